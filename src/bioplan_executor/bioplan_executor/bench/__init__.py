"""Benchmarks of the robot side; each prints its figures and writes JSON.

=======================  ===================================================================
module                   job
=======================  ===================================================================
:mod:`.robot`            ``robot_bench``: stage 3 and recovery planning; ``--driver``
:mod:`.driver`           the mock driver's publish rate and jitter (starts the node)
:mod:`.gui`              ``gui_bench``: the operator station in Chromium beside the graph
:mod:`.graph`            ``graph_bench``: the whole graph's CPU per process (ROS-free)
=======================  ===================================================================
"""
