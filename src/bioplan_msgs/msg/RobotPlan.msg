# The robot motion that carries the limb along a LimbTrajectory (stage 3 of the paper's Algorithm 1).
std_msgs/Header header                        # frame_id: the casualty/world frame
string plan_id
geometry_msgs/PoseStamped base_pose           # wMb: robot base (panda_link0) in the world frame
trajectory_msgs/JointTrajectory joint_trajectory   # Panda joints, time-parameterised (quasi-static)
geometry_msgs/Pose hand_to_grasp              # eMg: grasp frame in the hand TCP frame (the hold actually used)
int32 samples_tried
int32 rejected_ik                             # per rejection cause
int32 rejected_joint_limits
int32 rejected_collision
int32 rejected_discontinuity
float64 planning_time                         # [s]
float64 max_ik_position_error                 # [m]
float64 max_ik_orientation_error              # [rad]
