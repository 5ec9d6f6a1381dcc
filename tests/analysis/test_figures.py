"""Each figure draws from computed results (as the report and the dashboard call them)."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from analysis import figures
from analysis.report import figure_svg
from analysis.study import Stat, StepBand


def _per_frequency(gain0: float) -> dict[float, dict[str, Stat]]:
    f = [0.1, 0.2, 0.5, 1.0]
    return {fi: {"gain_db": Stat(gain0 - fi, 0.2, 4), "phase_deg": Stat(-30 * fi, 2.0, 4),
                 "force_error_neg_pct": Stat(-2 * fi, 0.5, 4), "force_error_pos_pct": Stat(3 * fi, 0.5, 4),
                 "lag_s": Stat(0.05, 0.01, 4)} for fi in f}  # fmt: skip


def test_each_figure_renders_with_one_series_per_condition() -> None:
    data = {"DF": _per_frequency(0.0), "IF": _per_frequency(1.0)}
    bode = figures.bode_figure(data, "gain_db", "phase_deg", "Force", {"DF": 0.7, "IF": None})
    assert isinstance(bode, Figure) and len(bode.axes) == 2
    assert len(bode.axes[0].get_lines()) >= 2 and bode.axes[0].get_xscale() == "log"
    freq = figures.frequency_figure(data, [(("force_error_neg_pct", "force_error_pos_pct"), "error (%)"), (("lag_s",), "lag (s)")], "t")
    assert len(freq.axes) == 2
    bars = figures.condition_bars_figure({"DF": {"angle_rmse_deg": Stat(3.0, 0.5, 4)}, "IF": {"angle_rmse_deg": Stat(2.0, None, 1)}},
                                         [("angle_rmse_deg", "RMSE (deg)")], "t")  # fmt: skip
    assert len(bars.axes[0].patches) == 2
    t = np.linspace(0, 1, 50)
    steps = figures.step_response_figure({"IF": {30.0: StepBand(t, 30 * (1 - np.exp(-t / 0.1)), np.ones(50), 4)}})
    assert len(steps.axes) == 1
    for fig in (bode, freq, bars, steps):
        assert figure_svg(fig).startswith("<svg")


def test_conditions_keep_their_colour() -> None:
    assert figures.colour("DF") != figures.colour("IF")
    assert figures.colour("something") == figures.colour("something")


def test_session_figures_for_the_dashboard(suit_archive) -> None:  # type: ignore[no-untyped-def]
    from analysis.report import session_figures
    from analysis.session_report import analyse_file

    figs = session_figures(analyse_file(suit_archive))
    captions = " ".join(c for c, _ in figs)
    assert "Angle" in " ".join(f.axes[0].get_title() for _, f in figs)
    assert "RMSE and SPARC" in captions and all(isinstance(f, Figure) for _, f in figs)
    assert figures.ordered(["IF", "DF", "unpowered", "X"]) == ["unpowered", "DF", "IF", "X"]
