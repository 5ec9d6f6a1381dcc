"""Friction identification: the viscous line and the static break-away statistics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from analysis.friction_id import (
    breakaway_force_n,
    breakaway_statistics,
    fit_viscous_line,
    steady_pull_means,
)


def study_pulls(rng: np.random.Generator, noise_n: float) -> tuple[np.ndarray, np.ndarray]:
    """27 speeds 0.0012-0.22 m/s, 25 pulls each, on the study's line 54.71 v + 10.59."""
    speeds = np.repeat(np.geomspace(0.0012, 0.22, 27), 25)
    return speeds, 54.71 * speeds + 10.59 + rng.normal(0.0, noise_n, speeds.size)


def test_noise_free_line_is_exact():
    v, f = study_pulls(np.random.default_rng(0), 0.0)
    fit = fit_viscous_line(v, f)
    assert fit.ok and fit.problems == []
    assert fit.slope_kg_s == pytest.approx(54.71, rel=1e-9)
    assert fit.offset_n == pytest.approx(10.59, rel=1e-9)
    assert fit.r_squared == pytest.approx(1.0)
    assert fit.n == 675 and fit.speed_range_m_s == pytest.approx((0.0012, 0.22))


def test_noisy_line_within_its_standard_errors():
    v, f = study_pulls(np.random.default_rng(1), 2.0)
    fit = fit_viscous_line(v, f)
    assert fit.ok
    assert abs(fit.slope_kg_s - 54.71) < 4 * fit.slope_stderr_kg_s
    assert abs(fit.offset_n - 10.59) < 4 * fit.offset_stderr_n
    assert fit.rmse_n == pytest.approx(2.0, rel=0.15)
    assert fit.force_n(np.array([0.1]))[0] == pytest.approx(fit.slope_kg_s * 0.1 + fit.offset_n)
    assert fit.to_dict()["n"] == 675


@pytest.mark.parametrize(
    ("v", "f", "needle"),
    [
        ([0.1, 0.2], [15.0, 20.0], "2 pulls with finite speed and force: accepted at least 3"),
        ([0.1, 0.1, 0.1], [15.0, 16.0, 14.0], "all pulls at one speed (0.1 m/s)"),
        ([0.1, 0.2, math.nan], [15.0, 20.0, 25.0], "2 pulls"),
        ([0.1, 0.2, 0.3], [15.0, 20.0], "accepted one speed per force"),
        ([0.1, 0.2, 0.3], [30.0, 20.0, 10.0], "the viscous slope is negative"),
    ],
)
def test_bad_input_is_not_ok_with_a_reason(v, f, needle):
    fit = fit_viscous_line(np.array(v), np.array(f))
    assert not fit.ok
    assert any(needle in p for p in fit.problems), fit.problems


def test_steady_part_of_a_pull():
    # accelerate over 0.5 s, hold 0.1 m/s for 2 s, stop; friction 20 N while steady, 40 N while accelerating
    t = np.arange(0.0, 3.0, 0.005)
    v = np.clip(t / 0.5, 0.0, 1.0) * 0.1 * (t < 2.5)
    f = np.where(np.abs(v - 0.1) < 1e-12, 20.0, 40.0)
    speed, force, n = steady_pull_means(v, f)
    assert speed == pytest.approx(0.1, rel=2e-3)
    assert force == pytest.approx(20.0, abs=1.0)  # the last 10 % of the ramp counts as steady
    assert n > 300
    assert steady_pull_means(np.zeros(10), np.ones(10)) == (pytest.approx(math.nan, nan_ok=True), pytest.approx(math.nan, nan_ok=True), 0)


def test_breakaway_is_the_force_where_the_cable_first_moves():
    force = np.linspace(0.0, 40.0, 401)  # 0.1 N per sample
    speed = np.where(force >= 25.0, 0.02, 0.0)
    assert breakaway_force_n(force, speed) == pytest.approx(25.0)
    assert breakaway_force_n(force, speed, load_n=4.9) == pytest.approx(20.1)
    assert math.isnan(breakaway_force_n(force, np.zeros_like(force)))


def test_breakaway_statistics_by_hand():
    # mean (10 + 20 + 25) / 3 = 18.3333; deviations -8.3333, 1.6667, 6.6667;
    # SD = sqrt((69.444 + 2.778 + 44.444) / 2) = sqrt(58.333) = 7.6376; max/min = 2.5
    s = breakaway_statistics(np.array([10.0, 20.0, 25.0, math.nan]))
    assert s.mean_n == pytest.approx(18.33333, abs=1e-4)
    assert s.sd_n == pytest.approx(7.6376, abs=1e-4)
    assert (s.min_n, s.max_n, s.ratio_max_min) == (10.0, 25.0, 2.5)
    assert (s.n, s.n_without_motion) == (3, 1)
    assert s.to_dict()["ratio_max_min"] == 2.5
    one = breakaway_statistics(np.array([12.0]))
    assert math.isnan(one.sd_n) and one.mean_n == 12.0
    none = breakaway_statistics(np.array([math.nan]))
    assert none.n == 0 and none.to_dict()["mean_n"] is None
