# A PlanGait request as planned: the caller's values with the node's defaults filled in. Recorded in bags.
std_msgs/Header header          # stamp: when the request was received
string gait_type                # "two_phase" | "three_phase"
float64 speed                   # average forward speed (m/s)
float64 step_length             # heel-to-heel step length (m)
float64 weight                  # w of eq. 32
float64 clearance               # swing clearance h of eq. 26 (m)
uint32 num_steps
float64 sample_rate             # (Hz)
string initial_guess            # "default" | "random"
uint32 seed
string profile                  # constraint profile, e.g. "paper"
