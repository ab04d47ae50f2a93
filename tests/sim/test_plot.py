"""The run's figure (issue 11, item 8): the paper's panels, shading where the twin substitutes a
sensor, labelled fault and detection markers. Skipped without matplotlib (the extra "plot")."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path
from typing import Any

import pytest

from sva.sim.plot import PANELS, marker_times, substitutions
from sva.sim.runner import RunResult, Trace, run_scenario
from sva.sim.scenario import load_scenario

matplotlib = pytest.importorskip("matplotlib")


@pytest.fixture(scope="module")
def paper2_short() -> RunResult:
    """paper-2 to 230 s: the position sensor fails at 200 s, one stroke on the twin."""
    return run_scenario(dataclasses.replace(load_scenario("paper-2"), duration=230.0))


@pytest.fixture(scope="module")
def figure(paper2_short: RunResult) -> Any:
    from sva.sim.plot import draw_run

    fig = draw_run(paper2_short.trace, paper2_short.report)
    yield fig
    import matplotlib.pyplot as plt

    plt.close(fig)


def _axis(fig: Any, key: str) -> Any:
    return fig.axes[[k for k, _, _ in PANELS].index(key)]


def test_one_axis_per_panel_in_order(figure: Any) -> None:
    from sva.sim.plot import panel_summary

    summary = panel_summary(figure)
    assert [ylabel for _, ylabel in summary] == [ylabel for _, ylabel, _ in PANELS]
    assert len(figure.axes) == 7
    titles = " | ".join(title for title, _ in summary)
    for needle in ("Fig. 5a", "position difference", "load torque", "torque difference",
                   "2 sigma", "feedback source", "state"):
        assert needle in titles


def test_differences_have_their_own_scale(figure: Any, paper2_short: RunResult) -> None:
    tr = paper2_short.trace
    ax = _axis(figure, "angle_diff")
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == "plant - twin"]
    assert list(line.get_ydata()) == pytest.approx(
        [p - w for p, w in zip(tr.position_true, tr.position_twin, strict=True)])
    lo, hi = ax.get_ylim()
    assert hi - lo < 20  # auto-scaled on the difference, not on the 0-90 deg travel
    ax = _axis(figure, "torque_diff")
    assert ax.get_lines()[0].get_label() == "plant - twin"
    assert ax.get_yscale() == "symlog"
    labels = [ln.get_label() for ln in _axis(figure, "torques").get_lines()]
    assert labels[:3] == ["torque sensor", "digital twin", "plant stem torque (true)"]


def test_efficiency_band_and_truth_per_stroke(figure: Any, paper2_short: RunResult) -> None:
    ax = _axis(figure, "efficiency")
    labels = [c.get_label() for c in ax.collections]
    assert labels == ["eta open +/- 2 sigma", "eta close +/- 2 sigma"]
    strokes = paper2_short.report["strokes"]
    for kind in ("open", "close"):
        (truth,) = [ln for ln in ax.get_lines()
                    if ln.get_label() == f"plant eta {kind} (per stroke)"]
        mine = [s for s in strokes if s["kind"] == kind]
        assert list(truth.get_xdata()) == [s["t_end"] for s in mine]
        assert list(truth.get_ydata()) == pytest.approx(
            [100 * s["eta_true_rated"] for s in mine])
    tr = paper2_short.trace
    assert len(tr.eta_open_var) == len(tr.t) and all(v >= 0 for v in tr.eta_close_var)


def test_substitution_shaded_and_markers_on_every_axis(figure: Any,
                                                       paper2_short: RunResult) -> None:
    spans = substitutions(paper2_short.trace)
    assert spans["torque"] == []
    ((start, end),) = spans["position"]
    assert 200.0 <= start <= 200.2 and end == paper2_short.trace.t[-1]
    fault = paper2_short.report["faults"][0]
    for ax in figure.axes:
        assert ax.patches, ax.get_ylabel()  # the shading (and the source bars)
        verticals = {round(float(ln.get_xdata()[0]), 3) for ln in ax.get_lines()
                     if len(set(ln.get_xdata())) == 1 and len(ln.get_xdata()) == 2}
        assert round(fault["t_injected"], 3) in verticals, ax.get_ylabel()
        assert round(fault["t_detected"], 3) in verticals, ax.get_ylabel()
    top = figure.axes[0]
    texts = [t.get_text().strip() for t in top.texts]
    assert "F0 position ZERO_VOLT" in texts
    assert "F0 detected (rest+twin+noise)" in texts
    legend = [t.get_text() for t in top.get_legend().get_texts()]
    for entry in ("position sensor", "digital twin", "plant (true)", "fault injected",
                  "fault detected", "twin substitutes the position sensor"):
        assert entry in legend
    assert all(ax.get_legend() is not None for ax in figure.axes[:5])


def test_plot_run_writes_the_png(paper2_short: RunResult, tmp_path: Path) -> None:
    from sva.sim.plot import plot_run

    out = plot_run(paper2_short.trace, paper2_short.report, tmp_path / "p2.png")
    head = out.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    assert struct.unpack(">II", head[16:24]) == (1400, 1800)


def test_marker_times_cover_every_kind() -> None:
    report: dict[str, Any] = {
        "faults": [{"index": 0, "sensor": "torque", "kind": "STUCK", "t_injected": 10.0,
                    "t_cleared": 30.0}],
        "detections": [
            {"t": 11.0, "sensor": "torque", "kind": "fault", "detectors": ["twin"],
             "fault": 0, "false_alarm": False},
            {"t": 35.0, "sensor": "torque", "kind": "recovered", "detectors": [],
             "fault": 0, "false_alarm": False},
            {"t": 50.0, "sensor": "position", "kind": "fault", "detectors": ["noise"],
             "fault": None, "false_alarm": True}],
        "plant_faults": [{"kind": "JAM", "t_injected": 60.0, "t_cleared": None}],
        "plant_changes": [{"param": "pump.eta", "kind": "step", "t_start": 70.0}],
    }
    assert marker_times(report) == [
        ("injected", 10.0, "F0 torque STUCK"), ("cleared", 30.0, "F0 cleared"),
        ("detected", 11.0, "F0 detected (twin)"), ("recovered", 35.0, "F0 recovered"),
        ("false_alarm", 50.0, "false alarm position"), ("plant", 60.0, "plant JAM"),
        ("plant", 70.0, "plant pump.eta step")]


def test_intervals_of_an_empty_and_a_flickering_trace() -> None:
    tr = Trace()
    assert substitutions(tr) == {"position": [], "torque": []}
    tr.t = [0.0, 0.1, 0.2, 0.3, 0.4]
    tr.position_source = [0, 1, 0, 1, 1]
    tr.torque_source = [1, 1, 0, 0, 0]
    spans = substitutions(tr)
    assert spans["position"] == [(0.1, 0.2), (0.3, 0.4)]
    assert spans["torque"] == [(0.0, 0.2)]
