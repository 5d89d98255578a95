"""The mock Franka driver (ROS-free): a simulated Panda at 1 kHz with the casualty's arm on it.

One module per job; the node (:mod:`bioplan_executor.driver.node`) only translates
messages and parameters:

=================  ==========================================================================
module             job
=================  ==========================================================================
:mod:`.params`     the parameters, one frozen dataclass per group, flat names for ROS
:mod:`.trajectory` the commanded JointTrajectory: validation, interpolation (JTC semantics)
:mod:`.limb_load`  the casualty's passive arm hanging on the grasp: configuration and wrench
:mod:`.faults`     fault injection on what is published (stamps, NaN, drops, silence)
:mod:`.modes`      the stop/hold state machine: :class:`DriverMode`, :func:`transition`
:mod:`.sensor`     what the robot reports: :class:`RobotSample`, kinematics, the torque sensor
:mod:`.sim`        :class:`DriverSim`: commands and events in, one sample per control cycle out
:mod:`.loop`       the real-time loop: absolute deadlines, loop statistics, SCHED_FIFO
=================  ==========================================================================

Threads: :class:`DriverRuntime` runs the control loop and a slower load worker (limb IK +
reactions); the loop only does O(1) work per cycle (the trajectory sample, Pinocchio's
FK/Jacobian/gravity and a few small vector operations), and the load worker's latest wrench
(world axes, at the grasp point) is re-expressed at the current TCP every cycle.
"""

from bioplan_safety.robot.panda import ARM_JOINT_NAMES, PandaModel

from .errors import DriverSimError, InvalidArgumentError, MotionLockedError, TrajectoryRejectedError
from .faults import FaultInjector, PublishPlan
from .limb_load import LimbLoadModel, LoadState, limb_jacobian, true_arm, wrench_on_robot_at_tcp
from .loop import DriverRuntime, LoopStats, PeriodicLoop, set_realtime_priority
from .modes import (ROBOT_MODE_IDLE, ROBOT_MODE_MOVE, ROBOT_MODE_NAMES, ROBOT_MODE_OTHER,
                    ROBOT_MODE_REFLEX, ROBOT_MODE_USER_STOPPED, STATUS_FAULT, STATUS_OK,
                    STATUS_STOP, STATUS_WARN, Act, Action, DriverMode, Event, Inputs, robot_mode,
                    transition)
from .params import DriverParams, FaultParams, LoadParams
from .sensor import RobotSample, TorqueSensor, fill_kinematics
from .sim import DriverSim
from .trajectory import JointSpline, TrajectoryCommand, build_spline

__all__ = [
    'DriverSimError', 'InvalidArgumentError', 'TrajectoryRejectedError', 'MotionLockedError',
    'ROBOT_MODE_OTHER', 'ROBOT_MODE_IDLE', 'ROBOT_MODE_MOVE', 'ROBOT_MODE_REFLEX',
    'ROBOT_MODE_USER_STOPPED', 'ROBOT_MODE_NAMES',
    'STATUS_OK', 'STATUS_WARN', 'STATUS_STOP', 'STATUS_FAULT',
    'DriverMode', 'Event', 'Act', 'Inputs', 'Action', 'transition', 'robot_mode',
    'LoadParams', 'FaultParams', 'DriverParams', 'TrajectoryCommand', 'JointSpline',
    'build_spline', 'LoadState', 'LimbLoadModel', 'true_arm', 'RobotSample', 'TorqueSensor',
    'fill_kinematics', 'PublishPlan', 'FaultInjector',
    'DriverSim', 'LoopStats', 'PeriodicLoop', 'DriverRuntime', 'set_realtime_priority',
    'wrench_on_robot_at_tcp', 'limb_jacobian', 'ARM_JOINT_NAMES', 'PandaModel',
]
