# status: action_msgs/GoalStatus (4 SUCCEEDED, 5 CANCELED, 6 ABORTED)
int8 status
nav2_msgs/action/UndockRobot_Result result
