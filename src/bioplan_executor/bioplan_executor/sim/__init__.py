"""The safety chain in lockstep (ROS-free): the product's cores stepped by one simulated clock.

=====================  ===================================================================
module                 job
=====================  ===================================================================
:mod:`.lockstep`       :class:`~.lockstep.Lockstep`: the mock driver's simulator, the safety
                       monitor's core (with its casualty tracker), the execution supervisor
                       and the recovery core wired as the nodes wire them, at 1 kHz
:mod:`.goal`           the executor's goal (execute, resume, retreat, release) as an explicit
                       state machine over supervision ticks
:mod:`.invariants`     the safety chain's invariants (docs/safety.md numbering), checked after
                       every step of the harness
:mod:`.machine`        the Hypothesis ``RuleBasedStateMachine`` over the harness
:mod:`.fuzz`           ``safety_fuzz``: many generated sequences, violations by invariant
=====================  ===================================================================
"""
