"""Stage 3 of the paper's Algorithm 1 (ROS-free): where the robot stands and how its arm moves.

=======================  ===================================================================
module                   job
=======================  ===================================================================
:mod:`.base_sampler`     base poses wMb ~ N(mu, Sigma) facing the path; the sample stream
:mod:`.ik`               Panda IK along the grasp path (accuracy, joint limits, continuity)
:mod:`.collision`        Panda capsules against the casualty, the ground and the platform
:mod:`.timing`           quasi-static time parameterisation of the joint path
:mod:`.planner`          :class:`RobotPlanner`: the pipeline of the four above
=======================  ===================================================================
"""
