"""`SimRig`: a rig without hardware, behind the same `rig.Rig` interface.

The closed loop (controller at 1 kHz with one sample of delay, plant sub-steps
of 100 us, participant, sensors) runs in one jitted kernel, `sim.plant.run_chunk`;
this class keeps the rig's bookkeeping around it: configuration, arming and
e-stop, setpoint queues on the rig clock, pacing, and turning telemetry rows
into `rig.Sample`s.

Pacing is the caller's choice, not a second code path: unpaced, each
`samples()` advances ``chunk_s`` of simulated time; paced (``realtime=True``),
it advances to the wall clock since `open()`.

Status and faults: `Status` bits come from the kernel each sample (ARMED,
FORCE_MODE / SPEED_MODE from the mode actually commanded, SAFE_STATE while the
motor is disabled, ESTOP while latched, SETPOINT_STARVED past the last stamp of
the active controller's setpoints). Trips (FORCE_LIMIT, SPEED_LIMIT) latch in
the controller until `arm()`; the warnings MOTOR_SATURATED (current at a limit)
and SLACK_CABLE (measured force below half the pretension while armed and
tethered) are reported while they hold. The e-stop and trips disable the motor
(see `rig.controllers` for why not pretension only).

Reproducibility: every random number comes from the seed. Noise is drawn per
second of rig time from ``numpy.random.default_rng([seed, NOISE_STREAM, second])``
(so a run does not depend on how it was chunked), the participant from
``default_rng([seed, PERSON_STREAM])``. The same seed, configuration and
setpoints give the same telemetry, bit for bit.
"""
from __future__ import annotations

import dataclasses
import math
import threading
import time

import numpy as np

from rig.config import Anthropometrics, CableGeometry, RigConfig
from rig.controllers import (
    C_REF_GA,
    new_controller_state,
    pack_controller,
    reset_controller,
)
from rig.ga_model import arm_segments, gravity_torque_max_nm
from rig.interface import LinkStats, Rig, RigError, RigInfo, Sample, Setpoints, Status
from sim import participant as part
from sim import plant
from sim import sensors

NOISE_STREAM = 1
PERSON_STREAM = 2
SENSOR_STREAM = 3
TICKS_PER_NOISE_BLOCK = 1000

PENDULUM_ARM_M = 0.45  # bench pendulum: weight's distance from the axis (estimate)
PENDULUM_ROD_INERTIA_KG_M2 = 0.05  # estimate
PENDULUM_GRAVITY_TORQUE_NM = 11.0  # used when the configuration has no G/A model (estimate)

_BASE_STATUS = int(Status.CONFIGURED)
_SETPOINT_KINDS = ("force_n", "angle_deg", "cable_speed_m_s", "display_angle_deg")
# which setpoint kind each controller follows (None: none)
_CONTROLLER_SETPOINT = {
    "unpowered": None,
    "DF": "force_n",
    "DFF": "force_n",
    "IF": "force_n",
    "position": "angle_deg",
    "speed": "cable_speed_m_s",
    "open_force": "force_n",
}


@dataclasses.dataclass
class _Queue:
    t_us: np.ndarray
    values: np.ndarray


class SimRig(Rig):
    """A simulated rig (see the module docstring).

    seed: all randomness. realtime: pace to the wall clock. chunk_s: simulated
    time per `samples()` call when unpaced. initial_angle_deg: where the arm or
    pendulum starts (default: hanging, 0 deg); with a tethered joint the cable
    starts at the tension that holds it there (as if put there and let go).
    participant: False leaves the joint without a person's torque (plant tests).
    """

    def __init__(
        self,
        seed: int = 0,
        realtime: bool = False,
        chunk_s: float = 0.05,
        *,
        initial_angle_deg: float = 0.0,
        participant: bool = True,
    ):
        if not (0.001 <= chunk_s <= 10.0):
            raise ValueError(f"SimRig chunk_s = {chunk_s!r}: accepted 0.001 to 10 s")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"SimRig seed = {seed!r}: accepted an integer >= 0")
        self.seed = int(seed)
        self.realtime = bool(realtime)
        self.chunk_s = float(chunk_s)
        self._initial_angle_rad = math.radians(initial_angle_deg)
        self._with_participant = participant
        self._lock = threading.Lock()
        self._estop_requested = False
        self._opened = False
        self._armed = False
        self._config: RigConfig | None = None
        self._ctrl_params: np.ndarray | None = None
        self._ctrl_state = new_controller_state()
        self._plant_p: np.ndarray | None = None
        self._plant_x: np.ndarray | None = None
        self._body_key: tuple | None = None
        self._part_params = np.zeros(part.N_PARAMS)
        self._part_state = part.new_participant_state()
        sensor_rng = np.random.default_rng([self.seed, SENSOR_STREAM])
        self._imu_p = sensors.pack_imu(sensor_rng)
        self._lc_p = sensors.pack_load_cell(sensor_rng)
        self._enc_p = sensors.pack_encoder()
        self._imu_s = sensors.new_imu_state()
        self._lc_s = sensors.new_load_cell_state()
        self._enc_s = sensors.new_encoder_state()
        self._clock = np.zeros(plant.K_N, dtype=np.int64)
        self._seq = 0
        self._wall_t0 = 0.0
        self._queues: dict[str, _Queue] = {k: _Queue(np.zeros(0, np.int64), np.zeros(0)) for k in _SETPOINT_KINDS}
        self._display_s_rad = (np.zeros(0), np.zeros(0))
        self._no_setpoints = (np.zeros(0), np.zeros(0, dtype=np.bool_))
        self._noise_first_block = -1
        self._noise_last_block = -1
        self._noise_rows = np.zeros((0, plant.NZ_N))
        self._rows = np.zeros((0, plant.R_N_COLS))
        self.last_rows = np.zeros((0, plant.R_N_COLS))
        """Telemetry rows of the last `samples()` call, with the plant's true state
        (columns `sim.plant.R_*`): for tests and for checking the sensors."""

    # ------------------------------------------------------------ Rig
    def open(self) -> RigInfo:
        if not self._opened:
            self._opened = True
            self._wall_t0 = time.monotonic() - self._clock[plant.K_TICK] * 1e-3
        return RigInfo(name="sim", firmware="exoconsole-sim", protocol_version="-",
                       capabilities=("realtime" if self.realtime else "unpaced", "truth"))

    def configure(self, config: RigConfig) -> None:
        if not isinstance(config, RigConfig):
            raise RigError(f"configure: expected a RigConfig, got {type(config).__name__}")
        old = self._config
        if self._armed and old is not None:
            if dataclasses.replace(config, assistance=old.assistance, gains=old.gains) != old:
                raise RigError("configure while armed: only assistance and gains may change; disarm first")
        ctrl_params = pack_controller(config)
        self._build_plant(config)
        if old is None or old.telemetry_rate_hz != config.telemetry_rate_hz:
            self._clock[plant.K_NEXT_ROW] = math.ceil(self._clock[plant.K_TICK] * 1e-3 * config.telemetry_rate_hz)
        support = config.assistance if (ctrl_params[C_REF_GA] != 0.0 and config.controller in ("DF", "DFF", "IF")) else 0.0
        part.set_expected_support(self._part_params, support)
        self._ctrl_params = ctrl_params
        self._config = config

    def arm(self) -> None:
        if self._config is None:
            raise RigError("arm: configure the rig first")
        if not self._opened:
            raise RigError("arm: open the rig first")
        with self._lock:
            self._estop_requested = False
            reset_controller(self._ctrl_state)
            self._armed = True

    def disarm(self) -> None:
        self._armed = False

    def set_setpoints(self, setpoints: Setpoints) -> None:
        if setpoints.kind not in _SETPOINT_KINDS:
            raise RigError(f"set_setpoints: kind {setpoints.kind!r} unknown; accepted {', '.join(_SETPOINT_KINDS)}")
        if setpoints.t_us.size == 0:
            return
        if not np.all(np.isfinite(setpoints.values)):
            raise RigError(f"set_setpoints: {setpoints.kind} values must be finite")
        q = self._queues[setpoints.kind]
        keep = q.t_us < setpoints.t_us[0]
        q.t_us = np.concatenate([q.t_us[keep], setpoints.t_us])
        q.values = np.concatenate([q.values[keep], setpoints.values])
        if setpoints.kind == "display_angle_deg":
            self._update_display()

    def samples(self, timeout_s: float = 0.05) -> list[Sample]:
        if not self._opened:
            raise RigError("samples: the rig is not open")
        if self._config is None:
            time.sleep(min(timeout_s, self.chunk_s) if self.realtime else 0.0)
            return []
        if self.realtime:
            rate = self._config.telemetry_rate_hz
            deadline = time.monotonic() + max(0.0, timeout_s)
            while True:
                target = int((time.monotonic() - self._wall_t0) * 1000.0)
                due_tick = math.ceil(self._clock[plant.K_NEXT_ROW] * 1000.0 / rate)
                if target > due_tick or time.monotonic() >= deadline:
                    break
                wait = (due_tick + 1 - target) * 1e-3
                time.sleep(max(0.0005, min(wait, deadline - time.monotonic())))
            n_ticks = max(0, target - int(self._clock[plant.K_TICK]))
        else:
            n_ticks = max(1, int(round(self.chunk_s * 1000.0)))
        return self.advance(n_ticks)

    def now_us(self) -> int:
        return int(self._clock[plant.K_TICK]) * 1000

    def estop(self) -> None:
        with self._lock:
            self._estop_requested = True

    def close(self) -> None:
        self._armed = False
        self._opened = False

    def link_stats(self) -> LinkStats:
        return LinkStats(connected=self._opened, frames_per_s=float(self._config.telemetry_rate_hz) if self._config else 0.0)

    # ------------------------------------------------------------ simulation
    def advance(self, n_ticks: int) -> list[Sample]:
        """Run the closed loop for n_ticks control periods (1 ms) and return the samples."""
        rows = self._advance_rows(n_ticks)
        seq = self._seq
        out = []
        append = out.append
        # columns 0..R_FAULTS of a row are the Sample's fields without seq, in order
        for t, a, w, f, fr, cf, cs, rpm, v, fm, st, fl in rows[:, : plant.R_FAULTS + 1].tolist():
            append(Sample(int(t), seq, a, w, f, fr, cf, cs, rpm, v, fm, int(st), int(fl)))
            seq += 1
        self._seq = seq
        return out

    def _advance_rows(self, n_ticks: int) -> np.ndarray:
        """Run the kernel for n_ticks; the telemetry rows (columns `sim.plant.R_*`)."""
        assert self._config is not None and self._ctrl_params is not None
        assert self._plant_p is not None and self._plant_x is not None
        if n_ticks <= 0:
            self.last_rows = self._rows[:0].copy()
            return self.last_rows
        cfg = self._config
        tick0 = int(self._clock[plant.K_TICK])
        with self._lock:
            estop_tick = 0 if self._estop_requested else -1
            self._estop_requested = False
        kind = _CONTROLLER_SETPOINT[cfg.controller]
        if cfg.reference_source == "ga_model" and cfg.controller in ("DF", "DFF", "IF"):
            kind = None  # the G/A model gives the reference; force setpoints are not played
        setpoint, starved = self._setpoints_at(kind, tick0, n_ticks)
        if self._prune(tick0 * 1000):
            self._update_display()
        ref_t_s, ref_angle_rad = self._display_s_rad
        no_target = ref_t_s.size == 0
        # No target on the screen (or the calibration sweep moving the arm): the person relaxes.
        part.set_relaxed(self._part_params, no_target or cfg.controller == "position")
        human = self._with_participant and (cfg.end_effector == "suit" or (cfg.end_effector == "pendulum" and not no_target))
        noise = self._noise(tick0, n_ticks)
        max_rows = n_ticks * cfg.telemetry_rate_hz // 1000 + 2
        if self._rows.shape[0] < max_rows:
            self._rows = np.zeros((max_rows, plant.R_N_COLS))
        n_rows = plant.run_chunk(
            self._ctrl_params, self._ctrl_state, self._plant_p, self._plant_x, self._part_params, self._part_state,
            self._imu_p, self._imu_s, self._lc_p, self._lc_s, self._enc_p, self._enc_s, self._clock, n_ticks,
            setpoint, starved, ref_t_s, ref_angle_rad, noise, self._armed, estop_tick, _BASE_STATUS, human,
            float(cfg.telemetry_rate_hz), self._rows,
        )  # fmt: skip
        rows = self._rows[:n_rows].copy()
        self.last_rows = rows
        return rows

    def _setpoints_at(self, kind: str | None, tick0: int, n_ticks: int) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order hold of the kind's queue at the ticks, in the controller's SI
        unit (NaN before the first stamp); starved = past the last stamp."""
        q = self._queues[kind] if kind is not None else None
        if q is None or q.t_us.size == 0:
            if self._no_setpoints[0].size != n_ticks:
                self._no_setpoints = (np.full(n_ticks, np.nan), np.zeros(n_ticks, dtype=np.bool_))
            return self._no_setpoints
        t_us = np.arange(tick0 * 1000, (tick0 + n_ticks) * 1000, 1000, dtype=np.int64)
        idx = np.searchsorted(q.t_us, t_us, side="right") - 1
        if idx[0] >= 0:
            values = q.values[idx]
        else:
            values = np.where(idx >= 0, q.values[np.maximum(idx, 0)], np.nan)
        if kind == "angle_deg":
            values = np.radians(values)
        return values, t_us > q.t_us[-1]

    def _prune(self, now_us: int) -> bool:
        """Drop setpoints more than 10 s in the past (keeping the one in force);
        True if the display queue changed."""
        display_changed = False
        for kind, q in self._queues.items():
            if q.t_us.size > 4096 and q.t_us[1024] < now_us - 10_000_000:
                cut = int(np.searchsorted(q.t_us, now_us - 10_000_000, side="right")) - 1
                if cut > 0:
                    q.t_us = q.t_us[cut:]
                    q.values = q.values[cut:]
                    display_changed |= kind == "display_angle_deg"
        return display_changed

    def _update_display(self) -> None:
        q = self._queues["display_angle_deg"]
        self._display_s_rad = (q.t_us * 1e-6, np.radians(q.values))

    def _noise(self, tick0: int, n_ticks: int) -> np.ndarray:
        """Pre-drawn noise for ticks tick0..tick0+n_ticks-1, independent of chunking:
        one block of TICKS_PER_NOISE_BLOCK rows per second of rig time."""
        first = tick0 // TICKS_PER_NOISE_BLOCK
        last = (tick0 + n_ticks - 1) // TICKS_PER_NOISE_BLOCK
        if first != self._noise_first_block or last > self._noise_last_block:
            blocks = []
            for block in range(first, last + 1):
                rng = np.random.default_rng([self.seed, NOISE_STREAM, block])
                b = rng.standard_normal((TICKS_PER_NOISE_BLOCK, plant.NZ_N))
                b[:, plant.NZ_STICK] = rng.random(TICKS_PER_NOISE_BLOCK)
                blocks.append(b)
            self._noise_rows = np.concatenate(blocks) if len(blocks) > 1 else blocks[0]
            self._noise_first_block = first
            self._noise_last_block = last
        start = tick0 - first * TICKS_PER_NOISE_BLOCK
        return self._noise_rows[start : start + n_ticks]

    def _build_plant(self, config: RigConfig) -> None:
        """(Re)build the plant when the end effector or body changed; re-tether
        the cable when a condition ties it on or off (suit, unpowered).

        The body (the arm or pendulum and the cable geometry) comes from a
        geometric G/A model: its anthropometrics (defaults if None), geometry and,
        on the pendulum, gravity torque. A fitted model describes the force
        curve, not the body, so it keeps the body already built for this end
        effector (defaults if there is none yet).
        """
        ee = config.end_effector
        ga = config.ga_model
        prev = self._body_key
        if (ga is None or ga.kind == "fitted") and prev is not None and prev[0] == ee:
            key = prev
        else:
            geometry = ga.geometry if ga is not None else CableGeometry()
            if ee == "suit":
                anthro = ga.anthropometrics if (ga is not None and ga.anthropometrics is not None) else Anthropometrics()
                tau_g = gravity_torque_max_nm(anthro)
            else:
                anthro = None
                use_ga = ee == "pendulum" and ga is not None and ga.kind == "geometric"
                tau_g = ga.gravity_torque_max_nm if use_ga else PENDULUM_GRAVITY_TORQUE_NM
            key = (ee, anthro, geometry, round(tau_g, 9))
        _, anthro, geometry, tau_g = key
        if anthro is not None:
            inertia = arm_segments(anthro).inertia_about_shoulder_kg_m2
        else:
            inertia = tau_g * PENDULUM_ARM_M / plant.G_M_S2 + PENDULUM_ROD_INERTIA_KG_M2
        tethered = not (ee == "suit" and config.controller == "unpowered")
        if key != self._body_key or self._plant_p is None:
            p = plant.plant_params(ee, tethered=tethered, geometry=(geometry.a_m, geometry.b_m, geometry.phi_rad),
                                   limb_inertia_kg_m2=inertia, limb_gravity_torque_nm=tau_g)
            theta0 = self._initial_angle_rad if ee in ("suit", "pendulum") else 0.0
            tension = config.pretension_n
            if tethered and ee in ("suit", "pendulum") and theta0 > 0.0:
                arm = plant.moment_arm_m(theta0, geometry.a_m, geometry.b_m, geometry.phi_rad)
                tension = max(tension, tau_g * math.sin(theta0) / arm)
            self._plant_p = p
            self._plant_x = plant.initial_plant_state(p, tension, theta0)
            self._body_key = key
            person_rng = np.random.default_rng([self.seed, PERSON_STREAM])
            self._part_params = part.pack_participant(
                person_rng, inertia_kg_m2=inertia, gravity_torque_max_nm=tau_g,
                experimenter_hand=(ee == "pendulum"), preview_s=2.0,
            )  # fmt: skip
            self._part_state = part.new_participant_state()
            # a new plant: the sensors start afresh (no encoder jump, no stale IMU queue)
            self._imu_s = sensors.new_imu_state()
            self._lc_s = sensors.new_load_cell_state()
            self._enc_s = sensors.new_encoder_state()
        else:
            assert self._plant_x is not None
            was_tethered = self._plant_p[plant.PL_TETHERED] != 0.0
            self._plant_p[plant.PL_TETHERED] = 1.0 if tethered else 0.0
            if not tethered:
                self._plant_x[plant.X_T2] = 0.0
            if tethered and not was_tethered:
                plant.retether(self._plant_p, self._plant_x, config.pretension_n)
