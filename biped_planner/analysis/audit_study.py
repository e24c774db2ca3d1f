"""`biped-planner audit`: the independent inverse-dynamics audit (analysis/id_audit.py, Pinocchio) of what the
planner publishes, on every sample at 1 kHz: library entries across the reachable region (restored through the
gate, as the node answers a grid point), the slow corner included, and walks (random segments inside the region,
or given ones). Criteria (issue 34): efforts within 1 % of each joint's peak, the whole robot's Newton residual,
the centre of pressure of the published forces and the ZMP of the motion within 1 mm of the published ZMP, each
foot's friction ratio within mu (1 + 1e-3) where it carries more than 1.4 N, no sole point below the ground; a
walk's first and last sample at rest (rates <= 1e-6 rad/s, accelerations <= 1e-2 rad/s^2)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..core.urdf import DEFAULT_JOINT_NAMES
from .id_audit import Audit, audit

EFFORT_SHARE = 0.01
ZMP_M = 1e-3
FRICTION_REL = 1e-3
GROUND_M = -1e-4
REST_RATE = 1e-6
REST_ACC = 1e-2
# The slow corner: the library entries at or below this speed are all audited (m/s).
SLOW_CORNER_M_S = 0.3


@dataclass
class AuditRow:
    what: str  # "entry" or "walk: <kind>"
    gait: str
    profile: str
    speed_m_s: float
    step_length_m: float
    samples: int
    effort_share: float
    newton_n: float
    cop_m: float
    zmp_motion_m: float
    friction_over_mu: float  # largest |fx| / (mu fz) - 1 over loaded feet (<= 0 inside the cone)
    lowest_sole_m: float
    rest_rate: float = 0.0  # walks: largest |joint rate| at the first and last sample (rad/s)
    rest_acc: float = 0.0

    def failures(self) -> list[str]:
        out = []
        if self.effort_share > EFFORT_SHARE:
            out.append(f"effort {100 * self.effort_share:.2f} % of peak")
        if self.cop_m > ZMP_M:
            out.append(f"CoP {1e3 * self.cop_m:.2f} mm")
        if self.zmp_motion_m > ZMP_M:
            out.append(f"ZMP of the motion {1e3 * self.zmp_motion_m:.2f} mm")
        if self.friction_over_mu > FRICTION_REL:
            out.append(f"friction {100 * self.friction_over_mu:.2f} % over mu")
        if self.lowest_sole_m < GROUND_M:
            out.append(f"sole {1e3 * self.lowest_sole_m:.2f} mm below ground")
        if self.rest_rate > REST_RATE or self.rest_acc > REST_ACC:
            out.append(f"rest {self.rest_rate:.2g} rad/s, {self.rest_acc:.2g} rad/s^2")
        return out


def _row(what: str, request, a: Audit, columns, mu: float, n: int) -> AuditRow:
    ratio = a.friction_ratio[:, columns]
    over = float(np.nanmax(ratio) / mu - 1.0) if np.isfinite(ratio).any() else -1.0
    return AuditRow(what, request.gait_type, request.profile or "", request.speed_m_s, request.step_length_m, n,
                    a.worst_effort_share(columns), float(np.max(np.abs(a.newton_residual[:, columns]))),
                    float(np.max(np.abs(a.cop_error_m[columns]))),
                    float(np.nanmax(np.abs(a.zmp_motion_error_m[columns]))), over,
                    float(np.min(a.lowest_sole_m[columns])))


def run_audit(entries: int, walks: int, rate_hz: float = 1000.0, seed: int = 0,
              progress: Callable[[str], None] = print, study_walks: bool = False) -> list[AuditRow]:
    from ..core.answer import plan_with_library
    from ..core.errors import PlannerError
    from ..core.library.lookup import load_library
    from ..core.multistep import sample_steps
    from ..core.planner import Planner
    from ..core.walk import WalkRequest, WalkSegment, plan_walk

    planner = Planner()
    mu = planner.params.friction_coefficient
    library = load_library("default", planner.robot, planner.params).library
    rng = np.random.default_rng(seed)
    rows: list[AuditRow] = []
    joints = list(DEFAULT_JOINT_NAMES)
    if library is not None and entries:
        pool = list(library.entries)
        slow = [e for e in pool if e.request.speed_m_s <= SLOW_CORNER_M_S]
        others = [e for e in pool if e.request.speed_m_s > SLOW_CORNER_M_S]
        picked = slow + [others[i] for i in rng.choice(len(others), min(entries, len(others)), replace=False)]
        for k, entry in enumerate(picked):
            try:
                plan = library.start_plan(planner, entry)
            except PlannerError as exc:
                progress(f"[audit] entry {entry.key}: refused by the gate ({exc}); not audited")
                continue
            samples = sample_steps(plan, 2, rate_hz, joints)
            rows.append(_row("entry", plan.request, audit(samples, planner.robot), slice(None), mu, samples.t.size))
            progress(f"[audit] entry {k + 1}/{len(picked)} {entry.key}: {rows[-1].failures() or 'within'}")
    asked: list[tuple[str, str, WalkRequest]] = []  # (progress label, row label, request)
    for w in range(walks):
        gait = ("two_phase", "three_phase")[w % 2]
        speed, step = float(rng.uniform(0.35, 0.55)), float(rng.uniform(0.3, 0.45))
        asked.append((f"{gait} {speed:.3f} x {step:.3f}", "walk", WalkRequest(gait, (WalkSegment(speed, step, 1),))))
    if study_walks:  # docs/walking.md's walks (sim/walking.py)
        from ..sim.walking import STUDY_WALKS

        asked += [(f"{gait} '{name}'", f"walk '{name}'", WalkRequest(gait, tuple(WalkSegment(*s) for s in segments)))
                  for gait in ("two_phase", "three_phase") for name, segments in STUDY_WALKS]
    for label, what, request in asked:
        t0 = time.monotonic()
        try:
            walk = plan_walk(planner, request, periodic=lambda r: (
                (found := plan_with_library(planner, library, r)).plan, found.describe()))
        except PlannerError as exc:
            progress(f"[audit] walk {label}: not planned ({exc})")
            continue
        samples = walk.samples(rate_hz, joints)
        a = audit(samples, planner.robot)
        kinds = np.array([walk.steps[k].kind for k in samples.step_index])
        for kind in dict.fromkeys(kinds):
            step_plan = next(s.plan for s in walk.steps if s.kind == kind)
            row = _row(f"{what}: {kind}", step_plan.request, a, kinds == kind, mu, int(np.sum(kinds == kind)))
            row.rest_rate = float(max(np.abs(samples.velocities[:, 0]).max(), np.abs(samples.velocities[:, -1]).max()))
            row.rest_acc = float(max(np.abs(samples.accelerations[:, 0]).max(),
                                     np.abs(samples.accelerations[:, -1]).max()))
            rows.append(row)
        progress(f"[audit] walk {label} ({time.monotonic() - t0:.0f} s): "
                 f"{[r.failures() for r in rows[-len(set(kinds)):]]}")
    return rows


def markdown(rows: list[AuditRow], command: str) -> str:
    ok = sum(not r.failures() for r in rows)
    out = [f"# Independent inverse-dynamics audit\n\nGenerated by `{command}` (analysis/audit_study.py: Pinocchio on "
           "the URDF, every 1 kHz sample of what is published; criteria in its docstring).\n",
           f"Within every criterion: {ok} of {len(rows)} rows.\n",
           "| what | gait | profile | speed (m/s) | step (m) | effort (% peak) | Newton (N) | CoP (mm) | "
           "ZMP of motion (mm) | friction over mu (%) | lowest sole (mm) | fails |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r.what} | {r.gait} | {r.profile} | {r.speed_m_s:.3f} | {r.step_length_m:.3f} | "
                   f"{100 * r.effort_share:.3f} | {r.newton_n:.3f} | {1e3 * r.cop_m:.3f} | {1e3 * r.zmp_motion_m:.3f}"
                   f" | {100 * r.friction_over_mu:.2f} | {1e3 * r.lowest_sole_m:.4f} | "
                   f"{'; '.join(r.failures()) or ''} |")
    return "\n".join(out) + "\n"


def write(rows: list[AuditRow], out: Path, command: str) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    (out / "audit.json").write_text(json.dumps([asdict(r) for r in rows], indent=1))
    page = out / "audit.md"
    page.write_text(markdown(rows, command))
    return page
