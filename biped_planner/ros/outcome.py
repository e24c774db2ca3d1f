"""What a caller of the node is answered: the fields the PlanGait / PlanWalk service responses and action results
share (Outcome, WalkOutcome), the code of each refusal (ERROR_CODES), and the message's sentence on how a plan
was found."""

from __future__ import annotations

from dataclasses import dataclass, field

from biped_planner_interfaces.msg import GaitMetrics, PlanningErrorCode, ZmpTrajectory
from trajectory_msgs.msg import JointTrajectory

from ..core.answer import LibraryPlan
from ..core.errors import (
    InvalidRequestError,
    PlanCancelledError,
    SolverFailedError,
    SolverTimeoutError,
    UnreachableRequestError,
    VerificationError,
)

# The code each refusal answers (a PlannerError class; anything else: INTERNAL_ERROR).
ERROR_CODES = {
    UnreachableRequestError: PlanningErrorCode.UNREACHABLE,
    InvalidRequestError: PlanningErrorCode.INVALID_REQUEST,
    SolverTimeoutError: PlanningErrorCode.TIMEOUT,
    SolverFailedError: PlanningErrorCode.SOLVER_FAILED,
    VerificationError: PlanningErrorCode.VERIFICATION_FAILED,
    PlanCancelledError: PlanningErrorCode.CANCELLED,
}


@dataclass
class Outcome:
    """What a caller is answered (the fields shared by the service response and the action result)."""

    success: bool
    code: int
    message: str
    trajectory: JointTrajectory = field(default_factory=JointTrajectory)
    zmp: ZmpTrajectory = field(default_factory=ZmpTrajectory)
    metrics: GaitMetrics = field(default_factory=GaitMetrics)
    bag_path: str = ""
    answer_path: str = ""  # core.answer ANSWER_PATHS (a walk: "walk"); empty when refused

    def fill(self, msg):
        """Copy into a PlanGait.Response or PlanGaitAction.Result."""
        msg.success, msg.message, msg.bag_path = self.success, self.message, self.bag_path
        msg.answer_path = self.answer_path
        msg.error_code.val = self.code
        msg.trajectory, msg.zmp, msg.metrics = self.trajectory, self.zmp, self.metrics
        return msg

    def fill_walk(self, msg):
        """Copy into a PlanWalk.Response or PlanWalkAction.Result (a refusal: no steps)."""
        msg.success, msg.message, msg.bag_path = self.success, self.message, self.bag_path
        msg.answer_path = self.answer_path
        msg.error_code.val = self.code
        msg.trajectory, msg.zmp = self.trajectory, self.zmp
        return msg


@dataclass
class WalkOutcome(Outcome):
    """A served walk: the Outcome's fields, with one GaitMetrics per step."""

    step_metrics: list[GaitMetrics] = field(default_factory=list)
    step_kinds: list[str] = field(default_factory=list)
    step_segments: list[int] = field(default_factory=list)
    end_state: list[float] = field(default_factory=list)
    step_answer_paths: list[str] = field(default_factory=list)

    def fill_walk(self, msg):
        super().fill_walk(msg)
        msg.metrics, msg.step_kinds, msg.step_segments = self.step_metrics, self.step_kinds, self.step_segments
        msg.end_state, msg.step_answer_paths = self.end_state, self.step_answer_paths
        return msg


def source_text(found: LibraryPlan) -> str:
    """Where a plan came from, for the answer's message."""
    if found.source == "restored":
        return f"answered from library entry {found.entry_key} (verified by this node's gate, no solve)"
    return found.describe()  # a library start, a continuation from an entry, or the cold path
