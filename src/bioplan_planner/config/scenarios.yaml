# Named arm poses and the default planning scenarios of bioplan_planner.
#
# Joint order and meaning: bioplan_safety.biomech.model (both sides use the same values: the
# left arm is the mirror image).  The loader checks every pose against the range of motion and
# the collision model (body, head, ground) of the default arm, on both sides, and refuses the
# file with a reason otherwise.  Force safety depends on the chosen force model and is checked
# per planning request (START_INVALID / GOAL_INVALID).
#
# The poses from `rest` to `elbow_bent_90_ground` are bioplan_safety.biomech.reference_poses()
# (a test keeps them equal); `abducted_135` and `across_chest_pronated` are added here.
units: deg
joint_names: [shoulder_flexion, shoulder_abduction, shoulder_rotation, elbow_flexion,
              forearm_pronation]

poses:
  rest:
    description: straight arm beside the body on the ground (the found pose)
    positions: [0, 0, 0, 0, 0]
  abducted_90:
    description: straight arm abducted 90 deg, lying on the ground out to the side
    positions: [0, 90, 0, 0, 0]
  raised_vertical:
    description: straight arm flexed 90 deg, held up vertically
    positions: [90, 0, 0, 0, 0]
  across_chest:
    description: humerus up, elbow 90 deg, internal rotation 70 deg, forearm across above the chest
    positions: [90, 0, 70, 90, 0]
  above_head:
    description: straight arm flexed 180 deg, lying on the ground beside and beyond the head
    positions: [180, 0, 0, 0, 0]
  elbow_bent_90_raised:
    description: humerus up, elbow bent 90 deg, forearm horizontal towards the head
    positions: [90, 0, 0, 90, 0]
  elbow_bent_90_ground:
    description: abducted 90 deg on the ground, elbow bent 90 deg, forearm raised (recovery step)
    positions: [0, 90, 0, 90, 0]
  abducted_135:
    description: straight arm abducted 135 deg, lying on the ground above shoulder level
    positions: [0, 135, 0, 0, 0]
  across_chest_pronated:
    description: across_chest with the forearm pronated 80 deg, so the grasp faces the robot
    positions: [90, 0, 70, 90, -80]

# Five scenarios modelled on the paper's Table II (trajectories 1-5; the paper gives the start
# and goal of trajectory 1 only: Fig. 4, "rest beside the body -> raised vertically"). Each is
# also feasible for the robot: the Panda hand reaches the grasp along the whole path from some
# sampled base pose (stage 3). Goals that leave the grasp facing the ground or the chest, such as
# `across_chest` (unpronated) or `above_head`, stay as named poses for planning the limb alone:
# no base pose lets the hand follow them (the hand would have to come from below).
scenarios:
  - name: rest_to_raised_vertical
    description: "Fig. 4: arm resting beside the body raised vertically (lift off the ground)"
    start: rest
    goal: raised_vertical
    paper_trajectory: 1
    default: true
  - name: rest_to_across_chest
    description: arm brought over the chest (pronated, grasp towards the robot) before a log roll
    start: rest
    goal: across_chest_pronated
    paper_trajectory: 2
  - name: rest_to_abducted_90
    description: arm moved out to the side, clear of the body, for access to the chest
    start: rest
    goal: abducted_90
    paper_trajectory: 3
  - name: raised_to_abducted_90
    description: arm held up vertically lowered out to the side onto the ground
    start: raised_vertical
    goal: abducted_90
    paper_trajectory: 4
  - name: abducted_90_to_abducted_135
    description: arm lying out to the side moved above shoulder level (drag-extraction position)
    start: abducted_90
    goal: abducted_135
    paper_trajectory: 5
