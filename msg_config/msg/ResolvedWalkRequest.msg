# A PlanWalk request as planned (the node's defaults filled in) and the steps it became. Recorded in walk bags.
std_msgs/Header header          # stamp: when the request was received
string gait_type                # "two_phase" | "three_phase"
WalkSegment[] segments
string start                    # "standing" | "walking"
string end                      # "standing" | "walking"
float64[] start_state           # start "walking": q (7 link angles, rad), qd (rad/s) at toe-off; else empty
float64 weight                  # w of eq. 32
float64 clearance               # swing clearance h of eq. 26 (m)
float64 sample_rate             # (Hz)
string profile                  # constraint profile, e.g. "robust"
# The walk's steps in order (the GaitMetrics messages of the bag, one per step, are in the same order).
string[] step_kinds             # "initiation" | "periodic" | "transition" | "termination"
uint32[] step_segments          # the segment each step belongs to (a transition: the segment it leads into)
float64[] step_start_times      # s from the trajectory's start; the step boundaries are on its time grid
float64[] end_state             # end "walking": the state a next walk starts from (start_state); else empty
