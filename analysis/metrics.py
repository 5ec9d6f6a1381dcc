"""The study's metrics: pure functions on numpy arrays, each with its equation and units.

Conventions: time in seconds, frequencies in hertz, phases in degrees (an edge:
they go straight into reports), gains as amplitude ratios or dB (20 log10).
Inputs are uniformly sampled unless a time vector is passed. Anything that can
fail to exist (a step that never reaches 90 %, a bandwidth beyond the tested
range) returns None together with a status string, so that callers report it
rather than average it away.
"""
from __future__ import annotations

from collections.abc import Hashable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import signal

# Status strings, also used verbatim in reports.
OK = "ok"
DID_NOT_REACH_90 = "did not reach 90 %"
DID_NOT_REACH_10 = "did not reach 10 %"
DID_NOT_SETTLE = "did not settle"
NOT_REACHED_IN_RANGE = "not reached within the tested range"

SETTLING_BAND = 0.05  # settling band: +-5 % of the step size around the target
MIN_SETTLED_S = 0.2  # a step must stay in the band this long before the window ends to count as settled


# --- tracking error -------------------------------------------------------------------------------------------


def rmse(reference: np.ndarray, measured: np.ndarray) -> float:
    """Root-mean-square error sqrt(mean((measured - reference)^2)), in the signals' unit. NaN for empty input."""
    reference = np.asarray(reference, dtype=np.float64)
    measured = np.asarray(measured, dtype=np.float64)
    if reference.shape != measured.shape:
        raise ValueError(f"rmse: reference has shape {reference.shape}, measured {measured.shape}; they must match")
    if reference.size == 0:
        return float("nan")
    return float(np.sqrt(np.mean((measured - reference) ** 2)))


def rmse_by_group(
    reference: Sequence[np.ndarray], measured: Sequence[np.ndarray], groups: Sequence[Hashable]
) -> dict[Hashable, float]:
    """RMSE per group (e.g. per target elevation), pooling every sample of the group's trials.

    RMSE_g = sqrt( sum_{trials i in g} sum_k (m_ik - r_ik)^2 / sum_{i in g} N_i ), unit of the signals.
    """
    sq: dict[Hashable, float] = {}
    n: dict[Hashable, int] = {}
    for r, m, g in zip(reference, measured, groups, strict=True):
        r = np.asarray(r, dtype=np.float64)
        m = np.asarray(m, dtype=np.float64)
        sq[g] = sq.get(g, 0.0) + float(np.sum((m - r) ** 2))
        n[g] = n.get(g, 0) + r.size
    return {g: float(np.sqrt(sq[g] / n[g])) if n[g] else float("nan") for g in sq}


def normalised_force_error_pct(force_n: np.ndarray, force_ref_n: np.ndarray) -> tuple[float, float]:
    """Normalised mean force error F_ne = mean((F_m - F_ref) / max(F_ref)), split by sign, in percent.

    With e_k = (F_m,k - F_ref,k) / max_k F_ref,k over N samples, returns
    (neg_pct, pos_pct) = (100/N sum_{e_k<0} e_k, 100/N sum_{e_k>0} e_k), so that
    neg_pct + pos_pct = 100 F_ne. Kept apart because an over- and an
    under-assisting phase of a cycle would otherwise cancel. NaN when max(F_ref) <= 0.
    """
    force_n = np.asarray(force_n, dtype=np.float64)
    force_ref_n = np.asarray(force_ref_n, dtype=np.float64)
    if force_n.size == 0 or np.max(force_ref_n) <= 0:
        return float("nan"), float("nan")
    e = (force_n - force_ref_n) / np.max(force_ref_n)
    return float(100.0 * np.sum(e[e < 0]) / e.size), float(100.0 * np.sum(e[e > 0]) / e.size)


def cross_correlation_lag_s(reference: np.ndarray, measured: np.ndarray, rate_hz: float,
                            max_lag_s: float | None = None) -> float:
    """Lag (s) of the maximum of the normalised cross-correlation of measured with reference; > 0 = measured lags.

    With K = max_lag_s * rate_hz samples (a quarter of the signal if None) and the
    fixed window W = m[K : N-K] of the measured signal, each lag k in [-K, K] gets
    the correlation coefficient of W with the equally long reference segment
    shifted by k:
        rho(k) = corr( m[n], r[n - k] ),  n = K .. N-K-1,
    lag = argmax_k rho(k) / rate_hz, refined to a fraction of a sample by a parabola
    through the peak and its two neighbours. Normalising per lag makes a pure delay
    give rho = 1 exactly at its lag, also for a sinusoid over a span that is not a
    whole number of periods (where the raw correlation sum is biased).
    """
    r = np.asarray(reference, dtype=np.float64)
    m = np.asarray(measured, dtype=np.float64)
    if r.size != m.size or r.size < 8:
        raise ValueError(f"cross_correlation_lag_s: need two equal-length signals of >= 8 samples, got {r.size} and {m.size}")
    k_max = r.size // 4 if max_lag_s is None else int(round(max_lag_s * rate_hz))
    k_max = max(1, min(k_max, (r.size - 4) // 2))
    w = m[k_max: r.size - k_max]
    w = w - w.mean()
    n = w.size
    # sum_n w[n] r[n + j] for j = 0..2K (j = K - k), and the sliding mean / energy of r
    cross = signal.correlate(r, w, mode="valid", method="fft")
    c1 = np.concatenate([[0.0], np.cumsum(r)])
    c2 = np.concatenate([[0.0], np.cumsum(r * r)])
    seg_sum = c1[n:] - c1[:-n]
    seg_var = np.maximum(c2[n:] - c2[:-n] - seg_sum**2 / n, 0.0)
    denom = np.sqrt(seg_var * np.sum(w * w))
    rho = np.divide(cross, denom, out=np.zeros_like(cross), where=denom > 0)[::-1]  # index i <-> lag k = i - K
    lags = np.arange(-k_max, k_max + 1)
    i = int(np.argmax(rho))
    shift = 0.0
    if 0 < i < rho.size - 1:
        y0, y1, y2 = rho[i - 1], rho[i], rho[i + 1]
        curvature = y0 - 2 * y1 + y2
        if curvature < 0:
            shift = 0.5 * (y0 - y2) / curvature
    return float((lags[i] + shift) / rate_hz)


# --- sine tracking --------------------------------------------------------------------------------------------


def fourier_coefficient(t_s: np.ndarray, x: np.ndarray, frequency_hz: float) -> complex:
    """Complex Fourier coefficient of x at frequency_hz over the largest whole number of periods.

    X = 2/N sum_k x_k exp(-i 2 pi f t_k), with t_k from the start of the span and the
    span cut to an integer number of periods (no leakage from a partial cycle);
    |X| is the amplitude of the sinusoid at f (unit of x), arg X its phase (rad)
    relative to cos(2 pi f t). Raises ValueError if the span is shorter than one period.
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    if t_s.size < 2:
        raise ValueError("fourier_coefficient: need at least two samples")
    dt = (t_s[-1] - t_s[0]) / (t_s.size - 1)
    period_samples = 1.0 / (frequency_hz * dt)
    n_periods = int(np.floor(t_s.size / period_samples + 1e-9))
    if n_periods < 1:
        raise ValueError(f"fourier_coefficient: span of {t_s.size * dt:.3g} s is shorter than one period at {frequency_hz} Hz")
    n = int(round(n_periods * period_samples))
    n = min(n, t_s.size)
    tt = t_s[:n] - t_s[0]
    xx = x[:n] - np.mean(x[:n])
    return complex(2.0 / n * np.sum(xx * np.exp(-2j * np.pi * frequency_hz * tt)))


def gain_phase(t_s: np.ndarray, reference: np.ndarray, measured: np.ndarray, frequency_hz: float) -> tuple[float, float]:
    """Amplitude ratio |M/R| (dimensionless) and phase arg(M/R) (deg, in (-180, 180]) at the driving frequency.

    M and R are `fourier_coefficient`s of measured and reference over the same
    span. A pure delay d gives ratio 1 and phase -360 f d (wrapped).
    """
    r = fourier_coefficient(t_s, reference, frequency_hz)
    m = fourier_coefficient(t_s, measured, frequency_hz)
    if r == 0:
        return float("nan"), float("nan")
    h = m / r
    phase_deg = float(np.degrees(np.angle(h)))
    if phase_deg <= -180.0:
        phase_deg += 360.0
    return float(abs(h)), phase_deg


def gain_db(ratio: float | np.ndarray) -> float | np.ndarray:
    """20 log10(ratio): amplitude ratio in dB."""
    return 20.0 * np.log10(ratio)


@dataclass(frozen=True)
class Crossing:
    """Where a gain curve crosses a level: `frequency_hz` (None when not reached) and why."""

    frequency_hz: float | None
    status: str
    low_frequency_db: float


def gain_crossing(frequencies_hz: Sequence[float], gain_db_values: Sequence[float], change_db: float = -3.0,
                  low_frequency_points: int = 1) -> Crossing:
    """First frequency where the gain departs by `change_db` from its low-frequency level.

    Low-frequency level G0 = mean of the gains (dB) at the `low_frequency_points`
    lowest frequencies. For change_db < 0 (bandwidth) the first f where
    G(f) <= G0 + change_db; for change_db > 0 (the rise of suit force) the first
    f where G(f) >= G0 + change_db. Between tested frequencies G is interpolated
    linearly in log f. When no tested frequency crosses, frequency_hz is None and
    status is "not reached within the tested range" (a valid result: the
    bandwidth is above the highest frequency tested). NaN gains are ignored.
    """
    f = np.asarray(frequencies_hz, dtype=np.float64)
    g = np.asarray(gain_db_values, dtype=np.float64)
    keep = np.isfinite(f) & np.isfinite(g) & (f > 0)
    f, g = f[keep], g[keep]
    order = np.argsort(f)
    f, g = f[order], g[order]
    if f.size == 0:
        return Crossing(None, "no frequencies", float("nan"))
    g0 = float(np.mean(g[: max(1, low_frequency_points)]))
    level = g0 + change_db
    beyond = g <= level if change_db < 0 else g >= level
    hits = np.flatnonzero(beyond)
    if hits.size == 0:
        return Crossing(None, NOT_REACHED_IN_RANGE, g0)
    i = int(hits[0])
    if i == 0:
        return Crossing(float(f[0]), OK, g0)
    lf0, lf1 = np.log(f[i - 1]), np.log(f[i])
    frac = (level - g[i - 1]) / (g[i] - g[i - 1])
    return Crossing(float(np.exp(lf0 + frac * (lf1 - lf0))), OK, g0)


# --- steps ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StepMetrics:
    """Step-response figures, times from the step onset (s); None where `*_status` says why."""

    rise_time_s: float | None
    rise_status: str
    delay_s: float | None  # onset to 10 % (dead time); None if never reached
    settling_time_s: float | None
    settling_status: str
    overshoot_pct: float
    baseline: float
    target: float


def _first_crossing_s(t_s: np.ndarray, y: np.ndarray, level: float) -> float | None:
    """First time y reaches `level` (y rising through it), linearly interpolated; None if never."""
    above = np.flatnonzero(y >= level)
    if above.size == 0:
        return None
    i = int(above[0])
    if i == 0:
        return float(t_s[0])
    return float(t_s[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t_s[i] - t_s[i - 1]))


def step_metrics(t_s: np.ndarray, y: np.ndarray, onset_s: float, target: float, baseline: float | None = None,
                 band: float = SETTLING_BAND, min_settled_s: float = MIN_SETTLED_S) -> StepMetrics:
    """Rise time (10-90 %), settling time and overshoot of a step response y(t) towards `target`.

    The baseline y0 (the mean of y before onset, unless given) is removed and the
    response normalised by the commanded step size: u(t) = (y(t) - y0) / (target - y0)
    (so a negative step works too). All times are from `onset_s` to the end of `t_s`.
    - rise time = t(u first >= 0.9) - t(u first >= 0.1), linear interpolation between samples;
      None with "did not reach 90 %" (or 10 %) when u never gets there.
    - delay = t(u first >= 0.1), the dead time from the onset (None if never).
    - settling time = the time after which |u - 1| <= band until the end of the window;
      None with "did not settle" when u is outside the band at the end or has been
      inside for less than `min_settled_s` (the default band is +-5 %).
    - overshoot = 100 max(0, max u - 1) (percent of the step size).
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    pre = t_s < onset_s
    if baseline is None:
        baseline = float(np.mean(y[pre])) if np.any(pre) else float(y[0])
    step = target - baseline
    if step == 0:
        raise ValueError("step_metrics: target equals the baseline; there is no step")
    post = t_s >= onset_s
    t = t_s[post] - onset_s
    u = (y[post] - baseline) / step
    if t.size == 0:
        return StepMetrics(None, DID_NOT_REACH_10, None, None, DID_NOT_SETTLE, 0.0, baseline, target)
    t10 = _first_crossing_s(t, u, 0.1)
    t90 = _first_crossing_s(t, u, 0.9)
    if t10 is None:
        rise, rise_status = None, DID_NOT_REACH_10
    elif t90 is None:
        rise, rise_status = None, DID_NOT_REACH_90
    else:
        rise, rise_status = t90 - t10, OK
    outside = np.flatnonzero(np.abs(u - 1.0) > band)
    if outside.size == 0:
        settle, settle_status = 0.0, OK
    elif outside[-1] == u.size - 1:
        settle, settle_status = None, DID_NOT_SETTLE
    else:
        j = int(outside[-1])
        # interpolate where |u - 1| re-enters the band between samples j and j + 1
        edge = 1.0 + band if u[j] > 1.0 else 1.0 - band
        settle = float(t[j] + (edge - u[j]) / (u[j + 1] - u[j]) * (t[j + 1] - t[j]))
        settle_status = OK
        if t[-1] - settle < min_settled_s:
            settle, settle_status = None, DID_NOT_SETTLE
    overshoot = 100.0 * max(0.0, float(np.max(u)) - 1.0)
    return StepMetrics(rise, rise_status, t10, settle, settle_status, overshoot, baseline, target)


# --- smoothness -----------------------------------------------------------------------------------------------


def sparc(speed: np.ndarray, rate_hz: float, padlevel: int = 4, cutoff_hz: float = 10.0,
          amplitude_threshold: float = 0.05) -> float:
    """Spectral arc length (SPARC) of a speed profile (Balasubramanian et al. 2015, J NeuroEng Rehabil 12:112).

    V(w) = |FFT(v)| zero-padded to N_fft = 2^(ceil(log2 N) + padlevel), normalised
    V^(w) = V(w)/max V. The arc is taken over [0, w_c] where w_c is the highest
    frequency <= cutoff_hz (10 Hz) with V^ >= amplitude_threshold (0.05), starting at
    the lowest such frequency:
        SPARC = - sum sqrt( (dw / (w_c - w_0))^2 + (dV^)^2 ).
    Dimensionless and negative; closer to 0 = smoother; invariant to the
    movement's amplitude and duration. -1.4058 for a minimum-jerk movement.
    """
    v = np.asarray(speed, dtype=np.float64)
    if v.size < 2 or not np.any(v):
        return float("nan")
    n_fft = int(2 ** (np.ceil(np.log2(v.size)) + padlevel))
    n_bins = min(int(np.floor(cutoff_hz * n_fft / rate_hz + 1e-9)), n_fft // 2) + 1  # bins k fs / n_fft <= cutoff
    if np.all(v >= 0):
        # A speed profile is >= 0, so |V(w)| <= sum v = V(0): the maximum is at 0 Hz, and only the bins
        # up to the cut-off are needed, which the chirp-z zoom FFT gives without the full padded FFT.
        mag = np.abs(signal.zoom_fft(v, [0.0, (n_bins - 1) * rate_hz / n_fft], m=n_bins, fs=rate_hz, endpoint=True))
        mag = mag / np.sum(v)
    else:
        # one-sided FFT: a real signal's spectrum is symmetric (same magnitudes, same maximum)
        full = np.abs(np.fft.rfft(v, n_fft))
        mag = full[:n_bins] / np.max(full)
    f = np.arange(n_bins) * (rate_hz / n_fft)
    above = np.flatnonzero(mag >= amplitude_threshold)
    f, mag = f[above[0]: above[-1] + 1], mag[above[0]: above[-1] + 1]
    if f.size < 2:
        return 0.0
    return float(-np.sum(np.sqrt((np.diff(f) / (f[-1] - f[0])) ** 2 + np.diff(mag) ** 2)))
