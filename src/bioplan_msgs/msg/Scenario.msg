# A planning scenario: move the arm from one named pose to another.
string name
string description
string start_pose
string goal_pose
