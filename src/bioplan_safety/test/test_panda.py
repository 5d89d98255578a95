"""Panda model: limits from the URDF, zero Jacobian, gravity, column-major packing, grasp frame."""
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import pytest

from bioplan_safety.robot.panda import (
    ARM_JOINT_NAMES, InvalidArgumentError, ModelUnavailableError, PandaModel,
    default_hand_to_grasp, find_panda_urdf, pack_column_major, pose_from_xyz_rpy,
    unpack_column_major, xyz_rpy_from_pose)


@pytest.fixture(scope='module')
def panda():
    return PandaModel.load()


def random_q(panda, rng, shrink=0.9):
    mid, half = panda.q_mid, 0.5 * (panda.q_max - panda.q_min) * shrink
    return rng.uniform(mid - half, mid + half)


def test_limits_match_urdf(panda):
    root = ET.parse(find_panda_urdf()).getroot()
    limits = {j.get('name'): j.find('limit') for j in root.findall('joint')}
    assert panda.joint_names == ARM_JOINT_NAMES
    for i, name in enumerate(ARM_JOINT_NAMES):
        lim = limits[name]
        assert panda.q_min[i] == pytest.approx(float(lim.get('lower')))
        assert panda.q_max[i] == pytest.approx(float(lim.get('upper')))
        assert panda.dq_max[i] == pytest.approx(float(lim.get('velocity')))
    assert panda.model.nq == 7


def fd_jacobian(panda, q, data, h=1e-6):
    J = np.zeros((6, 7))
    for c in range(7):
        dq = np.zeros(7)
        dq[c] = h
        Tp, Tm = panda.tcp_pose(q + dq, data), panda.tcp_pose(q - dq, data)
        J[:3, c] = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
        # angular velocity in base axes: R(q+h) R(q-h)^T = exp([w] 2h)
        J[3:, c] = pin.log3(Tp[:3, :3] @ Tm[:3, :3].T) / (2 * h)
    return J


def test_zero_jacobian_matches_finite_differences(panda):
    rng = np.random.default_rng(7)
    data = panda.create_data()
    for _ in range(5):
        q = random_q(panda, rng)
        J = panda.zero_jacobian(q, data)
        assert J.shape == (6, 7)
        np.testing.assert_allclose(J, fd_jacobian(panda, q, data), atol=1e-6)


def test_grasp_jacobian_with_offset(panda):
    eMg = pose_from_xyz_rpy((0.02, -0.03, 0.05), (0.3, -0.2, 0.4))
    p2 = panda.with_hand_to_grasp(eMg)
    rng = np.random.default_rng(3)
    data = p2.create_data()
    q = random_q(p2, rng)
    Jg = p2.grasp_jacobian(q, data)
    h = 1e-6
    for c in range(7):
        dq = np.zeros(7)
        dq[c] = h
        v = (p2.grasp_pose(q + dq, data)[:3, 3] - p2.grasp_pose(q - dq, data)[:3, 3]) / (2 * h)
        np.testing.assert_allclose(Jg[:3, c], v, atol=1e-6)
    np.testing.assert_allclose(Jg[3:], p2.zero_jacobian(q, data)[3:])


def test_gravity_is_gradient_of_potential_energy(panda):
    rng = np.random.default_rng(11)
    data = panda.create_data()
    h = 1e-6
    for _ in range(3):
        q = random_q(panda, rng)
        g = panda.gravity_torques(q, data)
        fd = np.zeros(7)
        for c in range(7):
            dq = np.zeros(7)
            dq[c] = h
            Vp = pin.computePotentialEnergy(panda.model, data, q + dq)
            Vm = pin.computePotentialEnergy(panda.model, data, q - dq)
            fd[c] = (Vp - Vm) / (2 * h)
        np.testing.assert_allclose(g, fd, atol=1e-5)
        # joint 1 turns about the vertical: gravity does no work on it
        assert abs(g[0]) < 1e-9


def test_gravity_is_linear_in_the_gravity_vector(panda):
    data = panda.create_data()
    q = panda.q_neutral
    g0 = panda.gravity_torques(q, data)
    np.testing.assert_allclose(panda.gravity_torques(q, data, gravity=(0, 0, -9.81)), g0, atol=1e-12)
    np.testing.assert_allclose(panda.gravity_torques(q, data, gravity=(0, 0, 9.81)), -g0, atol=1e-12)
    gx = panda.gravity_torques(q, data, gravity=(1.0, 0, 0))
    gy = panda.gravity_torques(q, data, gravity=(0, 2.0, 0))
    np.testing.assert_allclose(panda.gravity_torques(q, data, gravity=(1.0, 2.0, -9.81)),
                               gx + gy + g0, atol=1e-12)
    np.testing.assert_allclose(panda.gravity_torques(q, data, gravity=(0, 0, 0)), 0, atol=1e-12)


def test_wrench_round_trip_through_gravity_torques(panda):
    rng = np.random.default_rng(5)
    data = panda.create_data()
    for _ in range(5):
        q = random_q(panda, rng, 0.7)
        J = panda.zero_jacobian(q, data)
        assert np.linalg.cond(J) < 1e3
        w = np.concatenate([rng.normal(0, 20, 3), rng.normal(0, 2, 3)])
        tau = panda.gravity_torques(q, data) + J.T @ w
        w_rec = np.linalg.pinv(J.T) @ (tau - panda.gravity_torques(q, data))
        np.testing.assert_allclose(w_rec, w, atol=1e-9 * (1 + np.abs(w).max()) * np.linalg.cond(J))


def test_column_major_pack_unpack(panda):
    rng = np.random.default_rng(2)
    J = rng.normal(size=(6, 7))
    data = pack_column_major(J)
    assert data.shape == (42,)
    for r in range(6):
        for c in range(7):
            assert data[6 * c + r] == J[r, c]
    np.testing.assert_array_equal(unpack_column_major(data), J)
    Jm = panda.zero_jacobian(panda.q_neutral)
    np.testing.assert_array_equal(unpack_column_major(pack_column_major(Jm)), Jm)
    with pytest.raises(InvalidArgumentError):
        unpack_column_major(np.zeros(41))
    with pytest.raises(InvalidArgumentError):
        pack_column_major(np.full((6, 7), np.nan))


def test_frames_and_default_grasp(panda):
    q = panda.q_neutral
    data = panda.create_data()
    bMf = panda.frame_pose(q, 'flange', data)
    bMe = panda.tcp_pose(q, data)
    # TCP is 0.1034 m along the hand z axis beyond the flange (hand z = flange z)
    np.testing.assert_allclose(bMe[:3, 3] - bMf[:3, 3], 0.1034 * bMf[:3, 2], atol=1e-9)
    for side in ('right', 'left'):
        for tilt in (0.0, 0.6):
            eMg = default_hand_to_grasp(side, tilt)
            np.testing.assert_allclose(eMg[:3, :3] @ eMg[:3, :3].T, np.eye(3), atol=1e-12)
            p2 = panda.with_hand_to_grasp(eMg)
            bMg = p2.grasp_pose(q, data)
            np.testing.assert_allclose(bMg, bMe @ eMg)
            # approach tilted by the roll about the forearm axis; fingers (y_e) across x_g
            assert bMe[:3, 2] @ bMg[:3, 2] == pytest.approx(np.cos(tilt))
            assert abs(bMe[:3, 1] @ bMg[:3, 0]) < 1e-12
            np.testing.assert_allclose(bMe[:3, 0], bMg[:3, 0], atol=1e-12)
            np.testing.assert_allclose(p2.tcp_target_from_grasp(bMg), bMe, atol=1e-12)
    # mirror images: opposite roll
    np.testing.assert_allclose(default_hand_to_grasp('left', 0.3),
                               np.linalg.inv(default_hand_to_grasp('right', 0.3)), atol=1e-12)
    with pytest.raises(InvalidArgumentError):
        default_hand_to_grasp('middle')


def test_pose_helpers_round_trip():
    p = np.array([0.1, -0.2, 0.3, 0.4, -0.5, 1.2])
    np.testing.assert_allclose(xyz_rpy_from_pose(pose_from_xyz_rpy(p[:3], p[3:])), p, atol=1e-12)


def test_capsules_follow_the_links(panda):
    rng = np.random.default_rng(9)
    data = panda.create_data()
    links = {c.link for c in panda.capsules}
    assert {f'panda_link{i}' for i in range(8)} <= links and 'panda_hand' in links
    q = random_q(panda, rng)
    names, A, B, R = panda.capsules_in_base(q, data)
    assert len(names) == len(panda.capsules) == len(R)
    for c, a in zip(panda.capsules, A):
        M = panda.frame_pose(q, c.link, data)
        np.testing.assert_allclose(a, M[:3, :3] @ c.a + M[:3, 3], atol=1e-12)
    assert np.all(R > 0)


def test_input_validation(panda, monkeypatch):
    with pytest.raises(InvalidArgumentError) as e:
        panda.tcp_pose(np.array([np.nan] * 7))
    assert e.value.code == 'INVALID_ARGUMENT'
    with pytest.raises(InvalidArgumentError):
        panda.gravity_torques(np.zeros(6))
    monkeypatch.setenv('BIOPLAN_PANDA_URDF', '/nonexistent/panda.urdf')
    with pytest.raises(ModelUnavailableError) as e:
        find_panda_urdf()
    assert e.value.code == 'NOT_READY'


def test_reach_bound_holds_over_the_workspace(panda):
    # the IK prefilter must never reject a reachable target: sample the joint space
    rng = np.random.default_rng(13)
    data = panda.create_data()
    _, upper = panda.reach_bounds()
    worst = 0.0
    for _ in range(3000):
        q = rng.uniform(panda.q_min, panda.q_max)
        bMe = panda.tcp_pose(q, data)
        d = np.linalg.norm(panda.j7_origin_for_tcp(bMe) - panda.shoulder_in_base)
        np.testing.assert_allclose(panda.j7_origin_for_tcp(bMe), data.oMi[7].translation, atol=1e-9)
        worst = max(worst, d)
    assert worst <= upper
    assert worst > upper - 0.05  # and it is not uselessly loose
