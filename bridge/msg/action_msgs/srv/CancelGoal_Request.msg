# action_msgs/srv/CancelGoal request: a zero goal id and stamp cancel every goal
action_msgs/GoalInfo goal_info
