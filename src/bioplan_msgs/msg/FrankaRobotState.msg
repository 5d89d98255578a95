# The subset of franka_msgs/FrankaRobotState that bioplan uses, with the same field names and
# constants, so that a real-robot adapter is a thin remap. Poses in the robot base frame (panda_link0).
std_msgs/Header header

# position (q), velocity (dq) and effort (tau_J, measured link-side torque incl. gravity) [rad, rad/s, N*m]
sensor_msgs/JointState measured_joint_state
# desired joint state (q_d, dq_d, tau_J_d)
sensor_msgs/JointState desired_joint_state
# filtered external torque estimate: effort = tau_ext_hat_filtered [N*m]
sensor_msgs/JointState tau_ext_hat_filtered
# external wrench estimate on the end effector, in the base frame
geometry_msgs/WrenchStamped o_f_ext_hat_k
# measured end-effector pose in base frame
geometry_msgs/PoseStamped o_t_ee
# last desired end-effector pose
geometry_msgs/PoseStamped o_t_ee_d

float64 time                          # robot time [s]
float64 control_command_success_rate

uint8 ROBOT_MODE_OTHER=0
uint8 ROBOT_MODE_IDLE=1
uint8 ROBOT_MODE_MOVE=2
uint8 ROBOT_MODE_GUIDING=3
uint8 ROBOT_MODE_REFLEX=4
uint8 ROBOT_MODE_USER_STOPPED=5
uint8 ROBOT_MODE_AUTOMATIC_ERROR_RECOVERY=6
uint8 robot_mode
