"""Rig configuration: frozen, validated when made.

Every invalid value raises `ConfigError`, whose message names the field, the
value and the accepted range; all problems of one object are reported at once.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Literal

ControllerKind = Literal["unpowered", "DF", "DFF", "IF", "position", "speed", "open_force"]
CONTROLLER_KINDS: tuple[str, ...] = ("unpowered", "DF", "DFF", "IF", "position", "speed", "open_force")
ReferenceSource = Literal["setpoint", "ga_model"]
EndEffector = Literal["fixed", "friction_weight", "pendulum", "suit"]
END_EFFECTORS: tuple[str, ...] = ("fixed", "friction_weight", "pendulum", "suit")

RIG_MAX_FORCE_N = 220.0  # continuous cable force of motor + GP42 26:1 + 17 mm spool


class ConfigError(ValueError):
    """An invalid configuration value. `problems` lists every one found."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("; ".join(problems))


def _check(problems: list[str], owner: str, name: str, value: float, lo: float, hi: float, unit: str = "") -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and lo <= value <= hi
    if not ok:
        u = f" {unit}" if unit else ""
        problems.append(f"{owner}.{name} = {value!r}: accepted {lo:g} to {hi:g}{u}")


def _check_choice(problems: list[str], owner: str, name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        problems.append(f"{owner}.{name} = {value!r}: accepted one of {', '.join(choices)}")


@dataclass(frozen=True)
class Anthropometrics:
    """A participant's body, as the G/A model and the simulated arm need it."""

    body_mass_kg: float = 70.0
    height_m: float = 1.75
    sex: Literal["male", "female"] = "male"

    def __post_init__(self) -> None:
        p: list[str] = []
        _check(p, "anthropometrics", "body_mass_kg", self.body_mass_kg, 20.0, 250.0, "kg")
        _check(p, "anthropometrics", "height_m", self.height_m, 1.0, 2.5, "m")
        _check_choice(p, "anthropometrics", "sex", self.sex, ("male", "female"))
        if p:
            raise ConfigError(p)


@dataclass(frozen=True)
class CableGeometry:
    """Cable-guide geometry about the shoulder's (or pendulum's) centre of rotation C.

    a_m: distance from C to the distal tip of the cable guide.
    b_m: distance from C to the cable's tether point on the upper arm (or pendulum).
    phi_rad: angle between the vertical through C and the line from C to the guide tip.
    """

    a_m: float = 0.12
    b_m: float = 0.20
    phi_rad: float = math.radians(20.0)

    def __post_init__(self) -> None:
        p: list[str] = []
        _check(p, "geometry", "a_m", self.a_m, 0.01, 1.0, "m")
        _check(p, "geometry", "b_m", self.b_m, 0.01, 1.0, "m")
        _check(p, "geometry", "phi_rad", self.phi_rad, 0.0, math.pi / 2, "rad")
        if p:
            raise ConfigError(p)


@dataclass(frozen=True)
class GAModelConfig:
    """Parameters of the gravity-assistance model (the math is in `rig.ga_model`).

    kind "geometric": F_ref from gravity torque and cable geometry.
    kind "fitted": the six-parameter per-person form, `fitted_params` =
    (a1_n, b1, b2, c_rad, d1, d2).
    gravity_torque_max_nm: gravity torque of the supported limb (or pendulum) at
    90 deg; tau_g(theta) = gravity_torque_max_nm * sin(theta) for a straight limb.
    anthropometrics: the person's body, if a person is supported (the simulated
    arm is built from it); None on the pendulum bench.
    min_angle_deg: below this only pretension is commanded (the moment arm vanishes at 0).
    """

    kind: Literal["geometric", "fitted"] = "geometric"
    gravity_torque_max_nm: float = 9.0
    geometry: CableGeometry = field(default_factory=CableGeometry)
    fitted_params: tuple[float, float, float, float, float, float] | None = None
    anthropometrics: Anthropometrics | None = None
    min_angle_deg: float = 5.0

    def __post_init__(self) -> None:
        p: list[str] = []
        _check_choice(p, "ga_model", "kind", self.kind, ("geometric", "fitted"))
        _check(p, "ga_model", "gravity_torque_max_nm", self.gravity_torque_max_nm, 0.0, 100.0, "N m")
        _check(p, "ga_model", "min_angle_deg", self.min_angle_deg, 0.0, 45.0, "deg")
        if self.kind == "fitted":
            if self.fitted_params is None or len(self.fitted_params) != 6 or not all(
                isinstance(x, (int, float)) and math.isfinite(x) for x in self.fitted_params
            ):
                p.append(f"ga_model.fitted_params = {self.fitted_params!r}: accepted six finite numbers (a1, b1, b2, c, d1, d2)")
        if p:
            raise ConfigError(p)


@dataclass(frozen=True)
class ControllerGains:
    """Gains of the active controller (units depend on the controller; see
    `rig.controllers` for each controller's equation and defaults).

    p, i: proportional and integral gain on the force error e = F_ref - F_e.
    k_s_m: IF only: cable speed per arm angular speed (m/rad), the transparency term.
    dff_reference_feedforward: DFF only: add F_ref on top of the friction
    feed-forward, as DF does (see `rig.controllers` for the default and why).
    """

    p: float = 0.0
    i: float = 0.0
    k_s_m: float = 0.0
    dff_reference_feedforward: bool = True

    def __post_init__(self) -> None:
        p: list[str] = []
        _check(p, "gains", "p", self.p, 0.0, 1e4)
        _check(p, "gains", "i", self.i, 0.0, 1e5)
        _check(p, "gains", "k_s_m", self.k_s_m, 0.0, 1.0, "m/rad")
        if p:
            raise ConfigError(p)


@dataclass(frozen=True)
class RigConfig:
    """What the console asks of the rig for one condition or bench task."""

    controller: ControllerKind = "DF"
    gains: ControllerGains | None = None  # None: the controller's documented defaults
    reference_source: ReferenceSource = "setpoint"
    ga_model: GAModelConfig | None = None  # required when reference_source == "ga_model"
    assistance: float = 0.75  # fraction of full gravity support, 0-1
    force_limit_n: float = 200.0  # trip above this measured force
    pretension_n: float = 5.0  # floor of every force command; keeps the cable taut
    speed_limit_m_s: float = 0.5  # trip above this cable speed
    telemetry_rate_hz: int = 200
    end_effector: EndEffector = "fixed"  # what the cable is attached to (the sim builds it; a real rig checks it)

    def __post_init__(self) -> None:
        p: list[str] = []
        _check_choice(p, "config", "controller", self.controller, CONTROLLER_KINDS)
        _check_choice(p, "config", "reference_source", self.reference_source, ("setpoint", "ga_model"))
        _check_choice(p, "config", "end_effector", self.end_effector, END_EFFECTORS)
        _check(p, "config", "assistance", self.assistance, 0.0, 1.0)
        _check(p, "config", "force_limit_n", self.force_limit_n, 1.0, RIG_MAX_FORCE_N, "N")
        _check(p, "config", "pretension_n", self.pretension_n, 0.0, 20.0, "N")
        _check(p, "config", "speed_limit_m_s", self.speed_limit_m_s, 0.01, 1.0, "m/s")
        if not isinstance(self.telemetry_rate_hz, int) or isinstance(self.telemetry_rate_hz, bool):
            p.append(f"config.telemetry_rate_hz = {self.telemetry_rate_hz!r}: accepted an integer 50 to 1000 Hz")
        else:
            _check(p, "config", "telemetry_rate_hz", self.telemetry_rate_hz, 50, 1000, "Hz")
        if self.reference_source == "ga_model" and self.ga_model is None:
            p.append("config.ga_model = None: required when reference_source is 'ga_model'")
        if isinstance(self.force_limit_n, (int, float)) and isinstance(self.pretension_n, (int, float)):
            if self.pretension_n >= self.force_limit_n:
                p.append(f"config.pretension_n = {self.pretension_n!r}: must be below force_limit_n ({self.force_limit_n!r} N)")
        if p:
            raise ConfigError(p)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (for the archive's /config channel and the wire)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> RigConfig:
        """Inverse of `to_dict`. Unknown keys are ignored and missing ones take
        their defaults, at every level (a newer or older archive still reads)."""

        def known(kind: type, x: dict[str, Any]) -> dict[str, Any]:
            names = {f.name for f in fields(kind)}
            return {k: v for k, v in x.items() if k in names}

        d = known(cls, d)
        if d.get("gains") is not None:
            d["gains"] = ControllerGains(**known(ControllerGains, d["gains"]))
        if d.get("ga_model") is not None:
            g = known(GAModelConfig, d["ga_model"])
            if g.get("geometry") is not None:
                g["geometry"] = CableGeometry(**known(CableGeometry, g["geometry"]))
            else:
                g.pop("geometry", None)
            if g.get("anthropometrics") is not None:
                g["anthropometrics"] = Anthropometrics(**known(Anthropometrics, g["anthropometrics"]))
            if g.get("fitted_params") is not None:
                g["fitted_params"] = tuple(g["fitted_params"])
            d["ga_model"] = GAModelConfig(**g)
        return cls(**d)
