"""Executor node in a real process, driving the real mock Franka driver in another process.

The test process plays the rest of the graph through the same interfaces: it serves
/planner/get_plan with a limb plan computed by the biomech core, and it is the safety monitor
(graph_standins.FakeMonitor: a latched SafetyStatus heartbeat whose state and life the tests
control); test_executor_with_real_nodes.py runs the executor among the real planner, monitor
and recorder. What is checked: the robot-motion service and its codes, goal refusals and their
codes, dry runs, a full execution (trajectory streamed, driver follows to the goal, feedback,
plan topics), cancel, BUSY, and the aborts on STOP, FAULT, a dead monitor and a dead driver,
each with its code and a hold.

Reaction times are printed (cause -> hold seen on the command topic), not asserted: the bound
itself is proven on a simulated clock in test_executor_core.py.
"""
from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
import rclpy
from action_msgs.msg import GoalStatus
from graph_standins import FakeMonitor
from rclpy.executors import MultiThreadedExecutor
from trajectory_msgs.msg import JointTrajectory

from bioplan_msgs.action import ExecutePlan
from bioplan_msgs.msg import (ErrorCodes, FrankaRobotState, LimbTrajectory, RobotPlan,
                              SafetyStatus)
from bioplan_msgs.srv import GetPlan, PlanRobotMotion, StartRecording, StopRecording
from bioplan_safety import names
from bioplan_safety.ros.convert import (from_joint_trajectory, from_pose, joint_trajectory_msg,
                                        pose_msg)
from bioplan_safety.ros.lifecycle import BackgroundSpinner
from bioplan_safety.ros.qos import COMMAND_QOS, LATCHED_QOS, ROBOT_STATE_QOS
from bioplan_safety.names import SafetyState
from bioplan_safety.ros.rclpy_private import LockedActionClient
from bioplan_safety.biomech.model import JOINT_NAMES, ArmModel, grasp_pose_batch
from bioplan_safety.ros.processes import NodeProcess, wait_until
from bioplan_executor.execution.node_io import LatestMessage
from bioplan_safety.ros.services import code_name
from bioplan_safety.robot.panda import PandaModel

# Faster quasi-static limits than the paper's so that a run takes seconds, not minutes. Liveness
# timeouts doubled: on a shared machine under a full test load the Python driver can go silent
# while alive for about the default timeout (docs/decisions.md), and these tests are about codes
# and holds; the reaction with the default timeouts is proven in test_executor_core.py and
# measured by the fault drills.
EXECUTOR_ARGS = [
    '--ros-args', '-p', 'startup_wait:=0.5', '-p', 'plan_fetch_timeout:=2.0', '-p', 'service_timeout:=1.0',
    '-p', 'driver_timeout:=0.5', '-p', 'monitor_timeout:=0.4',
    '-p', 'max_approach_distance:=3.0',
    '-p', 'robot.max_grasp_speed:=0.15', '-p', 'robot.max_grasp_angular_speed:=0.75',
    '-p', 'robot.joint_speed_fraction:=0.5']
DRIVER_ARGS = ['--ros-args', '-p', 'seed:=3', '-p', 'tau_noise_std:=0.0']
GOAL_THETA = (0.8, 0.0, 0.0, 0.0, 0.0)   # shoulder flexion from rest: a short, reachable lift
MARGIN = 0.42


def limb_plan(plan_id: str, side: str = 'right', n: int = 6, goal=GOAL_THETA) -> LimbTrajectory:
    """A limb plan as the planner would store it, from the biomech core (rest -> goal)."""
    arm = ArmModel.default(side)
    thetas = np.linspace(0.0, 1.0, n)[:, None] * np.asarray(goal)[None, :]
    msg = LimbTrajectory()
    msg.header.frame_id = names.WORLD_FRAME
    msg.plan_id = plan_id
    msg.side = side
    msg.force_model = 'min_reaction'
    msg.planner = 'test'
    msg.trajectory = joint_trajectory_msg(JOINT_NAMES, np.arange(n, dtype=float), thetas)
    msg.grasp_poses = [pose_msg(M) for M in grasp_pose_batch(arm, thetas)]
    msg.force_margins = [MARGIN] * n
    msg.min_force_margin = MARGIN
    return msg


class FakeRecorder:
    """The recorder's services; remembers every start and stop."""

    def __init__(self, node):
        self.node = node
        self.calls = []
        self.services = []

    def enable(self, on: bool):
        if on and not self.services:
            self.services = [self.node.create_service(StartRecording, names.RECORDER_START_SERVICE, self._start),
                             self.node.create_service(StopRecording, names.RECORDER_STOP_SERVICE, self._stop)]
        elif not on:
            for service in self.services:
                self.node.destroy_service(service)
            self.services = []

    def _start(self, request, response):
        run_id = f'run{len(self.calls)}'
        self.calls.append(('start', run_id))
        response.success, response.run_id, response.bag_path = True, run_id, f'/bags/{run_id}/{run_id}_0.mcap'
        return response

    def _stop(self, request, response):
        run_id = self.calls[-1][1] if self.calls else ''
        self.calls.append(('stop', run_id))
        response.success, response.run_id, response.bag_path = True, run_id, f'/bags/{run_id}/{run_id}_0.mcap'
        return response


class Graph:
    """Test-side node + the executor and driver processes."""

    def __init__(self, tmp_path):
        self.tmp = tmp_path
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('test_executor_graph', context=self.context)
        self.poll_node = rclpy.create_node('_test_executor_poll', context=self.context)
        executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        executor.add_node(self.node)
        self.spinner = BackgroundSpinner(executor)
        self.plans: dict = {}
        self.planner_service = None
        self.serve_plans(True)
        self.monitor = FakeMonitor(self.node, margin=MARGIN)
        self.recorder = FakeRecorder(self.node)
        self.commands = []   # (monotonic receive time, JointTrajectory)
        self.node.create_subscription(JointTrajectory, names.TRAJECTORY_TOPIC,
                                      lambda m: self.commands.append((time.monotonic(), m)), COMMAND_QOS)
        self.latched = {}
        self.state = LatestMessage(self.poll_node, FrankaRobotState, names.ROBOT_STATE_TOPIC, ROBOT_STATE_QOS)
        self.plan_client = self.node.create_client(PlanRobotMotion, names.PLAN_ROBOT_SERVICE)
        self.action = LockedActionClient(self.node, ExecutePlan, names.EXECUTE_ACTION)
        self.processes = {}
        self.panda = PandaModel.load()

    # --- processes ---------------------------------------------------------------------------
    def start_driver(self):
        self.processes['driver'] = NodeProcess('bioplan_executor', 'mock_franka_driver', DRIVER_ARGS,
                                               log_path=self.tmp / f'driver_{len(self.processes)}.log').start()
        assert wait_until(lambda: self.q() is not None and self.state_age() < 0.05, 30.0), 'driver not up'

    def start_executor(self):
        self.processes['executor'] = NodeProcess('bioplan_executor', 'executor', EXECUTOR_ARGS,
                                                 log_path=self.tmp / 'executor.log').start()
        assert self.plan_client.wait_for_service(timeout_sec=30.0), 'executor service not up'
        assert self.action.wait_for_server(timeout_sec=10.0), 'executor action not up'

    def stop(self):
        self.monitor.kill()
        for process in reversed(list(self.processes.values())):
            process.stop(timeout=10.0)
        for name, process in self.processes.items():
            print(f'----- {name} (exit {process.returncode()}) -----\n{process.log_text()[-3000:]}')
        self.spinner.stop()
        self.poll_node.destroy_node()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    # --- planner stand-in -------------------------------------------------------------------------
    def serve_plans(self, on: bool):
        if on and self.planner_service is None:
            self.planner_service = self.node.create_service(GetPlan, names.GET_PLAN_SERVICE, self._get_plan)
        elif not on and self.planner_service is not None:
            self.node.destroy_service(self.planner_service)
            self.planner_service = None

    def _get_plan(self, request, response):
        plan = self.plans.get(request.plan_id)
        response.success = plan is not None
        response.error_code = ErrorCodes.SUCCESS if plan is not None else ErrorCodes.UNKNOWN_PLAN
        response.message = 'ok' if plan is not None else f'no plan {request.plan_id!r}'
        if plan is not None:
            response.trajectory = plan
        return response

    # --- robot state ---------------------------------------------------------------------------------
    def q(self):
        self.state.poll()
        msg, _ = self.state.latest()
        return None if msg is None else np.array(msg.measured_joint_state.position)

    def dq(self):
        self.state.poll()
        msg, _ = self.state.latest()
        return np.array(msg.measured_joint_state.velocity)

    def state_age(self):
        self.state.poll()
        return self.state.latest()[1]

    # --- calls -----------------------------------------------------------------------------------------
    def plan_robot(self, plan_id, seed=1, max_samples=0, time_budget=0.0, timeout=60.0):
        future = self.plan_client.call_async(PlanRobotMotion.Request(
            plan_id=plan_id, seed=seed, max_samples=max_samples, time_budget=time_budget))
        assert wait_until(future.done, timeout), 'plan_robot_motion did not answer'
        return future.result()

    def new_plan(self, plan_id) -> RobotPlan:
        self.plans[plan_id] = limb_plan(plan_id)
        response = self.plan_robot(plan_id)
        assert response.success, response.message
        # An idle mock driver places its robot at a new plan's start when the plan arrives.
        q_start = np.array(response.robot_plan.joint_trajectory.points[0].positions)
        wait_until(lambda: np.max(np.abs(self.q() - q_start)) < 1e-6, 2.0)
        return response.robot_plan

    def execute(self, plan_id, **goal) -> 'Run':
        return Run(self.action, ExecutePlan.Goal(plan_id=plan_id, **goal))


class Run:
    """One goal: feedback collected, cancel, result."""

    def __init__(self, client, goal):
        self.feedback = []
        self.sent = time.monotonic()
        self._goal_future = client.send_goal_async(
            goal, feedback_callback=lambda m: self.feedback.append((time.monotonic(), m.feedback)))
        assert wait_until(self._goal_future.done, 10.0), 'no goal response'
        self.handle = self._goal_future.result()
        assert self.handle.accepted, 'the executor accepts every goal (refusals come as results)'
        self._result_future = self.handle.get_result_async()

    def wait_progress(self, fraction, timeout=30.0):
        assert wait_until(lambda: self.feedback and self.feedback[-1][1].progress >= fraction, timeout), \
            f'progress {fraction} not reached'

    def cancel(self):
        future = self.handle.cancel_goal_async()
        assert wait_until(future.done, 10.0)
        return future.result()

    def result(self, timeout=60.0):
        assert wait_until(self._result_future.done, timeout), 'no result'
        response = self._result_future.result()
        self.finished = time.monotonic()
        return response.status, response.result


@pytest.fixture(scope='module')
def graph(tmp_path_factory):
    g = Graph(tmp_path_factory.mktemp('executor_graph'))
    try:
        g.start_driver()
        g.start_executor()
        yield g
    finally:
        g.stop()


def code_of(result) -> str:
    return code_name(result.error_code)


def assert_at_rest(graph, window=0.3):
    q0 = graph.q()
    time.sleep(window)
    q1 = graph.q()
    assert np.max(np.abs(q1 - q0)) < 1e-4, f'robot still moving: {np.max(np.abs(q1 - q0))} rad in {window} s'
    assert np.max(np.abs(graph.dq())) < 1e-3


def holds_after(graph, t):
    return [(tt, m) for tt, m in graph.commands if tt >= t and len(m.points) <= 1]


# ------------------------------------------------------------------------------------------------------
def test_state_constants_match_the_message():
    assert tuple(SafetyState) == (SafetyStatus.OK, SafetyStatus.WARN, SafetyStatus.STOP,
                                  SafetyStatus.FAULT)


def test_execute_without_a_live_monitor_is_refused(graph):
    graph.monitor.kill()
    graph.new_plan('no-monitor')
    q_before = graph.q()
    status, result = graph.execute('no-monitor').result()
    assert status == GoalStatus.STATUS_ABORTED
    assert code_of(result) == 'NO_MONITOR' and not result.success, result.message
    assert result.final_safety_state == SafetyStatus.FAULT   # no live monitor: not known to be safe
    np.testing.assert_allclose(graph.q(), q_before, atol=1e-6)

    # A monitor that was alive but went silent is no monitor either.
    graph.monitor.start()
    time.sleep(0.3)
    graph.monitor.kill()
    time.sleep(0.5)
    status, result = graph.execute('no-monitor').result()
    assert code_of(result) == 'NO_MONITOR', result.message
    assert 'ms ago' in result.message


def test_robot_motion_service(graph):
    graph.plans['svc'] = limb_plan('svc')
    for request, code in ((dict(plan_id=''), 'INVALID_ARGUMENT'),
                          (dict(plan_id='svc', max_samples=-3), 'INVALID_ARGUMENT'),
                          (dict(plan_id='svc', time_budget=math.nan), 'INVALID_ARGUMENT'),
                          (dict(plan_id='svc', time_budget=-1.0), 'INVALID_ARGUMENT'),
                          (dict(plan_id='not-there'), 'UNKNOWN_PLAN')):
        response = graph.plan_robot(**request)
        assert not response.success and code_name(response.error_code) == code, (request, response.message)

    latched = []
    response = graph.plan_robot('svc', seed=4)
    assert response.success, response.message
    plan = response.robot_plan
    assert plan.plan_id == 'svc' and plan.base_pose.header.frame_id == names.WORLD_FRAME
    joints, times, q, dq = from_joint_trajectory(plan.joint_trajectory)
    assert tuple(joints) == graph.panda.joint_names and len(times) >= 6
    assert times[0] == 0.0 and np.all(np.diff(times) > 0)
    assert np.all(q >= graph.panda.q_min) and np.all(q <= graph.panda.q_max)
    np.testing.assert_allclose(dq[0], 0.0)
    np.testing.assert_allclose(dq[-1], 0.0)
    # The robot carries the grasp where the limb plan says: wMb bMe(q) eMg = wMg at both ends.
    wMb, eMg = from_pose(plan.base_pose.pose), from_pose(plan.hand_to_grasp)
    limb = graph.plans['svc']
    for k, pose in ((0, limb.grasp_poses[0]), (-1, limb.grasp_poses[-1])):
        wMg = wMb @ graph.panda.tcp_pose(q[k]) @ eMg
        np.testing.assert_allclose(wMg[:3, 3], from_pose(pose)[:3, 3], atol=1.5e-3)
    assert plan.max_ik_position_error <= 1e-3 and plan.samples_tried >= 1
    # Same seed, same plan.
    again = graph.plan_robot('svc', seed=4).robot_plan
    assert again.base_pose.pose == plan.base_pose.pose
    # The RobotPlan is latched on /bioplan/robot_plan: a late subscriber gets it.
    sub = graph.node.create_subscription(RobotPlan, names.ROBOT_PLAN_TOPIC, latched.append, LATCHED_QOS)
    assert wait_until(lambda: latched, 10.0), 'robot plan not latched'
    graph.node.destroy_subscription(sub)
    assert latched[-1].plan_id == 'svc'


def test_unreachable_limb_path_says_why(graph):
    # Arm swung over the head: the grasp path is longer than the Panda can follow from one base.
    graph.plans['far'] = limb_plan('far', goal=(math.pi, 0.0, 0.0, 0.0, 0.0), n=8)
    response = graph.plan_robot('far', max_samples=5)
    assert not response.success and code_name(response.error_code) == 'UNREACHABLE', response.message
    plan = response.robot_plan
    assert plan.samples_tried == 5
    assert (plan.rejected_ik + plan.rejected_joint_limits + plan.rejected_collision
            + plan.rejected_discontinuity) == 5
    status, result = graph.execute('far').result()
    assert code_of(result) == 'NO_ROBOT_PLAN', result.message


def test_robot_motion_service_without_planner_is_not_ready(graph):
    graph.plans['gone'] = limb_plan('gone')
    graph.serve_plans(False)
    try:
        time.sleep(0.5)
        response = graph.plan_robot('gone')
        assert not response.success and code_name(response.error_code) == 'NOT_READY', response.message
    finally:
        graph.serve_plans(True)


def test_goal_refusals_come_with_codes(graph):
    graph.monitor.start()
    graph.plans['limb-only'] = limb_plan('limb-only')
    graph.new_plan('ok')
    cases = [(dict(plan_id=''), 'INVALID_ARGUMENT'),
             (dict(plan_id='ok', speed_scale=1.5), 'INVALID_ARGUMENT'),
             (dict(plan_id='ok', speed_scale=-0.2), 'INVALID_ARGUMENT'),
             (dict(plan_id='ok', speed_scale=math.nan), 'INVALID_ARGUMENT'),
             (dict(plan_id='nobody-knows'), 'UNKNOWN_PLAN'),
             (dict(plan_id='limb-only'), 'NO_ROBOT_PLAN')]
    for goal, code in cases:
        status, result = graph.execute(**goal).result()
        assert status == GoalStatus.STATUS_ABORTED and code_of(result) == code, (goal, result.message)
        assert result.message
    # Record asked, no recorder in the graph: refused before any motion.
    graph.recorder.enable(False)
    q_before = graph.q()
    status, result = graph.execute('ok', record=True).result()
    assert code_of(result) == 'RECORDER_FAILED', result.message
    np.testing.assert_allclose(graph.q(), q_before, atol=1e-6)


def test_latched_stop_is_refused_until_reset(graph):
    graph.new_plan('latched')
    graph.monitor.start(SafetyStatus.STOP, 'overload')
    try:
        time.sleep(0.2)
        status, result = graph.execute('latched').result()
        assert code_of(result) == 'SAFETY_STOP' and 'reset' in result.message
        assert result.final_safety_state == SafetyStatus.STOP
    finally:
        graph.monitor.set(SafetyStatus.OK, '')
        time.sleep(0.2)


def test_dry_run_checks_and_does_not_move(graph):
    graph.monitor.start()
    graph.new_plan('dry')
    time.sleep(0.3)
    q_before = graph.q()
    n_commands = len(graph.commands)
    status, result = graph.execute('dry', dry_run=True, speed_scale=0.5).result()
    assert status == GoalStatus.STATUS_SUCCEEDED and result.success, result.message
    assert 'dry run' in result.message
    assert len(graph.commands) == n_commands, 'a dry run sent a trajectory'
    np.testing.assert_allclose(graph.q(), q_before, atol=1e-6)


def test_execution_streams_and_the_driver_follows(graph):
    graph.monitor.start()
    robot_plan = graph.new_plan('run')
    _, times, q_plan, _ = from_joint_trajectory(robot_plan.joint_trajectory)
    n_commands = len(graph.commands)
    graph.recorder.enable(True)
    n_calls = len(graph.recorder.calls)
    run = graph.execute('run', speed_scale=0.8, record=True)
    status, result = run.result()
    assert status == GoalStatus.STATUS_SUCCEEDED and result.success, result.message
    assert code_of(result) == 'SUCCESS'
    # Recorded: started before, stopped after (record_tail later), the run id in the result.
    assert graph.recorder.calls[n_calls:] == [('start', result.run_id), ('stop', result.run_id)]
    assert result.bag_path.endswith(f'{result.run_id}_0.mcap')
    # One trajectory: the measured start, then every plan waypoint at its scaled time.
    sent = [m for _, m in graph.commands[n_commands:]]
    assert len(sent) == 1
    _, t_cmd, q_cmd, _ = from_joint_trajectory(sent[0])
    np.testing.assert_allclose(q_cmd[1:], q_plan, atol=1e-12)
    np.testing.assert_allclose((t_cmd[1:] - t_cmd[1]) * 0.8, times, atol=1e-6)
    # The driver followed: the robot is at the plan's last waypoint, at rest.
    np.testing.assert_allclose(graph.q(), q_plan[-1], atol=0.01)
    assert_at_rest(graph)
    # The whole nominal duration passed before success was declared.
    assert result.duration >= t_cmd[-1]
    assert result.min_margin == pytest.approx(MARGIN)
    assert result.final_safety_state == SafetyStatus.OK
    # Feedback: about feedback_rate per second, progress monotone to 1, the monitor's state.
    fb = [m for _, m in run.feedback]
    assert len(fb) >= 0.5 * 10 * t_cmd[-1]
    progress = np.array([m.progress for m in fb])
    assert np.all(np.diff(progress) >= 0) and progress[-1] == pytest.approx(1.0)
    waypoints = np.array([m.waypoint for m in fb])
    assert np.all(np.diff(waypoints) >= 0) and waypoints[-1] == len(times) - 1
    assert all(m.waypoint_count == len(times) for m in fb)
    assert all(m.safety_state == SafetyStatus.OK and m.margin == pytest.approx(MARGIN) for m in fb)
    # The executed plans are latched for the monitor, the driver and the recorder.
    got = {}
    subs = [graph.node.create_subscription(t, topic, lambda m, k=topic: got.__setitem__(k, m), LATCHED_QOS)
            for t, topic in ((LimbTrajectory, names.LIMB_PLAN_TOPIC), (RobotPlan, names.ROBOT_PLAN_TOPIC))]
    assert wait_until(lambda: len(got) == 2, 10.0)
    for sub in subs:
        graph.node.destroy_subscription(sub)
    assert got[names.LIMB_PLAN_TOPIC].plan_id == 'run' and got[names.ROBOT_PLAN_TOPIC].plan_id == 'run'


def test_second_goal_is_busy_and_cancel_holds(graph):
    graph.monitor.start()
    graph.new_plan('long')
    q_goal = from_joint_trajectory(graph.plan_robot('long').robot_plan.joint_trajectory)[2][-1]
    first = graph.execute('long', speed_scale=0.3)
    first.wait_progress(0.3)
    status, second = graph.execute('long').result()
    assert status == GoalStatus.STATUS_ABORTED and code_of(second) == 'BUSY', second.message
    # Stage 3 would compete with the supervisor for the CPU: refused while a run is on.
    busy = graph.plan_robot('long')
    assert not busy.success and code_name(busy.error_code) == 'BUSY', busy.message
    t_cancel = time.monotonic()
    first.cancel()
    status, result = first.result()
    assert status == GoalStatus.STATUS_CANCELED and code_of(result) == 'CANCELED', result.message
    holds = holds_after(graph, t_cancel)
    assert holds, 'no hold after the cancel'
    print(f'cancel -> hold on the command topic: {1e3 * (holds[0][0] - t_cancel):.0f} ms')
    assert 'at rest' in result.message
    assert_at_rest(graph)
    assert np.max(np.abs(graph.q() - q_goal)) > 0.05, 'the cancel did not stop the motion early'


def _abort_drill(graph, plan_id, cause, expected, speed=0.4, restore=None):
    graph.monitor.start()
    graph.new_plan(plan_id)
    graph.recorder.enable(True)
    n_calls = len(graph.recorder.calls)
    run = graph.execute(plan_id, speed_scale=speed, record=True)
    run.wait_progress(0.35)
    t_cause = time.monotonic()
    cause()
    try:
        status, result = run.result()
    finally:
        if restore is not None:
            restore()
    assert status == GoalStatus.STATUS_ABORTED and code_of(result) == expected, result.message
    # the recording is finished in every outcome
    assert [c[0] for c in graph.recorder.calls[n_calls:]] == ['start', 'stop'] and result.run_id
    holds = holds_after(graph, t_cause)
    assert holds, f'no hold after {expected}'
    print(f'{expected}: cause -> hold {1e3 * (holds[0][0] - t_cause):.0f} ms, '
          f'cause -> result {1e3 * (run.finished - t_cause):.0f} ms')
    return result, holds


def test_safety_stop_aborts_and_holds(graph):
    result, holds = _abort_drill(graph, 'stop', lambda: graph.monitor.set(SafetyStatus.STOP, 'limit crossed'),
                                 'SAFETY_STOP',
                                 restore=lambda: (time.sleep(0.5), graph.monitor.set(SafetyStatus.OK, '')))
    assert 'limit crossed' in result.message
    assert result.final_safety_state == SafetyStatus.STOP
    assert_at_rest(graph)


def test_monitor_fault_with_live_driver_is_safety_fault(graph):
    result, _ = _abort_drill(graph, 'fault', lambda: graph.monitor.set(SafetyStatus.FAULT, 'NaN in tau_J'),
                             'SAFETY_FAULT',
                             restore=lambda: (time.sleep(0.5), graph.monitor.set(SafetyStatus.OK, '')))
    assert 'NaN in tau_J' in result.message


def test_dead_monitor_aborts_with_no_monitor(graph):
    result, holds = _abort_drill(graph, 'dead-monitor', graph.monitor.kill, 'NO_MONITOR')
    # The hold is one point at rest (a smooth stop from the measured state).
    hold = holds[0][1]
    assert len(hold.points) == 1
    assert_at_rest(graph)
    assert result.final_safety_state == SafetyStatus.FAULT


def test_dead_driver_aborts_with_driver_stale(graph):
    driver = graph.processes['driver']
    result, _ = _abort_drill(graph, 'dead-driver', driver.kill, 'DRIVER_STALE')
    assert 'robot driver stale' in result.message
    # Without a driver nothing can move: refused before motion.
    status, refused = graph.execute('dead-driver').result()
    assert code_of(refused) == 'DRIVER_STALE', refused.message
    graph.start_driver()   # later tests (if any) get a robot again


def test_sigint_mid_run_holds_and_exits_cleanly(graph):
    graph.monitor.start()
    graph.new_plan('sigint')
    run = graph.execute('sigint', speed_scale=0.4)
    run.wait_progress(0.3)
    executor = graph.processes['executor']
    t_signal = time.monotonic()
    executor.signal(signal.SIGINT)
    executor.popen.wait(timeout=15.0)
    assert executor.returncode() == 0, executor.log_text()[-2000:]
    holds = holds_after(graph, t_signal)
    assert holds, 'no hold when the executor was stopped mid-run'
    print(f'SIGINT -> hold {1e3 * (holds[0][0] - t_signal):.0f} ms')
    assert_at_rest(graph)


@pytest.mark.parametrize('value', ['monitor_timeout:=-1.0', 'supervise_rate:=0.0', 'robot.sigma:=[1.0,2.0]'])
def test_bad_parameter_stops_the_node_with_a_message(tmp_path, value):
    process = NodeProcess('bioplan_executor', 'executor', ['--ros-args', '-p', value],
                          log_path=tmp_path / 'bad.log').start()
    try:
        process.popen.wait(timeout=60.0)
    finally:
        process.stop()
    assert process.returncode() == 1
    name = value.split(':=')[0].split('.')[-1]
    assert name in process.log_text(), process.log_text()
