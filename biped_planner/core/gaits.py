"""Gaits as data: each gait is a list of phases; one transcription loops over them.

Phase order follows the optimisation of the paper: the step starts at toe-off (SSP start) in the frame
of the support heel; at heel strike the legs swap (reset map, eq. 19) and the frame moves to the new
support heel; the DSP phase(s) follow; the state at the DSP end equals the SSP start (periodicity).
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


@dataclass(frozen=True)
class Gait:
    """A periodic step: phases in order; the last phase links back to the first."""

    name: str
    phases: tuple[Phase, ...]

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


GAIT_TYPES = ("two_phase", "three_phase")


def make_gait(gait_type: str, dsp1_fraction_bounds: tuple[float, float]) -> Gait:
    """The two gaits of the paper; DSP1's share of the DSP within dsp1_fraction_bounds (three-phase)."""
    if gait_type == "two_phase":
        return Gait("two_phase", (SSP, DSP1_WHOLE))
    if gait_type == "three_phase":
        lo, hi = dsp1_fraction_bounds
        return Gait("three_phase", (SSP, _dsp1_part((lo, hi)), _dsp2_part((1.0 - hi, 1.0 - lo))))
    raise ValueError(f"unknown gait type {gait_type!r}; expected one of {GAIT_TYPES}")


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
