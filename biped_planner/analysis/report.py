"""Figures from recorded bags (no re-solving): joint angles and rates, stick diagram, hip height, ZMP,
torques and contact forces. Used by `biped-planner report`, `sweep` and `reproduce`."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..bags.contents import BagData, load_bag  # noqa: E402
from ..core.config import load_robot  # noqa: E402
from ..core.model import POINT_NAMES, BipedModel  # noqa: E402

JOINT_LABELS = ("hip", "knee", "ankle")
LEG_COLORS = {"left": "tab:blue", "right": "tab:red"}
DPI = 90


def first_step(d: BagData) -> np.ndarray:
    """Mask of the samples of the first step."""
    return d.t <= d.metrics.period + 1e-9


def phase_boundaries(d: BagData) -> list[tuple[float, str]]:
    """(time, label of the phase starting there) within the first step."""
    phases = np.array(list(d.zmp.phase), dtype=np.uint8)
    sel = first_step(d)
    out = [(0.0, d.zmp.phase_names[phases[0]])]
    for i in np.nonzero(np.diff(phases[sel].astype(int)))[0]:
        out.append((float(d.t[i + 1]), d.zmp.phase_names[phases[i + 1]]))
    return out


def _phase_lines(ax, d: BagData) -> None:
    for t, label in phase_boundaries(d):
        if t > 0:
            ax.axvline(t, color="0.4", lw=0.8, ls="--")
        ax.text(t + 0.005, 0.98, label, transform=ax.get_xaxis_transform(), va="top", fontsize=8, color="0.3")


def link_points(d: BagData, model: BipedModel) -> np.ndarray:
    """(n, 10, 2) joint and foot points from the base pose and joint angles (left leg as 'support')."""
    theta4 = np.pi / 2 - d.torso_pitch
    q = np.zeros((7, d.t.size))
    q[3] = theta4
    for leg, (i_f, i_t, i_foot) in (("left", (2, 1, 0)), ("right", (4, 5, 6))):
        off = 0 if leg == "left" else 3
        hip, knee, ankle = d.positions[:, off], d.positions[:, off + 1], d.positions[:, off + 2]
        q[i_f] = theta4 - hip
        q[i_t] = q[i_f] - knee
        q[i_foot] = q[i_t] - np.pi / 2 - ankle
    pts = np.asarray(model.points.map(d.t.size)(q)).reshape(2, d.t.size, 10).transpose(1, 2, 0)
    return pts - pts[:, [POINT_NAMES.index("hip")], :] + d.hip[:, None, :]


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def fig_joints(d: BagData, values: np.ndarray, ylabel: str, title: str, path: Path) -> Path:
    sel = first_step(d)
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.2), sharex=True)
    for ax, leg, off in ((axes[0], "left", 0), (axes[1], "right", 3)):
        for j, name in enumerate(JOINT_LABELS):
            ax.plot(d.t[sel], values[sel, off + j], label=f"{leg} {name}")
        _phase_lines(ax, d)
        ax.set_ylabel(ylabel)
        ax.legend(fontsize=8, loc="lower left", ncol=3)
        ax.grid(alpha=0.3)
    axes[0].set_title(f"{title}: {d.label}")
    axes[1].set_xlabel("time from toe-off (s)")
    return _save(fig, path)


def fig_stick(d: BagData, model: BipedModel, path: Path) -> Path:
    sel = np.nonzero(first_step(d))[0]
    pts = link_points(d, model)[sel]
    names = list(POINT_NAMES)
    chain_a = ["support_toe", "support_heel", "support_ankle", "support_knee", "hip", "torso_top"]
    chain_b = ["hip", "swing_knee", "swing_ankle", "swing_heel", "swing_toe", "swing_ankle"]
    fig, ax = plt.subplots(figsize=(11, 5))
    for k in range(0, len(sel), max(1, len(sel) // 16)):
        for chain, color in ((chain_a, LEG_COLORS["left"]), (chain_b, LEG_COLORS["right"])):
            xy = pts[k, [names.index(n) for n in chain]]
            ax.plot(xy[:, 0], xy[:, 1], color=color, lw=1.0, alpha=0.7)
    # The SSP swing foot (right in step 1) and the clearance curve f(t) under it (eq. 26).
    ssp_end = phase_boundaries(d)[1][0]
    in_ssp = d.t[sel] <= ssp_end
    toe, heel = pts[:, names.index("swing_toe")], pts[:, names.index("swing_heel")]
    h, tt = d.metrics.clearance, d.t[sel][in_ssp]
    curve = h * (4 * tt * (ssp_end - tt) / ssp_end**2) ** 2
    ax.plot(toe[in_ssp, 0], toe[in_ssp, 1], color="tab:green", lw=2, label="swing toe")
    ax.plot(heel[in_ssp, 0], heel[in_ssp, 1], color="tab:orange", lw=2, label="swing heel")
    ax.plot(toe[in_ssp, 0], curve, color="tab:green", ls=":", lw=1.5, label="clearance f(t) at the toe")
    ax.plot(heel[in_ssp, 0], curve, color="tab:orange", ls=":", lw=1.5, label="clearance f(t) at the heel")
    ax.axhline(0.0, color="k", lw=1.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("height (m)")
    ax.set_title(f"Stick diagram: {d.label}; blue left leg + torso, red right leg")
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    return _save(fig, path)


def fig_hip(d: BagData, path: Path) -> Path:
    sel = first_step(d)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(d.t[sel], d.hip[sel, 1], color="k")
    _phase_lines(ax, d)
    ax.set_xlabel("time from toe-off (s)")
    ax.set_ylabel("hip height (m)")
    ax.set_title(f"Hip height: {d.label}")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def fig_zmp(d: BagData, path: Path, ax=None) -> Path | None:
    sel = first_step(d)
    z = d.zmp
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7, 4))
    t = d.t[sel]
    ax.plot(t, np.array(z.zmp_x)[sel], color="tab:red", label="ZMP")
    ax.plot(t, np.array(z.zmp_desired_x)[sel], color="tab:blue", ls="--", label="desired ZMP")
    ax.plot(t, np.array(z.support_min_x)[sel], color="k", ls=":", label="support polygon")
    ax.plot(t, np.array(z.support_max_x)[sel], color="k", ls=":")
    ax.plot([0.0], [z.zmp_x[0]], "o", mfc="none", mec="tab:red", ms=9,
            label=f"DSP->SSP switch (margin {z.transition_margin * 100:.1f} cm)")
    _phase_lines(ax, d)
    ax.set_xlabel("time from toe-off (s)")
    ax.set_ylabel("x (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    ax.set_title(f"ZMP: {d.label}", fontsize=10)
    if own:
        return _save(fig, path)
    return None


def fig_forces(d: BagData, path: Path) -> Path:
    sel = first_step(d)
    z = d.zmp
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    names = ["left hip", "left knee", "left ankle", "right hip", "right knee", "right ankle"]
    for j, name in enumerate(names):
        axes[0].plot(d.t[sel], d.efforts[sel, j], label=name)
    axes[0].set_ylabel("joint torque (N m)")
    axes[0].legend(fontsize=7, ncol=3)
    axes[0].set_title(f"Torques and ground reactions: {d.label}")
    mu = z.friction_coefficient
    for leg, fx, fz in (("left", z.left_foot_force_x, z.left_foot_force_z),
                        ("right", z.right_foot_force_x, z.right_foot_force_z)):
        fx, fz = np.array(fx)[sel], np.array(fz)[sel]
        c = LEG_COLORS[leg]
        axes[1].plot(d.t[sel], fz, color=c, label=f"{leg} foot normal")
        axes[1].plot(d.t[sel], fx, color=c, ls="--", label=f"{leg} foot tangential")
        axes[1].fill_between(d.t[sel], -mu * fz, mu * fz, color=c, alpha=0.1)
    axes[1].plot([], [], color="0.6", lw=6, alpha=0.3, label=f"friction cone |F_x| <= {mu:g} F_z")
    axes[1].set_ylabel("force (N)")
    axes[1].set_xlabel("time from toe-off (s)")
    axes[1].legend(fontsize=7, ncol=2)
    for ax in axes:
        _phase_lines(ax, d)
        ax.grid(alpha=0.3)
    return _save(fig, path)


def report_bag(d: BagData, out: Path, model: BipedModel) -> list[Path]:
    """All figures of one plan into out/."""
    out.mkdir(parents=True, exist_ok=True)
    return [
        fig_joints(d, d.positions, "angle (rad)", "Joint angles", out / "joint_angles.png"),
        fig_joints(d, d.velocities, "rate (rad/s)", "Joint velocities", out / "joint_velocities.png"),
        fig_stick(d, model, out / "stick_diagram.png"),
        fig_hip(d, out / "hip_height.png"),
        fig_zmp(d, out / "zmp.png"),
        fig_forces(d, out / "torques_forces.png"),
    ]


def report(bags: list[Path], out: Path) -> dict[str, list[Path]]:
    """Figures for every bag, in out/<bag name>/. Raises BagError on a bad bag (before drawing anything)."""
    data = [load_bag(Path(b)) for b in bags]
    model = BipedModel(load_robot())
    return {d.path.name: report_bag(d, Path(out) / d.path.name, model) for d in data}
