"""Mock driver's true casualty (ROS-free): its own segment lengths, and the arm's load present from
the first sample after the robot is placed at a plan's start (issue 11)."""

import math

import numpy as np
import pytest

from bioplan_executor import driver as ds
from bioplan_safety.params import ParameterError, build, replace_values
from bioplan_executor.robot.planner import RobotPlanner, interpolate_joint_path
from bioplan_safety import biomech

DEG = math.pi / 180.0
MS = 1_000_000
#: humerus vertical, elbow bent 90 deg, forearm horizontal (poses elbow_bent_90_raised)
ELBOW_BENT_RAISED = np.array([90, 0, 0, 90, 0]) * DEG


@pytest.fixture(scope='module')
def panda():
    return ds.PandaModel.load()


def _moment_about_shoulder(arm, theta, wrench_world):
    """The robot's moment on the arm about the shoulder: t + (G - S) x f (world)."""
    p = biomech.arm_points(arm, theta)
    return wrench_world[3:] + np.cross(p['grasp'] - p['shoulder'], wrench_world[:3])


@pytest.mark.parametrize('model', ['balanced', 'min_reaction'])
def test_forearm_length_sets_the_moment_the_robot_carries(model):
    """Whole arm about the shoulder (reaction-free): with the humerus vertical the robot's moment
    balances the forearm's weight alone, m_b g c_b L_b; so it scales with the true forearm's
    length (CoM distance), whatever the force distribution, and the upper arm's length drops out."""
    moments = {}
    for upper, fore in ((0.22, 0.25), (0.22, 0.32), (0.30, 0.32)):
        load = ds.LoadParams(model=model, upper_length=upper, fore_length=fore)
        limb = ds.LimbLoadModel(load, 'right', ELBOW_BENT_RAISED)
        assert (limb.arm.upper_length, limb.arm.fore_length) == (upper, fore)
        assert limb.arm.grasp_distance == pytest.approx(fore * 0.22 / 0.25)
        state = limb.loaded_state(ELBOW_BENT_RAISED)
        assert state.attached and not state.ground_supported
        m = np.linalg.norm(_moment_about_shoulder(limb.arm, ELBOW_BENT_RAISED, state.wrench_world))
        expected = load.fore_mass * limb.arm.gravity * limb.arm.fore_com_fraction * fore
        assert m == pytest.approx(expected, rel=1e-6)
        moments[(upper, fore)] = m
    assert moments[(0.22, 0.32)] / moments[(0.22, 0.25)] == pytest.approx(0.32 / 0.25, rel=1e-6)
    assert moments[(0.30, 0.32)] == pytest.approx(moments[(0.22, 0.32)], rel=1e-6)


def test_length_parameters_are_validated_and_rebuild_the_arm(panda):
    with pytest.raises(ParameterError, match='fore_length'):
        build(ds.DriverParams, {'load.fore_length': 0.0})
    with pytest.raises(ParameterError, match='upper_length'):
        build(ds.DriverParams, {'load.upper_length': float('nan')})
    with pytest.raises(ds.InvalidArgumentError, match='fore_length'):
        ds.LoadParams(fore_length=0.0)
    with pytest.raises(ds.InvalidArgumentError, match='upper_length'):
        ds.LoadParams(upper_length=float('nan'))
    sim = ds.DriverSim(panda, build(ds.DriverParams, {'tau_noise_std': 0.0}))
    sim.set_limb_plan('right', ELBOW_BENT_RAISED)
    assert sim.limb.arm.fore_length == 0.25
    sim.set_params(replace_values(sim.params, {'load.fore_length': 0.30}))
    assert sim.limb.arm.fore_length == 0.30 and sim.limb.arm.upper_length == 0.22


@pytest.mark.parametrize('fore_length', [0.25, 0.30])
def test_placement_at_a_raised_start_loads_the_hand_at_once(panda, fore_length):
    """The robot placed at a plan's first configuration (the arm held up, raised_vertical): the
    very first sample carries the arm's weight. Before, samples until the load worker's next
    update had no load at all, which the monitor read as the arm's whole weight on the shoulder.
    No load worker runs here: only the placement itself can have computed the load. The external
    torques are J^T of the true arm's wrench (no noise), and the longer forearm's differ."""
    true = ds.true_arm(ds.LoadParams(fore_length=fore_length), 'right')
    th = interpolate_joint_path(np.array([90, 0, 0, 0, 0]) * DEG,
                                np.array([0, 90, 0, 0, 0]) * DEG, 20)
    plan = RobotPlanner(panda).plan_limb(true, th, seed=3)   # the robot reaches the TRUE grasp
    q0 = plan.trajectory.positions[0]
    sim = ds.DriverSim(panda, build(ds.DriverParams,
                                    {'tau_noise_std': 0.0, 'load.fore_length': fore_length}))
    t = 1000 * MS
    s = sim.step(t)
    assert not s.load.attached
    sim.set_limb_plan('right', th[0])
    assert sim.set_robot_plan(plan.wMb, plan.eMg, q0)
    s = sim.step(t + MS)
    np.testing.assert_allclose(s.q, q0)
    assert s.load.attached, 'the first sample at the grasp carries the arm'
    expected = sim.limb.loaded_state(s.load.theta).wrench_world
    np.testing.assert_allclose(s.load.wrench_world, expected, atol=1e-9)
    assert np.linalg.norm(s.wrench_true[:3]) > 0.3 * (true.fore_mass * true.gravity)
    np.testing.assert_allclose(s.tau_J - s.gravity, s.J.T @ s.wrench_true, atol=1e-9)
    # The whole arm about the shoulder: the arm's weight moment with the true lengths
    p = biomech.arm_points(true, s.load.theta)
    g = np.array([0.0, 0.0, -true.gravity])
    weight = (true.upper_mass * np.cross(p['com_upper'] - p['shoulder'], g)
              + true.fore_mass * np.cross(p['com_fore'] - p['shoulder'], g))
    np.testing.assert_allclose(_moment_about_shoulder(true, s.load.theta, s.load.wrench_world),
                               -weight, atol=1e-6)
