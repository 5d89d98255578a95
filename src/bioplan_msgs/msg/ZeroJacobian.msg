# The Panda's zero Jacobian (6x7) at the end-effector frame, in the base frame, as libfranka's
# Model::zeroJacobian returns it: column-major, rows (vx, vy, vz, wx, wy, wz), J[r, c] = data[6*c + r].
# header.stamp equals the stamp of the FrankaRobotState sample it belongs to.
std_msgs/Header header        # frame_id: base frame (panda_link0)
string end_effector_frame     # frame whose origin the linear rows refer to (e.g. panda_hand_tcp)
float64[7] q                  # joint positions it was computed at [rad]
float64[42] zero_jacobian
