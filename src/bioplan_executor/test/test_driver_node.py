"""Mock Franka driver node in a real process: rate and stamps, trajectory following, the torque
round trip against the biomech core, stops and the watchdog, fault injection, parameter checks."""
from __future__ import annotations

import collections
import threading
import time

import numpy as np
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from trajectory_msgs.msg import JointTrajectory

from bioplan_msgs.msg import (FrankaRobotState, LimbTrajectory, ReactionForces,
                              RobotPlan, SafetyStatus, ZeroJacobian)
from geometry_msgs.msg import WrenchStamped
from bioplan_safety import biomech
from bioplan_safety import names
from bioplan_safety.ros.convert import (from_pose, from_vector3, from_wrench, joint_trajectory_msg,
                                        pose_msg, stamp_to_ns)
from bioplan_safety.ros.qos import COMMAND_QOS, LATCHED_QOS, ROBOT_STATE_QOS
from bioplan_safety.ros.processes import wait_until
from bioplan_safety.robot.panda import ARM_JOINT_NAMES, PandaModel, default_hand_to_grasp

DRIVER = ('bioplan_executor', 'mock_franka_driver')
MOVE, IDLE, REFLEX, USER_STOPPED = (FrankaRobotState.ROBOT_MODE_MOVE, FrankaRobotState.ROBOT_MODE_IDLE,
                                    FrankaRobotState.ROBOT_MODE_REFLEX,
                                    FrankaRobotState.ROBOT_MODE_USER_STOPPED)


@pytest.fixture(scope='module')
def panda():
    return PandaModel.load()


def start_driver(node_process, **params):
    args = ['--ros-args']
    base = {'seed': 11, 'tau_noise_std': 0.0}
    base.update(params)
    for k, v in base.items():
        if isinstance(v, bool):
            v = 'true' if v else 'false'
        elif isinstance(v, (list, tuple)):
            v = '[' + ','.join(repr(float(x)) for x in v) + ']'
        args += ['-p', f'{k}:={v}']
    return node_process(*DRIVER, *args)


class Decoded:
    """Messages received raw (the callback only appends bytes, so this Python subscriber keeps up
    with 1 kHz) and deserialised on first access from the test thread."""

    def __init__(self, msg_type, maxlen=5000):
        self.msg_type = msg_type
        self._raw = collections.deque()
        self._msgs = collections.deque(maxlen=maxlen)

    def append(self, raw: bytes) -> None:   # executor thread
        self._raw.append(raw)

    def _decode(self) -> None:
        from rclpy.serialization import deserialize_message
        while self._raw:
            self._msgs.append(deserialize_message(self._raw.popleft(), self.msg_type))

    def __len__(self):
        self._decode()
        return len(self._msgs)

    def __iter__(self):
        self._decode()
        return iter(list(self._msgs))

    def __getitem__(self, i):
        self._decode()
        return self._msgs[i]

    def clear(self) -> None:
        self._decode()
        self._msgs.clear()


class Probe:
    """Test-side subscriptions to everything the driver publishes, and its inputs."""

    def __init__(self, node):
        self.node = node
        self.states = Decoded(FrankaRobotState)
        self.jacobians = Decoded(ZeroJacobian)
        self.true_wrenches = Decoded(WrenchStamped, 2000)
        self.reactions = Decoded(ReactionForces, 500)
        for msg_type, topic, store in (
                (FrankaRobotState, names.ROBOT_STATE_TOPIC, self.states),
                (ZeroJacobian, names.ZERO_JACOBIAN_TOPIC, self.jacobians),
                (WrenchStamped, '/mock_franka_driver/true_wrench', self.true_wrenches),
                (ReactionForces, '/mock_franka_driver/true_reactions', self.reactions)):
            node.create_subscription(msg_type, topic, lambda raw, d=store: d.append(raw),
                                     ROBOT_STATE_QOS, raw=True)
        self.traj_pub = node.create_publisher(JointTrajectory, names.TRAJECTORY_TOPIC, COMMAND_QOS)
        self.status_pub = node.create_publisher(SafetyStatus, names.SAFETY_STATUS_TOPIC, LATCHED_QOS)
        self.robot_plan_pub = node.create_publisher(RobotPlan, names.ROBOT_PLAN_TOPIC, LATCHED_QOS)
        self.limb_plan_pub = node.create_publisher(LimbTrajectory, names.LIMB_PLAN_TOPIC,
                                                   LATCHED_QOS)
        self.param_client = node.create_client(SetParameters, '/mock_franka_driver/set_parameters')
        self.start_ns = None

    def robot_time_now(self) -> float:
        """The driver's robot time (`time` field) corresponding to this moment (same clock)."""
        if self.start_ns is None:
            m = self.states[-1]
            self.start_ns = stamp_ns(m) - m.time * 1e9
        return (self.node.get_clock().now().nanoseconds - self.start_ns) * 1e-9

    def states_after(self, t, n, timeout=10.0):
        """At least n states sampled after robot time t, in sample order."""
        assert wait_until(lambda: sum(m.time > t for m in self.states) >= n, timeout), \
            f'fewer than {n} robot states after t = {t:.3f} s'
        return sorted((m for m in self.states if m.time > t), key=lambda m: m.time)

    def wait_ready(self, timeout=20.0):
        assert wait_until(lambda: len(self.states) > 5 and self.traj_pub.get_subscription_count() > 0
                          and self.param_client.service_is_ready(), timeout), 'driver not up'

    def latest(self) -> FrankaRobotState:
        return self.states[-1]

    def wait_state(self, predicate, timeout=20.0):
        """Wait for a state received from now on that satisfies predicate; return the first."""
        self.states.clear()
        found = []

        def check():
            for m in list(self.states):
                if predicate(m):
                    found.append(m)
                    return True
            return False
        assert wait_until(check, timeout), 'no robot state matched'
        return found[0]

    def send_trajectory(self, times, positions, velocities=None, names=ARM_JOINT_NAMES):
        self.traj_pub.publish(joint_trajectory_msg(names, times, np.asarray(positions),
                                                   None if velocities is None
                                                   else np.asarray(velocities)))

    def send_status(self, state, reason=''):
        self.status_pub.publish(SafetyStatus(state=state, reason=reason))

    def set_params(self, **values):
        params = [Parameter(k.replace('__', '.'), value=v).to_parameter_msg()
                  for k, v in values.items()]
        future = self.param_client.call_async(SetParameters.Request(parameters=params))
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        assert done.wait(10.0), 'set_parameters did not answer'
        return future.result().results


def q_of(msg):
    return np.array(msg.measured_joint_state.position)


def stamp_ns(msg):
    return stamp_to_ns(msg.header.stamp)


# ---------------------------------------------------------------------------------------------
def test_publishes_state_and_jacobian_at_rate(node_process, ros_node, panda):
    driver = start_driver(node_process, rate_hz=1000.0)
    probe = Probe(ros_node)
    probe.wait_ready()
    probe.states.clear()
    probe.jacobians.clear()
    assert wait_until(lambda: len(probe.states) >= 1000 and len(probe.jacobians) >= 1000, 30.0), \
        f'received {len(probe.states)} states and {len(probe.jacobians)} Jacobians in 30 s'
    states, jacs = list(probe.states), list(probe.jacobians)
    stamps = np.array([stamp_ns(m) for m in states])
    assert np.all(np.diff(stamps) > 0)
    # the samples are 1 ms apart (stamps are data; the median ignores scheduling hiccups)
    assert np.median(np.diff(stamps)) == pytest.approx(1e6, rel=0.05)
    by_stamp = {stamp_ns(j): j for j in jacs}
    paired = [(s, by_stamp[stamp_ns(s)]) for s in states if stamp_ns(s) in by_stamp]
    # Every Jacobian shares its state's stamp; only messages this subscriber lost stay unpaired
    # (a stamp mismatch would leave all of them unpaired).
    assert len(paired) > 0.5 * min(len(states), len(jacs))
    assert all(np.array_equal(np.array(j.q), q_of(s)) for s, j in paired)
    s, j = paired[len(paired) // 2]
    q = q_of(s)
    assert np.array_equal(np.array(j.q), q) and j.end_effector_frame == 'panda_hand_tcp'
    J = np.array(j.zero_jacobian).reshape((6, 7), order='F')
    assert np.allclose(J, panda.zero_jacobian(q), atol=1e-12)
    M = from_pose(s.o_t_ee.pose)
    assert np.allclose(M, panda.tcp_pose(q), atol=1e-9)
    assert list(s.measured_joint_state.name) == list(ARM_JOINT_NAMES)
    assert np.allclose(s.measured_joint_state.effort, panda.gravity_torques(q), atol=1e-9)
    assert s.robot_mode == IDLE and s.header.frame_id == 'panda_link0'
    assert driver.alive()
    assert driver.stop() == 0


def test_follows_trajectory_in_commanded_time(node_process, ros_node, panda):
    # 100 Hz so that this Python subscriber keeps up and sees every sample of the motion
    start_driver(node_process, rate_hz=100.0, **{'load.enabled': False})
    probe = Probe(ros_node)
    probe.wait_ready()
    q0 = q_of(probe.latest())
    q1 = q0 + np.array([0.3, -0.2, 0.2, 0.3, -0.3, 0.2, 0.4])
    mid = 0.5 * (q0 + q1)
    v_mid = (q1 - q0) / 1.5 * 1.2
    assert all(m.robot_mode == IDLE for m in list(probe.states))
    probe.send_trajectory([0.75, 1.5], [mid, q1], [v_mid, np.zeros(7)])
    assert wait_until(lambda: any(m.robot_mode == MOVE for m in list(probe.states))
                      and probe.latest().robot_mode == IDLE, 15.0)
    seq = list(probe.states)   # not cleared: IDLE samples from before the command come first
    i_move = next(i for i, m in enumerate(seq) if m.robot_mode == MOVE)
    i_done = next(i for i in range(i_move, len(seq)) if seq[i].robot_mode == IDLE)
    assert i_move >= 1
    done = seq[i_done]
    duration = (stamp_ns(done) - stamp_ns(seq[i_move])) * 1e-9
    # the first MOVE / IDLE samples come at most one sample gap after the true start / end
    gap_start = (stamp_ns(seq[i_move]) - stamp_ns(seq[i_move - 1])) * 1e-9
    gap_end = (stamp_ns(done) - stamp_ns(seq[i_done - 1])) * 1e-9
    assert 1.5 - gap_start - 0.005 <= duration <= 1.5 + gap_end + 0.005
    assert np.allclose(q_of(done), q1, atol=1e-9)
    assert np.allclose(done.desired_joint_state.position, q1, atol=1e-9)
    assert np.allclose(done.measured_joint_state.velocity, 0.0)


def holding_plan(panda, theta, q):
    """RobotPlan + LimbTrajectory whose hand at q holds the default right arm at theta."""
    arm = biomech.ArmModel.default('right')
    eMg = default_hand_to_grasp('right', 0.3, (0.01, -0.02, 0.03))   # grasp point off the TCP
    wMg = biomech.grasp_pose(arm, theta)
    wMb = wMg @ np.linalg.inv(eMg) @ np.linalg.inv(panda.tcp_pose(q))
    plan = RobotPlan(plan_id='test_plan')
    plan.base_pose.header.frame_id = names.WORLD_FRAME
    plan.base_pose.pose = pose_msg(wMb)
    plan.hand_to_grasp = pose_msg(eMg)
    plan.joint_trajectory = joint_trajectory_msg(ARM_JOINT_NAMES, [0.0], q[None, :])
    limb = LimbTrajectory(plan_id='test_plan', side='right', force_model='balanced')
    limb.trajectory = joint_trajectory_msg(biomech.JOINT_NAMES, [0.0], np.asarray(theta)[None, :])
    return plan, limb, arm, wMb, eMg


def test_tau_round_trip_recovers_the_simulated_wrench(node_process, ros_node, panda):
    std = 0.05
    start_driver(node_process, rate_hz=500.0, tau_noise_std=std, ground_truth_decimation=1)
    probe = Probe(ros_node)
    probe.wait_ready()
    theta = np.radians([60.0, 20.0, 0.0, 45.0, 10.0])
    q = panda.q_neutral + np.array([0.1, 0.2, -0.1, 0.3, 0.0, -0.2, 0.1])
    plan, limb, arm, wMb, eMg = holding_plan(panda, theta, q)
    probe.limb_plan_pub.publish(limb)
    probe.robot_plan_pub.publish(plan)   # the driver places the idle robot at q: the hand holds
    assert wait_until(lambda: probe.true_wrenches and np.linalg.norm(
        from_vector3(probe.true_wrenches[-1].wrench.force)) > 10.0, 15.0), 'arm never attached'
    probe.states.clear()
    probe.jacobians.clear()
    assert wait_until(lambda: len(probe.states) > 300 and len(probe.jacobians) > 300, 20.0)
    # what the arm must do to the robot, computed here from the biomech core
    rx = biomech.solve_reactions(arm, theta, 'min_reaction')
    bRw = wMb[:3, :3].T
    f = -(bRw @ rx.wrench[:3])
    G_b = (np.linalg.inv(wMb) @ np.append(biomech.arm_points(arm, theta)['grasp'], 1.0))[:3]
    bMe = panda.tcp_pose(q)
    expected = np.concatenate([f, -(bRw @ rx.wrench[3:]) + np.cross(G_b - bMe[:3, 3], f)])
    jac = {stamp_ns(j): j for j in probe.jacobians}
    errors = []
    for s in list(probe.states):
        j = jac.get(stamp_ns(s))
        if j is None:
            continue
        qm = q_of(s)
        assert np.allclose(qm, q, atol=1e-9)
        J = np.array(j.zero_jacobian).reshape((6, 7), order='F')
        P = np.linalg.pinv(J.T)
        errors.append(P @ (np.array(s.measured_joint_state.effort) - panda.gravity_torques(qm))
                      - expected)
    errors = np.array(errors)
    assert len(errors) > 200
    sigma = std * np.sqrt(np.diag(P @ P.T))
    assert np.all(np.abs(errors) < 6.0 * sigma), 'recovered wrench outside the noise'
    assert np.all(np.abs(errors.mean(axis=0)) < 5.0 * sigma / np.sqrt(len(errors)))
    assert errors.std(axis=0) == pytest.approx(sigma, rel=0.25)   # the noise is really there
    truth = probe.true_wrenches[-1].wrench
    assert np.allclose(from_wrench(truth), expected, atol=1e-6)
    assert np.linalg.norm(expected[:3]) > 20.0
    assert wait_until(lambda: len(probe.reactions) > 0, 5.0)
    r = probe.reactions[-1]
    assert r.model == 'min_reaction'
    assert np.allclose(from_vector3(r.shoulder_force), rx.shoulder_force, atol=1e-6)


def test_stop_status_holds_and_watchdog(node_process, ros_node, panda):
    start_driver(node_process, rate_hz=250.0, monitor_timeout_ms=300.0, **{'load.enabled': False})
    probe = Probe(ros_node)
    probe.wait_ready()
    q0 = q_of(probe.latest())
    probe.send_trajectory([1.0], [q0 + 0.2])   # refused: no monitor status seen yet
    time.sleep(0.5)
    assert probe.latest().robot_mode == IDLE and np.allclose(q_of(probe.latest()), q0)
    probe.send_status(SafetyStatus.OK)
    assert wait_until(lambda: probe.status_pub.get_subscription_count() > 0, 5.0)
    time.sleep(0.1)
    stop_beat = threading.Event()

    def heartbeat():   # the monitor's periodic status
        while not stop_beat.is_set():
            probe.send_status(SafetyStatus.OK)
            time.sleep(0.05)
    beat = threading.Thread(target=heartbeat, daemon=True)
    beat.start()
    try:
        probe.send_trajectory([3.0], [q0 + 0.4])
        probe.wait_state(lambda m: m.robot_mode == MOVE)
        stop_beat.set()
        beat.join()
        probe.send_status(SafetyStatus.STOP, 'shoulder force over limit')
        held = probe.wait_state(lambda m: m.robot_mode == REFLEX)
        time.sleep(0.3)
        later = probe.latest()
        assert later.robot_mode == REFLEX and np.array_equal(q_of(later), q_of(held))
        assert not np.allclose(q_of(held), q0 + 0.4)   # stopped mid-way
        probe.send_trajectory([1.0], [q0])            # ignored while the STOP stands
        time.sleep(0.3)
        assert probe.latest().robot_mode == REFLEX and np.array_equal(q_of(probe.latest()), q_of(held))
        stop_beat.clear()
        beat = threading.Thread(target=heartbeat, daemon=True)
        beat.start()
        time.sleep(0.2)
        assert probe.latest().robot_mode == REFLEX    # OK again, but no new trajectory yet
        probe.send_trajectory([1.0], [q0])
        probe.wait_state(lambda m: m.robot_mode == MOVE)
        done = probe.wait_state(lambda m: m.robot_mode == IDLE, timeout=10.0)
        assert np.allclose(q_of(done), q0, atol=1e-9)
        # watchdog: the monitor goes silent during a motion -> REFLEX
        probe.send_trajectory([3.0], [q0 + 0.3])
        probe.wait_state(lambda m: m.robot_mode == MOVE)
        stop_beat.set()
        beat.join()
        probe.wait_state(lambda m: m.robot_mode == REFLEX, timeout=5.0)
    finally:
        stop_beat.set()


def test_fault_injection_via_parameters(node_process, ros_node):
    """Each fault shows in the data published after it was set.

    "After" is decided on the robot's own clock (the `time` field, which no stamp fault touches):
    the driver applies a parameter before it answers, so every sample whose robot time is past
    the answer is faulty. That keeps the checks exact even when this subscriber lags behind.
    """
    start_driver(node_process, rate_hz=250.0, **{'load.enabled': False})
    probe = Probe(ros_node)
    probe.wait_ready()
    probe.robot_time_now()
    start_ns = probe.start_ns   # robot time 0 on the ROS clock (clean stamps)
    states_after = probe.states_after

    def fault(**kv):
        assert all(r.successful for r in probe.set_params(**kv))
        return probe.robot_time_now()

    fault(faults__nan_joint=3)   # before nan_tau: SetParameters applies them one by one
    t = fault(faults__nan_tau=True)
    for m in states_after(t, 5):
        effort = np.array(m.measured_joint_state.effort)
        assert np.isnan(effort[3]) and np.isfinite(np.delete(effort, 3)).all()
    t = fault(faults__nan_tau=False)
    assert all(np.isfinite(m.measured_joint_state.effort).all() for m in states_after(t, 5))

    t = fault(faults__freeze_stamp=True)
    frozen = states_after(t, 20)
    assert len({stamp_ns(m) for m in frozen}) == 1
    t = fault(faults__freeze_stamp=False)
    st = [stamp_ns(m) for m in states_after(t, 10)]
    assert np.all(np.diff(st) > 0)

    t = fault(faults__out_of_order=True)
    st = [stamp_ns(m) for m in states_after(t, 20)]
    assert any(b < a for a, b in zip(st, st[1:]))
    t = fault(faults__out_of_order=False)
    assert np.all(np.diff([stamp_ns(m) for m in states_after(t, 10)]) > 0)

    # stale stamps: they fall behind the robot's clock by exactly the delay
    t = fault(faults__stamp_delay_ms=500.0)
    for m in states_after(t, 10):
        assert stamp_ns(m) - m.time * 1e9 == pytest.approx(start_ns - 0.5e9, abs=1e5)
    t = fault(faults__stamp_delay_ms=0.0)
    assert all(abs(stamp_ns(m) - m.time * 1e9 - start_ns) < 1e5 for m in states_after(t, 5))

    # Jacobian / state mismatch: every Jacobian stamp 5 ms after its state's
    t = fault(faults__jacobian_stamp_offset_ms=5.0)
    t_ns = start_ns + t * 1e9
    states = {stamp_ns(m) for m in states_after(t, 30)}
    assert wait_until(lambda: sum(stamp_ns(j) > t_ns + 5e6 for j in list(probe.jacobians)) > 20, 5.0)
    jst = [stamp_ns(j) for j in list(probe.jacobians) if stamp_ns(j) > t_ns + 5e6]
    assert not states.intersection(jst)
    assert sum((s - 5_000_000) in states for s in jst) > 5
    t = fault(faults__jacobian_stamp_offset_ms=0.0)
    states_after(t, 5)

    t = fault(faults__drop_jacobian=True)
    t_ns = start_ns + t * 1e9
    states_after(t, 50)   # 200 ms of states ...
    # ... and no Jacobian (the margin covers the last ones stamped 5 ms ahead by the offset fault)
    assert not any(stamp_ns(j) > t_ns + 6e6 for j in list(probe.jacobians))
    t = fault(faults__drop_jacobian=False)
    t_ns = start_ns + t * 1e9
    assert wait_until(lambda: any(stamp_ns(j) > t_ns for j in list(probe.jacobians)), 5.0)

    t = fault(faults__silence=True)
    time.sleep(0.5)
    assert not any(m.time > t for m in list(probe.states))
    t = fault(faults__silence=False)
    states_after(t, 5)

    t = fault(faults__user_stop=True)
    assert all(m.robot_mode == USER_STOPPED for m in states_after(t, 5))
    t = fault(faults__user_stop=False)
    assert all(m.robot_mode == IDLE for m in states_after(t, 5))


def test_parameters_are_validated_and_the_node_survives(node_process, ros_node):
    driver = start_driver(node_process, rate_hz=250.0, **{'load.enabled': False})
    probe = Probe(ros_node)
    probe.wait_ready()
    bad = [dict(load__model='bogus'), dict(rate_hz=-5.0), dict(load__muscle_stiffness=[1.0, 2.0]),
           dict(tau_bias=[0.0] * 6), dict(interpolation='quintic'), dict(faults__nan_joint=9),
           dict(rate_hz='fast'), dict(initial_positions=[0.0] * 7)]
    for values in bad:
        results = probe.set_params(**values)
        assert not results[0].successful, values
    assert driver.alive()
    probe.states.clear()
    assert wait_until(lambda: len(probe.states) > 10, 5.0)   # still publishing
    bias = [0.5, -0.25, 0.0, 0.125, 0.0, 0.0, -1.0]
    assert probe.set_params(tau_bias=bias)[0].successful
    for s in probe.states_after(probe.robot_time_now(), 5):
        measured = np.array(s.measured_joint_state.effort)
        noiseless = np.array(s.desired_joint_state.effort)
        assert np.allclose(measured - noiseless, bias, atol=1e-12)
    assert probe.set_params(rate_hz=125.0)[0].successful
    st = np.array([m.time for m in probe.states_after(probe.robot_time_now(), 40)])
    assert np.median(np.diff(st)) == pytest.approx(8e-3, rel=0.05)


def test_cdr_templates_equal_ordinary_serialisation(panda):
    """The patched CDR buffers deserialise to exactly what the message classes would carry."""
    from rclpy.serialization import deserialize_message
    from bioplan_executor import driver as ds
    from bioplan_executor.driver import node as mdn
    sim = ds.DriverSim(panda, ds.DriverParams(seed=3, tau_noise_std=0.1,
                                              tracking_time_constant=0.02))
    q0 = sim.sample.q.copy()
    sim.command(ds.TrajectoryCommand(ARM_JOINT_NAMES, np.array([1.0]), (q0 + 0.2)[None, :]), 0)
    for k in range(1, 300):
        s = sim.step(k * 1_000_000)
    s.robot_mode = FrankaRobotState.ROBOT_MODE_REFLEX
    s.tau_J[4] = np.nan
    tmpl, mode_at = mdn.state_template(FrankaRobotState(), ARM_JOINT_NAMES, 'panda_link0')
    stamp = 1_700_000_123_456_789_012
    raw = mdn.fill_state_template(tmpl, mode_at, s, stamp, 0.5)
    m = deserialize_message(raw, FrankaRobotState)
    # canonical CDR (issue 12): exactly the message, zero padding, as a fresh serialisation
    from bioplan_safety.robot import cdr
    cdr.check_canonical(raw, FrankaRobotState)
    assert cdr.serialize(m) == raw
    for header in (m.header, m.measured_joint_state.header, m.desired_joint_state.header,
                   m.tau_ext_hat_filtered.header, m.o_f_ext_hat_k.header, m.o_t_ee.header,
                   m.o_t_ee_d.header):
        assert stamp_to_ns(header.stamp) == stamp
    for header in (m.header, m.o_f_ext_hat_k.header, m.o_t_ee.header, m.o_t_ee_d.header):
        assert header.frame_id == 'panda_link0'
    js = m.measured_joint_state
    assert list(js.name) == list(ARM_JOINT_NAMES)
    assert np.array_equal(js.position, s.q) and np.array_equal(js.velocity, s.dq)
    assert np.array_equal(js.effort, s.tau_J, equal_nan=True) and np.isnan(js.effort[4])
    jd = m.desired_joint_state
    assert np.array_equal(jd.position, s.q_d) and np.array_equal(jd.velocity, s.dq_d)
    assert np.array_equal(jd.effort, s.tau_J_d)
    assert np.array_equal(m.tau_ext_hat_filtered.effort, s.tau_ext)
    assert np.array_equal(from_wrench(m.o_f_ext_hat_k.wrench), s.o_f_ext)
    assert np.allclose(from_pose(m.o_t_ee.pose), s.bMe, atol=1e-12)
    assert np.allclose(from_pose(m.o_t_ee_d.pose), s.bMe_d, atol=1e-12)
    assert not np.allclose(s.bMe, s.bMe_d)   # the lag makes them differ: both really written
    assert m.time == s.time_s and m.control_command_success_rate == 0.5
    assert m.robot_mode == FrankaRobotState.ROBOT_MODE_REFLEX
    jt = mdn.jacobian_template(ZeroJacobian(), 'panda_link0', 'panda_hand_tcp')
    raw = mdn.fill_jacobian_template(jt, s, stamp + 5)
    j = deserialize_message(raw, ZeroJacobian)
    assert cdr.serialize(j) == raw
    assert stamp_to_ns(j.header.stamp) == stamp + 5 and j.end_effector_frame == 'panda_hand_tcp'
    assert np.array_equal(j.q, s.q)
    assert np.array_equal(np.array(j.zero_jacobian).reshape((6, 7), order='F'), s.J)


@pytest.mark.parametrize('param', ['rate_hz:=-5.0', 'load.model:=no_such_model'])
def test_invalid_parameter_exits_with_a_message(node_process, param):
    """Out of its descriptor's range (rclpy's check) or refused by the simulator's validation:
    exit code 1 and one line that names the parameter, not a traceback."""
    from bioplan_safety.ros.processes import wait_until
    proc = node_process(*DRIVER, '--ros-args', '-p', param, log_name='bad_driver')
    assert wait_until(lambda: not proc.alive(), 30.0)
    assert proc.returncode() == 1
    log = proc.log_text()
    assert 'mock_franka_driver: invalid configuration' in log
    assert param.split(':=')[0].split('.')[-1] in log  # names the parameter
    assert 'Traceback' not in log


def test_every_driver_parameter_has_a_description_and_a_constraint_where_numeric():
    """Every field of the node's parameter dataclasses is a declared parameter (a field without
    ``param`` would silently not be declared), with a description, a range where numeric, the
    registry's force models as the choices of ``load.model``; the names are the flat ones that
    config/mock_driver.yaml, the launcher and the tests use."""
    import dataclasses
    from bioplan_executor import driver as ds
    from bioplan_executor.driver import node as mdn
    from bioplan_safety import params
    from bioplan_safety.biomech import FORCE_MODELS
    for cls in (mdn.DriverNodeParams, ds.DriverParams, ds.LoadParams, ds.FaultParams):
        for f in dataclasses.fields(cls):
            assert f.metadata, f'{cls.__name__}.{f.name} is neither a param nor a group'
    specs = {s.name: s for s in params.specs(mdn.DriverNodeParams)}
    for name, spec in specs.items():
        assert spec.description, name
        if isinstance(spec.default, (int, float)) and not isinstance(spec.default, bool):
            assert spec.value_range is not None, f'{name}: a number needs a range'
            assert spec.value_range[0] <= spec.default <= spec.value_range[1], name
    assert specs['load.model'].choices == tuple(FORCE_MODELS)
    assert {'rate_hz', 'load.upper_mass', 'faults.silence', 'faults.user_stop',
            'monitor_timeout_ms', 'ground_truth_decimation'} <= set(specs)
    assert specs['initial_positions'].read_only and specs['realtime_priority'].read_only
    import pathlib
    import yaml
    config = pathlib.Path(__file__).resolve().parents[1] / 'config' / 'mock_driver.yaml'
    listed = yaml.safe_load(config.read_text())['mock_franka_driver']['ros__parameters']
    for name, spec in specs.items():   # the config file lists them all, each with a valid value
        value = listed
        for key in name.split('.'):
            value = value[key]
        spec.check(value)
