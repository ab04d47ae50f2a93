"""The figures of the paper (Figures 5-8) from a run's trace.

One figure, one time axis shared by its panels (:data:`PANELS`, top to bottom): positions,
the plant - twin angle difference on its own scale (Fig. 5a/7), torques and the plant - twin
torque difference (Fig. 6/8), the efficiency estimates with their 2-sigma band and the plant's
truth per stroke (Fig. 5b), which sensor the twin substitutes, and the state. Every panel is
shaded where the twin substitutes a sensor and carries the fault and detection markers.

matplotlib is the optional extra ``plot`` (the device does not need it): it is imported only
when a figure is drawn, and :func:`require_matplotlib` says how to get it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sva.profile import State
from sva.sim.runner import Trace

#: How to get what :func:`plot_run` needs.
INSTALL_HINT = "pip install 'sva-twin[plot]'"

#: The panels of :func:`draw_run`, top to bottom: (key, y label, relative height).
PANELS: tuple[tuple[str, str, float], ...] = (
    ("positions", "angle [deg]", 3.0),
    ("angle_diff", "plant - twin [deg]", 1.5),
    ("torques", "torque [Nm]", 2.6),
    ("torque_diff", "plant - twin [Nm]", 1.5),
    ("efficiency", "vol. efficiency [%]", 2.4),
    ("sources", "twin substitutes", 0.9),
    ("state", "state", 1.3),
)

#: Shading where the twin substitutes a sensor (its value is the controller's feedback).
SUBSTITUTED = {"position": ("tab:red", 0.10), "torque": ("tab:cyan", 0.16)}
#: Vertical markers: (colour, line style, legend text).
MARKERS = {
    "injected": ("tab:red", ":", "fault injected"),
    "detected": ("tab:red", "-", "fault detected"),
    "false_alarm": ("magenta", "-", "false alarm"),
    "recovered": ("tab:green", "-.", "sensor recovered"),
    "cleared": ("tab:green", "--", "fault cleared"),
    "plant": ("saddlebrown", ":", "plant fault / change"),
}
ETA_COLOURS = {"open": "tab:green", "close": "tab:purple"}
_LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 8,
           "borderaxespad": 0.0}


class PlotUnavailable(RuntimeError):
    """matplotlib cannot be imported."""


def require_matplotlib() -> None:
    """Raise :class:`PlotUnavailable` (with :data:`INSTALL_HINT`) unless matplotlib imports.

    Meant to be called before a run whose result is to be plotted, so that a missing extra
    is reported at once and not after minutes of simulation.
    """
    try:
        import matplotlib  # noqa: F401
    except ImportError as exc:
        raise PlotUnavailable(
            f"plotting needs matplotlib, which is not installed: {INSTALL_HINT}") from exc


def plot_run(trace: Trace, report: dict[str, Any], path: str | Path) -> Path:
    """The run's figure (:func:`draw_run`) as a PNG into ``path``."""
    import matplotlib.pyplot as plt

    fig = draw_run(trace, report)
    out = Path(path)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def draw_run(trace: Trace, report: dict[str, Any]) -> Any:
    """The run's figure (a matplotlib ``Figure``, Agg backend): one axis per :data:`PANELS`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(PANELS), 1, figsize=(14, 18), sharex=True,
                             gridspec_kw={"height_ratios": [h for _, _, h in PANELS]})
    ax = {key: a for (key, _, _), a in zip(PANELS, axes, strict=True)}
    _positions(ax["positions"], trace)
    _angle_diff(ax["angle_diff"], trace)
    _torques(ax["torques"], trace)
    _torque_diff(ax["torque_diff"], trace)
    _efficiency(ax["efficiency"], trace, report)
    _sources(ax["sources"], trace)
    _state(ax["state"], trace)
    spans = substitutions(trace)
    for (_, ylabel, _), a in zip(PANELS, axes, strict=True):
        a.set_ylabel(ylabel)
        a.grid(alpha=0.3)
        _shade(a, spans)
        _markers(a, report)
    _label_markers(ax["positions"], report)
    for a in axes:
        _legend(a, with_key=a is ax["positions"])
    fig.align_ylabels(axes)
    axes[-1].set_xlabel("time [s]")
    if trace.t:
        axes[-1].set_xlim(trace.t[0], trace.t[-1])
    fig.suptitle(f"{report['scenario']}: plant, digital twin and redundancy", fontsize=13)
    fig.subplots_adjust(left=0.07, right=0.80, top=0.955, bottom=0.035, hspace=0.42)
    return fig


def panel_summary(fig: Any) -> list[tuple[str, str]]:
    """(title, y label) of each axis of ``fig``, top to bottom: what a test can check."""
    return [(a.get_title(), a.get_ylabel()) for a in fig.axes]


def substitutions(trace: Trace) -> dict[str, list[tuple[float, float]]]:
    """Per sensor, the time intervals in which the twin substitutes it (source 1 = twin)."""
    return {"position": _intervals(trace.t, trace.position_source),
            "torque": _intervals(trace.t, trace.torque_source)}


def _intervals(t: Sequence[float], flags: Sequence[int]) -> list[tuple[float, float]]:
    out: list[tuple[float, float]] = []
    start: float | None = None
    for ti, f in zip(t, flags, strict=True):
        if f and start is None:
            start = ti
        elif not f and start is not None:
            out.append((start, ti))
            start = None
    if start is not None:
        out.append((start, t[-1]))
    return out


def _diff(a: Sequence[float], b: Sequence[float]) -> list[float]:
    return [x - y for x, y in zip(a, b, strict=True)]


def _positions(ax: Any, trace: Trace) -> None:
    t = trace.t
    ax.plot(t, trace.position_sensor, label="position sensor", lw=1.2, color="tab:orange")
    ax.plot(t, trace.position_twin, label="digital twin", lw=1.0, color="tab:blue")
    ax.plot(t, trace.position_true, label="plant (true)", lw=1.0, ls="--", color="k")
    ax.set_title("valve position: sensor, twin, plant (Fig. 5a / 7)")


def _angle_diff(ax: Any, trace: Trace) -> None:
    diff = _diff(trace.position_true, trace.position_twin)
    ax.plot(trace.t, diff, lw=1.0, color="tab:red", label="plant - twin")
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_title("position difference plant - twin (Fig. 5a / 7)")


def _torques(ax: Any, trace: Trace) -> None:
    t = trace.t
    ax.plot(t, trace.torque_sensor, label="torque sensor", lw=1.2, color="tab:orange")
    ax.plot(t, trace.torque_twin, label="digital twin", lw=1.0, color="tab:blue")
    ax.plot(t, trace.torque_true, label="plant stem torque (true)", lw=1.0, ls="--",
            color="k")
    ax.set_title("load torque: sensor, twin, plant (Fig. 6 / 8)")


def _torque_diff(ax: Any, trace: Trace) -> None:
    diff = _diff(trace.torque_true, trace.torque_twin)
    ax.plot(trace.t, diff, lw=1.0, color="tab:red", label="plant - twin")
    ax.axhline(0.0, color="k", lw=0.6)
    # Linear within +/- 1 N m (the converged twin), logarithmic beyond (a stroke's first
    # samples, an unconverged friction estimate, a fault): both stay readable.
    ax.set_yscale("symlog", linthresh=1.0, linscale=1.0)
    ax.set_title("torque difference plant - twin (Fig. 8; linear within +/- 1 Nm, log beyond)")


def _efficiency(ax: Any, trace: Trace, report: dict[str, Any]) -> None:
    t = trace.t
    for kind, eta, var in (("open", trace.eta_open, trace.eta_open_var),
                           ("close", trace.eta_close, trace.eta_close_var)):
        colour = ETA_COLOURS[kind]
        est = [100 * v for v in eta]
        two_sigma = [200 * math.sqrt(max(v, 0.0)) for v in var]
        ax.plot(t, est, color=colour, lw=1.2, label=f"twin eta {kind}")
        upper = [e + s for e, s in zip(est, two_sigma, strict=True)]
        ax.fill_between(t, _diff(est, two_sigma), upper, color=colour, alpha=0.2, lw=0,
                        label=f"eta {kind} +/- 2 sigma")
        strokes = [s for s in report["strokes"] if s["kind"] == kind]
        ax.plot([s["t_end"] for s in strokes], [100 * s["eta_true_rated"] for s in strokes],
                ls="none", marker="o", mfc="none", mec=colour, ms=6,
                label=f"plant eta {kind} (per stroke)")
    values = [100 * v for v in trace.eta_open + trace.eta_close] + [
        100 * s["eta_true_rated"] for s in report["strokes"]]
    if values:  # the band may be wide at the start: scale on the estimates and the truth
        lo, hi = min(values), max(values)
        pad = max(0.5, 0.08 * (hi - lo))
        ax.set_ylim(lo - pad, hi + pad)
    ax.set_title("volumetric efficiency: estimate +/- 2 sigma, plant truth per stroke "
                 "(Fig. 5b)")


def _sources(ax: Any, trace: Trace) -> None:
    spans = substitutions(trace)
    for row, sensor in enumerate(("torque", "position")):
        colour, _ = SUBSTITUTED[sensor]
        ax.broken_barh([(a, b - a) for a, b in spans[sensor]], (row + 0.15, 0.7),
                       color=colour, alpha=0.8)
    ax.set_ylim(0, 2)
    ax.set_yticks([0.5, 1.5], ["torque", "position"])
    ax.set_title("feedback source: where the twin substitutes the sensor")


def _state(ax: Any, trace: Trace) -> None:
    ax.step(trace.t, trace.state, where="post", color="tab:gray", lw=1.2, label="state")
    seen = sorted(set(trace.state))
    ax.set_yticks(seen, [State(s).name.replace("_", " ", 1) for s in seen], fontsize=7)
    if seen:
        ax.set_ylim(min(seen) - 0.8, max(seen) + 0.8)
    ax.set_title("actuator state")


def _shade(ax: Any, spans: dict[str, list[tuple[float, float]]]) -> None:
    for sensor, intervals in spans.items():
        colour, alpha = SUBSTITUTED[sensor]
        for a, b in intervals:
            ax.axvspan(a, b, color=colour, alpha=alpha, lw=0, zorder=0)


def marker_times(report: dict[str, Any]) -> list[tuple[str, float, str]]:
    """(marker kind of :data:`MARKERS`, time, short label) of every fault and detection."""
    out: list[tuple[str, float, str]] = []
    for f in report["faults"]:
        name = f"F{f['index']}"
        if f["t_injected"] is not None:
            out.append(("injected", f["t_injected"], f"{name} {f['sensor']} {f['kind']}"))
        if f["t_cleared"] is not None:
            out.append(("cleared", f["t_cleared"], f"{name} cleared"))
    for d in report["detections"]:
        who = d["sensor"] if d["fault"] is None else f"F{d['fault']}"
        if d["kind"] == "recovered":
            out.append(("recovered", d["t"], f"{who} recovered"))
        elif d["false_alarm"]:
            out.append(("false_alarm", d["t"], f"false alarm {d['sensor']}"))
        else:
            out.append(("detected", d["t"], f"{who} detected ({'+'.join(d['detectors'])})"))
    for p in report.get("plant_faults", []):
        if p.get("t_injected") is not None:
            out.append(("plant", p["t_injected"], f"plant {p['kind']}"))
        if p.get("t_cleared") is not None:
            out.append(("plant", p["t_cleared"], f"plant {p['kind']} cleared"))
    for c in report.get("plant_changes", []):
        if c.get("t_start") is not None:
            out.append(("plant", c["t_start"], f"plant {c['param']} {c['kind']}"))
    return out


def _markers(ax: Any, report: dict[str, Any]) -> None:
    for kind, t, _ in marker_times(report):
        colour, ls, _ = MARKERS[kind]
        ax.axvline(t, color=colour, ls=ls, lw=1.1, alpha=0.9, zorder=3)


def _label_markers(ax: Any, report: dict[str, Any]) -> None:
    """The markers' labels on ``ax``: injections and clears left of their line, detections
    and recoveries right of it (they are often a few ms apart); what begins a fault from the
    top, what ends it from the middle (a clear is often close to the detection)."""
    for kind, t, text in marker_times(report):
        colour, _, _ = MARKERS[kind]
        left = kind in ("injected", "cleared", "plant")
        y = 0.48 if kind in ("cleared", "recovered") else 0.97
        ax.text(t, y, f"{text} " if left else f" {text}", transform=ax.get_xaxis_transform(),
                rotation=90, va="top", ha="right" if left else "left", fontsize=7,
                color=colour, zorder=4,
                bbox={"boxstyle": "square,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.7})


def _legend(ax: Any, with_key: bool) -> None:
    """The axis' own legend right of it; the top one also explains shading and markers."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles, labels = ax.get_legend_handles_labels()
    if with_key:
        for sensor, (colour, alpha) in SUBSTITUTED.items():
            handles.append(Patch(color=colour, alpha=min(1.0, 2.5 * alpha)))
            labels.append(f"twin substitutes the {sensor} sensor")
        for colour, ls, text in MARKERS.values():
            handles.append(Line2D([], [], color=colour, ls=ls, lw=1.3))
            labels.append(text)
    if handles:
        ax.legend(handles, labels, **_LEGEND)
