"""Typed errors of the planning core. Each carries a stable code the ROS adapter maps to its constants."""

from __future__ import annotations


class PlannerError(Exception):
    """Base class of every error the planner raises on purpose."""

    code = "planner_error"


class ConfigError(PlannerError):
    """A YAML configuration file is missing or invalid."""

    code = "config_error"


class InvalidRequestError(PlannerError, ValueError):
    """A request field is malformed (NaN, inf, non-positive, unknown gait, weight outside [0, 1])."""

    code = "invalid_request"

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(f"{field}: {reason}")
        self.field = field
        self.reason = reason


class UnreachableRequestError(InvalidRequestError):
    """A request is well formed but outside what the robot can reach (configured ranges)."""

    code = "unreachable"


class SolverFailedError(PlannerError):
    """IPOPT did not converge; carries its return status. No plan is returned."""

    code = "solver_failed"

    def __init__(self, status: str, iterations: int, solve_time_s: float, message: str = "") -> None:
        text = f"solver did not converge: {status} after {iterations} iterations ({solve_time_s:.2f} s)"
        super().__init__(text + (f"; {message}" if message else ""))
        self.status = status
        self.iterations = iterations
        self.solve_time_s = solve_time_s


class SolverTimeoutError(SolverFailedError):
    """IPOPT stopped at its wall-time limit."""

    code = "timeout"


class VerificationError(PlannerError):
    """The solver converged but the plan fails the verification gate on the dense resampling.

    `failures` names each failing check with its figure and threshold; `figures` holds every figure;
    `plan` is the rejected plan, for diagnosis only (never published).
    """

    code = "verification_failed"

    def __init__(self, message: str, failures: tuple[str, ...] = (), figures: dict[str, float] | None = None,
                 intervals_per_phase: tuple[int, ...] = (), plan: object = None) -> None:
        super().__init__(message)
        self.plan = plan
        self.failures = failures
        self.figures = dict(figures or {})
        self.intervals_per_phase = intervals_per_phase


class PlanCancelledError(PlannerError):
    """The caller cancelled the solve (cancel event set); no plan is returned."""

    code = "cancelled"

    def __init__(self, iterations: int, elapsed_s: float) -> None:
        super().__init__(f"cancelled after {iterations} iterations ({elapsed_s:.2f} s)")
        self.iterations = iterations
        self.elapsed_s = elapsed_s
