# return_code 0 ERROR_NONE, 1 ERROR_REJECTED, 2 ERROR_UNKNOWN_GOAL_ID, 3 ERROR_GOAL_TERMINATED
int8 return_code
action_msgs/GoalInfo[] goals_canceling
