"""The one interface the console drives: `Rig`, and the records that cross it.

Everything above `rig` talks to a rig only through `Rig`; `sim.SimRig` and
`rig.serial_rig.SerialRig` implement it, and nothing above `rig` knows which
one it has.

Clock: every time stamp that crosses this interface is on the *rig clock*, in
integer microseconds (`t_us`), counted from the rig's own start. The host
reads the rig clock with `Rig.now_us()` and stamps setpoints ahead of time on
that clock; the rig plays them back at their stamps (zero-order hold between
them, the last value held after the end).

Units: degrees for angles and deg/s for angular speeds (this is an edge of the
code: sensors and screens), SI for everything else, always in the field name.
"""
from __future__ import annotations

import abc
import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np

if TYPE_CHECKING:
    from rig.config import RigConfig


class Status(enum.IntFlag):
    """Bits of `Sample.status`: what the rig is doing."""

    CONFIGURED = 1 << 0
    ARMED = 1 << 1  # controller running, motor enabled
    ESTOP = 1 << 2  # emergency stop latched: motor disabled until disarm + arm
    FORCE_MODE = 1 << 3  # amplifier in current (torque) mode
    SPEED_MODE = 1 << 4  # amplifier in speed mode
    SETPOINT_STARVED = 1 << 5  # setpoints ran out; last value held
    SAFE_STATE = 1 << 6  # motor disabled or pretension only


class Fault(enum.IntFlag):
    """Bits of `Sample.faults`: conditions the operator must be told about.

    A fault latches until the next `arm()`; the rig drops to its safe state when
    any of `FORCE_LIMIT`, `SPEED_LIMIT`, `HEARTBEAT_LOST`, `SENSOR` is raised.
    """

    FORCE_LIMIT = 1 << 0  # measured cable force above the configured limit
    SPEED_LIMIT = 1 << 1  # cable speed above the configured limit
    HEARTBEAT_LOST = 1 << 2  # no host heartbeat for 200 ms (serial link)
    SENSOR = 1 << 3  # a sensor reading out of range or stale
    MOTOR_SATURATED = 1 << 4  # amplifier at its current limit (warning, not a trip)
    SLACK_CABLE = 1 << 5  # measured force below half the pretension while armed (warning)
    DEVICE_RESET = 1 << 6  # the device restarted since the last configure
    OVER_TEMPERATURE = 1 << 7


# Faults that drop the rig to its safe state; the rest are warnings.
TRIP_FAULTS = Fault.FORCE_LIMIT | Fault.SPEED_LIMIT | Fault.HEARTBEAT_LOST | Fault.SENSOR


@dataclass(frozen=True, slots=True)
class Sample:
    """One telemetry record, on the rig clock.

    Fields are in the order of the wire protocol's telemetry frame.
    """

    t_us: int  # rig clock, microseconds
    seq: int  # telemetry sequence number, +1 per sample; gaps mean loss
    angle_deg: float  # arm (or pendulum) elevation, 0 = hanging down, from the IMU
    angular_velocity_deg_s: float  # elevation rate from the IMU
    force_n: float  # measured cable force, load cell
    force_ref_n: float  # reference force the controller is tracking now
    command_force_n: float  # controller output in current mode, as force at the cable (0 in speed mode)
    command_speed_m_s: float  # controller output in speed mode, cable speed (0 in current mode)
    motor_speed_rpm: float  # motor shaft speed, encoder
    cable_speed_m_s: float  # spool surface speed from the encoder, + = pulling
    # Force the motor exerts on the cable at the spool, from the amplifier's actual
    # current I: I * k_t * gear ratio * efficiency / spool radius (what a real ESCON
    # reports on its analog "actual current" output). In speed mode, this minus
    # force_n is the sheath friction.
    motor_force_n: float
    status: int  # `Status` bits
    faults: int  # `Fault` bits

    FIELDS = (
        "t_us", "seq", "angle_deg", "angular_velocity_deg_s", "force_n", "force_ref_n",
        "command_force_n", "command_speed_m_s", "motor_speed_rpm", "cable_speed_m_s",
        "motor_force_n", "status", "faults",
    )  # fmt: skip


SetpointKind = Literal["force_n", "angle_deg", "cable_speed_m_s", "display_angle_deg"]


@dataclass(frozen=True)
class Setpoints:
    """A block of time-stamped setpoints, sent ahead of time.

    kind:
      - ``force_n``: force reference for DF/DFF/IF when the configuration's
        ``reference_source`` is ``"setpoint"`` (bench protocols), and the force
        command for the ``open_force`` controller (friction break-away).
      - ``angle_deg``: position setpoints for the ``position`` controller
        (calibration sweep).
      - ``cable_speed_m_s``: speed setpoints for the ``speed`` controller
        (friction identification).
      - ``display_angle_deg``: the reference angle the participant's screen shows
        at each time. The real device ignores it (it only logs it); the simulated
        participant (and the experimenter's hand on the pendulum) follows it,
        using the preview the screen gives.

    t_us and values are 1-D arrays of equal length, t_us strictly increasing.
    A new block of a kind replaces every queued setpoint of that kind at or after
    its first stamp.
    """

    kind: SetpointKind
    t_us: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.t_us, dtype=np.int64)
        v = np.asarray(self.values, dtype=np.float64)
        if t.ndim != 1 or t.shape != v.shape:
            raise ValueError(f"setpoints: t_us and values must be 1-D of equal length, got {t.shape} and {v.shape}")
        if t.size > 1 and np.any(np.diff(t) <= 0):
            raise ValueError("setpoints: t_us must be strictly increasing")
        object.__setattr__(self, "t_us", t)
        object.__setattr__(self, "values", v)


@dataclass(frozen=True)
class RigInfo:
    """What a rig says about itself when opened."""

    name: str  # "sim" or the device name from HELLO
    firmware: str
    protocol_version: str  # wire protocol major.minor ("-" for the in-process sim)
    capabilities: tuple[str, ...] = ()


@dataclass
class LinkStats:
    """Link quality, for the dashboard. The in-process sim reports a perfect link."""

    connected: bool = True
    frames_per_s: float = 0.0
    frames_lost: int = 0
    crc_errors: int = 0
    rtt_ms: float = 0.0
    reconnects: int = 0
    extra: dict[str, float] = field(default_factory=dict)


class RigError(Exception):
    """A rig could not do what was asked (bad state, link down, NACK). The message says why."""


class LinkLost(RigError):
    """The link to the rig went away; the rig has dropped (or will drop) to its safe state."""


class Rig(abc.ABC):
    """The rig interface. Methods are called from one thread (the session's),
    except `estop()`, which may be called from any thread at any time and must
    reach the safe state within one control period (1 ms) on the rig."""

    @abc.abstractmethod
    def open(self) -> RigInfo:
        """Connect (handshake, version check) and return what the rig is."""

    @abc.abstractmethod
    def configure(self, config: RigConfig) -> None:
        """Apply a configuration. Allowed while disarmed; while armed only the
        assistance level and gains may change (anything else raises RigError)."""

    @abc.abstractmethod
    def arm(self) -> None:
        """Start the controller and enable the motor; clears latched faults and e-stop."""

    @abc.abstractmethod
    def disarm(self) -> None:
        """Stop the controller and disable the motor (safe state)."""

    @abc.abstractmethod
    def set_setpoints(self, setpoints: Setpoints) -> None:
        """Queue setpoints on the rig clock (see `Setpoints`)."""

    @abc.abstractmethod
    def samples(self, timeout_s: float = 0.05) -> list[Sample]:
        """Return the telemetry samples that arrived since the last call, waiting
        at most timeout_s for at least one. Raises LinkLost if the link is gone.

        A simulated rig advances its simulation here: a paced one up to the wall
        clock, an unpaced one by a fixed chunk of simulated time per call."""

    @abc.abstractmethod
    def now_us(self) -> int:
        """The rig clock now (for a simulated rig: the simulated time reached)."""

    @abc.abstractmethod
    def estop(self) -> None:
        """Emergency stop: motor disabled (pretension only if configured), latched."""

    @abc.abstractmethod
    def close(self) -> None:
        """Drop to the safe state and release the link. Idempotent."""

    def link_stats(self) -> LinkStats:
        return LinkStats()

    def __enter__(self) -> Rig:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
