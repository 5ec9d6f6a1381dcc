"""The conditioning filter and resampling: zero phase, the right cut-off, a uniform 200 Hz grid."""
from __future__ import annotations

import numpy as np
import pytest

from analysis import metrics, signals


def test_lowpass_is_zero_phase_and_passes_slow_signals() -> None:
    t = np.arange(0, 20, 1 / 200)
    x = np.sin(2 * np.pi * 1.0 * t)
    y = signals.lowpass(x, 200.0)
    g, p = metrics.gain_phase(t, x, y, 1.0)
    assert g == pytest.approx(1.0, abs=1e-3)
    assert p == pytest.approx(0.0, abs=0.05)


def test_lowpass_attenuates_at_cutoff_as_the_squared_butterworth() -> None:
    t = np.arange(0, 20, 1 / 200)
    # digital Butterworth (bilinear): |H(f)|^2 = 1 / (1 + (tan(pi f / fs) / tan(pi fc / fs))^(2n)); forwards
    # and backwards squares it again
    for f_hz in (5.0, 10.0, 30.0):
        expected = 1 / (1 + (np.tan(np.pi * f_hz / 200) / np.tan(np.pi * 10 / 200)) ** 4)
        x = np.sin(2 * np.pi * f_hz * t)
        mid = slice(400, -400)  # away from the filter's start-up at the edges
        g, _ = metrics.gain_phase(t[mid], x[mid], signals.lowpass(x, 200.0)[mid], f_hz)
        assert g == pytest.approx(expected, rel=0.01)


def test_lowpass_of_short_signals_does_not_fail() -> None:
    assert signals.lowpass(np.array([1.0]), 200.0).tolist() == [1.0]
    assert signals.lowpass(np.arange(5.0), 200.0).shape == (5,)


def test_condition_resamples_1khz_with_gaps_to_200hz() -> None:
    t = np.arange(0, 5, 1e-3)
    keep = np.ones(t.size, bool)
    keep[1000:1040] = False  # 40 ms of lost samples
    t = t[keep]
    x = 3 * np.sin(2 * np.pi * 0.5 * t)
    grid, cols = signals.condition(t, {"x": x})
    assert np.allclose(np.diff(grid), 1 / 200)
    assert grid[0] == t[0] and grid[-1] <= t[-1]
    assert np.max(np.abs(cols["x"] - 3 * np.sin(2 * np.pi * 0.5 * grid))) < 0.01


def test_condition_without_filter_keeps_reference_values() -> None:
    t = np.arange(0, 1, 1 / 200)
    ref = np.where(t < 0.5, 5.0, 100.0)
    _, cols = signals.condition(t, {"r": ref}, cutoff_hz=None)
    assert np.array_equal(cols["r"], ref)
