"""A plan drawn as a visualization_msgs/MarkerArray (RViz, Foxglove): the sampled values, nothing computed.

Namespaces: `footprints` (each stance foot, heel to toe; both feet in a walk's standing phases),
`support_polygon` (per phase of every step, at the phase's middle sample, coloured by phase), `zmp` and
`zmp_desired` (paths on the ground), `base_path` (the pelvis, base_link), `com_path` (the centre of mass),
`swing_toe` and `clearance_curve` (per single support: the swing toe's path and eq. 26's floor under it).
x forward, z up, in the node's frame_id (y = 0 is the sagittal plane).
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from ..core.multistep import SteppedSamples

PHASE_COLOURS = ((0.2, 0.5, 1.0), (1.0, 0.6, 0.1), (0.6, 0.2, 0.9), (0.3, 0.8, 0.3))
GROUND_Z = 0.001  # m, lines just above the ground plane
STAND_LABEL = "STAND"  # a walk's standing phase (core.gaits): both feet flat side by side
LEGS = ("left", "right")


def _colour(rgb: tuple[float, float, float], a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=a)


def _marker(frame_id: str, ns: str, mid: int, kind: int, rgb: tuple[float, float, float], width: float) -> Marker:
    m = Marker()
    m.header.frame_id = frame_id
    m.ns, m.id, m.type, m.action = ns, mid, kind, Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = width
    m.color = _colour(rgb)
    return m


def _segments(samples: SteppedSamples) -> list[tuple[int, int, int]]:
    """(first, last, phase index) of every run of samples with the same step and phase."""
    key = samples.step_index * 16 + samples.phase_index.astype(int)
    cuts = np.flatnonzero(np.diff(key)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [len(key)]]) - 1
    return [(int(a), int(b), int(samples.phase_index[a])) for a, b in zip(starts, ends)]


def _line(frame_id: str, ns: str, mid: int, rgb, xs: np.ndarray, zs: np.ndarray, width: float = 0.005) -> Marker:
    m = _marker(frame_id, ns, mid, Marker.LINE_STRIP, rgb, width)
    m.points = [Point(x=float(x), y=0.0, z=float(z)) for x, z in zip(xs, zs)]
    return m


def plan_markers(samples: SteppedSamples, frame_id: str) -> MarkerArray:
    """Every marker of one plan, DELETEALL first so that a new plan replaces the old drawing."""
    out = MarkerArray()
    clear = Marker()
    clear.header.frame_id, clear.action = frame_id, Marker.DELETEALL
    out.markers.append(clear)
    names = list(samples.phase_names)
    segments = _segments(samples)
    for k, (a, b, phase) in enumerate(segments):
        mid = (a + b) // 2
        lo, hi = float(samples.support_min_x[mid]), float(samples.support_max_x[mid])
        poly = _marker(frame_id, "support_polygon", k, Marker.CUBE, PHASE_COLOURS[phase % len(PHASE_COLOURS)], 0.0)
        poly.pose.position.x, poly.pose.position.z = 0.5 * (lo + hi), -0.002 - 0.002 * phase
        poly.scale.x, poly.scale.y, poly.scale.z = max(hi - lo, 1e-3), 0.10, 0.002
        poly.color.a = 0.5
        out.markers.append(poly)
        label = _marker(frame_id, "phase_labels", k, Marker.TEXT_VIEW_FACING, (1.0, 1.0, 1.0), 0.03)
        label.pose.position.x, label.pose.position.y, label.pose.position.z = 0.5 * (lo + hi), 0.08, 0.02
        label.text = f"{names[phase]} (step {int(samples.step_index[mid])})"
        out.markers.append(label)
    ssp = names.index("SSP") if "SSP" in names else 0
    stand = names.index(STAND_LABEL) if STAND_LABEL in names else -1
    feet = [(a, b) for a, b, phase in segments if phase == ssp]
    ssp_spans = [float(samples.support_max_x[(a + b) // 2] - samples.support_min_x[(a + b) // 2]) for a, b in feet]
    drawn: set[tuple[str, float, float]] = set()  # a foot standing on after its single support is drawn once
    for a, b, phase in segments:
        if phase not in (ssp, stand):
            continue
        mid = (a + b) // 2
        lo, hi = float(samples.support_min_x[mid]), float(samples.support_max_x[mid])
        leg = samples.support_leg[mid]
        spans = [(leg, lo, hi)]  # single support: the support foot
        if phase == stand:
            # Standing, both feet flat: side by side (a walk's start: the polygon is one foot long), or the last
            # step's foot ahead (its end: the polygon runs from the support heel to that foot's toe).
            other = LEGS[1 - LEGS.index(leg)]
            length = float(np.median(ssp_spans)) if ssp_spans else hi - lo
            ahead = hi - lo > length + 1e-4
            spans = [(leg, lo, lo + length if ahead else hi), (other, hi - length if ahead else lo, hi)]
        for side, x0, x1 in spans:
            key = (side, round(x0, 4), round(x1, 4))
            if key in drawn:
                continue
            drawn.add(key)
            foot = _marker(frame_id, "footprints", len(drawn) - 1, Marker.CUBE, (0.9, 0.9, 0.9), 0.0)
            foot.pose.position.x, foot.pose.position.z = 0.5 * (x0 + x1), 0.0
            foot.pose.position.y = 0.06 if side == "left" else -0.06
            foot.scale.x, foot.scale.y, foot.scale.z = max(x1 - x0, 1e-3), 0.05, 0.004
            out.markers.append(foot)
    ground = np.full(len(samples.t), GROUND_Z)
    out.markers.append(_line(frame_id, "zmp", 0, (1.0, 0.1, 0.1), samples.zmp_x, ground))
    out.markers.append(_line(frame_id, "zmp_desired", 0, (0.1, 0.9, 0.1), samples.zmp_desired_x, ground + 0.001))
    out.markers.append(_line(frame_id, "base_path", 0, (1.0, 1.0, 0.2), samples.hip_position[0],
                             samples.hip_position[1]))
    out.markers.append(_line(frame_id, "com_path", 0, (0.2, 1.0, 1.0), samples.com_position[0],
                             samples.com_position[1]))
    for k, (a, b) in enumerate(feet):
        toe = samples.swing_toe_position[:, a:b + 1]
        out.markers.append(_line(frame_id, "swing_toe", k, (1.0, 0.4, 0.8), toe[0], toe[1], 0.003))
        out.markers.append(_line(frame_id, "clearance_curve", k, (0.6, 0.6, 0.6), toe[0],
                                 samples.clearance_floor[a:b + 1], 0.003))
    return out
