"""The operator's interface to the bioplan graph, as a small blocking Python API.

Everything an operator GUI on another machine does goes through these calls: the planner's and
executor's services, the execute action, the monitor's status topic and its stop/reset services.
Modelled on nav2_simple_commander's BasicNavigator: the class owns one node spun by an
executor in a background thread, and each method blocks the *calling* thread only.
Used by the `operator` command line, the main job and the end-to-end tests.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from bioplan_msgs.action import ExecutePlan, Recover
from bioplan_msgs.msg import SafetyStatus
from bioplan_msgs.srv import GetPlan, ListScenarios, PlanLimbTrajectory, PlanRobotMotion
from bioplan_safety import names
from bioplan_safety.ros.lifecycle import BackgroundSpinner
from bioplan_safety.ros.qos import HEARTBEAT_QOS, LATCHED_QOS
from bioplan_safety.ros.raw import RawReader, create_publisher
from bioplan_safety.ros.services import ServiceCallError, call_service
from bioplan_safety.ros.rclpy_private import LockedActionClient



class OperatorError(RuntimeError):
    """The graph could not be reached (service or action server missing, no answer in time)."""


@dataclass
class ExecutionOutcome:
    """Result of an execute call: the action result, the feedback count and the goal status."""

    accepted: bool
    result: ExecutePlan.Result | Recover.Result | None
    feedback_count: int
    status: int


class OperatorClient:
    """Blocking client of the bioplan graph.

    Parameters
    ----------
    node_name:
        Name of the client node (unique per operator).
    context:
        An rclpy context; a private one is created (and shut down by :meth:`close`) when omitted.
    """

    def __init__(self, node_name: str = 'bioplan_operator', context=None):
        self._own_context = context is None
        self._context = context or rclpy.context.Context()
        if self._own_context:
            rclpy.init(context=self._context)
        self.node = rclpy.create_node(node_name, context=self._context)
        self._clients: dict = {}
        self._status: SafetyStatus | None = None
        self._status_received: float | None = None   # monotonic time of the latest status
        self._status_listeners: list[Callable[[SafetyStatus], None]] = []
        self._status_lock = threading.Lock()
        self._heartbeat_pub = None
        # The 50 Hz status (and the station's scene) bypass the executor: a thread of their own
        # on a node no executor spins (RawReader), decoded there.
        self.reader_node = rclpy.create_node(f'{node_name}_reader', context=self._context)
        self.reader = RawReader(self.reader_node, name='operator_status')
        self.reader.subscribe(SafetyStatus, names.SAFETY_STATUS_TOPIC, self._on_status_data,
                              LATCHED_QOS)
        self._execute_client = LockedActionClient(self.node, ExecutePlan, names.EXECUTE_ACTION)
        self._recover_client = LockedActionClient(self.node, Recover, names.RECOVER_ACTION)
        # Single-threaded: rclpy 7.1's MultiThreadedExecutor dispatches only ~40 messages/s here,
        # less than the monitor's 50 Hz status. Callers block on futures, never the executor.
        executor = SingleThreadedExecutor(context=self._context)
        executor.add_node(self.node)
        self._spinner = BackgroundSpinner(executor)
        self.reader.start()

    # --- lifecycle ---------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop spinning and release the node (and the private context)."""
        self.reader.stop()
        self._spinner.stop()
        self._execute_client.destroy()
        self._recover_client.destroy()
        self.node.destroy_node()
        self.reader_node.destroy_node()
        if self._own_context:
            rclpy.try_shutdown(context=self._context)

    def __enter__(self) -> 'OperatorClient':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- services -------------------------------------------------------------------------------------
    def _call(self, srv_type, name: str, request, timeout: float, idempotent: bool = False):
        """A service call; an idempotent one is sent again when an attempt goes unanswered
        (a fresh client's first answer can be lost, see bioplan_safety.ros.services.call_service)."""
        try:
            return call_service(self.node, srv_type, name, request, timeout=timeout,
                                client_cache=self._clients, retries=2 if idempotent else 0)
        except ServiceCallError as exc:
            raise OperatorError(str(exc)) from exc

    def wait_for_graph(self, timeout: float = 30.0) -> list[str]:
        """Wait until the planner, executor and monitor services are up; return the missing ones."""
        wanted = {names.LIST_SCENARIOS_SERVICE: ListScenarios, names.PLAN_ROBOT_SERVICE: PlanRobotMotion,
                  names.MONITOR_RESET_SERVICE: Trigger}
        deadline = time.monotonic() + timeout
        missing = []
        for name, srv_type in wanted.items():
            client = self._clients.get(name) or self.node.create_client(srv_type, name)
            self._clients[name] = client
            if not client.wait_for_service(timeout_sec=max(0.1, deadline - time.monotonic())):
                missing.append(name)
        if not self._execute_client.wait_for_server(timeout_sec=max(0.1, deadline - time.monotonic())):
            missing.append(names.EXECUTE_ACTION)
        return missing

    def list_scenarios(self, timeout: float = 10.0) -> ListScenarios.Response:
        return self._call(ListScenarios, names.LIST_SCENARIOS_SERVICE, ListScenarios.Request(), timeout,
                          idempotent=True)

    def plan(self, start_pose: str = '', goal_pose: str = '', *,
             start_joints: Sequence[float] = (), goal_joints: Sequence[float] = (),
             side: str = '', force_model: str = '', planner: str = '',
             mp_time_budget: float = 0.0, to_time_budget: float = 0.0, seed: int = -1,
             casualty=None, timeout: float = 120.0) -> PlanLimbTrajectory.Response:
        """Plan a limb trajectory (named poses or joint values); see PlanLimbTrajectory.srv.

        ``casualty``: a bioplan_safety.biomech.casualty.CasualtySpec (None: the planner's default arm);
        the planner validates it (INVALID_ARGUMENT naming the field).
        """
        request = PlanLimbTrajectory.Request(
            start_pose=start_pose, goal_pose=goal_pose, side=side, force_model=force_model,
            planner=planner, mp_time_budget=float(mp_time_budget),
            to_time_budget=float(to_time_budget), seed=int(seed))
        if casualty is not None:
            from bioplan_safety.biomech.casualty import fill_msg
            fill_msg(request.casualty, casualty)
        request.start_joints = [float(v) for v in start_joints]
        request.goal_joints = [float(v) for v in goal_joints]
        return self._call(PlanLimbTrajectory, names.PLAN_LIMB_SERVICE, request, timeout)

    def get_plan(self, plan_id: str, timeout: float = 10.0) -> GetPlan.Response:
        return self._call(GetPlan, names.GET_PLAN_SERVICE, GetPlan.Request(plan_id=plan_id), timeout,
                          idempotent=True)

    def plan_robot(self, plan_id: str, *, seed: int = -1, max_samples: int = 0,
                   time_budget: float = 0.0, timeout: float = 120.0) -> PlanRobotMotion.Response:
        """Stage 3: base pose and Panda joint trajectory for a stored limb plan."""
        request = PlanRobotMotion.Request(plan_id=plan_id, seed=int(seed),
                                          max_samples=int(max_samples), time_budget=float(time_budget))
        return self._call(PlanRobotMotion, names.PLAN_ROBOT_SERVICE, request, timeout)

    def stop(self, timeout: float = 5.0) -> Trigger.Response:
        """Operator stop: the monitor latches STOP, the executor aborts and the driver holds."""
        return self._call(Trigger, names.MONITOR_STOP_SERVICE, Trigger.Request(), timeout,
                          idempotent=True)  # a second stop finds STOP latched: no change

    def reset(self, timeout: float = 5.0) -> Trigger.Response:
        """Clear a latched STOP/FAULT in the monitor."""
        # Never re-sent: a repeated reset could clear a STOP latched after the first one.
        return self._call(Trigger, names.MONITOR_RESET_SERVICE, Trigger.Request(), timeout)

    # --- status ----------------------------------------------------------------------------------------
    def _on_status_data(self, data: bytes, _info: dict) -> None:
        self._on_status(deserialize_message(data, SafetyStatus))

    def _on_status(self, msg: SafetyStatus) -> None:
        with self._status_lock:
            self._status = msg
            self._status_received = time.monotonic()
            listeners = list(self._status_listeners)
        for listener in listeners:
            listener(msg)

    def add_status_listener(self, listener: Callable[[SafetyStatus], None]) -> None:
        """Call ``listener(status)`` for every status received (in the status reader's thread:
        be quick)."""
        with self._status_lock:
            self._status_listeners.append(listener)

    def latest_status(self) -> tuple[SafetyStatus | None, float]:
        """(latest status or None, seconds since it was received or inf), without waiting."""
        with self._status_lock:
            if self._status_received is None:
                return None, math.inf
            return self._status, time.monotonic() - self._status_received

    # --- operator presence (deadman) ---------------------------------------------------------------
    def send_heartbeat(self, operator_id: str) -> None:
        """One deadman heartbeat: a std_msgs/Header with ``frame_id = operator_id``."""
        if self._heartbeat_pub is None:
            self._heartbeat_pub = create_publisher(self.node, Header, names.OPERATOR_HEARTBEAT_TOPIC,
                                                   HEARTBEAT_QOS)   # canonical CDR
        self._heartbeat_pub.publish(Header(stamp=self.node.get_clock().now().to_msg(),
                                           frame_id=operator_id))

    def status(self, timeout: float = 5.0) -> SafetyStatus | None:
        """Latest safety status (waits up to ``timeout`` for the first one); None if none arrives."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._status_lock:
                if self._status is not None:
                    return self._status
            time.sleep(0.02)
        return None

    # --- execution ---------------------------------------------------------------------------------------
    def execute(self, plan_id: str, *, speed_scale: float = 1.0, dry_run: bool = False,
                record: bool = True,
                on_feedback: Callable[[ExecutePlan.Feedback], None] | None = None,
                timeout: float = 600.0, cancel_after: float | None = None,
                deadman_id: str = '', deadman_timeout: float = 0.0,
                heartbeat_rate: float = 10.0) -> ExecutionOutcome:
        """Execute a stored plan and wait for the result.

        ``cancel_after`` cancels the goal after that many seconds (operator cancel).
        ``deadman_id``: the executor holds the robot (OPERATOR_LOST) when this operator's
        heartbeat stops for ``deadman_timeout`` (0: the executor's default, 1 s). With
        ``heartbeat_rate`` > 0 this client beats itself while it waits (the CLI's ``--deadman``:
        a frozen or killed operator process, or a dropped link, stops the robot); with 0 the
        caller beats (:meth:`send_heartbeat`; the GUI does, while its browser answers).
        """
        goal = ExecutePlan.Goal(plan_id=plan_id, speed_scale=float(speed_scale),
                                dry_run=bool(dry_run), record=bool(record))
        return self._with_deadman(goal, deadman_id, deadman_timeout, heartbeat_rate,
                                  lambda: self._run_action(self._execute_client, names.EXECUTE_ACTION,
                                                           goal, on_feedback, timeout, cancel_after))

    def _with_deadman(self, goal, deadman_id: str, deadman_timeout: float, heartbeat_rate: float,
                      run: Callable[[], ExecutionOutcome]) -> ExecutionOutcome:
        """Fill the goal's ``deadman_*`` fields (when ``deadman_id``) and, with ``heartbeat_rate``
        > 0, beat from this client's node while ``run()`` waits for the result."""
        beat_timer = None
        if deadman_id:
            goal.deadman_topic, goal.deadman_id = names.OPERATOR_HEARTBEAT_TOPIC, deadman_id
            goal.deadman_timeout = float(deadman_timeout)
            if heartbeat_rate > 0:
                self.send_heartbeat(deadman_id)
                beat_timer = self.node.create_timer(1.0 / heartbeat_rate,
                                                    lambda: self.send_heartbeat(deadman_id))
        try:
            return run()
        finally:
            if beat_timer is not None:
                beat_timer.cancel()
                self.node.destroy_timer(beat_timer)

    # --- recovery (the robot still holds the arm; the base does not move) ---------------------------
    def resume(self, plan_id: str = '', **kwargs) -> ExecutionOutcome:
        """Continue the interrupted plan (default: the last executed one) from the nearest
        waypoint ahead; reset the monitor first. Keywords as for :meth:`recover_motion`."""
        return self.recover_motion(Recover.Goal.RESUME, plan_id=plan_id, **kwargs)

    def retreat(self, plan_id: str = '', **kwargs) -> ExecutionOutcome:
        """Go back along the executed part of the plan to its start (under the monitor's
        recovery rule, also right after an overload STOP)."""
        return self.recover_motion(Recover.Goal.RETREAT, plan_id=plan_id, **kwargs)

    def recover(self, to: str = '', joints: Sequence[float] = (), **kwargs) -> ExecutionOutcome:
        """Plan and follow a new limb path from where the limb is to the named pose ``to`` or
        the limb ``joints`` [rad], with the base fixed (UNREACHABLE when it cannot follow)."""
        return self.recover_motion(Recover.Goal.RECOVER, goal_pose=to, goal_joints=joints, **kwargs)

    def release(self, **kwargs) -> ExecutionOutcome:
        """The arm rests on the ground: open the gripper and back the hand away (NOT_RESTING
        while it is held up)."""
        return self.recover_motion(Recover.Goal.RELEASE, **kwargs)

    def recover_motion(self, mode: int, *, plan_id: str = '', goal_pose: str = '',
                       goal_joints: Sequence[float] = (), speed_scale: float = 1.0,
                       record: bool = True,
                       on_feedback: Callable[[Recover.Feedback], None] | None = None,
                       timeout: float = 600.0, cancel_after: float | None = None,
                       deadman_id: str = '', deadman_timeout: float = 0.0,
                       heartbeat_rate: float = 10.0) -> ExecutionOutcome:
        """One Recover goal (bioplan_msgs/action/Recover: RESUME, RETREAT, RECOVER, RELEASE).
        ``deadman_id``, ``deadman_timeout``, ``heartbeat_rate``: the operator deadman, as for
        :meth:`execute` (none by default)."""
        goal = Recover.Goal(mode=int(mode), plan_id=plan_id, goal_pose=goal_pose,
                            speed_scale=float(speed_scale), record=bool(record))
        goal.goal_joints = [float(v) for v in goal_joints]
        return self._with_deadman(goal, deadman_id, deadman_timeout, heartbeat_rate,
                                  lambda: self._run_action(self._recover_client, names.RECOVER_ACTION,
                                                           goal, on_feedback, timeout, cancel_after))

    def _run_action(self, client, name: str, goal, on_feedback, timeout: float,
                    cancel_after: float | None) -> ExecutionOutcome:
        if not client.wait_for_server(timeout_sec=10.0):
            raise OperatorError(f'action server {name} not available')
        feedback_count = 0

        def feedback(msg):
            nonlocal feedback_count
            feedback_count += 1
            if on_feedback is not None:
                on_feedback(msg.feedback)

        goal_handle = _wait(client.send_goal_async(goal, feedback_callback=feedback),
                            10.0, 'goal response')
        if not goal_handle.accepted:
            return ExecutionOutcome(False, None, 0, 0)
        result_future = goal_handle.get_result_async()
        if cancel_after is not None:
            if not _wait_done(result_future, cancel_after):
                _wait(goal_handle.cancel_goal_async(), 10.0, 'cancel response')
        response = _wait(result_future, timeout, 'execution result')
        return ExecutionOutcome(True, response.result, feedback_count, response.status)


def _wait_done(future, timeout: float) -> bool:
    done = threading.Event()
    future.add_done_callback(lambda _: done.set())
    return done.wait(timeout)


def _wait(future, timeout: float, what: str):
    if not _wait_done(future, timeout):
        raise OperatorError(f'no {what} within {timeout:.0f} s')
    if future.exception() is not None:
        raise OperatorError(f'{what} failed: {future.exception()}')
    return future.result()
