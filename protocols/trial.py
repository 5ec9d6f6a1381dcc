"""One concrete trial of an expanded protocol, and the trial kinds it can be.

Each kind declares the reference it produces, its parameters (name with unit,
default, accepted range) and how its duration and reference follow from them.
The schema validates protocol files against these declarations, the expansion
uses them to compute durations, and `Trial.reference_at` evaluates them.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Callable, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from protocols import trajectories as tj

RIG_MAX_FORCE_N = 220.0  # continuous cable force of the rig (motor, GP42 26:1, 17 mm spool)
MAX_ANGLE_DEG = 180.0
MAX_CABLE_SPEED_M_S = 1.0
MAX_FREQUENCY_HZ = 10.0  # far above what an arm or the 200 Hz IMU can follow: a larger value is a typo
MAX_ANGULAR_SPEED_DEG_S = 1000.0

REFERENCES = ("angle", "force", "position", "cable_speed", "none")
REQUIRED = object()


@dataclass(frozen=True)
class ParamSpec:
    """A trial parameter; `check` names its accepted range (see `protocols.schema`)."""

    check: str
    default: Any = REQUIRED
    help: str = ""


@dataclass(frozen=True)
class TrialKind:
    """What a trial kind needs and produces (all functions take the trial's params)."""

    name: str
    reference: str
    params: Mapping[str, ParamSpec]
    duration_s: Callable[[Mapping[str, Any]], float]
    reference_fn: Callable[[NDArray[np.float64], Mapping[str, Any]], NDArray[np.float64]]
    derived: Callable[[Mapping[str, Any]], dict[str, float]] = lambda p: {}
    start_deg: Callable[[Mapping[str, Any]], float] | None = None  # angle/position kinds only
    end_deg: Callable[[Mapping[str, Any]], float] | None = None
    cycle_s: Callable[[Mapping[str, Any]], float] | None = None  # for "skip_cycles"
    checks: Callable[[Mapping[str, Any]], list[tuple[str, str, str]]] = lambda p: []  # (key, problem, accepted)


def _f(p: Mapping[str, Any], k: str) -> float:
    return float(p[k])


def _mjt_duration(p: Mapping[str, Any]) -> float:
    return tj.out_and_back_duration_s(_f(p, "start_deg"), _f(p, "target_deg"), _f(p, "peak_speed_deg_s"), _f(p, "hold_s"))


def _mjt_ref(t: NDArray[np.float64], p: Mapping[str, Any]) -> NDArray[np.float64]:
    return tj.out_and_back_deg(t, _f(p, "start_deg"), _f(p, "target_deg"), _f(p, "peak_speed_deg_s"), _f(p, "hold_s"))


def _mjt_checks(p: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    if abs(_f(p, "target_deg") - _f(p, "start_deg")) < 1e-9:
        return [("target_deg", "the target equals start_deg, so there is no move", "a target different from start_deg")]
    return []


_MOVE_PARAMS = {
    "target_deg": ParamSpec("angle", help="angle the move goes to"),
    "start_deg": ParamSpec("angle", 0.0, "angle held before and returned to after the move"),
    "peak_speed_deg_s": ParamSpec("angular_speed", help="peak elevation speed of each move"),
    "hold_s": ParamSpec("nonneg", 2.0, "hold before the move and at the target"),
}


def _sine_duration(p: Mapping[str, Any]) -> float:
    return tj.whole_cycles_duration_s(_f(p, "duration_s"), _f(p, "frequency_hz"))


def _sine_checks(p: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    lo, hi = _f(p, "offset_deg") - _f(p, "amplitude_deg"), _f(p, "offset_deg") + _f(p, "amplitude_deg")
    if lo < 0 or hi > MAX_ANGLE_DEG:
        return [("amplitude_deg", f"the sine spans {lo:g} to {hi:g} deg",
                 f"offset_deg +- amplitude_deg within 0 to {MAX_ANGLE_DEG:g} deg")]
    return []


def _calibration_checks(p: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    if _f(p, "low_deg") >= _f(p, "high_deg"):
        return [("high_deg", f"high_deg is not above low_deg = {_f(p, 'low_deg'):g}", "high_deg > low_deg")]
    return []


def _force_peak_checks(p: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    if _f(p, "peak_n") <= _f(p, "pretension_n"):
        return [("peak_n", f"peak_n is not above pretension_n = {_f(p, 'pretension_n'):g}", "peak_n > pretension_n")]
    return []


def _friction_derived(p: Mapping[str, Any]) -> dict[str, float]:
    pull_s = tj.friction_pull_s(_f(p, "speed_m_s"), _f(p, "distance_m"), _f(p, "min_pull_s"))
    return {"pull_s": pull_s, "return_s": _f(p, "speed_m_s") * pull_s / _f(p, "return_speed_m_s")}


def _friction_duration(p: Mapping[str, Any]) -> float:
    d = _friction_derived(p)
    return d["pull_s"] + d["return_s"] + _f(p, "pause_s")


KINDS: dict[str, TrialKind] = {
    k.name: k
    for k in [
        TrialKind(
            "step", "force",
            {"amplitude_n": ParamSpec("force", help="force held during the step"),
             "hold_s": ParamSpec("positive", 4.0, "time at the step amplitude"),
             "rest_s": ParamSpec("nonneg", 4.0, "time at the pretension after the step"),
             "pretension_n": ParamSpec("force", 5.0, "force between steps")},
            lambda p: _f(p, "hold_s") + _f(p, "rest_s"),
            lambda t, p: tj.step_force_n(t, _f(p, "amplitude_n"), _f(p, "hold_s"), _f(p, "pretension_n")),
        ),
        TrialKind(
            "ramp", "force",
            {"peak_n": ParamSpec("force", 150.0, "force the ramp rises to"),
             "rate_n_s": ParamSpec("positive", 50.0, "slope of the ramp"),
             "lead_s": ParamSpec("nonneg", 1.0, "time at the pretension before the ramp"),
             "hold_s": ParamSpec("nonneg", 1.0, "time at the peak"),
             "rest_s": ParamSpec("nonneg", 4.0, "time at the pretension after the ramp"),
             "pretension_n": ParamSpec("force", 5.0, "force before and after the ramp")},
            lambda p: tj.ramp_duration_s(_f(p, "peak_n"), _f(p, "rate_n_s"), _f(p, "lead_s"), _f(p, "hold_s"), _f(p, "rest_s")),
            lambda t, p: tj.ramp_force_n(t, _f(p, "peak_n"), _f(p, "rate_n_s"), _f(p, "lead_s"), _f(p, "hold_s"), _f(p, "pretension_n")),
            checks=_force_peak_checks,
        ),
        TrialKind(
            "force_sine", "force",
            {"amplitude_n": ParamSpec("force", 150.0, "peak force F0 of F0/2 (sin(2 pi f t - pi/2) + 1)"),
             "frequency_hz": ParamSpec("frequency", help="frequency f"),
             "duration_s": ParamSpec("positive", help="length, rounded up to whole cycles")},
            _sine_duration,
            lambda t, p: tj.raised_sine_force_n(t, _f(p, "amplitude_n"), _f(p, "frequency_hz")),
            derived=lambda p: {"cycles": round(_sine_duration(p) * _f(p, "frequency_hz"))},
            cycle_s=lambda p: 1.0 / _f(p, "frequency_hz"),
        ),
        TrialKind(
            "pendulum", "angle", _MOVE_PARAMS, _mjt_duration, _mjt_ref,
            start_deg=lambda p: _f(p, "start_deg"), end_deg=lambda p: _f(p, "start_deg"), checks=_mjt_checks,
        ),
        TrialKind(
            "mjt", "angle", _MOVE_PARAMS, _mjt_duration, _mjt_ref,
            start_deg=lambda p: _f(p, "start_deg"), end_deg=lambda p: _f(p, "start_deg"), checks=_mjt_checks,
        ),
        TrialKind(
            "sine", "angle",
            {"frequency_hz": ParamSpec("frequency", help="frequency f of offset + A sin(2 pi f t)"),
             "duration_s": ParamSpec("positive", help="length, rounded up to whole cycles"),
             "offset_deg": ParamSpec("angle", 50.0, "centre angle (and start angle)"),
             "amplitude_deg": ParamSpec("positive", 40.0, "amplitude A")},
            _sine_duration,
            lambda t, p: tj.sine_deg(t, _f(p, "offset_deg"), _f(p, "amplitude_deg"), _f(p, "frequency_hz")),
            derived=lambda p: {"cycles": round(_sine_duration(p) * _f(p, "frequency_hz"))},
            start_deg=lambda p: _f(p, "offset_deg"), end_deg=lambda p: _f(p, "offset_deg"),
            cycle_s=lambda p: 1.0 / _f(p, "frequency_hz"), checks=_sine_checks,
        ),
        TrialKind(
            "calibration", "position",
            {"low_deg": ParamSpec("angle", 10.0, "bottom of the sweep"),
             "high_deg": ParamSpec("angle", 90.0, "top of the sweep"),
             "sweep_s": ParamSpec("positive", 5.0, "time for each way"),
             "cycles": ParamSpec("count", 3, "up-and-down cycles")},
            lambda p: 2.0 * _f(p, "sweep_s") * int(p["cycles"]),
            lambda t, p: tj.calibration_sweep_deg(t, _f(p, "low_deg"), _f(p, "high_deg"), _f(p, "sweep_s"), int(p["cycles"])),
            start_deg=lambda p: _f(p, "low_deg"), end_deg=lambda p: _f(p, "low_deg"),
            cycle_s=lambda p: 2.0 * _f(p, "sweep_s"), checks=_calibration_checks,
        ),
        TrialKind(
            "friction_speed", "cable_speed",
            {"speed_m_s": ParamSpec("speed", help="constant pulling speed"),
             "distance_m": ParamSpec("positive", 0.01, "cable length pulled (unless min_pull_s is longer)"),
             "min_pull_s": ParamSpec("positive", 0.4, "shortest pull, so fast pulls settle"),
             "return_speed_m_s": ParamSpec("speed", 0.05, "speed paying the cable back out"),
             "pause_s": ParamSpec("nonneg", 0.5, "standstill after the return")},
            _friction_duration,
            lambda t, p: tj.friction_speed_profile_m_s(t, _f(p, "speed_m_s"), _friction_derived(p)["pull_s"],
                                                       _f(p, "return_speed_m_s"), _f(p, "pause_s")),
            derived=_friction_derived,
        ),
        TrialKind(
            "friction_breakaway", "force",
            {"rate_n_s": ParamSpec("positive", 10.0, "slope of the open-loop force ramp"),
             "peak_n": ParamSpec("force", 40.0, "force where the ramp stops"),
             "pretension_n": ParamSpec("force", 5.0, "force before the ramp and after it"),
             "rest_s": ParamSpec("nonneg", 2.0, "time at the pretension after the ramp")},
            lambda p: (_f(p, "peak_n") - _f(p, "pretension_n")) / _f(p, "rate_n_s") + _f(p, "rest_s"),
            lambda t, p: tj.breakaway_force_n(t, _f(p, "pretension_n"), _f(p, "rate_n_s"), _f(p, "peak_n")),
            checks=_force_peak_checks,
        ),
        TrialKind(
            "rest", "none",
            {"duration_s": ParamSpec("positive", help="length of the rest"),
             "cue": ParamSpec("text", "Rest: relax your arm", "what the screens show")},
            lambda p: _f(p, "duration_s"),
            lambda t, p: np.zeros(np.shape(t)),
        ),
    ]
}

# Keys of Trial.to_json() that are fields, not params.
_FIELDS = ("index", "block", "condition", "kind", "controller", "reference", "start_s", "duration_s",
           "analysed_from_s", "preview_s")
# Params added by the expansion to angle/position trials that begin away from where the last one ended.
APPROACH_PARAMS = ("approach_from_deg", "approach_move_s", "approach_s")


@dataclass(frozen=True)
class Trial:
    """One concrete trial: what the rig and the screens do, when, and which span is analysed.

    `start_s` is from the start of the session, `analysed_from_s` from the start
    of the trial. `params` hold the reference parameters under unit-named keys.
    Angle and position trials that begin away from where the previous trial
    ended start with a minimum-jerk approach (`approach_s`, not analysed).
    """

    index: int
    block: str
    condition: str | None
    kind: str
    controller: str | None
    reference: str
    start_s: float
    duration_s: float
    analysed_from_s: float
    preview_s: float
    params: Mapping[str, float | str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", MappingProxyType(dict(self.params)))

    def __hash__(self) -> int:  # params is a read-only mapping, which does not hash itself
        return hash((self.index, self.block, self.kind, self.start_s, self.duration_s))

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def reference_at(self, t_s: ArrayLike) -> NDArray[np.float64]:
        """The reference at `t_s` seconds from the trial start: deg for angle and position,
        N for force, m/s for cable_speed, zeros for none. Holds its end values outside the trial."""
        t = np.asarray(t_s, dtype=np.float64)
        kind = KINDS[self.kind]
        approach_s = float(self.params.get("approach_s", 0.0))
        own = kind.reference_fn(t - approach_s, self.params)
        if approach_s <= 0 or kind.start_deg is None:
            return np.asarray(own, dtype=np.float64)
        start = kind.start_deg(self.params)
        lead = tj.min_jerk_deg(t, float(self.params["approach_from_deg"]), start, float(self.params["approach_move_s"]))
        return np.where(t < approach_s, lead, own)

    def to_json(self) -> dict[str, Any]:
        """A flat dict: the fields, then the params (JSON-safe; inverse of `from_json`)."""
        d: dict[str, Any] = {k: getattr(self, k) for k in _FIELDS}
        d.update(self.params)
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> "Trial":
        """Rebuild a trial from `to_json()` output (used to resume a session)."""
        missing = [k for k in _FIELDS if k not in d]
        if missing:
            raise ValueError(f"trial record lacks {', '.join(missing)}")
        if d["kind"] not in KINDS:
            raise ValueError(f"trial record has unknown kind {d['kind']!r}; accepted: {', '.join(KINDS)}")
        params = {k: v for k, v in d.items() if k not in _FIELDS}
        return cls(
            index=int(d["index"]), block=str(d["block"]), condition=d["condition"], kind=str(d["kind"]),
            controller=d["controller"], reference=str(d["reference"]), start_s=float(d["start_s"]),
            duration_s=float(d["duration_s"]), analysed_from_s=float(d["analysed_from_s"]),
            preview_s=float(d["preview_s"]), params=params,
        )
