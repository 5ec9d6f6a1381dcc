"""Friction identification of the cable in its sheath.

The study's set-up: a 500 g weight lifted through the sheath at constant cable
speeds from 0.0012 to 0.22 m/s (27 speeds, 25 pulls each), and a force ramped
until the cable breaks away (44 repetitions). Friction force here means the
force the motor applies at the spool minus the force needed at the far end
(the weight), in N.

- `steady_pull_means`: one constant-speed pull reduced to its steady part's
  mean speed and mean friction force.
- `fit_viscous_line`: F = k_v v + F_0 by ordinary least squares over the pulls
  (`scipy.stats.linregress`); the study found k_v = 54.71 kg/s, F_0 = 10.59 N
  (`rig.friction`).
- `breakaway_force_n`: the force at which a ramped cable first moves.
- `breakaway_statistics`: mean, SD, min, max and max/min of break-away forces
  (the real sheath's varied by a factor of about 2.5).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


@dataclass(frozen=True)
class ViscousFit:
    """F_friction = slope_kg_s * v + offset_n, over `n` pulls."""

    slope_kg_s: float
    offset_n: float
    slope_stderr_kg_s: float
    offset_stderr_n: float
    r_squared: float
    rmse_n: float
    n: int
    speed_range_m_s: tuple[float, float]
    residuals_n: np.ndarray
    ok: bool
    problems: list[str] = field(default_factory=list)

    def force_n(self, cable_speed_m_s: np.ndarray) -> np.ndarray:
        """The fitted line at the given speeds (N)."""
        return self.slope_kg_s * np.asarray(cable_speed_m_s, dtype=np.float64) + self.offset_n

    def to_dict(self) -> dict[str, Any]:
        return {
            "slope_kg_s": _num(self.slope_kg_s),
            "offset_n": _num(self.offset_n),
            "slope_stderr_kg_s": _num(self.slope_stderr_kg_s),
            "offset_stderr_n": _num(self.offset_stderr_n),
            "r_squared": _num(self.r_squared),
            "rmse_n": _num(self.rmse_n),
            "n": self.n,
            "speed_range_m_s": [_num(self.speed_range_m_s[0]), _num(self.speed_range_m_s[1])],
            "ok": self.ok,
            "problems": list(self.problems),
        }


@dataclass(frozen=True)
class BreakawayStats:
    """Static break-away forces over repetitions (N); ratio = max / min."""

    mean_n: float
    sd_n: float
    min_n: float
    max_n: float
    ratio_max_min: float
    n: int
    n_without_motion: int  # repetitions in which the cable never moved (NaN inputs)

    def to_dict(self) -> dict[str, Any]:
        return {
            "mean_n": _num(self.mean_n),
            "sd_n": _num(self.sd_n),
            "min_n": _num(self.min_n),
            "max_n": _num(self.max_n),
            "ratio_max_min": _num(self.ratio_max_min),
            "n": self.n,
            "n_without_motion": self.n_without_motion,
        }


def steady_pull_means(
    cable_speed_m_s: np.ndarray, friction_force_n: np.ndarray, *, target_speed_m_s: float | None = None, tolerance: float = 0.1
) -> tuple[float, float, int]:
    """Mean speed (m/s), mean friction force (N) and sample count of the steady
    part of one constant-speed pull: the samples whose speed is within
    +-tolerance (relative) of the target speed (default: the median of the
    positive speeds). (nan, nan, 0) when there is no such part."""
    v = np.asarray(cable_speed_m_s, dtype=np.float64)
    f = np.asarray(friction_force_n, dtype=np.float64)
    if v.shape != f.shape:
        raise ValueError(f"cable_speed_m_s has {v.size} samples but friction_force_n has {f.size}: accepted equally long arrays")
    finite = np.isfinite(v) & np.isfinite(f)
    v, f = v[finite], f[finite]
    if target_speed_m_s is None:
        moving = v[v > 0]
        if moving.size == 0:
            return math.nan, math.nan, 0
        target_speed_m_s = float(np.median(moving))
    steady = np.abs(v - target_speed_m_s) <= tolerance * abs(target_speed_m_s)
    if not np.any(steady):
        return math.nan, math.nan, 0
    return float(np.mean(v[steady])), float(np.mean(f[steady])), int(np.sum(steady))


def fit_viscous_line(cable_speed_m_s: np.ndarray, friction_force_n: np.ndarray, *, min_pulls: int = 3) -> ViscousFit:
    """Least-squares line F = k_v v + F_0 through (speed, friction force) pairs,
    one per constant-speed pull (units m/s and N; k_v in kg/s = N s/m).

    Non-finite pairs are dropped. Not `ok` (with `problems`) for fewer than
    `min_pulls` pairs, fewer than two distinct speeds, or a negative slope.
    """
    v = np.asarray(cable_speed_m_s, dtype=np.float64).ravel()
    f = np.asarray(friction_force_n, dtype=np.float64).ravel()
    nan = math.nan
    if v.shape != f.shape:
        problem = f"cable_speed_m_s has {v.size} values but friction_force_n has {f.size}: accepted one speed per force"
        return ViscousFit(nan, nan, nan, nan, nan, nan, 0, (nan, nan), np.zeros(0), False, [problem])
    finite = np.isfinite(v) & np.isfinite(f)
    v, f = v[finite], f[finite]
    problems: list[str] = []
    if v.size < min_pulls:
        problems.append(f"{v.size} pulls with finite speed and force: accepted at least {min_pulls}")
    elif np.unique(v).size < 2:
        problems.append(f"all pulls at one speed ({v[0]:g} m/s): accepted at least two distinct speeds")
    if problems:
        rng = (float(v.min()), float(v.max())) if v.size else (nan, nan)
        return ViscousFit(nan, nan, nan, nan, nan, nan, int(v.size), rng, np.zeros(0), False, problems)
    res = stats.linregress(v, f)
    residuals = f - (res.slope * v + res.intercept)
    if res.slope < 0:
        problems.append(f"the viscous slope is negative ({res.slope:.3g} kg/s): accepted a force that grows with speed")
    return ViscousFit(
        slope_kg_s=float(res.slope),
        offset_n=float(res.intercept),
        slope_stderr_kg_s=float(res.stderr) if v.size > 2 else nan,
        offset_stderr_n=float(res.intercept_stderr) if v.size > 2 else nan,
        r_squared=float(res.rvalue**2),
        rmse_n=float(np.sqrt(np.mean(residuals**2))),
        n=int(v.size),
        speed_range_m_s=(float(v.min()), float(v.max())),
        residuals_n=residuals,
        ok=not problems,
        problems=problems,
    )


def breakaway_force_n(
    force_n: np.ndarray, cable_speed_m_s: np.ndarray, *, speed_threshold_m_s: float = 0.005, load_n: float = 0.0
) -> float:
    """Static break-away of one ramp: the force at the first sample whose cable
    speed exceeds `speed_threshold_m_s`, minus the far-end load (N).
    NaN if the cable never moved."""
    f = np.asarray(force_n, dtype=np.float64)
    v = np.asarray(cable_speed_m_s, dtype=np.float64)
    if f.shape != v.shape:
        raise ValueError(f"force_n has {f.size} samples but cable_speed_m_s has {v.size}: accepted equally long arrays")
    moving = np.flatnonzero(v > speed_threshold_m_s)
    if moving.size == 0:
        return math.nan
    return float(f[moving[0]] - load_n)


def breakaway_statistics(breakaway_forces_n: np.ndarray) -> BreakawayStats:
    """Mean, sample SD (ddof=1), min, max and max/min of break-away forces (N).

    NaN entries (repetitions without motion) are counted apart and left out.
    SD is NaN for one repetition; the ratio is NaN if the minimum is <= 0.
    """
    f = np.asarray(breakaway_forces_n, dtype=np.float64).ravel()
    moved = f[np.isfinite(f)]
    n_without = int(f.size - moved.size)
    if moved.size == 0:
        return BreakawayStats(math.nan, math.nan, math.nan, math.nan, math.nan, 0, n_without)
    lo, hi = float(moved.min()), float(moved.max())
    return BreakawayStats(
        mean_n=float(np.mean(moved)),
        sd_n=float(np.std(moved, ddof=1)) if moved.size > 1 else math.nan,
        min_n=lo,
        max_n=hi,
        ratio_max_min=hi / lo if lo > 0 else math.nan,
        n=int(moved.size),
        n_without_motion=n_without,
    )
