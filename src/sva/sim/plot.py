"""The figures of the paper (Figures 5-8) from a run's trace.

matplotlib is the optional extra ``plot`` (the device does not need it): it is imported only
when a figure is drawn, and :func:`require_matplotlib` says how to get it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from sva.sim.runner import Trace

#: How to get what :func:`plot_run` needs.
INSTALL_HINT = "pip install 'sva-twin[plot]'"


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
    """Positions + difference, efficiencies, torques and the feedback source, into ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = trace.t
    fig, axes = plt.subplots(4, 1, figsize=(11, 12), sharex=True,
                             gridspec_kw={"height_ratios": [3, 2, 2, 1]})
    ax = axes[0]
    ax.plot(t, trace.position_sensor, label="position sensor", lw=1.0, color="tab:orange")
    ax.plot(t, trace.position_twin, label="digital twin", lw=1.0, color="tab:blue")
    ax.plot(t, trace.position_true, label="plant (true)", lw=1.0, ls="--", color="k")
    diff = [p - w for p, w in zip(trace.position_true, trace.position_twin, strict=True)]
    ax.plot(t, diff, label="plant - twin", lw=1.0, color="tab:red")
    ax.set_ylabel("angle [deg]")
    ax.set_title(f"{report['scenario']}: positions (Fig. 5a/7)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)

    ax = axes[1]
    ax.plot(t, [100 * v for v in trace.eta_open], label="twin eta open", color="tab:green")
    ax.plot(t, [100 * v for v in trace.eta_close], label="twin eta close", color="tab:purple")
    for s in report["strokes"]:
        color = "tab:green" if s["kind"] == "open" else "tab:purple"
        ax.hlines(100 * s["eta_true_rated"], s["t_start"], s["t_end"], colors=color, lw=3,
                  alpha=0.4)
    ax.set_ylabel("vol. efficiency [%]")
    ax.set_title("volumetric efficiency: estimate (line), plant truth per stroke (bars) (Fig. 5b)")
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)

    ax = axes[2]
    ax.plot(t, trace.torque_true, label="plant stem torque", lw=1.0, color="k")
    ax.plot(t, trace.torque_twin, label="twin torque", lw=1.0, color="tab:blue")
    ax.set_ylabel("torque [Nm]")
    ax.set_title("load torque (Fig. 6/8)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)

    ax = axes[3]
    ax.step(t, trace.state, where="post", label="state S#", color="tab:gray")
    ax.step(t, [12 * s for s in trace.position_source], where="post",
            label="position source (12 = twin)", color="tab:red")
    ax.set_ylabel("state")
    ax.set_xlabel("time [s]")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    for f in report["faults"]:
        for a in axes:
            a.axvline(f["t_injected"], color="tab:red", ls=":", lw=1)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
