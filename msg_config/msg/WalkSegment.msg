# One segment of a walk: periodic steps at one gait (action/PlanWalk, srv/PlanWalk). SI units.
float64 speed                   # average forward speed (m/s), > 0
float64 step_length             # heel-to-heel step length (m), > 0
uint32 steps                    # periodic steps at this speed (planner.yaml walk.max_steps_per_segment at most)
