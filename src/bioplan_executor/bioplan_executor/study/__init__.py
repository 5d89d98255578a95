"""Population safety study (ROS-free): which casualties can be moved safely, with what margin.

A study is the product of a population (sex x body mass x height), scenarios, force models,
limits variants and seeds.  Each task plans one combination with the planner's own code path
(:func:`bioplan_planner.limb_planner.plan_limb_path`: MP + TO + dense re-check) and, optionally,
the robot side (base sampling + Panda IK, :class:`bioplan_executor.robot.planner.RobotPlanner`).

Modules
-------
- :mod:`.config`: the study YAML, validated, expanded into tasks (``StudyError`` -> exit 2).
- :mod:`.task`: one task -> one result row (pure function; runs in a Ray worker or in-process).
- :mod:`.store`: the rows as Parquet parts in the output directory, resume, compaction.
- :mod:`.engine`: Ray (local by default, or a cluster), retries, streaming, progress bar.
- :mod:`.report`: summary table, heat maps, failure constraints.
- :mod:`.cli`: ``study --config FILE --out DIR ...`` and ``study report DIR``.
- :mod:`.bench`: ``study_bench``: throughput with 1 and 2 workers, overhead against direct planning.
"""
