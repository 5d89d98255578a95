"""Executing a plan: the supervisor's rules and recovery motions (ROS-free), and the executor node.

=======================  ===================================================================
module                   job
=======================  ===================================================================
:mod:`.core`             :class:`ExecutionSupervisor`: ``step(Observation) -> Decision``
:mod:`.recovery_core`    recovery motions with the limb held: admission rules, trajectories
:mod:`.node`             the executor node (ROS): services, the ExecutePlan action
:mod:`.node_io`          the node's on-demand reads (latest messages, heartbeats, stored plans)
:mod:`.node_params`      the node's parameters
:mod:`.node_recovery`    the node's Recover action
=======================  ===================================================================
"""
