"""The G/A model against hand-computed values, and the njit scalar against the vectorised form."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.config import Anthropometrics, CableGeometry, GAModelConfig
from rig.ga_model import (
    GA_A1_N,
    GA_D2,
    GA_KIND,
    GA_KIND_FITTED,
    GA_KIND_GEOMETRIC,
    GA_MIN_ANGLE_RAD,
    GA_N_PARAMS,
    arm_segments,
    assisted_force_n,
    ga_force_n,
    ga_force_n_array,
    geometric_ga_model,
    gravity_torque_max_nm,
    gravity_torque_nm,
    pack_ga_params,
)

# a = 0.3 m, b = 0.4 m: a 3-4-5 triangle when phi + theta = 90 deg.
TRIANGLE = CableGeometry(a_m=0.3, b_m=0.4, phi_rad=0.0)


def geometric(tau_max_nm: float, geometry: CableGeometry, min_angle_deg: float = 0.0) -> GAModelConfig:
    return GAModelConfig(kind="geometric", gravity_torque_max_nm=tau_max_nm, geometry=geometry, min_angle_deg=min_angle_deg)


def fitted(params: tuple[float, ...], min_angle_deg: float = 0.0) -> GAModelConfig:
    return GAModelConfig(kind="fitted", fitted_params=params, min_angle_deg=min_angle_deg)  # type: ignore[arg-type]


def test_gravity_torque_of_a_65_kg_1_71_m_man_by_hand():
    # de Leva 1996, male: lengths scale by 1.71 / 1.741 = 0.982194
    #   upper arm 0.2817 * 0.982194 = 0.276684 m, forearm 0.2689 * 0.982194 = 0.264112 m,
    #   hand 0.0862 * 0.982194 = 0.084665 m
    # masses 0.0271 * 65 = 1.7615, 0.0162 * 65 = 1.053, 0.0061 * 65 = 0.3965 kg
    # CoM from the shoulder: 0.5772 * 0.276684 = 0.159702;
    #   0.276684 + 0.4574 * 0.264112 = 0.397488; 0.540796 + 0.79 * 0.084665 = 0.607681 m
    # sum m d = 0.281315 + 0.418555 + 0.240946 = 0.940816 kg m; * 9.80665 = 9.22625 N m
    anthro = Anthropometrics(body_mass_kg=65.0, height_m=1.71, sex="male")
    assert gravity_torque_max_nm(anthro) == pytest.approx(9.22625, abs=2e-4)
    segments = arm_segments(anthro)
    assert segments.com_from_shoulder_m == pytest.approx((0.159702, 0.397488, 0.607681), abs=2e-6)
    # DESIGN.md: about 8-9.5 N m and 0.32-0.40 kg m^2 for this person
    assert 8.0 <= gravity_torque_max_nm(anthro) <= 9.5
    assert 0.32 <= segments.inertia_about_shoulder_kg_m2 <= 0.40


def test_gravity_torque_scales_with_mass_and_differs_by_sex():
    male = Anthropometrics(70.0, 1.75, "male")
    assert gravity_torque_max_nm(Anthropometrics(140.0, 1.75, "male")) == pytest.approx(2 * gravity_torque_max_nm(male))
    # female fractions are all smaller (2.55/1.38/0.56 % of body mass)
    assert gravity_torque_max_nm(Anthropometrics(70.0, 1.75, "female")) < gravity_torque_max_nm(male)
    assert gravity_torque_nm(np.radians([0.0, 30.0, 90.0]), 8.0) == pytest.approx([0.0, 4.0, 8.0])


@pytest.mark.parametrize(
    ("theta_deg", "phi_deg", "geometry", "tau_max_nm", "expected_n"),
    [
        # psi = 90 deg: L = sqrt(0.09 + 0.16) = 0.5, cos(rho) = 0.4 / 0.5 = 0.8, sin(rho) = 0.6,
        # moment arm b sin(rho) = 0.24 m; F = 6 * sin(90) / 0.24 = 25 N
        (90.0, 0.0, TRIANGLE, 6.0, 25.0),
        # same triangle with phi = 30: F = 6 * sin(60) / 0.24 = 6 * 0.8660254 / 0.24 = 21.650635 N
        (60.0, 30.0, TRIANGLE, 6.0, 21.650635),
        # a = b = 0.2, psi = 60: L^2 = 0.04 + 0.04 + 0.04 = 0.12, cos(rho) = 0.3 / 0.34641 = 0.8660254,
        # rho = 30 deg, moment arm 0.1 m; F = 8 * sin(30) / 0.1 = 40 N
        (30.0, 30.0, CableGeometry(0.2, 0.2, 0.0), 8.0, 40.0),
    ],
)
def test_geometric_estimator_by_hand(theta_deg, phi_deg, geometry, tau_max_nm, expected_n):
    geometry = CableGeometry(geometry.a_m, geometry.b_m, math.radians(phi_deg))
    ga = geometric(tau_max_nm, geometry)
    theta = math.radians(theta_deg)
    assert ga_force_n(theta, pack_ga_params(ga)) == pytest.approx(expected_n, rel=1e-6)
    assert ga_force_n_array(np.array([theta]), ga)[0] == pytest.approx(expected_n, rel=1e-6)


@pytest.mark.parametrize(
    ("theta_deg", "expected_n"),
    [
        # a1 = 40, b1 = 0.5, b2 = 0.5, c = 30 deg, d1 = 2, d2 = 1
        # theta = 60: cos(90) = 0, arg = 1 - 0.5 / 2 = 0.75, F = 40 * 0.8660254 / sqrt(0.75) = 40 N
        (60.0, 40.0),
        # theta = 30: cos(60) = 0.5, N = 0.75, D = 2.5, arg = 0.7, F = 40 * 0.5 / 0.8366600 = 23.904572 N
        (30.0, 23.904572),
    ],
)
def test_fitted_form_by_hand(theta_deg, expected_n):
    ga = fitted((40.0, 0.5, 0.5, math.radians(30.0), 2.0, 1.0))
    theta = math.radians(theta_deg)
    assert ga_force_n(theta, pack_ga_params(ga)) == pytest.approx(expected_n, rel=1e-6)
    assert ga_force_n_array(np.array([theta]), ga)[0] == pytest.approx(expected_n, rel=1e-6)


def test_below_min_angle_only_pretension_and_zero_angle_is_defined():
    ga = geometric(6.0, TRIANGLE, min_angle_deg=5.0)
    p = pack_ga_params(ga)
    assert p[GA_MIN_ANGLE_RAD] == pytest.approx(math.radians(5.0))
    for theta_deg in (-10.0, 0.0, 4.99):
        assert ga_force_n(math.radians(theta_deg), p) == 0.0
    assert ga_force_n(math.radians(5.01), p) > 0.0
    # with phi = 0 the moment arm vanishes at 0 deg: F is 0/0 there; the model returns 0 ...
    ga0 = geometric(6.0, TRIANGLE, min_angle_deg=0.0)
    assert ga_force_n(0.0, pack_ga_params(ga0)) == 0.0
    assert ga_force_n_array(np.array([0.0]), ga0)[0] == 0.0
    # ... and just above 0 it tends to tau (a + b) / (a b) = 6 * 0.7 / 0.12 = 35 N, finite
    assert ga_force_n(1e-6, pack_ga_params(ga0)) == pytest.approx(35.0, rel=1e-4)


def test_fitted_form_outside_its_valid_range_gives_zero():
    # D = 0.2 + cos(theta) is negative beyond 101.5 deg; the square-root argument
    # 1 - 0.5 / D is negative for 0 < D < 0.5 (theta in 72.5 .. 101.5 deg)
    ga = fitted((40.0, 0.5, 0.0, 0.0, 0.2, 1.0))
    p = pack_ga_params(ga)
    assert ga_force_n(math.radians(85.0), p) == 0.0
    assert ga_force_n(math.radians(120.0), p) > 0.0 or ga_force_n(math.radians(120.0), p) == 0.0
    assert ga_force_n(math.radians(40.0), p) > 0.0
    assert np.all(np.isfinite(ga_force_n_array(np.radians(np.arange(-90.0, 270.0, 0.5)), ga)))


def test_pack_layout():
    geo = pack_ga_params(geometric(6.0, TRIANGLE))
    assert geo.dtype == np.float64 and geo.shape == (GA_N_PARAMS,)
    assert geo[GA_KIND] == GA_KIND_GEOMETRIC
    params = (40.0, 0.5, 0.5, 0.3, 2.0, 1.0)
    fit = pack_ga_params(fitted(params))
    assert fit[GA_KIND] == GA_KIND_FITTED
    assert tuple(fit[GA_A1_N : GA_D2 + 1]) == params


CONFIGS = [
    geometric(9.0, CableGeometry(0.12, 0.20, math.radians(20.0)), 5.0),
    geometric(6.0, TRIANGLE, 0.0),
    fitted((80.0, 0.77, 0.80, 1.29, 0.92, 0.39), 5.0),
    fitted((40.0, 0.5, 0.0, 0.0, 0.2, 1.0), 0.0),
]


@settings(max_examples=200, deadline=None)
@given(theta_rad=st.floats(-1.0, 4.0, allow_nan=False), which=st.integers(0, len(CONFIGS) - 1))
def test_njit_scalar_equals_vectorised(theta_rad, which):
    ga = CONFIGS[which]
    scalar = ga_force_n(theta_rad, pack_ga_params(ga))
    vector = ga_force_n_array(np.array([theta_rad]), ga)[0]
    assert scalar == pytest.approx(vector, rel=1e-12, abs=1e-9)


def test_assisted_force_scales_then_floors_and_clamps():
    ga = geometric(6.0, TRIANGLE, min_angle_deg=5.0)
    theta = np.radians([2.0, 90.0, 90.0])
    f = assisted_force_n(theta, ga, assistance=0.75, pretension_n=5.0, force_limit_n=200.0)
    assert f[0] == 5.0  # below the minimum angle: pretension only
    assert f[1] == pytest.approx(0.75 * 25.0)
    strong = geometric(60.0, TRIANGLE, min_angle_deg=5.0)  # 250 N at 90 deg
    assert assisted_force_n(np.radians([90.0]), strong, 1.0, 5.0, 200.0)[0] == 200.0
    assert assisted_force_n(np.radians([90.0]), ga, 0.0, 5.0, 200.0)[0] == 5.0


def test_geometric_model_from_a_person():
    anthro = Anthropometrics(80.0, 1.80, "female")
    geometry = CableGeometry(0.1, 0.25, math.radians(15.0))
    ga = geometric_ga_model(anthro, geometry)
    assert ga.kind == "geometric"
    assert ga.anthropometrics == anthro and ga.geometry == geometry
    assert ga.gravity_torque_max_nm == pytest.approx(gravity_torque_max_nm(anthro))
    # a supported arm needs more force when the tether is closer to the shoulder
    closer = geometric_ga_model(anthro, CableGeometry(0.1, 0.15, math.radians(15.0)))
    theta = np.radians([60.0])
    assert ga_force_n_array(theta, closer)[0] > ga_force_n_array(theta, ga)[0]


@settings(max_examples=100, deadline=None)
@given(
    theta_rad=st.floats(0.1, 2.5),
    a_m=st.floats(0.02, 0.5),
    b_m=st.floats(0.02, 0.5),
    phi_rad=st.floats(0.0, 1.5),
)
def test_law_of_sines_form_equals_design_arccos_form(theta_rad, a_m, b_m, phi_rad):
    # DESIGN.md: rho = arccos((b + a cos(psi)) / sqrt(a^2 + b^2 + 2ab cos(psi))), F = tau sin(theta) / (b sin(rho))
    psi = phi_rad + theta_rad
    length = math.sqrt(a_m**2 + b_m**2 + 2 * a_m * b_m * math.cos(psi))
    rho = math.acos(min(1.0, (b_m + a_m * math.cos(psi)) / length))
    if b_m * math.sin(rho) < 1e-3:  # the arccos form loses its digits there
        return
    expected = 5.0 * math.sin(theta_rad) / (b_m * math.sin(rho))
    ga = geometric(5.0, CableGeometry(a_m, b_m, phi_rad))
    assert ga_force_n(theta_rad, pack_ga_params(ga)) == pytest.approx(expected, rel=1e-6)
