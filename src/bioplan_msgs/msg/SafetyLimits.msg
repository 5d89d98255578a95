# Biomechanical limits (paper Eq. 16). Strict: a value must stay below its limit.
float64 shoulder_force_max   # |r1| [N], default 150
float64 elbow_force_max      # |r2| [N], default 400
float64 elbow_torque_max     # |t2| [N*m], default 10
float64 warn_fraction        # WARN when any value exceeds warn_fraction * limit, default 0.8
