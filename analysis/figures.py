"""The study's figures (matplotlib, Agg backend): each function takes computed results and returns a Figure.

Both the study report and the operator dashboard (for the session at hand)
draw these. Inputs are the summaries of `analysis.study`:
`{condition: {level: {metric: Stat}}}` (level = frequency in Hz, amplitude in N,
or None), and `StepBand`s for step responses. Nothing here computes a metric.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")  # no display: the report and the dashboard render to files / bytes
import matplotlib.ticker
import numpy as np
from matplotlib.figure import Figure

from analysis.study import Stat, StepBand

# One colour per condition, the same in every figure.
CONDITION_COLOURS = {"unpowered": "#7f7f7f", "DF": "#1f77b4", "DFF": "#2ca02c", "IF": "#d62728"}
_FALLBACK = ("#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22")
PerLevel = Mapping[str, Mapping[float | None, Mapping[str, Stat]]]


def ordered(conditions) -> list[str]:  # type: ignore[no-untyped-def]
    """Conditions in the study's order (unpowered, DF, DFF, IF), others after them by name."""
    rank = {c: i for i, c in enumerate(CONDITION_COLOURS)}
    return sorted(conditions, key=lambda c: (rank.get(c, len(rank)), c))


def colour(condition: str) -> str:
    if condition in CONDITION_COLOURS:
        return CONDITION_COLOURS[condition]
    return _FALLBACK[sum(map(ord, condition)) % len(_FALLBACK)]


def _style(ax) -> None:  # type: ignore[no-untyped-def]
    ax.grid(True, which="both", alpha=0.3, linewidth=0.6)
    ax.spines[["top", "right"]].set_visible(False)
    if ax.get_xscale() == "log":  # plain numbers (0.05, 0.1, 0.5, 1) rather than 5 x 10^-2
        ax.xaxis.set_major_locator(matplotlib.ticker.LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())


def _series(per_level: Mapping[float | None, Mapping[str, Stat]], metric: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pts = [(lv, st[metric]) for lv, st in per_level.items() if lv is not None and metric in st and st[metric].mean is not None]
    pts.sort(key=lambda p: p[0])
    x = np.array([p[0] for p in pts], dtype=float)
    y = np.array([p[1].mean for p in pts], dtype=float)
    e = np.array([p[1].sd or 0.0 for p in pts], dtype=float)
    return x, y, e


def _line_with_band(ax, x, y, e, cond: str, marker: str = "o", label: str | None = None) -> None:  # type: ignore[no-untyped-def]
    if x.size == 0:
        return
    c = colour(cond)
    ax.plot(x, y, marker=marker, markersize=3.5, color=c, label=cond if label is None else label, linewidth=1.3)
    if np.any(e > 0):
        ax.fill_between(x, y - e, y + e, color=c, alpha=0.18, linewidth=0)


def bode_figure(data: PerLevel, gain_metric: str, phase_metric: str, title: str,
                bandwidth_hz: Mapping[str, float | None] | None = None) -> Figure:
    """Bode plot: gain (dB) and phase (deg) against frequency (log), mean +- SD band per condition;
    a dashed line at each condition's bandwidth when given."""
    fig = Figure(figsize=(6.4, 5.2), layout="constrained")
    ax_g, ax_p = fig.subplots(2, 1, sharex=True)
    for cond in ordered(data):
        per_level = data[cond]
        _line_with_band(ax_g, *_series(per_level, gain_metric), cond)
        _line_with_band(ax_p, *_series(per_level, phase_metric), cond)
        bw = (bandwidth_hz or {}).get(cond)
        if bw is not None:
            ax_g.axvline(bw, color=colour(cond), linestyle="--", linewidth=0.9)
    for ax in (ax_g, ax_p):
        ax.set_xscale("log")
        _style(ax)
    ax_g.axhline(-3.0, color="k", linewidth=0.6, linestyle=":")
    ax_g.set_ylabel("gain (dB)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_g.set_title(title)
    if data:
        ax_g.legend(frameon=False, fontsize=8)
    return fig


def condition_bars_figure(stats: Mapping[str, Mapping[str, Stat]], metrics: Sequence[tuple[str, str]], title: str) -> Figure:
    """Bars of mean +- SD per condition, one panel per (metric, axis label); n printed on each bar."""
    fig = Figure(figsize=(2.6 * max(1, len(metrics)) + 0.6, 3.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, max(1, len(metrics))))
    conds = ordered(stats)
    for ax, (metric, label) in zip(axes, metrics, strict=False):
        for i, cond in enumerate(conds):
            s = stats[cond].get(metric)
            if s is None or s.mean is None:
                continue
            ax.bar(i, s.mean, yerr=s.sd or 0.0, color=colour(cond), capsize=3, width=0.65)
            ax.annotate(f"n={s.n}", (i, 0), xytext=(0, 2), textcoords="offset points", ha="center", fontsize=7)
        ax.set_xticks(range(len(conds)), conds, rotation=0)
        ax.set_ylabel(label)
        _style(ax)
        ax.grid(False, axis="x")
    fig.suptitle(title)
    return fig


def frequency_figure(data: PerLevel, panels: Sequence[tuple[Sequence[str], str]], title: str) -> Figure:
    """Metrics against frequency (log), one panel per (metrics, axis label), mean +- SD band per condition.
    Several metrics in one panel (e.g. negative and positive force error) share a colour per condition,
    with a different marker each."""
    fig = Figure(figsize=(6.4, 2.6 * max(1, len(panels)) + 0.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(len(panels), 1, sharex=True))
    markers = ("o", "s", "^", "v")
    for ax, (names, label) in zip(axes, panels, strict=True):
        for cond in ordered(data):
            per_level = data[cond]
            for j, name in enumerate(names):
                x, y, e = _series(per_level, name)
                _line_with_band(ax, x, y, e, cond, markers[j % len(markers)], label=None if j == 0 else "_" + cond)
        ax.set_xscale("log")
        ax.set_ylabel(label)
        _style(ax)
        if len(names) > 1:
            ax.axhline(0.0, color="k", linewidth=0.6)
    axes[-1].set_xlabel("frequency (Hz)")
    axes[0].set_title(title)
    if data:
        axes[0].legend(frameon=False, fontsize=8)
    return fig


def step_response_figure(bands: Mapping[str, Mapping[float, StepBand]], title: str = "Step responses") -> Figure:
    """Measured force (N) against time from the step onset (s), mean +- SD over repetitions,
    one panel per condition, one curve per amplitude (darker = larger)."""
    conds = ordered(bands)
    fig = Figure(figsize=(3.6 * max(1, len(conds)) + 0.4, 3.6), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, max(1, len(conds)), sharey=True))
    for ax, cond in zip(axes, conds, strict=False):
        amps = sorted(bands[cond])
        base = matplotlib.colors.to_rgb(colour(cond))
        for k, amp in enumerate(amps):
            b = bands[cond][amp]
            shade = 0.35 + 0.65 * (k + 1) / len(amps)
            c = tuple(1 - shade * (1 - ch) for ch in base)
            ax.plot(b.t_s, b.mean_n, color=c, linewidth=1.1)
            ax.fill_between(b.t_s, b.mean_n - b.sd_n, b.mean_n + b.sd_n, color=c, alpha=0.25, linewidth=0)
            ax.axhline(amp, color=c, linewidth=0.5, linestyle=":")
        ax.set_title(f"{cond} (n = {max((bands[cond][a].n for a in amps), default=0)} per amplitude)", fontsize=9)
        ax.set_xlabel("time from onset (s)")
        _style(ax)
    axes[0].set_ylabel("force (N)")
    fig.suptitle(title)
    return fig
