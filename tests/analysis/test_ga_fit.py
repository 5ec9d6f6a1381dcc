"""The six-parameter G/A fit on synthetic calibration sweeps."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from analysis.ga_fit import (
    GAFit,
    GAFitError,
    check_ga_params,
    fit_ga_model,
    normalise_ga_params,
)
from rig.config import Anthropometrics, CableGeometry, GAModelConfig
from rig.ga_model import fitted_force_n_array, ga_force_n_array, geometric_ga_model

RATE_HZ = 200.0
TRUE_PARAMS = (80.0, 0.5, 0.3, 0.4, 1.0, 0.5)  # not normalised; the fit reports its normalisation


def sweep_deg(n_cycles: int = 3, lo_deg: float = 10.0, hi_deg: float = 90.0, move_s: float = 5.0) -> np.ndarray:
    """The calibration sweep: minimum-jerk 10 -> 90 deg in 5 s and back, n_cycles times."""
    tau = np.arange(0.0, move_s, 1.0 / RATE_HZ) / move_s
    s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    cycle = np.concatenate([lo_deg + (hi_deg - lo_deg) * s, hi_deg - (hi_deg - lo_deg) * s])
    return np.tile(cycle, n_cycles)


def measured(angle_deg: np.ndarray, curve_n: np.ndarray, hysteresis_n: float, noise_n: float, seed: int = 0) -> np.ndarray:
    """Force on the lifting branch above, on the lowering branch below the curve, plus noise."""
    velocity = np.gradient(angle_deg) * RATE_HZ
    rng = np.random.default_rng(seed)
    return curve_n + hysteresis_n * np.tanh(velocity / 2.0) + rng.normal(0.0, noise_n, angle_deg.size)


def curve_error_n(fit: GAFit, params: tuple[float, ...]) -> float:
    theta = np.radians(np.linspace(*fit.angle_range_deg, 200))
    return float(np.max(np.abs(fitted_force_n_array(theta, fit.params) - fitted_force_n_array(theta, params))))


def test_noise_free_sweep_with_hysteresis_recovers_the_parameters():
    angle = sweep_deg()
    force = measured(angle, fitted_force_n_array(np.radians(angle), TRUE_PARAMS), hysteresis_n=5.0, noise_n=0.0)
    fit = fit_ga_model(angle, force)
    assert fit.ok, fit.problems
    assert fit.cycles_found == 3 and fit.discarded_first_cycle
    truth = normalise_ga_params(TRUE_PARAMS, fit.angle_range_deg[1])
    # a1 is the force at the top of the range over sin(theta) (N); the rest are dimensionless / rad
    assert fit.params[0] == pytest.approx(truth[0], rel=1e-3)
    assert fit.params[1:] == pytest.approx(truth[1:], abs=0.01)
    assert curve_error_n(fit, TRUE_PARAMS) < 0.05
    # the two branches are 2 * 5 N apart and the midway curve is between them
    assert fit.mean_hysteresis_n == pytest.approx(10.0, abs=0.3)
    assert np.all(fit.bins.lowering_force_n < fit.bins.midway_force_n)
    assert np.all(fit.bins.midway_force_n < fit.bins.lifting_force_n)


def test_noisy_sweep_recovers_the_curve_and_discards_the_first_cycle():
    angle = sweep_deg()
    curve = fitted_force_n_array(np.radians(angle), TRUE_PARAMS)
    force = measured(angle, curve, hysteresis_n=6.0, noise_n=1.5, seed=3)
    first = slice(0, angle.size // 3)
    force[first] += 15.0  # the arm settling into the cuff: the first cycle is off
    angle = angle + np.random.default_rng(4).normal(0.0, 1.0, angle.size)  # IMU noise
    fit = fit_ga_model(angle, force)
    assert fit.ok, fit.problems
    assert fit.rmse_n < 0.5
    assert curve_error_n(fit, TRUE_PARAMS) < 1.0
    truth = normalise_ga_params(TRUE_PARAMS, fit.angle_range_deg[1])
    assert fit.params[0] == pytest.approx(truth[0], rel=0.01)
    # the parameters themselves are weakly determined (condition number ~1e3): only the curve is asserted closely
    kept = fit_ga_model(angle, force, discard_first_cycle=False)
    assert curve_error_n(kept, TRUE_PARAMS) > 3.0  # the bad first cycle would have biased it


def test_fitted_form_represents_the_geometric_model():
    geometric = geometric_ga_model(Anthropometrics(65.0, 1.71, "male"), CableGeometry(0.12, 0.20, math.radians(20.0)))
    angle = sweep_deg()
    force = measured(angle, ga_force_n_array(np.radians(angle), geometric), hysteresis_n=6.0, noise_n=1.0, seed=5)
    fit = fit_ga_model(angle, force, geometric=geometric)
    assert fit.ok, fit.problems
    assert fit.rmse_n < 0.5
    assert fit.geometric_force_n is not None
    assert np.max(np.abs(fit.geometric_force_n - fit.fitted_force_n)) < 1.0


def test_rejects_a_fit_whose_denominator_must_cross_zero():
    # data with a notch only reachable if d1 + d2 cos(c + theta) = 0.3 + cos(0.6 + theta) crossed zero (near 73 deg)
    angle = sweep_deg()
    theta = np.radians(angle)
    notch = 60.0 * np.sin(theta) * np.sqrt(np.abs(np.cos(0.6 + theta) + 0.3) / (0.6 + 0.2 * np.cos(0.6 + theta)))
    fit = fit_ga_model(angle, measured(angle, notch, hysteresis_n=5.0, noise_n=1.0))
    assert not fit.ok
    assert any("denominator" in p for p in fit.problems), fit.problems
    with pytest.raises(GAFitError, match="denominator"):
        fit.to_config()


def test_check_ga_params_finds_a_denominator_crossing_zero():
    # D = 0.3 + cos(0.6 + theta) = 0 at theta = arccos(-0.3) - 0.6 = 1.8755 - 0.6 rad = 73.1 deg
    problems = check_ga_params((60.0, 0.0, 0.0, 0.6, 0.3, 1.0), (10.0, 90.0))
    assert any(p.startswith("the denominator d1 + d2 cos(c + theta) crosses zero") and "from 73." in p for p in problems), problems
    assert check_ga_params(TRUE_PARAMS, (10.0, 90.0)) == []


def test_rmse_too_large_is_rejected():
    angle = sweep_deg()
    wiggly = fitted_force_n_array(np.radians(angle), TRUE_PARAMS) + 8.0 * np.sin(np.radians(angle) * 12.0)
    fit = fit_ga_model(angle, measured(angle, wiggly, hysteresis_n=5.0, noise_n=0.5), max_rmse_n=2.0)
    assert not fit.ok
    assert any(p.startswith("RMSE of the fit") and "accepted at most 2 N" in p for p in fit.problems), fit.problems


@pytest.mark.parametrize(
    ("angle", "needle"),
    [
        (np.linspace(10.0, 90.0, 30), "finite samples: accepted at least"),
        (sweep_deg(n_cycles=1), "found 1 sweep cycle(s): accepted at least 2"),
        (sweep_deg(lo_deg=40.0, hi_deg=60.0), "accepted a span of at least 30 deg"),
    ],
)
def test_too_little_data_is_reported_not_raised(angle, needle):
    force = measured(angle, fitted_force_n_array(np.radians(angle), TRUE_PARAMS), 5.0, 0.5)
    fit = fit_ga_model(angle, force)
    assert not fit.ok
    assert any(needle in p for p in fit.problems), fit.problems
    json.dumps(fit.to_dict())


def test_mismatched_arrays_are_reported():
    fit = fit_ga_model(np.zeros(10), np.zeros(11))
    assert not fit.ok and fit.params is None
    assert fit.problems == ["angle_deg has 10 samples but force_n has 11: accepted equally long arrays"]


def test_to_config_and_archive_round_trip():
    angle = sweep_deg()
    force = measured(angle, fitted_force_n_array(np.radians(angle), TRUE_PARAMS), 5.0, 1.0, seed=7)
    base = geometric_ga_model(Anthropometrics(70.0, 1.75, "female"), CableGeometry(), min_angle_deg=6.0)
    fit = fit_ga_model(angle, force, geometric=base)
    config = fit.to_config(base)
    assert isinstance(config, GAModelConfig) and config.kind == "fitted"
    assert config.anthropometrics == base.anthropometrics and config.min_angle_deg == 6.0
    theta = np.radians(np.linspace(15.0, 85.0, 30))
    assert ga_force_n_array(theta, config) == pytest.approx(fit.force_n(np.degrees(theta)))
    d = json.loads(json.dumps(fit.to_dict()))
    assert d["ok"] and d["params"]["a1_n"] == pytest.approx(fit.params[0])
    again = GAFit.from_dict(d)
    assert again.params == pytest.approx(fit.params) and again.rmse_n == pytest.approx(fit.rmse_n)
    assert again.to_config(base) == config


def test_normalisation_is_a_property_of_the_curve():
    theta = np.radians(np.linspace(10.0, 90.0, 50))
    a1, b1, b2, c, d1, d2 = TRUE_PARAMS
    same_curves = [
        (a1, 3 * b1, 3 * b2, c, 3 * d1, 3 * d2),  # scaling N and D together
        (a1, b1, -b2, c + math.pi, d1, -d2),  # c + pi with the cosine terms negated
    ]
    reference = normalise_ga_params(TRUE_PARAMS)
    for params in same_curves:
        assert fitted_force_n_array(theta, params) == pytest.approx(fitted_force_n_array(theta, TRUE_PARAMS))
        assert normalise_ga_params(params) == pytest.approx(reference)
    assert fitted_force_n_array(theta, reference) == pytest.approx(fitted_force_n_array(theta, TRUE_PARAMS))
    assert reference[0] == pytest.approx(fitted_force_n_array(np.radians([90.0]), TRUE_PARAMS)[0])  # a1 = F(90 deg)


def test_rejects_a_curve_that_diverges_just_above_the_sweep():
    # c = 0, d = (1, 0): arg = 1 - 0.91284 + cos(theta) = 0.08716 + cos(theta) -> 0 at 95 deg
    # (cos 95 deg = -0.08716); F = 20 sin(theta) / sqrt(arg) is 67.7 N at 90 deg and has no value beyond 95 deg
    params = (20.0, 0.91284, -1.0, 0.0, 1.0, 0.0)
    angle = sweep_deg()
    fit = fit_ga_model(angle, measured(angle, fitted_force_n_array(np.radians(angle), params), 3.0, 0.5))
    assert not fit.ok
    assert any("within 10 deg of the swept range" in p or "just outside the swept range" in p for p in fit.problems), fit.problems
