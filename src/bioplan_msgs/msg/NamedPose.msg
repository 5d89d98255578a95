# A named configuration of the casualty's arm (joint order of the arm model's joint_names).
string name
string description
string side                 # "right" or "left"
string[] joint_names
float64[] positions         # [rad]
