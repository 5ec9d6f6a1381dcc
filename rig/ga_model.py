"""Gravity-assistance (G/A) model: the cable force that holds up the arm.

The assistive torque plus the person's own torque balances gravity,
``tau_g = tau_ref + tau_h``. At full support (``tau_h = 0``) the cable force is

    F_ref(theta) = tau_g(theta) / (b sin(rho(theta)))

with the straight-limb gravity torque ``tau_g(theta) = tau_max sin(theta)``,
``theta`` the elevation (0 = arm hanging down), and the angle ``rho`` at the
tether point between the upper arm and the cable (law of cosines in the
triangle shoulder centre C - guide tip - tether point)::

    psi = phi + theta
    L   = sqrt(a^2 + b^2 + 2 a b cos(psi))          cable length guide tip -> tether (m)
    rho = arccos((b + a cos(psi)) / L)
    F_ref = tau_max sin(theta) / (b sqrt(1 - (b + a cos(psi))^2 / L^2))

The code evaluates ``sin(rho)`` as ``a |sin(psi)| / L`` (law of sines in the
same triangle), identical to ``sqrt(1 - cos(rho)^2)`` but free of its
cancellation near ``psi = 0``.

(``a``: C to the guide's distal tip, ``b``: C to the tether point, ``phi``:
angle between the vertical through C and the line C -> guide tip; DESIGN.md
"Gravity-assistance (G/A) estimator", after the source study.)

The per-person fitted form (six parameters, fitted by ``analysis.ga_fit``)::

    F_ref(theta) = a1 sin(theta) / sqrt(1 - (b1 + b2 cos(c + theta)) / (d1 + d2 cos(c + theta)))

Behaviour near 0 deg and where the model is invalid
---------------------------------------------------
The moment arm ``b sin(rho) = a b |sin(phi + theta)| / L`` vanishes at
``phi + theta = 0``: with ``phi = 0`` the geometric ``F_ref`` is 0/0 at
``theta = 0`` (its limit, ``tau_max (a + b) / (a b)``, is finite only because
the straight-arm torque vanishes too; any torque error there makes it diverge),
and a fitted form says nothing below the sweep's 10 deg. Below ``min_angle_deg`` of the
configuration, and wherever the model's own terms are not positive (moment arm
<= 1e-9 m; for the fitted form a denominator ``d1 + d2 cos(c + theta)`` or a
square-root argument <= 0, i.e. outside the range it was fitted on), these
functions return **0 N**: the controller then applies only its pretension
floor. Above it the value is *unclamped*: the controller clamps the command to
the rig's force limit.

Assistance scaling is the caller's job: ``ga_force_n`` is full support; the
controller commands ``assistance * F_ref`` (then pretension floor and force
limit). ``assisted_force_n`` does the same for analysis and views.

The 1 kHz controller kernel calls the scalar ``ga_force_n(theta_rad, params)``
with parameters packed once by ``pack_ga_params``; the packed layout is given
by the ``GA_*`` index constants below.

Gravity torque of the arm comes from de Leva (1996), "Adjustments to
Zatsiorsky-Seluyanov's segment inertia parameters", J. Biomech. 29(9):1223-1230,
Table 4: segment mass as a fraction of body mass, longitudinal centre-of-mass
position and transverse radius of gyration as fractions of segment length (from
the proximal joint centre), and the mean segment lengths and stature of the
reference sample, from which a segment length is scaled with height.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from rig.config import Anthropometrics, CableGeometry, GAModelConfig

G_M_S2 = 9.80665

# ---------------------------------------------------------------- packed layout
GA_KIND = 0  # GA_KIND_GEOMETRIC or GA_KIND_FITTED
GA_MIN_ANGLE_RAD = 1  # below this: 0 N (pretension only)
GA_TAU_MAX_NM = 2  # gravity torque at 90 deg, straight limb (geometric form)
GA_A_M = 3  # C -> guide tip (geometric form)
GA_B_M = 4  # C -> tether point (geometric form)
GA_PHI_RAD = 5  # vertical -> guide-tip line (geometric form)
GA_A1_N = 6  # fitted form: a1 (N)
GA_B1 = 7  # fitted form: b1 (-)
GA_B2 = 8  # fitted form: b2 (-)
GA_C_RAD = 9  # fitted form: c (rad)
GA_D1 = 10  # fitted form: d1 (-)
GA_D2 = 11  # fitted form: d2 (-)
GA_N_PARAMS = 12  # length of the packed array

GA_KIND_GEOMETRIC = 0.0
GA_KIND_FITTED = 1.0

_MIN_MOMENT_ARM_M = 1e-9
_MIN_POSITIVE = 1e-12


# ---------------------------------------------------------------- anthropometrics
@dataclass(frozen=True)
class SegmentTable:
    """One sex's arm rows of de Leva (1996) Table 4.

    mass_fraction: segment mass / body mass.
    com_fraction: centre of mass from the proximal joint / segment length.
    gyration_fraction: radius of gyration about the CoM / segment length, about
    the transverse (medio-lateral) axis, the axis of elevation in the sagittal plane.
    length_m: mean segment length of the reference sample; scaled by
    height / stature_m for a person.
    Order: upper arm (shoulder -> elbow joint centre), forearm (elbow -> wrist),
    hand (wrist -> 3rd metacarpale).
    """

    mass_fraction: tuple[float, float, float]
    com_fraction: tuple[float, float, float]
    gyration_fraction: tuple[float, float, float]
    length_m: tuple[float, float, float]
    stature_m: float


DE_LEVA_1996: dict[str, SegmentTable] = {
    "male": SegmentTable(
        mass_fraction=(0.0271, 0.0162, 0.0061),
        com_fraction=(0.5772, 0.4574, 0.7900),
        gyration_fraction=(0.269, 0.265, 0.513),
        length_m=(0.2817, 0.2689, 0.0862),
        stature_m=1.741,
    ),
    "female": SegmentTable(
        mass_fraction=(0.0255, 0.0138, 0.0056),
        com_fraction=(0.5754, 0.4559, 0.7474),
        gyration_fraction=(0.260, 0.257, 0.454),
        length_m=(0.2751, 0.2643, 0.0780),
        stature_m=1.735,
    ),
}


@dataclass(frozen=True)
class ArmSegments:
    """A person's straight arm from de Leva (1996), proximal to distal
    (upper arm, forearm, hand). Distances are from the shoulder joint centre."""

    mass_kg: tuple[float, float, float]
    length_m: tuple[float, float, float]
    com_from_shoulder_m: tuple[float, float, float]
    gyration_radius_m: tuple[float, float, float]

    @property
    def total_mass_kg(self) -> float:
        return float(sum(self.mass_kg))

    @property
    def com_from_shoulder_m_total(self) -> float:
        """Centre of mass of the whole straight arm from the shoulder (m)."""
        return float(sum(m * d for m, d in zip(self.mass_kg, self.com_from_shoulder_m)) / self.total_mass_kg)

    @property
    def inertia_about_shoulder_kg_m2(self) -> float:
        """I = sum m_i (k_i^2 + d_i^2) (parallel-axis theorem), medio-lateral axis (kg m^2)."""
        return float(sum(m * (k * k + d * d) for m, k, d in zip(self.mass_kg, self.gyration_radius_m, self.com_from_shoulder_m)))


def arm_segments(anthro: Anthropometrics) -> ArmSegments:
    """Segment masses and positions of a straight arm from de Leva (1996) Table 4.

    m_i = mass_fraction_i * body_mass; L_i = length_i * height / stature;
    d_i = (sum of the proximal segments' lengths) + com_fraction_i * L_i.
    """
    t = DE_LEVA_1996[anthro.sex]
    scale = anthro.height_m / t.stature_m
    lengths = tuple(length * scale for length in t.length_m)
    masses = tuple(f * anthro.body_mass_kg for f in t.mass_fraction)
    proximal = (0.0, lengths[0], lengths[0] + lengths[1])
    coms = tuple(p + f * length for p, f, length in zip(proximal, t.com_fraction, lengths))
    radii = tuple(f * length for f, length in zip(t.gyration_fraction, lengths))
    return ArmSegments(mass_kg=masses, length_m=lengths, com_from_shoulder_m=coms, gyration_radius_m=radii)  # type: ignore[arg-type]


def gravity_torque_max_nm(anthro: Anthropometrics) -> float:
    """Gravity torque of the straight arm about the shoulder at 90 deg (N m).

    tau_max = g * sum_i m_i d_i over upper arm, forearm and hand (de Leva 1996,
    see `arm_segments`); g = 9.80665 m/s^2.
    """
    s = arm_segments(anthro)
    return float(G_M_S2 * sum(m * d for m, d in zip(s.mass_kg, s.com_from_shoulder_m)))


def gravity_torque_nm(theta_rad: np.ndarray | float, tau_max_nm: float) -> np.ndarray:
    """Straight-limb gravity torque tau_g(theta) = tau_max sin(theta) (N m)."""
    return tau_max_nm * np.sin(np.asarray(theta_rad, dtype=np.float64))


def geometric_ga_model(anthro: Anthropometrics, geometry: CableGeometry, *, min_angle_deg: float = 5.0) -> GAModelConfig:
    """The geometric G/A estimator for a person: tau_max from de Leva (1996)
    and the cable geometry (a, b, phi)."""
    return GAModelConfig(
        kind="geometric",
        gravity_torque_max_nm=gravity_torque_max_nm(anthro),
        geometry=geometry,
        anthropometrics=anthro,
        min_angle_deg=min_angle_deg,
    )


# ---------------------------------------------------------------- packing
def pack_ga_params(ga: GAModelConfig) -> np.ndarray:
    """Pack a GAModelConfig into the float64 array `ga_force_n` reads
    (layout: the GA_* index constants of this module)."""
    p = np.zeros(GA_N_PARAMS, dtype=np.float64)
    p[GA_KIND] = GA_KIND_FITTED if ga.kind == "fitted" else GA_KIND_GEOMETRIC
    p[GA_MIN_ANGLE_RAD] = math.radians(ga.min_angle_deg)
    p[GA_TAU_MAX_NM] = ga.gravity_torque_max_nm
    p[GA_A_M] = ga.geometry.a_m
    p[GA_B_M] = ga.geometry.b_m
    p[GA_PHI_RAD] = ga.geometry.phi_rad
    if ga.kind == "fitted":
        assert ga.fitted_params is not None  # GAModelConfig validated it
        p[GA_A1_N : GA_D2 + 1] = ga.fitted_params
    return p


# ---------------------------------------------------------------- scalar (njit)
@numba.njit(cache=True)
def geometric_force_n(theta_rad: float, tau_max_nm: float, a_m: float, b_m: float, phi_rad: float) -> float:
    """Geometric estimator at full support, F_ref = tau_max sin(theta) / (b sin(rho)) (N).

    Returns 0 where the moment arm b sin(rho) <= 1e-9 m (no minimum-angle rule here).
    """
    cos_psi = math.cos(phi_rad + theta_rad)
    length_sq = a_m * a_m + b_m * b_m + 2.0 * a_m * b_m * cos_psi
    if length_sq <= _MIN_POSITIVE:
        return 0.0
    # sin(rho) = a |sin(psi)| / L (law of sines), the same as sqrt(1 - cos(rho)^2)
    # without its cancellation near psi = 0, where cos(rho) -> 1
    moment_arm_m = b_m * a_m * abs(math.sin(phi_rad + theta_rad)) / math.sqrt(length_sq)
    if moment_arm_m <= _MIN_MOMENT_ARM_M:
        return 0.0
    return tau_max_nm * math.sin(theta_rad) / moment_arm_m


@numba.njit(cache=True)
def fitted_force_n(theta_rad: float, a1: float, b1: float, b2: float, c: float, d1: float, d2: float) -> float:
    """Six-parameter form a1 sin(theta) / sqrt(1 - (b1 + b2 cos(c+theta)) / (d1 + d2 cos(c+theta))) (N).

    Returns 0 where the denominator or the square-root argument is <= 1e-12
    (the form is invalid there); no minimum-angle rule here.
    """
    cos_ct = math.cos(c + theta_rad)
    den = d1 + d2 * cos_ct
    if den <= _MIN_POSITIVE:
        return 0.0
    arg = 1.0 - (b1 + b2 * cos_ct) / den
    if arg <= _MIN_POSITIVE:
        return 0.0
    return a1 * math.sin(theta_rad) / math.sqrt(arg)


@numba.njit(cache=True)
def ga_force_n(theta_rad: float, ga_params: np.ndarray) -> float:
    """F_ref(theta) at full support (N) from a `pack_ga_params` array.

    0 below the minimum angle and where the model is invalid (module
    docstring); otherwise unclamped. Not scaled by assistance.
    """
    if theta_rad < ga_params[GA_MIN_ANGLE_RAD]:
        return 0.0
    if ga_params[GA_KIND] == GA_KIND_FITTED:
        return fitted_force_n(
            theta_rad,
            ga_params[GA_A1_N],
            ga_params[GA_B1],
            ga_params[GA_B2],
            ga_params[GA_C_RAD],
            ga_params[GA_D1],
            ga_params[GA_D2],
        )
    return geometric_force_n(theta_rad, ga_params[GA_TAU_MAX_NM], ga_params[GA_A_M], ga_params[GA_B_M], ga_params[GA_PHI_RAD])


# ---------------------------------------------------------------- vectorised
def geometric_force_n_array(theta_rad: np.ndarray, tau_max_nm: float, geometry: CableGeometry) -> np.ndarray:
    """Vectorised `geometric_force_n` (N); no minimum-angle rule."""
    theta = np.asarray(theta_rad, dtype=np.float64)
    a, b = geometry.a_m, geometry.b_m
    cos_psi = np.cos(geometry.phi_rad + theta)
    length_sq = a * a + b * b + 2.0 * a * b * cos_psi
    with np.errstate(divide="ignore", invalid="ignore"):
        moment_arm_m = b * a * np.abs(np.sin(geometry.phi_rad + theta)) / np.sqrt(np.maximum(length_sq, _MIN_POSITIVE))
        valid = (length_sq > _MIN_POSITIVE) & (moment_arm_m > _MIN_MOMENT_ARM_M)
        force = np.where(valid, tau_max_nm * np.sin(theta) / np.where(valid, moment_arm_m, 1.0), 0.0)
    return force


def fitted_force_n_array(theta_rad: np.ndarray, params: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """Vectorised `fitted_force_n` (N) for params (a1, b1, b2, c, d1, d2); no minimum-angle rule."""
    a1, b1, b2, c, d1, d2 = (float(x) for x in params)
    theta = np.asarray(theta_rad, dtype=np.float64)
    cos_ct = np.cos(c + theta)
    den = d1 + d2 * cos_ct
    with np.errstate(divide="ignore", invalid="ignore"):
        arg = 1.0 - (b1 + b2 * cos_ct) / np.where(den > _MIN_POSITIVE, den, 1.0)
        valid = (den > _MIN_POSITIVE) & (arg > _MIN_POSITIVE)
        force = np.where(valid, a1 * np.sin(theta) / np.sqrt(np.where(valid, arg, 1.0)), 0.0)
    return force


def ga_force_n_array(theta_rad: np.ndarray, ga: GAModelConfig) -> np.ndarray:
    """Vectorised `ga_force_n`: F_ref at full support (N), 0 below
    `ga.min_angle_deg` and where the model is invalid; unclamped otherwise."""
    theta = np.asarray(theta_rad, dtype=np.float64)
    if ga.kind == "fitted":
        assert ga.fitted_params is not None
        force = fitted_force_n_array(theta, ga.fitted_params)
    else:
        force = geometric_force_n_array(theta, ga.gravity_torque_max_nm, ga.geometry)
    return np.where(theta < math.radians(ga.min_angle_deg), 0.0, force)


def assisted_force_n(
    theta_rad: np.ndarray, ga: GAModelConfig, assistance: float, pretension_n: float, force_limit_n: float
) -> np.ndarray:
    """The force the controller asks for: clip(assistance * F_ref(theta), pretension_n, force_limit_n) (N).

    Below the minimum angle F_ref = 0, so this is the pretension.
    """
    return np.clip(assistance * ga_force_n_array(theta_rad, ga), pretension_n, force_limit_n)
