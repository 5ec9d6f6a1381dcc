"""Signal conditioning before any metric: a uniform 200 Hz grid and a 10 Hz zero-phase low-pass.

The study analysed its data at 200 Hz, low-passed with a second-order
Butterworth filter at 10 Hz applied forwards and backwards (zero phase).
Filtering forwards and backwards squares the magnitude response, so the
combined filter is -6 dB (not -3 dB) at the cut-off and of fourth order in
roll-off; that is the usual reading of "second-order Butterworth, zero phase"
and the one used here.
"""
from __future__ import annotations

import functools

import numpy as np
from scipy import signal

ANALYSIS_RATE_HZ = 200.0
CUTOFF_HZ = 10.0
FILTER_ORDER = 2


@functools.lru_cache(maxsize=32)
def _butter_sos(order: int, cutoff_hz: float, rate_hz: float) -> np.ndarray:
    return signal.butter(order, cutoff_hz, btype="low", fs=rate_hz, output="sos")


def lowpass(x: np.ndarray, rate_hz: float, cutoff_hz: float = CUTOFF_HZ, order: int = FILTER_ORDER) -> np.ndarray:
    """Zero-phase Butterworth low-pass of a uniformly sampled signal.

    y = filtfilt(butter(order, cutoff_hz, fs=rate_hz), x), in second-order
    sections (`scipy.signal.sosfiltfilt`), units of `x` unchanged. Signals too
    shorter than the edge padding (three cut-off periods) are padded as far as they allow; a
    signal of fewer than 2 samples is returned as it is. NaNs are not allowed.
    A 2-D `x` is filtered along its last axis (one row per signal).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.shape[-1] < 2:
        return x.copy()
    if cutoff_hz >= rate_hz / 2:  # nothing to remove below Nyquist
        return x.copy()
    sos = _butter_sos(order, cutoff_hz, rate_hz)
    # Pad (odd extension) over three cut-off periods, not scipy's few samples: the ends then
    # carry no start-up transient at 1 kHz either.
    pad = int(3 * rate_hz / cutoff_hz)
    return signal.sosfiltfilt(sos, x, axis=-1, padlen=min(pad, x.shape[-1] - 1))


def uniform_time_s(t_s: np.ndarray, rate_hz: float = ANALYSIS_RATE_HZ) -> np.ndarray:
    """The uniform grid t_0, t_0 + 1/rate_hz, ... covering [t_s[0], t_s[-1]] (s)."""
    t_s = np.asarray(t_s, dtype=np.float64)
    if t_s.size == 0:
        return t_s.copy()
    n = int(np.floor((t_s[-1] - t_s[0]) * rate_hz + 1e-9)) + 1
    return t_s[0] + np.arange(n) / rate_hz


def native_rate_hz(t_s: np.ndarray) -> float:
    """Sampling rate (Hz) from the median interval of time stamps `t_s` (s); robust to a few lost samples."""
    t_s = np.asarray(t_s, dtype=np.float64)
    if t_s.size < 2:
        return ANALYSIS_RATE_HZ
    dt = np.median(np.diff(t_s))
    return float(1.0 / dt) if dt > 0 else ANALYSIS_RATE_HZ


def condition(
    t_s: np.ndarray,
    columns: dict[str, np.ndarray],
    rate_hz: float = ANALYSIS_RATE_HZ,
    cutoff_hz: float | None = CUTOFF_HZ,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Resample columns onto a uniform `rate_hz` grid and low-pass them at `cutoff_hz` (zero phase).

    Telemetry may come faster than `rate_hz` (e.g. 1 kHz) and may have gaps
    (lost samples). Each column is first interpolated linearly onto a uniform
    grid at its native rate (or `rate_hz`, whichever is higher), low-passed
    there (the filter then also serves as the anti-alias filter), and then
    interpolated onto the `rate_hz` grid. `cutoff_hz=None` skips filtering
    (for reference signals, which are noise-free by construction).
    Returns (t_s on the grid, {name: resampled column}).
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    grid_t_s = uniform_time_s(t_s, rate_hz)
    if t_s.size < 2:
        return grid_t_s, {k: np.asarray(v, dtype=np.float64)[: grid_t_s.size].copy() for k, v in columns.items()}
    native_hz = native_rate_hz(t_s)
    fine_rate_hz = rate_hz if native_hz < rate_hz * 1.01 else native_hz  # within 1 %: already at the analysis rate
    fine_t_s = uniform_time_s(t_s, fine_rate_hz)
    names = list(columns)
    if not names:
        return grid_t_s, {}
    fine = np.vstack([np.interp(fine_t_s, t_s, np.asarray(columns[k], dtype=np.float64)) for k in names])
    if cutoff_hz is not None:
        fine = lowpass(fine, fine_rate_hz, cutoff_hz)
    if fine_rate_hz != rate_hz:
        fine = np.vstack([np.interp(grid_t_s, fine_t_s, row) for row in fine])
    return grid_t_s, {k: fine[i] for i, k in enumerate(names)}


def derivative(x: np.ndarray, rate_hz: float) -> np.ndarray:
    """Time derivative dx/dt of a uniformly sampled signal (units of x per second), central differences."""
    x = np.asarray(x, dtype=np.float64)
    if x.size < 2:
        return np.zeros_like(x)
    return np.gradient(x, 1.0 / rate_hz)
