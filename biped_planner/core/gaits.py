"""Gaits as data: each gait is a list of phases; one transcription loops over them.

Phase order follows the optimisation of the paper: the step starts at toe-off (SSP start) in the frame
of the support heel; at heel strike the legs swap (reset map, eq. 19) and the frame moves to the new
support heel; the DSP phase(s) follow; the state at the DSP end equals the SSP start (periodicity).

A walk's transient steps are gaits too (`make_gait("two_phase/initiation", ...)`): the same phases, a
standing phase (both feet flat side by side) before an initiation's swing or after a termination's landing,
and boundary states instead of periodicity (`Gait.kind`, read by the transcription).
"""

from __future__ import annotations

from dataclasses import dataclass

from .model import ROOT_CONTACT, Contact

FOOT_POINTS = ("support_heel", "support_toe", "swing_heel", "swing_toe")


@dataclass(frozen=True)
class Phase:
    """One phase: its contacts, support polygon (rear, front point), and duration within its group."""

    name: str
    label: str
    group: str  # "ssp" or "dsp": the durations of a group's phases add up to the group's duration
    contacts: tuple[Contact, ...]
    support_polygon: tuple[str, str]
    duration_fraction_bounds: tuple[float, float] | None  # of the group's duration; None = whole group
    starts_with_reset: bool = False  # heel strike + leg swap just before this phase
    swing_clearance: bool = False  # eq. 26: swing toe and heel above the clearance curve f(t)

    @property
    def force_names(self) -> tuple[str, ...]:
        return tuple(n for c in self.contacts for n in c.force_names)

    @property
    def airborne_points(self) -> tuple[str, ...]:
        """Foot points not in contact in this phase: they must stay above the ground."""
        touching = {c.point for c in self.contacts}
        return tuple(p for p in FOOT_POINTS if p not in touching)


STEP_KINDS = ("periodic", "initiation", "transition", "termination")


@dataclass(frozen=True)
class Gait:
    """A step: phases in order. A periodic step's last phase links back to its first; a transient one (kind
    initiation, transition or termination) starts and ends at boundary states instead."""

    name: str
    phases: tuple[Phase, ...]
    kind: str = "periodic"

    @property
    def ident(self) -> str:
        """The name as an identifier (CasADi function names): "two_phase/initiation" -> "two_phase_initiation"."""
        return self.name.replace("/", "_")

    @property
    def base(self) -> str:
        """The gait type (two_phase / three_phase) of this step, whatever its kind."""
        return self.name.split("/")[0]

    @property
    def starts_standing(self) -> bool:
        return self.phases[0].group == "stand"

    @property
    def ends_standing(self) -> bool:
        return self.phases[-1].group == "stand"

    def phase(self, name: str) -> Phase:
        return next(p for p in self.phases if p.name == name)


FLAT_SUPPORT_FOOT = (ROOT_CONTACT, Contact("support_toe", "y"))
REAR_TOE_PIN = Contact("swing_toe", "xy")

SSP = Phase(
    name="ssp", label="SSP", group="ssp", contacts=FLAT_SUPPORT_FOOT,
    support_polygon=("support_heel", "support_toe"), duration_fraction_bounds=None,
    swing_clearance=True,
)
# DSP subphase 1: front (new support) foot turns about its heel, rear foot about its toe.
DSP1_WHOLE = Phase(
    name="dsp1", label="DSP1", group="dsp", contacts=(ROOT_CONTACT, REAR_TOE_PIN),
    support_polygon=("swing_toe", "support_heel"), duration_fraction_bounds=None,
    starts_with_reset=True,
)


def _dsp1_part(bounds: tuple[float, float]) -> Phase:
    return Phase(
        name="dsp1", label="DSP1", group="dsp", contacts=(ROOT_CONTACT, REAR_TOE_PIN),
        support_polygon=("swing_toe", "support_heel"), duration_fraction_bounds=bounds,
        starts_with_reset=True,
    )


def _dsp2_part(bounds: tuple[float, float]) -> Phase:
    # DSP subphase 2: front foot flat, rear toe still pinned.
    return Phase(
        name="dsp2", label="DSP2", group="dsp", contacts=FLAT_SUPPORT_FOOT + (REAR_TOE_PIN,),
        support_polygon=("swing_toe", "support_toe"), duration_fraction_bounds=bounds,
    )


def _stand(name: str, support_polygon: tuple[str, str]) -> Phase:
    # Standing: both feet flat (a walk's start: side by side; its end: the last step's swing foot flat ahead),
    # duration free within planner.yaml walk.stand_duration_s. Its contacts are held at acceleration level like
    # every other phase's (position and velocity where they are made, J qdd + Jdot qd = 0 at every point).
    return Phase(
        name=name, label="STAND", group="stand",
        contacts=FLAT_SUPPORT_FOOT + (Contact("swing_heel", "xy"), Contact("swing_toe", "y")),
        support_polygon=support_polygon, duration_fraction_bounds=None,
    )


GAIT_TYPES = ("two_phase", "three_phase")


def make_gait(gait_type: str, dsp1_fraction_bounds: tuple[float, float]) -> Gait:
    """The two gaits of the paper; DSP1's share of the DSP within dsp1_fraction_bounds (three-phase).
    "GAIT/KIND" (KIND one of STEP_KINDS) is that gait's transient step: initiation = standing, then the step;
    termination = the swing, then standing (the swing foot lands flat ahead, walk.termination_step_fraction of
    a step length, no leg swap);
    transition = the step between two boundary states."""
    base, _, kind = gait_type.partition("/")
    kind = kind or "periodic"
    if kind not in STEP_KINDS:
        raise ValueError(f"unknown step kind {kind!r}; expected one of {STEP_KINDS}")
    if base == "two_phase":
        step: tuple[Phase, ...] = (SSP, DSP1_WHOLE)
    elif base == "three_phase":
        lo, hi = dsp1_fraction_bounds
        step = (SSP, _dsp1_part((lo, hi)), _dsp2_part((1.0 - hi, 1.0 - lo)))
    else:
        raise ValueError(f"unknown gait type {base!r}; expected one of {GAIT_TYPES}")
    if kind == "initiation":  # feet side by side: one polygon
        step = (_stand("stand_start", ("support_heel", "support_toe")),) + step
    elif kind == "termination":  # the swing foot comes down flat ahead, the support foot stays the support
        step = (SSP, _stand("stand_end", ("support_heel", "swing_toe")))
    return Gait(gait_type if kind != "periodic" else base, step, kind)


def relabel_point(name: str) -> str:
    """The same physical point after the leg swap (support <-> swing)."""
    if name.startswith("support_"):
        return "swing_" + name[len("support_"):]
    if name.startswith("swing_"):
        return "support_" + name[len("swing_"):]
    return name


def stationary_points(contacts: tuple[Contact, ...]) -> set[str]:
    """Foot points held still by a contact set (a pinned point; a flat foot pins its toe too)."""
    still = {c.point for c in contacts if c.directions == "xy"}
    for side in ("support", "swing"):
        if f"{side}_heel" in still and any(c.point == f"{side}_toe" for c in contacts):
            still.add(f"{side}_toe")
    return still


def touchdown_contacts(previous: Phase, phase: Phase) -> tuple[Contact, ...]:
    """Contacts of `phase` made at its start (not already still in `previous`), root excluded."""
    still = stationary_points(previous.contacts)
    if phase.starts_with_reset:
        still = {relabel_point(p) for p in still}
    return tuple(c for c in phase.contacts if c != ROOT_CONTACT and c.point not in still)


# Model coordinates (link angles): support foot, tibia, femur, torso, swing femur, tibia, foot.
SWING_CHAIN_FROM_FOOT = (6, 5, 4)


def free_coordinates(phase: Phase) -> tuple[int, ...]:
    """The link angles a phase's contacts leave free (the others follow from the closed chain): a state inside
    the phase is fixed by these angles and their rates without redundant equations. The support toe fixes the
    support foot; each constrained direction of the swing foot fixes one more angle of the swing leg from the
    foot up."""
    fixed: set[int] = set()
    swing_rows = 0
    for c in phase.contacts:
        if c == ROOT_CONTACT:
            continue
        if c.point.startswith("support_"):
            fixed.add(0)
        else:
            swing_rows += len(c.directions)
    fixed.update(SWING_CHAIN_FROM_FOOT[:swing_rows])
    return tuple(i for i in range(7) if i not in fixed)
