# Example population safety study (216 tasks; about a minute on 2 cores: 56 s with --workers 2):
#   ros2 run bioplan_executor study --config src/bioplan_executor/config/study_example.yaml --out study_out
#   ros2 run bioplan_executor study report study_out
# Format and meaning of every field: bioplan_executor/study/config.py.
name: example
population:
  sexes: [male, female]
  # percentiles of the reference distributions (approximate adult figures, see config.py);
  # explicit grids instead: body_mass: {values: [50, 75, 100, 125]} (kg), height: {values: [1.6, 1.8]} (m)
  body_mass: {percentiles: [5, 50, 95]}
  height: {percentiles: [5, 50, 95]}
  side: right
scenarios: [rest_to_raised_vertical, rest_to_across_chest, raised_to_abducted_90]
force_models: [balanced, min_reaction]
limits:
  paper: {}                                   # 150 N / 400 N / 10 N*m (paper Eq. 16)
  # a tolerance for an injured shoulder, for illustration (not from the literature)
  injured: {shoulder_force_max: 12.0, elbow_force_max: 60.0, elbow_torque_max: 1.5}
seeds: 1
planner:
  mp_time_budget: 1.5
  to_time_budget: 1.0
robot: {enabled: false}
engine: {max_retries: 3}
