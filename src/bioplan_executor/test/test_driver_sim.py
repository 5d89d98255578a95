"""Mock Franka driver, simulator core (ROS-free): trajectory following, the arm's load, the torque
round trip, stops, the watchdog, fault injection, parameter validation, loop statistics."""
import threading
import time

import numpy as np
import pytest

from bioplan_safety import biomech
from bioplan_executor import driver as ds
from bioplan_safety.errors import BioplanError
from bioplan_safety.params import ParameterError, build, replace_values, values_of
from bioplan_safety.robot.panda import default_hand_to_grasp

MS = 1_000_000


@pytest.fixture(scope='module')
def panda():
    return ds.PandaModel.load()


def make_sim(panda, **flat):
    values = {'tau_noise_std': 0.0, 'seed': 7}
    values.update(flat)
    return ds.DriverSim(panda, build(ds.DriverParams, values))


def run(sim, t0_ns, seconds, rate=1000.0):
    """Step the simulation for `seconds` of simulated time; return the last sample time."""
    n = int(round(seconds * rate))
    t = t0_ns
    for _ in range(n):
        t += int(1e9 / rate)
        sim.step(t)
    return t


def cmd_to(q_target, duration, names=ds.ARM_JOINT_NAMES, velocities=False):
    pos = np.asarray(q_target, dtype=float)[None, :]
    vel = np.zeros((1, 7)) if velocities else None
    return ds.TrajectoryCommand(tuple(names), np.array([duration]), pos, vel)


def holding_setup(panda, theta, q=None, model='min_reaction', **flat):
    """A sim whose hand holds the arm's grasp at limb configuration theta.

    The base pose is chosen so that the TCP at q (default the ready pose) is exactly at the limb's
    grasp frame: wMb = wMg inv(eMg) inv(bMe(q)).
    """
    sim = make_sim(panda, **{'load.model': model, **flat})
    q = panda.q_neutral if q is None else np.asarray(q)
    arm = biomech.ArmModel.default('right')
    wMg = biomech.grasp_pose(arm, theta)
    bMe = panda.tcp_pose(q)
    # a grasp point off the TCP, so that moving the wrench to the TCP matters
    eMg = default_hand_to_grasp('right', 0.3, (0.01, -0.02, 0.03))
    wMb = wMg @ np.linalg.inv(eMg) @ np.linalg.inv(bMe)
    sim.set_limb_plan('right', theta)
    sim.set_robot_plan(wMb, eMg, q)
    sim.step(0)          # places the robot at q
    sim.update_load()    # limb IK: attaches
    sim.step(MS)
    return sim, arm, wMb


# ------------------------------------------------------------------------------ trajectories
def test_hermite_spline_matches_points_and_velocities():
    times = np.array([0.0, 0.4, 1.0])
    P = np.array([[0.0] * 7, [0.3] * 7, [-0.1] * 7])
    V = np.array([[0.0] * 7, [0.5] * 7, [0.0] * 7])
    spline = ds.JointSpline(times, P, V)
    for t, p, v in zip(times[:-1], P[:-1], V[:-1]):
        q, dq, done = spline.sample(t + 1e-12)
        assert np.allclose(q, p, atol=1e-9) and np.allclose(dq, v, atol=1e-9) and not done
    q, dq, _ = spline.sample(0.4 - 1e-12)    # end of segment 0 from the left
    assert np.allclose(q, P[1], atol=1e-9) and np.allclose(dq, V[1], atol=1e-8)
    q, dq, done = spline.sample(1.5)
    assert np.allclose(q, P[-1]) and np.allclose(dq, 0.0) and done
    # velocity is the derivative of position
    t = 0.7
    num = (spline.sample(t + 1e-6)[0] - spline.sample(t - 1e-6)[0]) / 2e-6
    assert np.allclose(num, spline.sample(t)[1], atol=1e-5)


def test_linear_spline_without_velocities():
    spline = ds.JointSpline(np.array([0.0, 2.0]), np.array([[0.0] * 7, [1.0] * 7]))
    q, dq, _ = spline.sample(0.5)
    assert np.allclose(q, 0.25) and np.allclose(dq, 0.5)


def test_build_spline_reorders_prepends_and_rejects(panda):
    q0 = panda.q_neutral
    target = q0 + 0.1
    names = tuple(reversed(ds.ARM_JOINT_NAMES))
    cmd = ds.TrajectoryCommand(names, np.array([1.0]), target[::-1][None, :])
    spline = ds.build_spline(cmd, q0, np.zeros(7), panda)
    assert np.allclose(spline.positions[0], q0) and np.allclose(spline.positions[-1], target)
    assert ds.build_spline(ds.TrajectoryCommand(ds.ARM_JOINT_NAMES, np.zeros(0), np.zeros((0, 7))),
                           q0, np.zeros(7), panda) is None
    # one point at t = 0 at the current position: hold
    assert ds.build_spline(ds.TrajectoryCommand(ds.ARM_JOINT_NAMES, np.array([0.0]), q0[None, :]),
                           q0, np.zeros(7), panda) is None
    bad = [
        ds.TrajectoryCommand(ds.ARM_JOINT_NAMES[:6] + ('foo',), np.array([1.0]), target[None, :]),
        ds.TrajectoryCommand(ds.ARM_JOINT_NAMES, np.array([1.0]), np.full((1, 7), np.nan)),
        ds.TrajectoryCommand(ds.ARM_JOINT_NAMES, np.array([1.0, 1.0]), np.vstack([target, target])),
        ds.TrajectoryCommand(ds.ARM_JOINT_NAMES, np.array([1.0]), (panda.q_max + 0.1)[None, :]),
        ds.TrajectoryCommand(ds.ARM_JOINT_NAMES, np.array([0.0]), target[None, :]),   # jump
        ds.TrajectoryCommand(ds.ARM_JOINT_NAMES, np.array([0.01]), (q0 + 0.5)[None, :]),  # speed
    ]
    for c in bad:
        with pytest.raises(ds.TrajectoryRejectedError):
            ds.build_spline(c, q0, np.zeros(7), panda)


def test_sim_follows_trajectory_and_reports_modes(panda):
    sim = make_sim(panda, **{'load.enabled': False})
    q0 = sim.sample.q.copy()
    target = q0 + np.array([0.2, -0.1, 0.1, 0.2, -0.2, 0.1, 0.3])
    sim.step(0)
    assert sim.sample.robot_mode == ds.ROBOT_MODE_IDLE
    sim.command(cmd_to(target, 1.0, velocities=True), now_ns=0)
    modes, qs = [], []
    t = 0
    for _ in range(1200):
        t += MS
        s = sim.step(t)
        modes.append(s.robot_mode)
        qs.append(s.q.copy())
    qs = np.array(qs)
    assert modes[10] == ds.ROBOT_MODE_MOVE and modes[-1] == ds.ROBOT_MODE_IDLE
    t_end = (modes.index(ds.ROBOT_MODE_IDLE, 1) + 1) * 1e-3
    assert t_end == pytest.approx(1.0, abs=2e-3)
    assert np.allclose(sim.sample.q, target, atol=1e-12)
    # rest-to-rest cubic: monotone, speed within the Panda limits
    assert np.all(np.diff(qs[:, 0]) >= -1e-12)
    assert np.all(np.abs(np.diff(qs, axis=0)) / 1e-3 <= panda.dq_max)


def test_new_command_replaces_current_one(panda):
    sim = make_sim(panda, **{'load.enabled': False})
    q0 = sim.sample.q.copy()
    sim.command(cmd_to(q0 + 0.3, 2.0), 0)
    t = run(sim, 0, 0.5)
    mid = sim.sample.q.copy()
    sim.command(cmd_to(q0 - 0.1, 1.0), t)
    run(sim, t, 0.002)
    assert np.allclose(sim.sample.q, mid, atol=0.01)   # continues from where it was, no jump
    run(sim, t, 1.5)
    assert np.allclose(sim.sample.q, q0 - 0.1, atol=1e-12)


def test_tracking_lag(panda):
    sim = make_sim(panda, **{'load.enabled': False, 'tracking_time_constant': 0.05})
    q0 = sim.sample.q.copy()
    sim.command(cmd_to(q0 + 0.2, 0.5), 0)
    run(sim, 0, 0.25)
    assert np.all(np.abs(sim.sample.q - q0) < np.abs(sim.sample.q_d - q0))   # behind
    run(sim, 0, 1.0)
    assert np.allclose(sim.sample.q, q0 + 0.2, atol=1e-4)


# ------------------------------------------------------------------------------ the arm's load
def test_limb_jacobian_matches_finite_differences():
    arm = biomech.ArmModel.default('left')
    theta = np.radians([40.0, 20.0, 10.0, 50.0, 15.0])
    J = ds.limb_jacobian(arm, theta)
    M0 = biomech.grasp_pose(arm, theta)
    for i in range(5):
        d = np.zeros(5)
        d[i] = 1e-6
        M1 = biomech.grasp_pose(arm, theta + d)
        v = (M1[:3, 3] - M0[:3, 3]) / 1e-6
        dR = M1[:3, :3] @ M0[:3, :3].T
        w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / 2e-6
        assert np.allclose(J[:3, i], v, atol=1e-5) and np.allclose(J[3:, i], w, atol=1e-5)


def gravity_generalized_forces(arm, theta, h=1e-6):
    """Q_gravity = -dV/dtheta, V = potential energy of both segments (finite differences)."""
    def V(th):
        p = biomech.arm_points(arm, th)
        return arm.gravity * (arm.upper_mass * p['com_upper'][2] + arm.fore_mass * p['com_fore'][2])
    Q = np.zeros(5)
    for i in range(5):
        d = np.zeros(5)
        d[i] = h
        Q[i] = -(V(theta + d) - V(theta - d)) / (2 * h)
    return Q


@pytest.mark.parametrize('model', biomech.FORCE_MODELS)
def test_load_is_in_joint_space_equilibrium(model):
    """J_l^T w + Q_gravity (+ tau_m) = 0 for every true model, with and without muscle tone."""
    theta = np.radians([50.0, 15.0, 5.0, 40.0, 10.0])
    load = ds.LimbLoadModel(ds.LoadParams(model=model), 'right', theta)
    st = load.loaded_state(theta)
    J = ds.limb_jacobian(load.arm, theta)
    Q = gravity_generalized_forces(load.arm, theta)
    assert np.allclose(J.T @ st.wrench_world + Q, 0.0, atol=1e-6)
    # total weight: robot force + torso reaction carry the whole arm
    total = st.wrench_world[:3] + st.reactions.shoulder_force
    assert np.allclose(total, [0, 0, load.arm.total_mass * load.arm.gravity], atol=1e-9)
    k = (2.0, 1.0, 0.5, 1.5, 0.3)
    toned = ds.LimbLoadModel(ds.LoadParams(model=model, muscle_stiffness=k), 'right', theta)
    st2 = toned.loaded_state(theta)
    tau_m = -np.array(k) * theta
    assert np.allclose(st2.muscle_torques, tau_m)
    assert np.allclose(J.T @ st2.wrench_world + Q + tau_m, 0.0, atol=1e-6)
    # muscles holding the arm up towards rest (theta > 0, rest 0) here add load: the wrench changes
    assert np.linalg.norm(st2.wrench_world - st.wrench_world) > 0.1


def test_axial_push_is_invisible_in_joint_space_and_shifts_reactions():
    theta = np.radians([45.0, 10.0, 0.0, 30.0, 0.0])
    base = ds.LimbLoadModel(ds.LoadParams(), 'right', theta).loaded_state(theta)
    pushed = ds.LimbLoadModel(ds.LoadParams(axial_push=80.0), 'right', theta).loaded_state(theta)
    dw = pushed.wrench_world - base.wrench_world
    J = ds.limb_jacobian(biomech.ArmModel.default('right'), theta)
    assert np.allclose(J.T @ dw, 0.0, atol=1e-9)
    assert np.linalg.norm(dw[:3]) == pytest.approx(80.0)
    h = biomech.arm_points(biomech.ArmModel.default('right'), theta)['humerus_axis']
    assert np.allclose(pushed.reactions.shoulder_force - base.reactions.shoulder_force, 80.0 * h)
    # the measured mode of the monitor sees the same reactions from this wrench (no residual)
    meas = biomech.solve_measured(biomech.ArmModel.default('right'), theta, pushed.wrench_world)
    assert meas.residual < 1e-9
    assert np.allclose(meas.shoulder_force, pushed.reactions.shoulder_force, atol=1e-9)


def test_ground_supported_arm_loads_nothing(panda):
    sim, _, _ = holding_setup(panda, np.zeros(5), model='balanced')
    st = sim.load_state
    assert st.attached and st.ground_supported
    assert np.allclose(st.wrench_world, 0.0) and np.allclose(sim.sample.wrench_true, 0.0)
    assert np.allclose(sim.sample.tau_J, sim.sample.gravity)


def test_attach_only_when_the_hand_is_at_the_grasp(panda):
    theta = np.radians([45.0, 10.0, 0.0, 30.0, 0.0])
    sim, arm, _ = holding_setup(panda, theta)
    assert sim.load_state.attached and sim.load_state.position_error < 1e-6
    assert np.linalg.norm(sim.sample.wrench_true) > 10.0
    load = ds.LimbLoadModel(ds.LoadParams(), 'right', theta)
    wMg = biomech.grasp_pose(arm, theta)
    S = biomech.arm_points(arm, theta)['shoulder']
    # 3 cm beside the grasp, or at it but rotated 0.2 rad: the resting arm is not picked up
    near = wMg.copy()
    near[:3, 3] += 0.03 * wMg[:3, 1]
    turned = wMg.copy()
    turned[:3, :3] = wMg[:3, :3] @ biomech.grasp_pose(arm, [0, 0, 0, 0, 0.2])[:3, :3] @ \
        biomech.grasp_pose(arm, np.zeros(5))[:3, :3].T
    for pose in (near, turned):
        st = load.update(pose)
        assert not st.attached and np.allclose(st.wrench_world, 0.0)
        assert np.allclose(load.theta, theta)   # an arm that is not held does not move
    assert load.update(wMg).attached
    # the hand goes beyond the arm's reach (0.3 m further from the shoulder): released, the arm
    # stays where it was
    far = wMg.copy()
    far[:3, 3] += 0.3 * (wMg[:3, 3] - S) / np.linalg.norm(wMg[:3, 3] - S)
    st = load.update(far)
    assert not st.attached and np.allclose(st.wrench_world, 0.0)
    assert np.allclose(load.theta, theta, atol=1e-9)
    # disabled load: never attached
    off = ds.LimbLoadModel(ds.LoadParams(enabled=False), 'right', theta)
    assert not off.update(wMg).attached


def test_arm_follows_the_hand_while_attached(panda):
    theta = np.radians([30.0, 10.0, 0.0, 30.0, 0.0])
    sim, arm, wMb = holding_setup(panda, theta)
    # drive the grasp along the arm's own motion (robot IK of the limb's next grasp pose)
    theta2 = theta + np.radians([2.0, 0.0, 0.0, 1.0, 0.0])
    wMg2 = biomech.grasp_pose(arm, theta2)
    bMe2 = np.linalg.inv(wMb) @ wMg2 @ np.linalg.inv(sim.eMg)
    q2 = _robot_ik(panda, bMe2, sim.sample.q)
    sim.command(cmd_to(q2, 0.5), 2 * MS)
    t = 2 * MS
    for _ in range(60):   # load worker at 100 Hz against the 1 kHz loop
        t = run(sim, t, 0.01)
        sim.update_load()
    assert sim.load_state.attached
    assert np.allclose(sim.limb.theta, theta2, atol=1e-3)


def _robot_ik(panda, bMe_target, q0, iters=100):
    """Small damped least-squares IK for the test (independent of robot.ik)."""
    import pinocchio as pin
    q = np.array(q0, dtype=float)
    data = panda.create_data()
    for _ in range(iters):
        M = panda.tcp_pose(q, data)
        err = np.concatenate([bMe_target[:3, 3] - M[:3, 3],
                              pin.log3(bMe_target[:3, :3] @ M[:3, :3].T)])
        if np.linalg.norm(err) < 1e-10:
            break
        J = panda.zero_jacobian(q, data)
        q += J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(6), err)
    return q


# ------------------------------------------------------------------------------ torque round trip
def expected_wrench_at_tcp(panda, sim, arm, theta, wMb, model='min_reaction'):
    """The arm's wrench on the robot, computed here from the biomech core (not the driver's code)."""
    rx = biomech.solve_reactions(arm, theta, model)
    f_w, t_w = -np.asarray(rx.wrench[:3]), -np.asarray(rx.wrench[3:])   # forearm on robot, at G
    bRw = wMb[:3, :3].T
    f_b, t_b = bRw @ f_w, bRw @ t_w
    bMe = panda.tcp_pose(sim.sample.q)
    G_b = np.linalg.inv(wMb) @ np.append(biomech.arm_points(arm, theta)['grasp'], 1.0)
    t_tcp = t_b + np.cross(G_b[:3] - bMe[:3, 3], f_b)
    return np.concatenate([f_b, t_tcp])


@pytest.mark.parametrize('model', ['min_reaction', 'balanced'])
def test_tau_round_trip_recovers_the_simulated_wrench(panda, model):
    theta = np.radians([60.0, 20.0, 0.0, 45.0, 10.0])
    sim, arm, wMb = holding_setup(panda, theta, model=model,
                                  **{'tau_bias': (0.0,) * 7})
    s = sim.sample
    expected = expected_wrench_at_tcp(panda, sim, arm, theta, wMb, model)
    assert np.allclose(s.wrench_true, expected, atol=1e-6)
    g = panda.gravity_torques(s.q)
    J = panda.zero_jacobian(s.q)
    assert np.allclose(s.J, J) and np.allclose(s.gravity, g)
    recovered = np.linalg.pinv(J.T) @ (s.tau_J - g)
    assert np.allclose(recovered, expected, atol=1e-8)
    assert np.linalg.norm(expected[:3]) > 20.0   # the arm really loads the hand


def test_tau_round_trip_with_noise_and_bias(panda):
    theta = np.radians([60.0, 20.0, 0.0, 45.0, 10.0])
    std = 0.1
    bias = (0.3, -0.2, 0.1, 0.0, 0.05, -0.1, 0.2)
    sim, arm, wMb = holding_setup(panda, theta, **{'tau_noise_std': std, 'tau_bias': bias})
    errs, t = [], MS
    for _ in range(2000):
        t += MS
        s = sim.step(t)
        P = np.linalg.pinv(s.J.T)
        errs.append(P @ (s.tau_J - s.gravity - np.array(bias)) - s.wrench_true)
    errs = np.array(errs)
    # zero-mean noise whose covariance is std^2 P P^T (the noise really is what was asked for)
    cov = std ** 2 * P @ P.T
    assert np.all(np.abs(errs.mean(axis=0)) < 4 * np.sqrt(np.diag(cov) / len(errs)))
    assert np.allclose(errs.std(axis=0), np.sqrt(np.diag(cov)), rtol=0.1)
    # the bias shows up as a constant wrench offset P @ bias
    s = sim.step(t + MS)
    assert np.allclose(np.mean(s.tau_J - s.tau_J_d), np.mean(bias), atol=4 * std)


# ------------------------------------------------------------------------------ stops
def test_safety_stop_holds_until_ok_and_a_new_trajectory(panda):
    sim = make_sim(panda, **{'load.enabled': False})
    q0 = sim.sample.q.copy()
    sim.command(cmd_to(q0 + 0.3, 2.0), 0)
    t = run(sim, 0, 0.5)
    sim.on_safety_status(ds.STATUS_STOP, 'shoulder force', t)
    t = run(sim, t, 0.01)
    held = sim.sample.q.copy()
    t = run(sim, t, 1.0)
    assert sim.sample.robot_mode == ds.ROBOT_MODE_REFLEX
    assert np.array_equal(sim.sample.q, held) and np.allclose(sim.sample.dq, 0.0)
    with pytest.raises(ds.MotionLockedError):
        sim.command(cmd_to(q0, 1.0), t)
    sim.on_safety_status(ds.STATUS_OK, '', t)
    t = run(sim, t, 0.1)
    assert sim.sample.robot_mode == ds.ROBOT_MODE_REFLEX   # still held: no new trajectory yet
    sim.command(cmd_to(q0, 1.0), t)
    t = run(sim, t, 0.1)
    assert sim.sample.robot_mode == ds.ROBOT_MODE_MOVE
    run(sim, t, 1.0)
    assert np.allclose(sim.sample.q, q0)


def test_fault_status_also_holds(panda):
    sim = make_sim(panda, **{'load.enabled': False})
    sim.command(cmd_to(sim.sample.q + 0.2, 1.0), 0)
    t = run(sim, 0, 0.2)
    sim.on_safety_status(ds.STATUS_FAULT, 'stale data', t)
    run(sim, t, 0.05)
    assert sim.sample.robot_mode == ds.ROBOT_MODE_REFLEX and 'FAULT' in sim.stop_reason


def test_watchdog_holds_without_monitor_status(panda):
    sim = make_sim(panda, **{'load.enabled': False, 'monitor_timeout_ms': 50.0})
    with pytest.raises(ds.MotionLockedError):   # no status seen yet
        sim.command(cmd_to(sim.sample.q + 0.2, 1.0), 0)
    sim.on_safety_status(ds.STATUS_OK, '', 0)
    sim.command(cmd_to(sim.sample.q + 0.2, 1.0), 0)
    t = 0
    for _ in range(40):   # statuses every 10 ms keep it moving
        t = run(sim, t, 0.01)
        sim.on_safety_status(ds.STATUS_OK, '', t)
    assert sim.sample.robot_mode == ds.ROBOT_MODE_MOVE
    t = run(sim, t, 0.06)   # silence > 50 ms
    assert sim.sample.robot_mode == ds.ROBOT_MODE_REFLEX
    assert 'no safety status' in sim.stop_reason


def test_user_stop(panda):
    sim = make_sim(panda, **{'load.enabled': False})
    sim.command(cmd_to(sim.sample.q + 0.2, 1.0), 0)
    t = run(sim, 0, 0.2)
    sim.set_params(replace_values(sim.params, {'faults.user_stop': True}))
    t = run(sim, t, 0.01)
    held = sim.sample.q.copy()
    t = run(sim, t, 0.5)
    assert sim.sample.robot_mode == ds.ROBOT_MODE_USER_STOPPED
    assert np.array_equal(sim.sample.q, held)
    with pytest.raises(ds.MotionLockedError):
        sim.command(cmd_to(held, 1.0), t)
    sim.set_params(replace_values(sim.params, {'faults.user_stop': False}))
    t = run(sim, t, 0.01)
    assert sim.sample.robot_mode == ds.ROBOT_MODE_IDLE and np.array_equal(sim.sample.q, held)


# ------------------------------------------------------------------------------ faults
def test_fault_injector_stamps_drops_and_nan(panda):
    sim = make_sim(panda, **{'load.enabled': False})
    inj = ds.FaultInjector()

    def publish(faults, t):
        s = sim.step(t)
        return inj.apply(faults, s, MS), s

    clean = ds.FaultParams()
    p, s = publish(clean, 10 * MS)
    assert p.state and p.jacobian and p.state_stamp_ns == p.jacobian_stamp_ns == 10 * MS
    assert np.all(np.isfinite(s.tau_J))
    frozen = [publish(ds.FaultParams(freeze_stamp=True), t * MS)[0].state_stamp_ns
              for t in range(11, 20)]
    assert len(set(frozen)) == 1 and frozen[0] == 11 * MS
    assert publish(clean, 21 * MS)[0].state_stamp_ns == 21 * MS   # unfrozen
    assert publish(ds.FaultParams(stamp_delay_ms=250.0), 30 * MS)[0].state_stamp_ns == 30 * MS - 250 * MS
    stamps = [publish(ds.FaultParams(out_of_order=True), t * MS)[0].state_stamp_ns
              for t in range(40, 50)]
    assert any(b < a for a, b in zip(stamps, stamps[1:]))
    p, _ = publish(ds.FaultParams(jacobian_stamp_offset_ms=3.0), 60 * MS)
    assert p.jacobian_stamp_ns - p.state_stamp_ns == 3 * MS
    p, _ = publish(ds.FaultParams(drop_jacobian=True), 61 * MS)
    assert p.state and not p.jacobian
    p, _ = publish(ds.FaultParams(silence=True), 62 * MS)
    assert not p.state and not p.jacobian
    p, s = publish(ds.FaultParams(nan_tau=True, nan_joint=2), 63 * MS)
    assert np.isnan(s.tau_J[2]) and np.isfinite(np.delete(s.tau_J, 2)).all()
    p, s = publish(ds.FaultParams(nan_tau=True), 64 * MS)
    assert np.all(np.isnan(s.tau_J))
    p, s = publish(clean, 65 * MS)   # the torque filter is not poisoned by the NaN
    assert np.all(np.isfinite(s.tau_J)) and np.all(np.isfinite(s.tau_ext))


# ------------------------------------------------------------------------------ parameters
@pytest.mark.parametrize('name,value', [
    ('rate_hz', 0.0), ('rate_hz', float('nan')), ('interpolation', 'quintic'),
    ('tau_noise_std', -1.0), ('tau_bias', (0.0,) * 6), ('load.model', 'bogus'),
    ('load.side', 'middle'), ('load.muscle_stiffness', (-1.0,) * 5), ('load.rate_hz', 0.0),
    ('faults.nan_joint', 7), ('tau_ext_filter_hz', 900.0), ('load.upper_mass', 0.0),
])
def test_bad_parameters_are_rejected(name, value):
    """Refused by the flat ROS names (what the node declares and re-validates) and by the
    dataclass made directly (the ROS-free cores), each naming the parameter."""
    group_name, _, key = name.rpartition('.')
    with pytest.raises(BioplanError, match=key) as err:
        build(ds.DriverParams, {name: value})
    assert err.value.code in ('INVALID_ARGUMENT', 'UNKNOWN_MODEL', 'UNKNOWN_SIDE')
    cls = {'': ds.DriverParams, 'load': ds.LoadParams, 'faults': ds.FaultParams}[group_name]
    with pytest.raises(ds.InvalidArgumentError, match=key):
        cls(**{key: value})


def test_unknown_parameter_and_codes():
    with pytest.raises(ParameterError, match='unknown parameter'):
        build(ds.DriverParams, {'load.nonsense': 1.0})
    with pytest.raises(ds.InvalidArgumentError) as err:
        ds.LoadParams(model='bogus')
    assert err.value.code == 'UNKNOWN_MODEL'
    flat = values_of(ds.DriverParams())
    assert build(ds.DriverParams, flat) == ds.DriverParams()
    assert flat['load.model'] == 'min_reaction' and flat['rate_hz'] == 1000.0


def test_runtime_parameter_change_applies(panda):
    theta = np.radians([45.0, 10.0, 0.0, 30.0, 0.0])
    sim, arm, _ = holding_setup(panda, theta)
    f0 = sim.sample.wrench_true[:3].copy()
    sim.set_params(replace_values(sim.params, {'load.axial_push': 50.0}))
    sim.update_load()
    sim.step(5 * MS)
    assert np.linalg.norm(sim.sample.wrench_true[:3] - f0) == pytest.approx(50.0, rel=1e-6)


# ------------------------------------------------------------------------------ loop statistics
def test_loop_stats_percentiles():
    st = ds.LoopStats(MS)
    t = 0
    periods = [MS] * 198 + [MS + 2 * MS, MS + 5 * MS]   # 199 periods: p99 = 2nd largest
    for p in periods:
        t += p
        st.record(t, t, t + 100_000)
    s = st.summary()
    assert s["cycles"] == 200
    assert s['jitter']['p50_ms'] <= 0.01 and s['jitter']['max_ms'] == pytest.approx(5.0)
    assert s['jitter']['p99_ms'] == pytest.approx(2.0, abs=0.011)
    assert s['work']['p50_ms'] == pytest.approx(0.1, abs=0.011)


def test_periodic_loop_runs_on_absolute_deadlines():
    calls = []
    stats = ds.LoopStats(2 * MS)
    loop = ds.PeriodicLoop('t', lambda: 2 * MS, lambda now: calls.append(now), stats).start()
    time.sleep(0.2)
    loop.stop()
    assert len(calls) > 5 and stats.cycles == len(calls)
    # deadlines are start + k * period: no cycle starts before its deadline
    assert stats.summary()['latency']['p50_ms'] >= 0.0


def test_runtime_publishes_samples_and_loads(panda):
    theta = np.radians([45.0, 10.0, 0.0, 30.0, 0.0])
    sim, _, _ = holding_setup(panda, theta)
    got, loads = [], []
    done = threading.Event()

    def publish(sample, plan):
        got.append((plan.state_stamp_ns, sample.robot_mode))
        if len(got) >= 50:
            done.set()

    rt = ds.DriverRuntime(sim, publish, on_load=loads.append).start()
    done.wait(10.0)
    rt.stop()
    stamps = [g[0] for g in got]
    assert len(got) >= 50 and all(b > a for a, b in zip(stamps, stamps[1:]))
    assert loads and loads[0].attached
