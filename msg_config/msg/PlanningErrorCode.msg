# Outcome of a PlanGait call or goal (in the spirit of moveit_msgs/MoveItErrorCodes).
int32 SUCCESS = 1
int32 INVALID_REQUEST = -1      # a field is NaN, inf, non-positive, out of [0, 1], or the gait type is unknown
int32 UNREACHABLE = -2          # well formed, but outside what the robot can reach (configured ranges)
int32 SOLVER_FAILED = -3        # IPOPT did not converge (infeasible, iteration limit, ...); see message
int32 TIMEOUT = -4              # IPOPT stopped at the wall-time limit
int32 BUSY = -5                 # another plan is being solved; try again
int32 VERIFICATION_FAILED = -6  # converged, but the solution failed the dense physics checks
int32 RECORDING_FAILED = -7     # the plan could not be recorded (bags folder not writable, disk full)
int32 CANCELLED = -8              # the goal was cancelled, or the node is shutting down; nothing published
int32 INTERNAL_ERROR = -99

int32 val
