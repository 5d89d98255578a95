"""The driver's stop/hold state machine: one mode, one pure transition function (ROS-free).

What holds the simulated Panda and what lets it move again, minus the threads: the simulator
(:class:`~bioplan_executor.driver.sim.DriverSim`) turns every event into :class:`Inputs`, asks
:func:`transition` under its hand-over lock, stores the new mode and carries out the
:class:`Action`. The trajectory itself runs only in FOLLOWING: in every other mode the control
loop holds at the desired position it had reached (so a HOLD decided in a callback takes effect
at the loop's next cycle, 1 ms later).

Modes (:class:`DriverMode`) and the franka robot mode they report (:func:`robot_mode`):

- IDLE: holding still, free to move (a trajectory is accepted; a new robot plan may place the
  robot at its start). robot_mode IDLE.
- FOLLOWING: following a trajectory. robot_mode MOVE.
- STOPPED: held by a safety STOP/FAULT or by the watchdog; trajectories are refused until an
  OK/WARN status arrives (the latch). robot_mode REFLEX.
- REARMED: still holding after a stop (robot_mode REFLEX) but an OK/WARN status has arrived:
  the next trajectory resumes motion, an empty one ends the reflex.
- USER_STOPPED: the user-stop button (``faults.user_stop``) is pressed: holding, trajectories
  refused; its release leaves the robot holding (IDLE) until a new trajectory.

The user stop is read as a level with every event. Pressed during STOPPED or REARMED it keeps
that mode (a user stop neither clears nor hides a safety latch), and the robot mode reads
USER_STOPPED whenever the button is pressed.

A HOLD drops the trajectory being followed; one into STOPPED or USER_STOPPED (rules 1, 3, 4) also
drops a command handed over to the loop and not yet taken, so it never starts, even after a
re-arm. A HOLD into IDLE (rules 6, 12) leaves a newer hand-over to the next cycle.

Transition rules (for each event the first that applies wins; no rule: mode kept, NONE):

Safety status (the status callback)
 1. STOP or FAULT: any mode -> STOPPED, HOLD.
 2. OK or WARN: STOPPED -> REARMED.

Control cycle (the loop, at the start of every cycle)
 3. watchdog expired (``monitor_timeout_ms`` without a status): any mode but STOPPED
    -> STOPPED, HOLD.
 4. user stop pressed: IDLE, FOLLOWING -> USER_STOPPED, HOLD.
 5. user stop released: USER_STOPPED -> IDLE.
 6. the followed trajectory reached its last point (FINISHED): FOLLOWING -> IDLE, HOLD.

Trajectory offered (``command()``, the subscription callback)
 7. user stop pressed -> REFUSE.
 8. STOPPED -> REFUSE (waiting for an OK status).
 9. the watchdog is on and no status has arrived yet -> REFUSE.
10. otherwise -> ACCEPT (handed to the loop, mode kept).

Trajectory taken (the loop, the handed-over command validated; a malformed one is logged and
never reaches the machine, so a REARMED robot stays REARMED)
11. user stop pressed, STOPPED or USER_STOPPED (a stop came after the hand-over) -> DROP.
12. empty (no point, or a single point at the current position): -> IDLE, HOLD.
13. a trajectory to follow: IDLE, FOLLOWING, REARMED -> FOLLOWING, FOLLOW (it replaces the
    current one).

Placement at a new robot plan's first configuration (asked by the robot-plan callback, asked
again by the loop when it applies it)
14. IDLE or REARMED with the user stop released -> PLACE (mode kept).
15. otherwise -> DROP (never while following, held by a stop or by the user stop).
"""

from __future__ import annotations

import enum
from typing import NamedTuple, Tuple

from bioplan_safety.names import SafetyState

__all__ = [
    'ROBOT_MODE_OTHER', 'ROBOT_MODE_IDLE', 'ROBOT_MODE_MOVE', 'ROBOT_MODE_REFLEX',
    'ROBOT_MODE_USER_STOPPED', 'ROBOT_MODE_NAMES', 'STATUS_OK', 'STATUS_WARN', 'STATUS_STOP',
    'STATUS_FAULT', 'DriverMode', 'Event', 'Act', 'Inputs', 'Action', 'transition', 'robot_mode',
]

# franka_msgs / libfranka robot modes (same values as bioplan_msgs/FrankaRobotState).
ROBOT_MODE_OTHER = 0
ROBOT_MODE_IDLE = 1
ROBOT_MODE_MOVE = 2
ROBOT_MODE_REFLEX = 4
ROBOT_MODE_USER_STOPPED = 5
ROBOT_MODE_NAMES = {0: 'OTHER', 1: 'IDLE', 2: 'MOVE', 3: 'GUIDING', 4: 'REFLEX',
                    5: 'USER_STOPPED', 6: 'AUTOMATIC_ERROR_RECOVERY'}

# SafetyStatus states, short names for the rules below (bioplan_safety.names: ROS-free).
STATUS_OK, STATUS_WARN, STATUS_STOP, STATUS_FAULT = SafetyState


class DriverMode(enum.Enum):
    """What the driver lets the robot do (see the module docstring)."""

    IDLE = 'idle'
    FOLLOWING = 'following'
    STOPPED = 'stopped'
    REARMED = 'rearmed'
    USER_STOPPED = 'user_stopped'


class Event(enum.Enum):
    """What happened (who reports it: see the rule groups in the module docstring)."""

    SAFETY_STOP = 'safety_stop'   # a STOP or FAULT status
    SAFETY_OK = 'safety_ok'       # an OK or WARN status
    CYCLE = 'cycle'               # a control cycle starts
    FINISHED = 'finished'         # the followed trajectory reached its last point
    OFFER = 'offer'               # a trajectory arrives: may it be handed to the loop?
    TRAJECTORY = 'trajectory'     # the loop takes a handed-over, validated trajectory
    PLACE = 'place'               # placement at a robot plan's first configuration


class Act(enum.Enum):
    """What the simulator must do."""

    NONE = 'none'
    HOLD = 'hold'       # drop the trajectory, hold where it is; into STOPPED or USER_STOPPED
    #                     also drop a command handed over and not yet taken (it never starts)
    FOLLOW = 'follow'   # start the taken trajectory
    ACCEPT = 'accept'   # hand the offered trajectory over to the loop
    REFUSE = 'refuse'   # refuse the offered trajectory (MotionLockedError with the message)
    DROP = 'drop'       # drop the taken trajectory or the placement
    PLACE = 'place'     # place the robot at the plan's first configuration


class Inputs(NamedTuple):
    """One event and the levels it is judged with.

    Attributes
    ----------
    event : Event
    detail : the text a rule's message quotes: SAFETY_STOP the status ("safety STOP: ..."),
        CYCLE what the watchdog reports, OFFER the current stop reason, TRAJECTORY its
        description ("a trajectory of N points, T s")
    user_stop : the user-stop button is pressed (``faults.user_stop``, read at every event)
    watchdog_expired : CYCLE: the watchdog is on and the latest status is older than its timeout
    status_seen : OFFER: a safety status has arrived, or the watchdog is off
    empty : TRAJECTORY: the command asks to hold (no point, or one at the current position)
    """

    event: Event
    detail: str = ''
    user_stop: bool = False
    watchdog_expired: bool = False
    status_seen: bool = True
    empty: bool = False


class Action(NamedTuple):
    """What to do, the rule that decided it (0: none applied) and what to log (may be empty)."""

    kind: Act = Act.NONE
    rule: int = 0
    message: str = ''
    level: str = 'info'


_KEEP = Action()


def transition(mode: DriverMode, inputs: Inputs) -> Tuple[DriverMode, Action]:
    """The next mode and the action for one event (rules 1-15 of the module docstring).

    Pure: no clock, no state beyond ``mode``; called under the simulator's hand-over lock.

    Parameters
    ----------
    mode : DriverMode
        The current mode.
    inputs : Inputs
        The event and the levels it is judged with.

    Returns
    -------
    (DriverMode, Action)
        The new mode (``mode`` when no rule applies) and what to do.
    """
    M, e = DriverMode, inputs.event
    if e is Event.SAFETY_STOP:
        note = '' if mode is M.STOPPED else f'holding position (REFLEX): {inputs.detail}'
        return M.STOPPED, Action(Act.HOLD, 1, note, 'warn')
    if e is Event.SAFETY_OK:
        if mode is M.STOPPED:
            return M.REARMED, Action(Act.NONE, 2, 'safety status OK again: a new trajectory '
                                                  'resumes motion')
        return mode, _KEEP
    if e is Event.CYCLE:
        if inputs.watchdog_expired and mode is not M.STOPPED:
            return M.STOPPED, Action(Act.HOLD, 3, f'holding position (REFLEX): {inputs.detail}',
                                     'warn')
        if inputs.user_stop and mode in (M.IDLE, M.FOLLOWING):
            return M.USER_STOPPED, Action(Act.HOLD, 4, 'user stop pressed: holding position',
                                          'warn')
        if not inputs.user_stop and mode is M.USER_STOPPED:
            return M.IDLE, Action(Act.NONE, 5, 'user stop released: holding until a new '
                                               'trajectory')
        return mode, _KEEP
    if e is Event.FINISHED:
        if mode is M.FOLLOWING:
            return M.IDLE, Action(Act.HOLD, 6, 'trajectory finished: holding')
        return mode, _KEEP
    if e is Event.OFFER:
        if inputs.user_stop:
            return mode, Action(Act.REFUSE, 7, 'user stop pressed: the robot holds')
        if mode is M.STOPPED:
            return mode, Action(Act.REFUSE, 8, f'robot held by a stop ({inputs.detail}); waiting '
                                               'for an OK safety status before accepting a '
                                               'trajectory')
        if not inputs.status_seen:
            return mode, Action(Act.REFUSE, 9, 'no safety status received yet (watchdog enabled)')
        return mode, Action(Act.ACCEPT, 10)
    if e is Event.TRAJECTORY:
        if inputs.user_stop or mode in (M.STOPPED, M.USER_STOPPED):
            return mode, Action(Act.DROP, 11, 'trajectory dropped: the robot is held by a stop',
                                'warn')
        if inputs.empty:
            return M.IDLE, Action(Act.HOLD, 12, 'empty trajectory: holding position')
        return M.FOLLOWING, Action(Act.FOLLOW, 13, f'following {inputs.detail}')
    if e is Event.PLACE:
        if not inputs.user_stop and mode in (M.IDLE, M.REARMED):
            return mode, Action(Act.PLACE, 14, "placed at the robot plan's first configuration")
        return mode, Action(Act.DROP, 15)
    raise ValueError(f'unknown driver event {e!r}')


_ROBOT_MODES = {DriverMode.IDLE: ROBOT_MODE_IDLE, DriverMode.FOLLOWING: ROBOT_MODE_MOVE,
                DriverMode.STOPPED: ROBOT_MODE_REFLEX, DriverMode.REARMED: ROBOT_MODE_REFLEX,
                DriverMode.USER_STOPPED: ROBOT_MODE_USER_STOPPED}


def robot_mode(mode: DriverMode, user_stop: bool) -> int:
    """The franka robot mode reported in ``mode``: USER_STOPPED whenever the button is pressed."""
    return ROBOT_MODE_USER_STOPPED if user_stop else _ROBOT_MODES[mode]
