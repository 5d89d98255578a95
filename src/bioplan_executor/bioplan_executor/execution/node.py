"""Executor node: the robot-motion service (stage 3) and the execute action.

`ros2 run bioplan_executor executor`. A thin layer over :mod:`execution.core` (supervision) and
:mod:`~bioplan_executor.robot.planner` (base pose + IK + timing): it translates messages and parameters, it does
not decide anything the cores do not.

Interfaces (names in :mod:`bioplan_safety.names`):

- service ``/executor/plan_robot_motion`` (PlanRobotMotion): fetches the limb plan by id from
  ``/planner/get_plan``, runs stage 3, keeps the RobotPlan by plan id and publishes it on
  ``/bioplan/robot_plan`` (latched; the driver learns wMb and eMg from it). Codes: INVALID_ARGUMENT,
  NOT_READY (planner not there), UNKNOWN_PLAN (forwarded from the planner), UNREACHABLE,
  UNKNOWN_SIDE, BUSY (an execution is running: stage 3 would compete with the supervisor for CPU).
- action ``/executor/execute_plan`` (ExecutePlan). **Every goal is accepted**; a refusal is an
  aborted goal whose result carries the code, so that an operator always learns why (a rejected
  goal carries no code). Refusals before any motion: INVALID_ARGUMENT (empty plan id, speed_scale
  outside (0, 1]), UNKNOWN_PLAN, NO_ROBOT_PLAN, BUSY (**one execution at a time: a second goal
  is refused, never preempts the running one**), NO_MONITOR, SAFETY_STOP / SAFETY_FAULT (latched
  in the monitor), DRIVER_STALE, NOT_READY (robot too far from the plan start), RECORDER_FAILED.
  ``dry_run`` runs every check (the recorder's availability included) and succeeds without
  moving or recording. Otherwise: start the recorder (``record``), publish the limb plan and the
  robot plan (latched), send the commanded trajectory (approach + plan scaled by 1/speed_scale)
  as one JointTrajectory on ``/panda_arm_controller/joint_trajectory`` (header stamp 0: start on
  receipt), supervise at ``supervise_rate`` with feedback at ``feedback_rate``. A stop (cancel ->
  CANCELED, SAFETY_STOP, SAFETY_FAULT, DRIVER_STALE, NO_MONITOR, TRACKING_ERROR) sends a hold: one
  point at rest, where a constant deceleration from the measured velocity stops the robot. The recorder is stopped in every outcome, ``record_tail``
  seconds after the end. Before moving, the executor waits up to ``start_wait`` for the robot
  to be at the plan start (a mock driver places its robot there when a new plan arrives), then
  approaches from where it is (at most ``max_approach_distance``, else NOT_READY).
  Result: ``duration`` = time from the trajectory sent to the end [s]; ``min_margin`` = lowest
  measured margin in the statuses received during the run (NaN when none);
  ``final_safety_state`` = the live monitor's state at the end, FAULT when no monitor is live.
  Reaction to a cause: STOP/FAULT/cancel within one tick (1 / supervise_rate); a silent
  monitor or driver within its timeout + two ticks (staleness is confirmed over two ticks).
  Operator deadman: a goal with ``deadman_topic`` is refused (OPERATOR_LOST) unless a
  std_msgs/Header with ``frame_id == deadman_id`` arrives there within ``startup_wait``, and holds
  the robot (OPERATOR_LOST) when none arrived for ``deadman_timeout`` (0: the parameter), as a
  STOP would; goals without one (the CLI's default) are not watched (:class:`HeartbeatWatch`).

- action ``/executor/recover`` (Recover): resume / retreat / recover / release with the arm held
  and the base fixed (:mod:`recovery_core`: admission rules and trajectories); accepted and
  answered like execute (one motion at a time, shared with execute; the same operator deadman
  when the goal has one). Retreat and recover run
  under the monitor's recovery rule (``/safety_monitor/start_recovery`` .. ``end_recovery``);
  release opens the mock gripper (``/mock_franka_driver/open_gripper``) and waits for
  ``/panda/grasp_state`` false before backing away.

Robot state and safety status are not processed in callbacks: 1 kHz FrankaRobotState callbacks
cost a Python executor most of a core. The supervisor takes them on demand, each tick, from
subscriptions of a hidden helper node that no executor spins (:class:`LatestMessage`); the
middleware's reception timestamp gives each sample's age. Services, clients and the action
server run in a MultiThreadedExecutor with separate callback groups, so blocking calls (GetPlan,
recorder) run in worker threads and never hold up the action server.

Shutdown (SIGINT/SIGTERM): a running execution sends a hold, ends NOT_READY and closes its
recording before the process exits 0. The trajectory is sent whole, as to a
joint_trajectory_controller: if the executor itself is killed -9 mid-run, the driver finishes it
under the monitor's watch (the driver holds on STOP/FAULT; its optional watchdog holds when the
monitor falls silent).

Frames: world = casualty frame; RobotPlan.base_pose = wMb (panda_link0 in world);
RobotPlan.hand_to_grasp = eMg (grasp frame in the hand TCP frame, per arm side).
"""
from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from collections import OrderedDict
from typing import Optional

import numpy as np
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from trajectory_msgs.msg import JointTrajectory

from bioplan_msgs.action import ExecutePlan, Recover
from bioplan_msgs.msg import ErrorCodes, FrankaRobotState, LimbTrajectory, RobotPlan, SafetyStatus
from bioplan_msgs.srv import (GetPlan, PlanLimbTrajectory, PlanRobotMotion, StartRecording,
                              StopRecording)
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from bioplan_safety import names
from bioplan_safety.ros.convert import (duration_to_sec, from_joint_trajectory, from_vector3,
                                        joint_trajectory_msg, pose_msg)
from bioplan_safety.ros.lifecycle import run_node
from bioplan_safety.ros.qos import COMMAND_QOS, LATCHED_QOS
from bioplan_safety.ros.raw import create_publisher
from bioplan_safety.ros.services import ServiceCallError, call_service, code_name, code_value
from bioplan_safety.errors import BioplanError
from bioplan_safety.names import SafetyState

from bioplan_safety.robot.panda import PandaModel, RobotCoreError

from bioplan_executor.execution.core import (STALENESS_CODES, ExecutionError, ExecutionSupervisor,
                                             Observation, build_execution_trajectory,
                                             effective_speed_scale, hold_target, preflight,
                                             reorder_joints)
from bioplan_executor.execution.recovery_core import HeldContext, RecoveryPlanner
from bioplan_executor.robot.planner import RobotPlanner
from bioplan_executor.execution.node_io import (HeartbeatWatch, LatestMessage, StoredPlan,
                                                measured_joints)
from bioplan_executor.execution.node_params import (declare_executor_parameters,
                                                    declare_recovery_parameters,
                                                    declare_robot_parameters)
from bioplan_executor.execution.node_recovery import MODE_NAMES, RecoveryActions

__all__ = ['ExecutorNode', 'main']


# --- the node ------------------------------------------------------------------------------------------
class ExecutorNode(RecoveryActions, Node):
    """The executor (see the module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('executor', **kwargs)
        self.params = declare_executor_parameters(self)
        self.robot = declare_robot_parameters(self)
        self.recovery_params, self._gripper_timeout, self._recover_plan_timeout = \
            declare_recovery_parameters(self)
        self.panda = PandaModel.load()  # eMg per arm side: RobotPlanner.hand_to_grasp
        self._planner = RobotPlanner(self.panda, self.robot.planner)
        rp = self.robot.planner
        self._recovery = RecoveryPlanner(self.panda, self.recovery_params, rp.timing, rp.ik,
                                         rp.collision, rp.check_collisions, rp.max_limb_step)
        self._held: Optional[HeldContext] = None   # what the robot holds (recovery_core)
        self._plans: 'OrderedDict[str, StoredPlan]' = OrderedDict()
        self._plans_lock = threading.Lock()
        self._run_lock = threading.Lock()
        self._running = threading.Event()
        self._shutdown = threading.Event()
        self.hold_sent_in_shutdown = False
        self._deadman: Optional[HeartbeatWatch] = None   # the running goal's, if it has one
        self._deadman_timeout: Optional[float] = None

        self._service_group = MutuallyExclusiveCallbackGroup()
        self._action_group = ReentrantCallbackGroup()
        self._client_group = ReentrantCallbackGroup()

        # canonical CDR on the wire and in the bag (bioplan_safety.ros.raw.CanonicalPublisher)
        self._limb_pub = create_publisher(self, LimbTrajectory, names.LIMB_PLAN_TOPIC, LATCHED_QOS)
        self._robot_plan_pub = create_publisher(self, RobotPlan, names.ROBOT_PLAN_TOPIC,
                                                LATCHED_QOS)
        self._trajectory_pub = create_publisher(self, JointTrajectory, names.TRAJECTORY_TOPIC,
                                                COMMAND_QOS)

        # Hidden, never spun: its subscriptions are taken on demand by the supervisor.
        self._poll_node = Node('_executor_state_poll', context=self.context)
        self._state = LatestMessage(self._poll_node, FrankaRobotState, names.ROBOT_STATE_TOPIC, QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.VOLATILE), decode=measured_joints)
        self._status = LatestMessage(self._poll_node, SafetyStatus, names.SAFETY_STATUS_TOPIC, QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self._grasp = LatestMessage(self._poll_node, Bool, names.GRASP_STATE_TOPIC, LATCHED_QOS)

        self._client_cache = {
            names.GET_PLAN_SERVICE: self.create_client(GetPlan, names.GET_PLAN_SERVICE,
                                                    callback_group=self._client_group),
            names.RECORDER_START_SERVICE: self.create_client(StartRecording, names.RECORDER_START_SERVICE,
                                                          callback_group=self._client_group),
            names.RECORDER_STOP_SERVICE: self.create_client(StopRecording, names.RECORDER_STOP_SERVICE,
                                                         callback_group=self._client_group),
            names.PLAN_LIMB_SERVICE: self.create_client(PlanLimbTrajectory, names.PLAN_LIMB_SERVICE,
                                                     callback_group=self._client_group),
        }
        for name in (names.MONITOR_START_RECOVERY_SERVICE, names.MONITOR_END_RECOVERY_SERVICE,
                     names.GRIPPER_OPEN_SERVICE):
            self._client_cache[name] = self.create_client(Trigger, name,
                                                          callback_group=self._client_group)
        self.create_service(PlanRobotMotion, names.PLAN_ROBOT_SERVICE, self._on_plan_robot_motion,
                            callback_group=self._service_group)
        self._action_server = ActionServer(
            self, ExecutePlan, names.EXECUTE_ACTION, execute_callback=self._on_execute,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel,
            callback_group=self._action_group)
        self._recover_server = ActionServer(
            self, Recover, names.RECOVER_ACTION, execute_callback=self._on_recover,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel,
            callback_group=self._action_group)
        self.get_logger().info(
            f'executor ready: monitor timeout {self.params.monitor_timeout * 1e3:.0f} ms, driver '
            f'timeout {self.params.driver_timeout * 1e3:.0f} ms, supervision at '
            f'{self.params.supervise_rate:.0f} Hz')

    # --- observations -------------------------------------------------------------------------------
    def _observe(self, joint_names, cancel_requested: bool = False) -> tuple[Observation, list]:
        """Poll state and status; return the observation and the statuses received since last time."""
        statuses = self._status.poll(keep_all=True)
        self._state.poll()
        status, monitor_age = self._status.latest()
        state, driver_age = self._state.latest()
        q = dq = None
        if state is not None:
            try:
                q = reorder_joints(state.names, state.position, joint_names)
                dq = (reorder_joints(state.names, state.velocity, joint_names)
                      if len(state.velocity) == len(state.position) else np.zeros(len(joint_names)))
            except ExecutionError:
                q = np.full(len(joint_names), math.nan)  # malformed state: treated as bad data
                dq = np.zeros(len(joint_names))
        deadman = self._deadman
        obs = Observation(now=time.monotonic(), driver_age=driver_age, q=q, dq=dq,
                          monitor_age=monitor_age,
                          safety_state=None if status is None else int(status.state),
                          safety_reason='' if status is None else status.reason,
                          cancel_requested=cancel_requested,
                          operator_age=None if deadman is None else deadman.age())
        return obs, statuses

    def _observe_after_startup(self, joint_names) -> Observation:
        """Observation, waiting up to startup_wait for the first status / state (discovery)."""
        deadline = time.monotonic() + self.params.startup_wait
        while True:
            obs, _ = self._observe(joint_names)
            never = obs.safety_state is None or obs.q is None or obs.operator_age == math.inf
            if not never or time.monotonic() >= deadline or self._shutdown.is_set():
                return obs
            time.sleep(0.02)

    def _preflight(self, joint_names, obs: Observation) -> Observation:
        """execution.core.preflight; a stale peer is looked at again one tick later (as in a run)."""
        try:
            preflight(obs, self.params, self._deadman_timeout)
            return obs
        except ExecutionError as exc:
            if exc.code not in STALENESS_CODES:
                raise
        time.sleep(self.params.supervise_period)
        obs, _ = self._observe(joint_names)
        preflight(obs, self.params, self._deadman_timeout)
        return obs

    def _observe_at_start(self, joint_names, q_start) -> Observation:
        """Observation once the robot is at the plan start, or after start_wait (then it approaches)."""
        deadline = time.monotonic() + self.params.start_wait
        while True:
            obs, _ = self._observe(joint_names)
            at_start = obs.q is not None and np.all(np.isfinite(obs.q)) and \
                float(np.max(np.abs(obs.q - q_start))) <= self.params.goal_tolerance
            if at_start or time.monotonic() >= deadline or self._shutdown.is_set():
                return obs
            time.sleep(self.params.supervise_period)

    # --- robot-motion service -------------------------------------------------------------------------
    def _on_plan_robot_motion(self, request, response):
        try:
            plan = self._plan_robot_motion(request)
            response.robot_plan = plan
            response.success = True
            response.error_code = ErrorCodes.SUCCESS
            p = plan.base_pose.pose.position
            response.message = (
                f'base at ({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) after {plan.samples_tried} samples; '
                f'{len(plan.joint_trajectory.points)} waypoints over '
                f'{duration_to_sec(plan.joint_trajectory.points[-1].time_from_start):.1f} s; '
                f'planned in {plan.planning_time:.2f} s')
        except (ExecutionError, RobotCoreError) as exc:
            response.success = False
            response.error_code = code_value(exc.code)
            response.message = str(exc)
            sampled = getattr(exc, 'result', None)   # UNREACHABLE: what the sampler tried and why
            if sampled is not None:
                self._fill_sampling_stats(response.robot_plan, sampled.samples_tried, sampled.rejections)
                response.robot_plan.plan_id = request.plan_id
                response.robot_plan.planning_time = float(sampled.elapsed)
        except Exception as exc:  # noqa: BLE001 - the node keeps serving; the message says what
            code = getattr(exc, 'code', 'INTERNAL_ERROR')
            response.success = False
            response.error_code = code_value(code if isinstance(code, str) else 'INTERNAL_ERROR')
            response.message = f'{type(exc).__name__}: {exc}'
            if response.error_code == ErrorCodes.INTERNAL_ERROR:
                self.get_logger().error(f'plan_robot_motion failed:\n{traceback.format_exc()}')
        if not response.success:
            self.get_logger().warn(f'plan_robot_motion({request.plan_id!r}): '
                                   f'{code_name(response.error_code)}: {response.message}')
        return response

    def _plan_robot_motion(self, request) -> RobotPlan:
        plan_id = request.plan_id
        if not plan_id:
            raise ExecutionError('INVALID_ARGUMENT', 'plan_id is empty')
        if request.max_samples < 0:
            raise ExecutionError('INVALID_ARGUMENT', f'max_samples must be >= 0, got {request.max_samples}')
        if not (math.isfinite(request.time_budget) and request.time_budget >= 0):
            raise ExecutionError('INVALID_ARGUMENT', f'time_budget must be >= 0, got {request.time_budget}')
        if self._running.is_set():
            raise ExecutionError('BUSY', 'an execution is running; plan the robot motion before or after it')
        limb = self._fetch_limb_plan(plan_id, self.params.plan_fetch_timeout)
        arm = self._arm(limb)
        joints, _, thetas, _ = from_joint_trajectory(limb.trajectory)
        if len(thetas) < 1:
            raise ExecutionError('INVALID_ARGUMENT', f'plan {plan_id} has no waypoints')
        thetas = np.array([reorder_joints(joints, row, arm.joint_names) for row in thetas])
        self._check_grasp_consistency(limb, arm, thetas)
        seed = None if request.seed < 0 else int(request.seed)
        result = self._planner.plan_limb(arm, thetas, seed=seed,
                                         max_samples=int(request.max_samples) or None,
                                         time_budget=float(request.time_budget) or None)
        msg = self._robot_plan_msg(plan_id, result)
        with self._plans_lock:
            self._plans[plan_id] = StoredPlan(limb, msg, result.trajectory)
            self._plans.move_to_end(plan_id)
            while len(self._plans) > self.params.max_stored_plans:
                self._plans.popitem(last=False)
        # The limb plan first: the driver places the robot at the robot plan's start together
        # with the arm at the limb plan's, and the monitor judges that pair.
        self._limb_pub.publish(limb)
        self._robot_plan_pub.publish(msg)
        self.get_logger().info(f'robot plan for {plan_id}: {result.samples_tried} samples, '
                               f'{len(result.q)} waypoints, {result.trajectory.duration:.1f} s')
        return msg

    def _fetch_limb_plan(self, plan_id: str, timeout: float) -> LimbTrajectory:
        try:
            # a query (idempotent): sent again when an answer is lost, e.g. the first ones of a
            # restarted planner (ros2/rmw_fastrtps#390, bioplan_safety.ros.services.call_service)
            response = call_service(self, GetPlan, names.GET_PLAN_SERVICE, GetPlan.Request(plan_id=plan_id),
                                    timeout=timeout, client_cache=self._client_cache, retries=2)
        except ServiceCallError as exc:
            raise ExecutionError('NOT_READY', f'planner not available: {exc}') from exc
        if not response.success:
            raise ExecutionError(code_name(response.error_code), f'planner: {response.message}')
        return response.trajectory

    def _arm(self, limb: LimbTrajectory):
        """The arm the limb plan was made for (its casualty model), never a default of ours."""
        from bioplan_safety.biomech.casualty import arm_of, spec_from_msg  # science core, ROS-free
        try:
            return arm_of(spec_from_msg(limb.casualty), limb.side or 'right')
        except ValueError as exc:
            raise ExecutionError('INVALID_ARGUMENT',
                                 f'plan {limb.plan_id}: bad casualty model: {exc}') from exc

    def _check_grasp_consistency(self, limb: LimbTrajectory, arm, thetas: np.ndarray) -> None:
        """The planner's grasp poses must be this node's arm model's (else the robot grasps elsewhere)."""
        if len(limb.grasp_poses) != len(thetas):
            return
        from bioplan_safety.biomech.model import grasp_pose_batch
        ours = grasp_pose_batch(arm, thetas)[:, :3, 3]
        theirs = np.array([from_vector3(p.position) for p in limb.grasp_poses])
        gap = float(np.max(np.linalg.norm(ours - theirs, axis=1)))
        if gap > self.robot.grasp_consistency_tolerance:
            raise ExecutionError('INVALID_ARGUMENT',
                                 f'the plan\'s grasp poses are {gap * 1e3:.1f} mm from this node\'s arm '
                                 'model: the planner and the executor use different arm parameters')

    def _robot_plan_base(self, plan_id: str, wMb, eMg, traj) -> RobotPlan:
        """A RobotPlan with its stamps, base pose, joint trajectory and hand-to-grasp filled."""
        msg = RobotPlan()
        stamp = self.get_clock().now().to_msg()
        msg.header.stamp = stamp
        msg.header.frame_id = names.WORLD_FRAME
        msg.plan_id = plan_id
        msg.base_pose.header.stamp = stamp
        msg.base_pose.header.frame_id = names.WORLD_FRAME
        msg.base_pose.pose = pose_msg(wMb)
        msg.joint_trajectory = joint_trajectory_msg(traj.joint_names, traj.times, traj.positions,
                                                    traj.velocities)
        msg.hand_to_grasp = pose_msg(eMg)
        return msg

    def _robot_plan_msg(self, plan_id: str, result) -> RobotPlan:
        msg = self._robot_plan_base(plan_id, result.wMb, result.eMg, result.trajectory)
        self._fill_sampling_stats(msg, result.samples_tried, result.rejections)
        msg.planning_time = float(result.planning_time)
        msg.max_ik_position_error = float(result.max_ik_position_error)
        msg.max_ik_orientation_error = float(result.max_ik_orientation_error)
        return msg

    @staticmethod
    def _fill_sampling_stats(msg: RobotPlan, samples_tried: int, rejections: dict) -> None:
        msg.samples_tried = int(samples_tried)
        msg.rejected_ik = int(rejections.get('ik', 0))
        msg.rejected_joint_limits = int(rejections.get('joint_limits', 0))
        msg.rejected_collision = int(rejections.get('collision', 0))
        msg.rejected_discontinuity = int(rejections.get('discontinuity', 0))

    # --- execute action -------------------------------------------------------------------------------
    def _on_goal(self, goal_request) -> GoalResponse:
        # Every goal is accepted so that every refusal reaches the operator with its code.
        return GoalResponse.REJECT if self._shutdown.is_set() else GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        return CancelResponse.ACCEPT

    def _on_execute(self, goal_handle):
        return self._serve_motion(goal_handle, ExecutePlan.Result(), 'execution')

    def _serve_motion(self, goal_handle, result, what: str, *execute_args):
        """One motion goal (execute or recover): one at a time, every outcome answered."""
        result.min_margin = math.nan
        result.final_safety_state = int(SafetyState.FAULT)
        if not self._run_lock.acquire(blocking=False):
            result.error_code, result.message = ErrorCodes.BUSY, f'another {what} is running'
            return self._finish(goal_handle, result, 'BUSY')
        self._running.set()
        try:
            code = self._execute(goal_handle, result, *execute_args)
        except Exception as exc:  # noqa: BLE001 - a bug must not leave the goal hanging
            self.get_logger().error(f'{what} failed:\n{traceback.format_exc()}')
            code = 'INTERNAL_ERROR'
            result.success, result.error_code = False, ErrorCodes.INTERNAL_ERROR
            result.message = f'{type(exc).__name__}: {exc}'
        finally:
            self._running.clear()
            self._run_lock.release()
        return self._finish(goal_handle, result, code)

    def _finish(self, goal_handle, result, code: str):
        request = goal_handle.request
        what = (f'recover[{MODE_NAMES.get(int(request.mode), request.mode)}]'
                if isinstance(result, Recover.Result) else 'execute')
        text = f'{what}({request.plan_id!r}): {code}: {result.message}'
        # rclpy pins a severity to each logging call site: one call per severity.
        if result.success:
            self.get_logger().info(text)
        else:
            self.get_logger().warn(text)
        try:
            if result.success:
                goal_handle.succeed()
            elif code == 'CANCELED' and goal_handle.is_cancel_requested:
                goal_handle.canceled()
            else:
                goal_handle.abort()
        except Exception as exc:  # noqa: BLE001 - e.g. the context is shutting down
            self.get_logger().warn(f'could not set the goal state: {exc}')
        return result

    def _lookup(self, plan_id: str) -> StoredPlan:
        if not plan_id:
            raise ExecutionError('INVALID_ARGUMENT', 'plan_id is empty')
        with self._plans_lock:
            stored = self._plans.get(plan_id)
            if stored is not None:
                self._plans.move_to_end(plan_id)
                return stored
        try:  # not here: tell an unknown plan from one without a robot motion
            self._fetch_limb_plan(plan_id, min(self.params.service_timeout, 2.0))
        except ExecutionError as exc:
            if exc.code == 'UNKNOWN_PLAN':
                raise ExecutionError('UNKNOWN_PLAN', f'plan {plan_id!r} is not known to the planner') from exc
            raise ExecutionError('NO_ROBOT_PLAN', f'no robot plan for {plan_id!r} (and the planner '
                                 f'could not say whether the plan exists: {exc})') from exc
        raise ExecutionError('NO_ROBOT_PLAN', f'plan {plan_id!r} has no robot motion yet: call '
                             f'{names.PLAN_ROBOT_SERVICE} first')

    def _execute(self, goal_handle, result, body=None, feedback_type=ExecutePlan.Feedback) -> str:
        """Run one goal through ``body`` (default: execute a plan); fill ``result``; return the
        code name."""
        p = self.params
        run = {'recording': False, 'moved': False, 'hold_sent': False, 'supervisor': None, 'names': (),
               'feedback': feedback_type, 'cleanup': []}
        code = 'INTERNAL_ERROR'
        try:
            code = (body or self._run_goal)(goal_handle, result, run)
        except (ExecutionError, RobotCoreError) as exc:
            code = exc.code
            result.message = str(exc)
        finally:
            for cleanup in run['cleanup']:
                cleanup()
            self._end_deadman()
            sup = run['supervisor']
            if run['moved'] and not run['hold_sent'] and code != 'SUCCESS':
                self._send_hold(run['names'], run)
            if sup is not None:
                result.duration = float(sup.last_elapsed)
                if math.isfinite(sup.min_margin):
                    result.min_margin = sup.min_margin
            if run['recording']:
                code = self._stop_recording(result, code, tail=run['moved'])
            self._status.poll()
            status, age = self._status.latest()
            if status is not None and age <= p.monitor_timeout:
                result.final_safety_state = int(status.state)
        result.success = code == 'SUCCESS'
        result.error_code = code_value(code)
        return code

    def _run_goal(self, goal_handle, result, run) -> str:
        goal = goal_handle.request
        p = self.params
        scale = effective_speed_scale(goal.speed_scale)
        stored = self._lookup(goal.plan_id)
        joints = tuple(stored.trajectory.joint_names)
        run['names'] = joints
        self._start_deadman(goal)
        self._preflight(joints, self._observe_after_startup(joints))
        obs = self._preflight(joints, self._observe_at_start(joints, stored.trajectory.positions[0]))
        trajectory = build_execution_trajectory(obs.q, stored.trajectory, scale, self.panda.dq_max, p)
        if goal.dry_run:
            if goal.record:
                client = self._client_cache[names.RECORDER_START_SERVICE]
                if not client.wait_for_service(timeout_sec=p.service_timeout):
                    raise ExecutionError('RECORDER_FAILED', f'recorder {names.RECORDER_START_SERVICE} '
                                         'not available')
            result.message = (f'dry run: plan {goal.plan_id} would take {trajectory.duration:.1f} s '
                              f'(approach {trajectory.approach_duration:.1f} s, speed scale {scale:g}); '
                              'monitor and driver live')
            return 'SUCCESS'
        if goal_handle.is_cancel_requested:
            raise ExecutionError('CANCELED', 'canceled before the motion started')
        if goal.record:
            self._start_recording(result)
            run['recording'] = True
        self._limb_pub.publish(stored.limb)
        self._robot_plan_pub.publish(stored.robot)
        # Time has passed (recorder start): check again and approach from where the robot is now.
        obs = self._preflight(joints, self._observe(joints)[0])
        trajectory = build_execution_trajectory(obs.q, stored.trajectory, scale, self.panda.dq_max, p)
        self._held = self._held_context(goal.plan_id, stored)
        supervisor = ExecutionSupervisor(trajectory, p, self._deadman_timeout)
        run['supervisor'] = supervisor
        code, message = self._supervise(goal_handle, trajectory, supervisor, run)
        result.message = message
        return code

    def _start_deadman(self, goal) -> None:
        """Watch the goal's operator heartbeat (if it asks for a deadman)."""
        if not goal.deadman_topic:
            return
        timeout = self.params.resolve_deadman_timeout(goal.deadman_timeout)
        if not goal.deadman_id:
            raise ExecutionError('INVALID_ARGUMENT', 'deadman_topic given without a deadman_id')
        try:
            self._deadman = HeartbeatWatch(self._poll_node, goal.deadman_topic, goal.deadman_id)
        except Exception as exc:  # noqa: BLE001 - rclpy's topic name check raises several types
            raise ExecutionError('INVALID_ARGUMENT',
                                 f'deadman_topic {goal.deadman_topic!r} is not usable: {exc}') from exc
        self._deadman_timeout = timeout

    def _end_deadman(self) -> None:
        watch, self._deadman, self._deadman_timeout = self._deadman, None, None
        if watch is not None:
            watch.destroy()

    def _supervise(self, goal_handle, trajectory, supervisor, run) -> tuple[str, str]:
        p = self.params
        joints = trajectory.joint_names
        msg = joint_trajectory_msg(joints, trajectory.commanded.times, trajectory.commanded.positions,
                                   trajectory.commanded.velocities)
        self._trajectory_pub.publish(msg)
        supervisor.start(time.monotonic())
        run['moved'] = True
        self.get_logger().info(f'executing {goal_handle.request.plan_id}: {len(msg.points)} points over '
                               f'{trajectory.duration:.1f} s (approach {trajectory.approach_duration:.1f} s)')
        period = p.supervise_period
        next_tick = time.monotonic()
        next_feedback = next_tick
        last_good = None   # latest observation with finite joints: where a hold is computed from
        while True:
            obs, statuses = self._observe(joints, cancel_requested=goal_handle.is_cancel_requested)
            for status in statuses:
                supervisor.note_margin(status.margin)
            if obs.q is not None and np.all(np.isfinite(obs.q)):
                last_good = obs
            if self._shutdown.is_set():
                decision_code, decision_message = 'NOT_READY', 'the executor is shutting down'
                self._send_hold(joints, run, last_good)
                self.hold_sent_in_shutdown = True
                break
            decision = supervisor.step(obs)
            if decision.send_hold:
                self._send_hold(joints, run, last_good)
            if obs.now >= next_feedback or decision.done:
                self._publish_feedback(goal_handle, supervisor, obs, run['feedback'])
                next_feedback = obs.now + 1.0 / p.feedback_rate
            if decision.done:
                decision_code, decision_message = decision.code, decision.message
                break
            # Fixed-rate ticks; after a stall (descheduled process) resume from now, no burst.
            next_tick = max(next_tick + period, time.monotonic())
            time.sleep(max(0.0, next_tick - time.monotonic()))
        if decision_code in ('CANCELED', 'SAFETY_STOP', 'SAFETY_FAULT', 'NO_MONITOR', 'TRACKING_ERROR',
                             'OPERATOR_LOST'):
            rest = self._wait_for_rest(joints)
            decision_message += '; robot at rest' if rest else '; robot NOT confirmed at rest'
        return decision_code, decision_message

    def _wait_for_rest(self, joints) -> bool:
        """Wait (up to stop_settle_timeout) until the hold has played out and the robot rests.

        Rest must last a few ticks: while the hold brings a moving robot back to the measured
        position, the speed passes through zero once on the way.
        """
        p = self.params
        start = time.monotonic()
        earliest = start + p.hold_duration
        deadline = earliest + p.stop_settle_timeout
        still_since = None
        while True:
            obs, _ = self._observe(joints)
            still = (obs.dq is not None and obs.driver_age <= p.driver_timeout
                     and float(np.max(np.abs(obs.dq))) <= p.rest_velocity)
            still_since = (still_since or obs.now) if still else None
            if still_since is not None and obs.now >= earliest and \
                    obs.now - still_since >= 5 * p.supervise_period:
                return True
            if obs.now >= deadline:
                return False
            time.sleep(p.supervise_period)

    def _send_hold(self, joints, run, obs: Optional[Observation] = None) -> None:
        """Hold: one point at rest after hold_duration, where a constant deceleration from the
        measured velocity stops the robot (execution.core.hold_target)."""
        if obs is None or obs.q is None or not np.all(np.isfinite(obs.q)):
            obs, _ = self._observe(joints)
        if obs.q is None or not np.all(np.isfinite(obs.q)):
            # No usable measurement: an empty trajectory, which joint_trajectory_controller treats
            # as "stop and hold the current position".
            msg = JointTrajectory()
            msg.joint_names = list(joints)
        else:
            limits = ((self.panda.q_min, self.panda.q_max) if tuple(joints) == tuple(self.panda.joint_names)
                      else (None, None))
            target = hold_target(obs.q, obs.dq, obs.driver_age, self.params.hold_duration, *limits)
            msg = joint_trajectory_msg(joints, [self.params.hold_duration], target[None, :],
                                       np.zeros((1, len(joints))))
        self._trajectory_pub.publish(msg)
        run['hold_sent'] = True
        self.get_logger().warn('hold sent')

    def _publish_feedback(self, goal_handle, supervisor, obs: Observation, feedback_type) -> None:
        feedback = feedback_type()
        feedback.progress = float(supervisor.progress(obs.now))
        feedback.waypoint = int(supervisor.waypoint(obs.now))
        feedback.waypoint_count = int(supervisor.trajectory.waypoint_count)
        status, _ = self._status.latest()
        if status is not None:
            feedback.safety_state = int(status.state)
            feedback.safety_reason = status.reason
            feedback.forces = status.measured
            feedback.margin = float(status.margin)
        else:
            feedback.safety_state = int(SafetyState.FAULT)
            feedback.safety_reason = 'no safety status'
            feedback.margin = math.nan
        goal_handle.publish_feedback(feedback)

    # --- recorder -------------------------------------------------------------------------------------
    def _start_recording(self, result) -> None:
        try:
            response = call_service(self, StartRecording, names.RECORDER_START_SERVICE, StartRecording.Request(),
                                    timeout=self.params.service_timeout, client_cache=self._client_cache)
        except ServiceCallError as exc:
            raise ExecutionError('RECORDER_FAILED', f'recorder not available: {exc}') from exc
        if not response.success:
            raise ExecutionError('RECORDER_FAILED', f'recorder refused to start '
                                 f'({code_name(response.error_code)}): {response.message}')
        result.run_id, result.bag_path = response.run_id, response.bag_path

    def _stop_recording(self, result, code: str, tail: bool) -> str:
        """Stop the recorder (after record_tail when the robot moved); return the final code."""
        if tail and not self._shutdown.is_set():
            time.sleep(self.params.record_tail)
        timeout = 1.0 if self._shutdown.is_set() else self.params.service_timeout
        try:
            response = call_service(self, StopRecording, names.RECORDER_STOP_SERVICE, StopRecording.Request(),
                                    timeout=timeout, client_cache=self._client_cache)
            ok, why = response.success, response.message
            if response.bag_path:
                result.bag_path = response.bag_path
        except ServiceCallError as exc:
            ok, why = False, str(exc)
        if ok:
            return code
        self.get_logger().error(f'recorder stop failed: {why}')
        if code == 'SUCCESS':
            result.message += f'; but the recording could not be finished: {why}'
            return 'RECORDER_FAILED'
        result.message += f'; recorder stop failed: {why}'
        return code

    # --- lifecycle --------------------------------------------------------------------------------------
    def request_shutdown(self) -> None:
        """Stop accepting goals; a running execution holds the robot and ends."""
        self._shutdown.set()

    def execution_active(self) -> bool:
        return self._running.is_set()

    def shutdown(self, grace: float = 5.0) -> None:
        """Hold, then close: :func:`run_node`'s hook on SIGINT/SIGTERM, with the context alive.

        Goals are refused from now on; the node keeps spinning its executor (for at most
        ``grace`` seconds) while a running execution holds the robot and closes its recording,
        then waits for the driver to acknowledge the last hold.
        """
        self.request_shutdown()
        executor = self.executor
        deadline = time.monotonic() + grace
        try:
            while executor is not None and self.execution_active() and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - shutting down whatever happens
            pass
        if self.hold_sent_in_shutdown:
            self.flush_commands()  # a hold published just before the writer is deleted could be lost

    def flush_commands(self, timeout: float = 1.0) -> bool:
        """Wait until the driver has acknowledged every command sent (the last hold above all)."""
        return self._trajectory_pub.wait_for_all_acked(Duration(seconds=timeout))

    def destroy_node(self):
        self._action_server.destroy()
        self._recover_server.destroy()
        self._poll_node.destroy_node()
        return super().destroy_node()


def main(args=None) -> int:
    """Entry point (`ros2 run bioplan_executor executor`).

    On Ctrl-C / SIGTERM the node still publishes the hold and stops the recorder
    (:meth:`ExecutorNode.shutdown`): run_node keeps the context alive for that.
    """
    return run_node('executor', ExecutorNode, lambda: MultiThreadedExecutor(num_threads=6),
                    (BioplanError, ValueError, OSError), args)


if __name__ == '__main__':
    sys.exit(main())
