"""Fit the six-parameter G/A form to a calibration sweep.

The sweep: a position controller lifts the relaxed arm from 10 to 90 deg in
5 s and lowers it back, three times; the cable force holding the arm is logged
at ~200 Hz. Sheath friction makes the lifting curve sit above the lowering
curve; the arm's weight is the curve midway between them. Steps:

1. Smooth the angle (quadratic Savitzky-Golay, 0.25 s) and find the cycles: rising
   crossings of the sweep's mid-angle with a Schmitt band of 10 % of the span;
   a cycle ends at the lowest angle between two rising crossings. The first
   cycle (the arm settling into the cuff) is discarded.
2. Split samples by the sign of angular velocity (lifting > +min_speed,
   lowering < -min_speed; the turn-arounds in between belong to neither), bin
   by angle (bin_width_deg), average each branch per bin; the midway curve is
   their mean where both branches have at least `min_samples_per_bin` samples.
3. Fit, by constrained least squares on the midway curve,

       F_ref(theta) = a1 sin(theta) / sqrt(1 - (b1 + b2 cos(c + theta)) / (d1 + d2 cos(c + theta)))

   with `scipy.optimize.minimize(method="trust-constr")` (an interior-point /
   trust-region method) and constraints keeping the denominator
   d1 + d2 cos(c + theta) and the square-root argument positive at every angle
   of the swept range.

Identifiability: the six parameters are not all determined by a curve.
Scaling (b1, b2, d1, d2) together changes nothing, and a1 trades against
(d1 - b1, d2 - b2). The optimiser therefore works on four identifiable
numbers and the six are reported in a fixed normalisation: d1^2 + d2^2 = 1,
and a1 = F_ref(theta_n) / sin(theta_n) at the top of the swept range theta_n
(so that the square-root argument is 1 there; a1 is then in newtons and is
the force at 90 deg for a sweep to 90 deg). `normalise_ga_params` puts any
parameter set into this normalisation, so fits can be compared.

A fit is not `ok` (and `problems` says why) when there are too few bins or too
small an angle span, the optimiser fails, the denominator or square-root
argument is not positive everywhere in the swept range or sits on its
positivity bound (the data ask for a denominator crossing zero), the RMSE
exceeds `max_rmse_n`, or just outside the swept range the curve turns invalid
or shoots up (the arm will go a little beyond the sweep).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize, signal

from rig.config import GAModelConfig
from rig.ga_model import fitted_force_n_array, ga_force_n_array

PARAM_NAMES = ("a1_n", "b1", "b2", "c_rad", "d1", "d2")

# Lower bounds the optimiser holds, in its internal normalisation: the denominator
# with d1^2 + d2^2 = 1; the numerator N = sin^2(theta) D / f^2 with f the force over
# the sweep's peak force, so N = 1e-3 means a force some 30x the peak (diverging).
_DENOMINATOR_BOUND = 0.02
_NUMERATOR_BOUND = 1e-3
_CONSTRAINT_GRID_N = 13  # the final check uses _CHECK_GRID_N
_CHECK_GRID_N = 181


class GAFitError(ValueError):
    """A fit that cannot become a controller's G/A model."""


@dataclass(frozen=True)
class SweepBins:
    """The calibration sweep reduced to per-angle-bin branch means."""

    angle_deg: np.ndarray  # mean angle of the bin's samples (both branches)
    lifting_force_n: np.ndarray
    lowering_force_n: np.ndarray
    midway_force_n: np.ndarray
    n_lifting: np.ndarray
    n_lowering: np.ndarray


@dataclass(frozen=True)
class GAFit:
    """Result of `fit_ga_model`. `params` = (a1_n, b1, b2, c_rad, d1, d2) in
    the module's normalisation, or None when no fit was possible."""

    params: tuple[float, float, float, float, float, float] | None
    ok: bool
    problems: list[str]
    bins: SweepBins
    fitted_force_n: np.ndarray  # model at bins.angle_deg
    residuals_n: np.ndarray  # bins.midway_force_n - fitted_force_n
    rmse_n: float
    angle_range_deg: tuple[float, float]
    min_denominator: float  # over the swept range, normalised d1^2 + d2^2 = 1
    min_sqrt_argument: float  # over the swept range
    cycles_found: int
    discarded_first_cycle: bool
    n_samples: int  # samples that entered the bins
    optimizer: dict[str, Any] = field(default_factory=dict)
    geometric_force_n: np.ndarray | None = None  # the geometric estimate at bins.angle_deg, for display

    @property
    def max_abs_residual_n(self) -> float:
        return float(np.max(np.abs(self.residuals_n))) if self.residuals_n.size else math.nan

    @property
    def mean_hysteresis_n(self) -> float:
        """Mean of lifting minus lowering force over the bins (N)."""
        d = self.bins.lifting_force_n - self.bins.lowering_force_n
        return float(np.mean(d)) if d.size else math.nan

    def force_n(self, angle_deg: np.ndarray) -> np.ndarray:
        """The fitted curve at any angles (deg); 0 where the form is invalid."""
        if self.params is None:
            return np.full(np.shape(angle_deg), np.nan)
        return fitted_force_n_array(np.radians(angle_deg), self.params)

    def to_config(self, base: GAModelConfig | None = None, *, min_angle_deg: float | None = None, allow_problems: bool = False) -> GAModelConfig:
        """A GAModelConfig(kind="fitted") with these parameters; geometry,
        anthropometrics, gravity torque and minimum angle are taken from `base`
        (e.g. the participant's geometric model). Raises GAFitError for a fit
        that is not ok, unless `allow_problems`."""
        if self.params is None or (not self.ok and not allow_problems):
            raise GAFitError("calibration fit not usable: " + ("; ".join(self.problems) or "no parameters"))
        base = base if base is not None else GAModelConfig()
        return dataclasses.replace(
            base,
            kind="fitted",
            fitted_params=tuple(float(x) for x in self.params),  # type: ignore[arg-type]
            min_angle_deg=base.min_angle_deg if min_angle_deg is None else min_angle_deg,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary for the archive (NaN becomes None)."""

        def num(x: float) -> float | None:
            return float(x) if x is not None and math.isfinite(x) else None

        def arr(a: np.ndarray | None) -> list[float | None] | None:
            return None if a is None else [num(float(x)) for x in np.asarray(a, dtype=np.float64)]

        return {
            "model": "ga_fitted_six_parameter",
            "params": None if self.params is None else dict(zip(PARAM_NAMES, (float(x) for x in self.params))),
            "fitted_params": None if self.params is None else [float(x) for x in self.params],
            "ok": self.ok,
            "problems": list(self.problems),
            "rmse_n": num(self.rmse_n),
            "max_abs_residual_n": num(self.max_abs_residual_n),
            "mean_hysteresis_n": num(self.mean_hysteresis_n),
            "angle_range_deg": [num(self.angle_range_deg[0]), num(self.angle_range_deg[1])],
            "min_denominator": num(self.min_denominator),
            "min_sqrt_argument": num(self.min_sqrt_argument),
            "cycles_found": self.cycles_found,
            "discarded_first_cycle": self.discarded_first_cycle,
            "n_samples": self.n_samples,
            "n_bins": int(self.bins.angle_deg.size),
            "optimizer": dict(self.optimizer),
            "bins": {
                "angle_deg": arr(self.bins.angle_deg),
                "lifting_force_n": arr(self.bins.lifting_force_n),
                "lowering_force_n": arr(self.bins.lowering_force_n),
                "midway_force_n": arr(self.bins.midway_force_n),
                "fitted_force_n": arr(self.fitted_force_n),
                "residuals_n": arr(self.residuals_n),
                "geometric_force_n": arr(self.geometric_force_n),
            },
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> GAFit:
        """Inverse of `to_dict` (for a calibration read back from an archive)."""

        def arr(x: list[float | None] | None) -> np.ndarray:
            return np.array([math.nan if v is None else v for v in (x or [])], dtype=np.float64)

        b = d["bins"]
        bins = SweepBins(
            angle_deg=arr(b["angle_deg"]),
            lifting_force_n=arr(b["lifting_force_n"]),
            lowering_force_n=arr(b["lowering_force_n"]),
            midway_force_n=arr(b["midway_force_n"]),
            n_lifting=np.zeros(len(b["angle_deg"]), dtype=np.int64),
            n_lowering=np.zeros(len(b["angle_deg"]), dtype=np.int64),
        )
        nan = math.nan
        rng = d.get("angle_range_deg") or [nan, nan]
        return cls(
            params=None if d.get("fitted_params") is None else tuple(d["fitted_params"]),  # type: ignore[arg-type]
            ok=bool(d["ok"]),
            problems=list(d.get("problems", [])),
            bins=bins,
            fitted_force_n=arr(b.get("fitted_force_n")),
            residuals_n=arr(b.get("residuals_n")),
            rmse_n=nan if d.get("rmse_n") is None else d["rmse_n"],
            angle_range_deg=(nan if rng[0] is None else rng[0], nan if rng[1] is None else rng[1]),
            min_denominator=nan if d.get("min_denominator") is None else d["min_denominator"],
            min_sqrt_argument=nan if d.get("min_sqrt_argument") is None else d["min_sqrt_argument"],
            cycles_found=int(d.get("cycles_found", 0)),
            discarded_first_cycle=bool(d.get("discarded_first_cycle", False)),
            n_samples=int(d.get("n_samples", 0)),
            optimizer=dict(d.get("optimizer", {})),
            geometric_force_n=None if b.get("geometric_force_n") is None else arr(b["geometric_force_n"]),
        )


# ---------------------------------------------------------------- the form's algebra
def denominator(theta_rad: np.ndarray, params: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """d1 + d2 cos(c + theta) of the six-parameter form."""
    _, _, _, c, d1, d2 = (float(x) for x in params)
    return d1 + d2 * np.cos(c + np.asarray(theta_rad, dtype=np.float64))


def sqrt_argument(theta_rad: np.ndarray, params: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """1 - (b1 + b2 cos(c + theta)) / (d1 + d2 cos(c + theta)); NaN where the denominator is 0."""
    _, b1, b2, c, _, _ = (float(x) for x in params)
    den = denominator(theta_rad, params)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den != 0.0, 1.0 - (b1 + b2 * np.cos(c + np.asarray(theta_rad, dtype=np.float64))) / den, np.nan)


def check_ga_params(params: tuple[float, ...] | np.ndarray, angle_range_deg: tuple[float, float]) -> list[str]:
    """Problems of a six-parameter set over an angle range (deg): the
    denominator d1 + d2 cos(c + theta) must be positive, and so must the
    square-root argument, at every angle. Empty list = valid."""
    lo, hi = angle_range_deg
    theta = np.radians(np.linspace(lo, hi, _CHECK_GRID_N))
    problems = []
    den = denominator(theta, params)
    if not np.all(np.isfinite(np.asarray(params, dtype=np.float64))):
        return [f"parameters {tuple(params)!r} are not all finite"]
    if np.any(den <= 0.0):
        bad = np.degrees(theta[den <= 0.0])
        problems.append(
            f"the denominator d1 + d2 cos(c + theta) crosses zero in the swept range: not positive from {bad.min():.1f} to {bad.max():.1f} deg "
            f"(accepted: positive over {lo:.1f}-{hi:.1f} deg)"
        )
    arg = sqrt_argument(theta, params)
    if np.any(~(arg > 0.0)):
        bad = np.degrees(theta[~(arg > 0.0)])
        problems.append(
            f"the square-root argument is not positive from {bad.min():.1f} to {bad.max():.1f} deg (accepted: positive over {lo:.1f}-{hi:.1f} deg)"
        )
    return problems


def normalise_ga_params(params: tuple[float, ...] | np.ndarray, theta_n_deg: float = 90.0) -> tuple[float, float, float, float, float, float]:
    """The same curve in this module's normalisation: d1^2 + d2^2 = 1 with the
    denominator's sign kept, a1 = F_ref(theta_n)/sin(theta_n) (square-root
    argument 1 at theta_n), and c in [-pi/2, pi/2]. Raises GAFitError if the
    form is invalid at theta_n."""
    a1, b1, b2, c, d1, d2 = (float(x) for x in params)
    s = math.hypot(d1, d2)
    if s == 0.0:
        raise GAFitError("d1 and d2 are both zero")
    b1, b2, d1, d2 = b1 / s, b2 / s, d1 / s, d2 / s
    theta_n = math.radians(theta_n_deg)
    x_n = math.cos(c + theta_n)
    den_n = d1 + d2 * x_n
    arg_n = 1.0 - (b1 + b2 * x_n) / den_n if den_n != 0.0 else math.nan
    if not arg_n > 0.0:
        raise GAFitError(f"the form is invalid at {theta_n_deg:g} deg (square-root argument {arg_n!r})")
    k = 1.0 / arg_n  # multiply (D - N) by k: arg becomes 1 at theta_n, a1 scales by sqrt(k)
    # D - N = (d1 - b1) + (d2 - b2) x  ->  k (D - N)
    b1_new = d1 - k * (d1 - b1)
    b2_new = d2 - k * (d2 - b2)
    # cos(c + pi + theta) = -cos(c + theta): c is defined modulo pi with (b2, d2) negated
    turns = round(c / math.pi)
    if turns % 2:
        b2_new, d2 = -b2_new, -d2
    return (a1 * math.sqrt(k), b1_new, b2_new, c - turns * math.pi, d1, d2)


def _internal_to_params(u: np.ndarray, theta_n_rad: float, force_scale_n: float) -> tuple[float, float, float, float, float, float]:
    """Internal (c, beta, p, q): f = sin(theta) sqrt(D / (p + q x)), D = cos(beta) + sin(beta) x,
    x = cos(c + theta), f = F / force_scale_n.  ->  (a1, b1, b2, c, d1, d2)."""
    c, beta, p, q = (float(v) for v in u)
    d1, d2 = math.cos(beta), math.sin(beta)
    x_n = math.cos(c + theta_n_rad)
    num_n = p + q * x_n
    den_n = d1 + d2 * x_n
    # arg(theta) = a1'^2 (p + q x) / D, normalised so arg(theta_n) = 1
    a1_sq = den_n / num_n  # in units of force_scale_n^2
    b1 = d1 - a1_sq * p
    b2 = d2 - a1_sq * q
    return normalise_ga_params((force_scale_n * math.sqrt(a1_sq), b1, b2, c, d1, d2), math.degrees(theta_n_rad))


def _internal_force(u: np.ndarray, theta: np.ndarray) -> np.ndarray:
    return _internal_force_jac(u, theta)[0]


def _internal_force_jac(u: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """f = sin(theta) sqrt(D / N), D = cos(beta) + sin(beta) x, N = p + q x,
    x = cos(c + theta), and df/du (n x 4). D and N are floored at 1e-9 so the
    optimiser sees a smooth function while it is outside the feasible set."""
    c, beta, p, q = (float(v) for v in u)
    x = np.cos(c + theta)
    sx = np.sin(c + theta)
    den = np.maximum(math.cos(beta) + math.sin(beta) * x, 1e-9)
    num = np.maximum(p + q * x, 1e-9)
    f = np.sin(theta) * np.sqrt(den / num)
    jac = np.empty((theta.size, 4))
    jac[:, 0] = 0.5 * f * (-math.sin(beta) * sx / den + q * sx / num)
    jac[:, 1] = 0.5 * f * (-math.sin(beta) + math.cos(beta) * x) / den
    jac[:, 2] = -0.5 * f / num
    jac[:, 3] = -0.5 * f * x / num
    return f, jac


def _initial_guesses(theta: np.ndarray, f: np.ndarray) -> list[np.ndarray]:
    """Starting points from linear least squares on y = sin^2(theta) / f^2 = N / D.

    For a fixed c, y (d1 + d2 x) = p + q x (x = cos(c + theta)) is linear:
    with d1 = 1 it reads y = p + q x - d2 x y, with d2 = 1 it reads
    x y = p + q x - d1 y. Both are solved on a 1-deg grid of c in [-90, 90) deg
    (c + pi with d2, q negated is the same curve) and the feasible solutions
    ranked by their force residual. Returns internal (c, beta, p, q) vectors.
    """
    y = np.sin(theta) ** 2 / f**2
    c = np.radians(np.arange(-90.0, 90.0, 1.0))[:, None]
    x = np.cos(c + theta[None, :])  # (n_c, n)
    ones = np.ones_like(x)
    candidates = []
    for fix_d1 in (True, False):
        a = np.stack([ones, x, -x * y] if fix_d1 else [ones, x, -np.broadcast_to(y, x.shape)], axis=2)  # (n_c, n, 3)
        rhs = np.broadcast_to(y, x.shape) if fix_d1 else x * y
        ata = np.einsum("kni,knj->kij", a, a) + 1e-12 * np.eye(3)
        atb = np.einsum("kni,kn->ki", a, rhs)
        sol = np.linalg.solve(ata, atb[..., None])[..., 0]
        p, q, d = sol[:, 0], sol[:, 1], sol[:, 2]
        d1, d2 = (np.ones_like(d), d) if fix_d1 else (d, np.ones_like(d))
        s = np.hypot(d1, d2)
        candidates.append((c[:, 0], d1 / s, d2 / s, p / s, q / s))
    c_all, d1, d2, p, q = (np.concatenate(v) for v in zip(*candidates))
    xs = np.cos(c_all[:, None] + theta[None, :])
    den = d1[:, None] + d2[:, None] * xs
    num = p[:, None] + q[:, None] * xs
    flip = np.all(den < 0, axis=1)  # (N, D) -> (-N, -D) is the same curve
    sign = np.where(flip, -1.0, 1.0)
    d1, d2, p, q = d1 * sign, d2 * sign, p * sign, q * sign
    den, num = den * sign[:, None], num * sign[:, None]
    ok = np.all(den > 0, axis=1) & np.all(num > 0, axis=1)
    if not np.any(ok):
        return []
    model = np.sin(theta)[None, :] * np.sqrt(np.where(ok[:, None], den / np.where(num > 0, num, 1.0), 0.0))
    err = np.where(ok, np.sum((model - f[None, :]) ** 2, axis=1), np.inf)
    order = np.argsort(err)[: min(3, int(np.sum(ok)))]
    return [np.array([c_all[i], math.atan2(d2[i], d1[i]), p[i], q[i]]) for i in order]


def _constraints(u: np.ndarray, theta_grid: np.ndarray) -> np.ndarray:
    """Denominator D (rows 0..n-1) and numerator N (rows n..2n-1) at the grid angles."""
    c, beta, p, q = u
    x = np.cos(c + theta_grid)
    return np.concatenate([math.cos(beta) + math.sin(beta) * x, p + q * x])


def _constraints_jac(u: np.ndarray, theta_grid: np.ndarray) -> np.ndarray:
    c, beta, p, q = u
    x, sx = np.cos(c + theta_grid), np.sin(c + theta_grid)
    zero = np.zeros_like(x)
    den_rows = np.column_stack([-math.sin(beta) * sx, -math.sin(beta) + math.cos(beta) * x, zero, zero])
    num_rows = np.column_stack([-q * sx, zero, np.ones_like(x), x])
    return np.vstack([den_rows, num_rows])


def _constraints_hess(u: np.ndarray, v: np.ndarray, theta_grid: np.ndarray) -> np.ndarray:
    """sum_i v_i * Hessian of constraint i."""
    c, beta, p, q = u
    x, sx = np.cos(c + theta_grid), np.sin(c + theta_grid)
    n = theta_grid.size
    v_den, v_num = v[:n], v[n:]
    h = np.zeros((4, 4))
    h[0, 0] = v_den @ (-math.sin(beta) * x) + v_num @ (-q * x)
    h[0, 1] = h[1, 0] = v_den @ (-math.cos(beta) * sx)
    h[1, 1] = v_den @ (-math.cos(beta) - math.sin(beta) * x)
    h[0, 3] = h[3, 0] = v_num @ (-sx)
    return h


_LOWER_BOUNDS = np.concatenate([np.full(_CONSTRAINT_GRID_N, _DENOMINATOR_BOUND), np.full(_CONSTRAINT_GRID_N, _NUMERATOR_BOUND)])


def _constrained_fit(theta: np.ndarray, f: np.ndarray, theta_grid: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
    """Least squares of the internal form on (theta, f) subject to D >= 0.02 and
    N >= 1e-3 on theta_grid, by `minimize(method="trust-constr")`.

    Start: the best linear guess, polished by an unconstrained Gauss-Newton
    (`least_squares`). If that is feasible the interior-point run starts there
    with a small barrier and only confirms it (a few iterations); otherwise it
    starts from the linear guess with the default barrier and does the work.
    Residuals are weighted by the start's scatter (floored at 1e-5 of the peak
    force), a chi-square-like cost, and the variables are whitened with the
    start's Jacobian (u = u_start + T z): the form is ill-conditioned (condition
    number 1e2-1e4) and without this the interior-point iterations crawl along
    the weakest direction and stop far from the optimum.
    """
    guesses = _initial_guesses(theta, f)
    if not guesses:
        guesses = [np.array([0.0, 0.0, 1.0, 0.0])]  # f = sin(theta): a plain pendulum with a constant moment arm
    u_start = guesses[0]
    barrier = 0.1
    polished = optimize.least_squares(
        lambda u: _internal_force(u, theta) - f, u_start, jac=lambda u: _internal_force_jac(u, theta)[1], method="lm"
    )
    if polished.success and np.all(_constraints(polished.x, theta_grid) > _LOWER_BOUNDS):
        u_start, barrier = polished.x, 1e-6

    weight = 1.0 / max(float(np.mean((_internal_force(u_start, theta) - f) ** 2)), 1e-10)
    _, sv, vt = np.linalg.svd(_internal_force_jac(u_start, theta)[1] * math.sqrt(weight), full_matrices=False)
    to_u = vt.T / np.maximum(sv, 1e-12 * sv[0])

    def u_of(z: np.ndarray) -> np.ndarray:
        return u_start + to_u @ z

    def cost(z: np.ndarray) -> float:
        return weight * float(np.sum((_internal_force(u_of(z), theta) - f) ** 2))

    def cost_grad(z: np.ndarray) -> np.ndarray:
        model, jac = _internal_force_jac(u_of(z), theta)
        return 2.0 * weight * (jac @ to_u).T @ (model - f)

    def cost_hess(z: np.ndarray) -> np.ndarray:  # Gauss-Newton: the residuals are small at the optimum
        jac = _internal_force_jac(u_of(z), theta)[1] @ to_u
        return 2.0 * weight * jac.T @ jac

    cons = optimize.NonlinearConstraint(
        lambda z: _constraints(u_of(z), theta_grid),
        _LOWER_BOUNDS,
        np.inf,
        jac=lambda z: _constraints_jac(u_of(z), theta_grid) @ to_u,
        hess=lambda z, v: to_u.T @ _constraints_hess(u_of(z), v, theta_grid) @ to_u,
    )
    res = optimize.minimize(
        cost,
        np.zeros(4),
        jac=cost_grad,
        hess=cost_hess,
        method="trust-constr",
        constraints=[cons],
        options={"maxiter": 400, "gtol": 1e-6, "xtol": 1e-6, "initial_barrier_parameter": barrier, "initial_barrier_tolerance": barrier},
    )
    info = {"method": "trust-constr", "success": bool(res.success), "message": str(res.message), "nit": int(res.nit)}
    return u_of(res.x), info


# ---------------------------------------------------------------- sweep reduction
def _cycle_starts(angle_deg: np.ndarray) -> np.ndarray:
    """Indices where each sweep cycle starts (the lowest angle before each
    rising crossing of the mid-angle, Schmitt band 10 % of the span)."""
    lo, hi = np.percentile(angle_deg, [2.0, 98.0])
    mid, band = 0.5 * (lo + hi), 0.1 * (hi - lo)
    rising = []
    state_high = angle_deg[0] > mid
    for i, a in enumerate(angle_deg):
        if state_high and a < mid - band:
            state_high = False
        elif not state_high and a > mid + band:
            state_high = True
            rising.append(i)
    starts = [0]
    for k in range(1, len(rising)):
        seg = angle_deg[rising[k - 1] : rising[k]]
        starts.append(rising[k - 1] + int(np.argmin(seg)))
    return np.array(starts if rising else [], dtype=np.int64)


def bin_sweep(
    angle_deg: np.ndarray,
    force_n: np.ndarray,
    angular_velocity_deg_s: np.ndarray,
    *,
    bin_width_deg: float = 2.0,
    min_speed_deg_s: float = 3.0,
    min_samples_per_bin: int = 3,
) -> SweepBins:
    """Per-bin means of the lifting (velocity > +min_speed) and lowering
    (velocity < -min_speed) branches, and the midway curve (their mean),
    for bins where both branches have at least `min_samples_per_bin` samples."""
    lifting = angular_velocity_deg_s > min_speed_deg_s
    lowering = angular_velocity_deg_s < -min_speed_deg_s
    lo = math.floor(float(np.min(angle_deg)) / bin_width_deg) * bin_width_deg
    edges = np.arange(lo, float(np.max(angle_deg)) + bin_width_deg, bin_width_deg)
    idx = np.digitize(angle_deg, edges) - 1
    n_bins = max(len(edges) - 1, 0)

    def branch(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = idx[mask]
        n = np.bincount(i, minlength=n_bins)[:n_bins]
        with np.errstate(invalid="ignore", divide="ignore"):
            f = np.bincount(i, weights=force_n[mask], minlength=n_bins)[:n_bins] / n
            a = np.bincount(i, weights=angle_deg[mask], minlength=n_bins)[:n_bins] / n
        return n, f, a

    n_up, f_up, a_up = branch(lifting)
    n_dn, f_dn, a_dn = branch(lowering)
    keep = (n_up >= min_samples_per_bin) & (n_dn >= min_samples_per_bin)
    return SweepBins(
        angle_deg=0.5 * (a_up[keep] + a_dn[keep]),
        lifting_force_n=f_up[keep],
        lowering_force_n=f_dn[keep],
        midway_force_n=0.5 * (f_up[keep] + f_dn[keep]),
        n_lifting=n_up[keep],
        n_lowering=n_dn[keep],
    )


def _extrapolation_problems(
    params: tuple[float, ...], angle_range_deg: tuple[float, float], peak_n: float, extrapolate_deg: float, max_ratio: float
) -> list[str]:
    """Problems of the fitted curve just outside the swept range (see `fit_ga_model`)."""
    lo, hi = angle_range_deg
    problems = []
    for a_deg, b_deg in ((max(lo - extrapolate_deg, 1.0), lo), (hi, min(hi + extrapolate_deg, 179.0))):
        grid_deg = np.linspace(a_deg, b_deg, 41)
        theta = np.radians(grid_deg)
        valid = (denominator(theta, params) > 0) & (sqrt_argument(theta, params) > 0)
        if not np.all(valid):
            problems.append(
                f"the fitted form is invalid at {grid_deg[~valid][0]:.1f} deg, within {extrapolate_deg:g} deg of the swept range "
                f"{lo:.1f}-{hi:.1f} deg (accepted: valid there)"
            )
            continue
        force = fitted_force_n_array(theta, params)
        if np.max(force) > max_ratio * peak_n:
            i = int(np.argmax(force))
            problems.append(
                f"the fitted curve rises to {force[i]:.1f} N at {grid_deg[i]:.1f} deg, just outside the swept range "
                f"(accepted at most {max_ratio:g} x the sweep's peak, {max_ratio * peak_n:.1f} N)"
            )
    return problems


def geometric_estimate_force_n(angle_deg: np.ndarray, geometric: GAModelConfig) -> np.ndarray:
    """The geometric G/A estimate at full support (N) at angles in degrees, to
    draw beside the fit (0 below the model's minimum angle)."""
    return ga_force_n_array(np.radians(np.asarray(angle_deg, dtype=np.float64)), geometric)


# ---------------------------------------------------------------- the fit
def fit_ga_model(
    angle_deg: np.ndarray,
    force_n: np.ndarray,
    *,
    discard_first_cycle: bool = True,
    sample_rate_hz: float = 200.0,
    bin_width_deg: float = 2.0,
    min_speed_deg_s: float = 3.0,
    min_samples_per_bin: int = 3,
    min_bins: int = 10,
    min_span_deg: float = 30.0,
    max_rmse_n: float = 5.0,
    extrapolate_deg: float = 10.0,
    max_extrapolation_ratio: float = 1.5,
    geometric: GAModelConfig | None = None,
) -> GAFit:
    """Fit the six-parameter G/A form to a calibration sweep (module docstring).

    angle_deg, force_n: equally long arrays sampled uniformly at
    `sample_rate_hz` (elevation in deg, cable force in N). `geometric`: a
    geometric model whose curve is kept in the result for display.
    Safety: the arm will leave the swept range a little, so within
    `extrapolate_deg` of it the fitted form must stay valid and below
    `max_extrapolation_ratio` times the sweep's peak force (an ill-conditioned
    fit can otherwise command the force limit just above 90 deg).
    Never raises for bad data: the returned fit has ok=False and problems.
    """
    angle = np.asarray(angle_deg, dtype=np.float64).ravel()
    force = np.asarray(force_n, dtype=np.float64).ravel()
    problems: list[str] = []
    empty = SweepBins(*(np.zeros(0) for _ in range(4)), np.zeros(0, np.int64), np.zeros(0, np.int64))  # type: ignore[arg-type]

    def failed(cycles: int = 0, bins: SweepBins = empty, n: int = 0) -> GAFit:
        return GAFit(None, False, problems, bins, np.zeros(0), np.zeros(0), math.nan, (math.nan, math.nan), math.nan, math.nan, cycles, False, n)

    if angle.shape != force.shape:
        problems.append(f"angle_deg has {angle.size} samples but force_n has {force.size}: accepted equally long arrays")
        return failed()
    finite = np.isfinite(angle) & np.isfinite(force)
    angle, force = angle[finite], force[finite]
    window = max(5, int(round(0.25 * sample_rate_hz)) | 1)
    if angle.size < 2 * window:
        problems.append(f"only {angle.size} finite samples: accepted at least {2 * window} (a sweep of several seconds at {sample_rate_hz:g} Hz)")
        return failed()

    # IMU noise would smear the bins and flip the branch of slow samples: bin and
    # split on a 0.25 s quadratic Savitzky-Golay fit (no lag; its bias on a 5 s sweep is negligible)
    angle = signal.savgol_filter(angle, window, 2)
    velocity_deg_s = signal.savgol_filter(angle, window, 2, deriv=1, delta=1.0 / sample_rate_hz)
    starts = _cycle_starts(angle)
    cycles = len(starts)
    discarded = False
    if discard_first_cycle:
        if cycles >= 2:
            keep_from = int(starts[1])
            angle, force, velocity_deg_s = angle[keep_from:], force[keep_from:], velocity_deg_s[keep_from:]
            discarded = True
        else:
            problems.append(f"found {cycles} sweep cycle(s): accepted at least 2 to discard the first (or pass discard_first_cycle=False)")

    bins = bin_sweep(angle, force, velocity_deg_s, bin_width_deg=bin_width_deg, min_speed_deg_s=min_speed_deg_s, min_samples_per_bin=min_samples_per_bin)
    n_used = int(np.sum(bins.n_lifting) + np.sum(bins.n_lowering))
    if bins.angle_deg.size < min_bins:
        problems.append(
            f"only {bins.angle_deg.size} angle bins have both lifting and lowering data: accepted at least {min_bins} (bins of {bin_width_deg:g} deg)"
        )
        return failed(cycles, bins, n_used)
    lo, hi = float(bins.angle_deg.min()), float(bins.angle_deg.max())
    if hi - lo < min_span_deg:
        problems.append(f"the sweep spans {lo:.1f}-{hi:.1f} deg: accepted a span of at least {min_span_deg:g} deg")
        return failed(cycles, bins, n_used)
    if lo <= 0.0 or hi >= 180.0:
        problems.append(f"the sweep spans {lo:.1f}-{hi:.1f} deg: accepted angles strictly between 0 and 180 deg")
        return failed(cycles, bins, n_used)
    if np.any(bins.midway_force_n <= 0.0):
        problems.append("the midway force is not positive in some bins: accepted a sweep of a supported, tensioned cable")
        return failed(cycles, bins, n_used)

    theta = np.radians(bins.angle_deg)
    scale_n = float(np.max(bins.midway_force_n))
    f = bins.midway_force_n / scale_n
    theta_grid = np.radians(np.linspace(lo, hi, _CONSTRAINT_GRID_N))

    u_best, optimizer_info = _constrained_fit(theta, f, theta_grid)
    g = _constraints(u_best, theta_grid)
    feasible = bool(np.all(g >= _LOWER_BOUNDS - 1e-9))
    if not feasible:
        problems.append("the optimiser found no parameters that keep the denominator and square-root argument positive over the swept range")

    theta_n = math.radians(hi)
    try:
        params = _internal_to_params(u_best, theta_n, scale_n)
    except (ValueError, ZeroDivisionError):  # GAFitError is a ValueError
        problems.append("the fitted form is invalid at the top of the swept range")
        return failed(cycles, bins, n_used)
    problems.extend(check_ga_params(params, (lo, hi)))

    den_grid, num_grid = g[:_CONSTRAINT_GRID_N], g[_CONSTRAINT_GRID_N:]
    if feasible and np.min(den_grid) <= _DENOMINATOR_BOUND * 1.05:
        at = np.degrees(theta_grid[int(np.argmin(den_grid))])
        problems.append(
            f"the denominator d1 + d2 cos(c + theta) is held at its positivity bound near {at:.1f} deg: the data ask for a denominator that crosses zero"
        )
    if feasible and np.min(num_grid) <= _NUMERATOR_BOUND * 1.05:
        at = np.degrees(theta_grid[int(np.argmin(num_grid))])
        problems.append(f"the square-root argument is held at its positivity bound near {at:.1f} deg: the data ask for a diverging force")

    problems.extend(_extrapolation_problems(params, (lo, hi), scale_n, extrapolate_deg, max_extrapolation_ratio))
    fitted = fitted_force_n_array(theta, params)
    residuals = bins.midway_force_n - fitted
    rmse = float(np.sqrt(np.mean(residuals**2)))
    if not rmse <= max_rmse_n:
        problems.append(f"RMSE of the fit {rmse:.2f} N: accepted at most {max_rmse_n:g} N")
    theta_check = np.radians(np.linspace(lo, hi, _CHECK_GRID_N))
    geometric_curve = geometric_estimate_force_n(bins.angle_deg, geometric) if geometric is not None else None
    return GAFit(
        params=params,
        ok=not problems,
        problems=problems,
        bins=bins,
        fitted_force_n=fitted,
        residuals_n=residuals,
        rmse_n=rmse,
        angle_range_deg=(lo, hi),
        min_denominator=float(np.min(denominator(theta_check, params))),
        min_sqrt_argument=float(np.nanmin(sqrt_argument(theta_check, params))),
        cycles_found=cycles,
        discarded_first_cycle=discarded,
        n_samples=n_used,
        optimizer=optimizer_info,
        geometric_force_n=geometric_curve,
    )
