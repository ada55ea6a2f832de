# Docking state machine status (as Nav2's docking server feedback/result).
# phase: idle | acquiring | waiting_for_plan | approach | final_alignment | backing_off | docked | failed
#        | undocking | undocked
# result_code: "" while running, "success" or a failure code (timeout, no_plan, collision_risk, lost_dock, cancelled, stale_inputs, ...)
std_msgs/Header header
uint32 request_id
string phase
string result_code
string message
uint32 retries
# incremented when the controller wants a (new) plan, e.g. after backing off
uint32 plan_request
