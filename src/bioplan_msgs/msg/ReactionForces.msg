# Quasi-static joint reaction forces of the casualty's arm and the robot wrench that goes with them.
# All vectors are expressed in header.frame_id (the casualty/world frame "world", z up) in SI units.
std_msgs/Header header

# Distribution model: shoulder_relief | elbow_relief | balanced | min_reaction | measured
string model

geometry_msgs/Vector3 shoulder_force     # r1: torso on upper arm at the shoulder [N]
geometry_msgs/Vector3 elbow_force        # r2: upper arm on forearm at the elbow [N]
float64 elbow_torque                     # t2: about elbow_torque_axis, acting on the forearm [N*m]
geometry_msgs/Vector3 elbow_torque_axis  # unit axis u = flexion axis x forearm axis
geometry_msgs/Wrench wrench              # robot on forearm, torque about the grasp point [N, N*m]

bool well_posed            # false: the model is singular here (its forces are not to be trusted)
float64 condition          # condition number of the solved system
bool ground_supported      # the limb rests on the ground: the ground, not the robot, carries it
float64 residual           # measured mode: equilibrium residual norm [N, N*m]; 0 for predictions
float64 axial_push_min     # admissible band of axial push along the humerus within the limits [N]
float64 axial_push_max     # (min > max means no push keeps every limit)
