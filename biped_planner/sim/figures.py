"""Figures of a simulated run: CoP vs planned ZMP, hip height, torso pitch, stick diagram."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .runner import SimRun  # noqa: E402

LEG_COLORS = {"left": "tab:blue", "right": "tab:red"}
DPI = 90
STICK_EVERY_S = 0.05


def _step_lines(ax, run: SimRun) -> None:
    ref = run.reference
    for k in range(ref.num_steps):
        ax.axvline(ref.heel_strike_s(k), color="0.75", lw=0.6, ls=":")


def _stick(ax, points: np.ndarray, color: str | None, lw: float) -> None:
    """Torso and both legs of one pose (rows as runner.STICK_POINTS); color None: per leg."""
    ax.plot(points[[0, 1], 0], points[[0, 1], 1], color=color or "0.4", lw=lw)
    for leg, rows in (("left", [1, 2, 3, 4, 5, 3]), ("right", [10, 6, 7, 8, 9, 7])):
        ax.plot(points[rows, 0], points[rows, 1], color=color or LEG_COLORS[leg], lw=lw, alpha=0.8)


def plot_run(run: SimRun, path: Path, title: str) -> Path:
    """One PNG with four panels; returns its path."""
    ref = run.reference
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5))
    ax = axes[0, 0]
    rear = ref.support_min_x  # plotted relative to the planned support polygon's rear end
    ax.fill_between(ref.t, 0.0, ref.support_max_x - rear, color="0.88", step="mid", label="planned support")
    ax.plot(ref.t, ref.zmp_x - rear, color="k", lw=1.2, label="planned ZMP")
    ax.plot(run.t, run.cop_x - np.interp(run.t, ref.t, rear), color="tab:orange", lw=0.8, label="simulated CoP")
    ax.set(xlabel="t (s)", ylabel="x - planned support rear end (m)", title="centre of pressure vs planned ZMP")
    ax.legend(fontsize=8, loc="upper left")
    ax = axes[0, 1]
    ax.plot(ref.t, ref.hip[1], color="k", lw=1.2, label="plan")
    ax.plot(run.t, run.qpos[:, 1], color="tab:green", lw=1.0, label="simulation")
    ax.set(xlabel="t (s)", ylabel="hip height (m)", title="hip height")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    ax.plot(ref.t, ref.torso_pitch, color="k", lw=1.2, label="plan")
    ax.plot(run.t, run.qpos[:, 2], color="tab:purple", lw=1.0, label="simulation")
    ax.set(xlabel="t (s)", ylabel="torso pitch (rad, + forward)", title="torso pitch")
    ax.legend(fontsize=8)
    for a in (axes[0, 0], axes[0, 1], axes[1, 0]):
        _step_lines(a, run)
        if run.fell:
            a.axvline(run.t_stop_s, color="tab:red", lw=1.0)
        a.set_xlim(0.0, min(ref.t[-1], run.t_stop_s + ref.period_s))
    ax = axes[1, 1]
    every = max(1, int(round(STICK_EVERY_S / max(np.diff(run.snapshot_t).min(initial=1.0), 1e-9))))
    frames = list(range(0, len(run.snapshot_t), every)) + [len(run.snapshot_t) - 1]
    for i in frames:
        _stick(ax, run.snapshots[i], None, 0.7)
    if run.fell:
        _stick(ax, run.snapshots[-1], "k", 1.6)
        ax.plot([], [], color="k", lw=1.6, label=f"last pose: {run.stop_reason}")
        ax.legend(fontsize=8)
    ax.axhline(0.0, color="k", lw=0.8)
    ax.set_aspect("equal")
    ax.set(xlabel="x (m)", ylabel="z (m)", title=f"simulated stick diagram every {STICK_EVERY_S:g} s "
                                                 "(blue left, red right)")
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
