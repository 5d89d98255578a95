"""The Franka CDR codec round trip: what the templates encode, the fast readers decode exactly."""

from __future__ import annotations

import struct
from types import SimpleNamespace

import numpy as np
import pytest
from rclpy.serialization import deserialize_message

from bioplan_msgs.msg import FrankaRobotState, ZeroJacobian
from bioplan_safety.robot import cdr, franka_cdr
from bioplan_safety.robot.panda import ARM_JOINT_NAMES


def _sample(rng) -> SimpleNamespace:
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    pose = np.concatenate([rng.normal(size=3), quat])
    return SimpleNamespace(
        q=rng.normal(size=7), dq=rng.normal(size=7), tau_J=rng.normal(size=7) * 10,
        q_d=rng.normal(size=7), dq_d=rng.normal(size=7), tau_J_d=rng.normal(size=7),
        tau_ext=rng.normal(size=7), o_f_ext=rng.normal(size=6), ee_pose=pose,
        ee_pose_d=np.roll(pose, 1), time_s=float(rng.uniform(0, 1e4)),
        robot_mode=int(rng.integers(0, 7)), J=rng.normal(size=(6, 7)))


@pytest.mark.parametrize('seed', range(5))
def test_state_and_jacobian_round_trip(seed):
    rng = np.random.default_rng(seed)
    state_t, mode_at = franka_cdr.state_template(FrankaRobotState(), ARM_JOINT_NAMES, 'panda_link0')
    jac_t = franka_cdr.jacobian_template(ZeroJacobian(), 'panda_link0', 'panda_hand_tcp')
    for _ in range(3):            # the templates are reused: every fill overwrites the last
        s = _sample(rng)
        stamp = int(rng.integers(0, 2**60))   # within builtin_interfaces/Time's int32 seconds
        raw = franka_cdr.fill_state_template(state_t, mode_at, s, stamp, 0.75)
        cdr.check_canonical(raw, FrankaRobotState)
        got_stamp, q, tau, pose = franka_cdr.robot_state_fields(raw)
        assert got_stamp == stamp
        assert np.array_equal(q, s.q) and np.array_equal(tau, s.tau_J)
        assert np.array_equal(pose, s.ee_pose)
        got_stamp, names, position, velocity = franka_cdr.measured_joints_fields(raw)
        assert (got_stamp, names) == (stamp, tuple(ARM_JOINT_NAMES))
        assert np.array_equal(position, s.q) and np.array_equal(velocity, s.dq)
        assert franka_cdr.header_stamp_ns(franka_cdr.with_header_stamp(raw, stamp + 7)) == stamp + 7
        m = deserialize_message(raw, FrankaRobotState)        # rclpy agrees on every field
        assert m.robot_mode == s.robot_mode and m.control_command_success_rate == 0.75
        assert np.array_equal(m.desired_joint_state.effort, s.tau_J_d)

        raw = franka_cdr.fill_jacobian_template(jac_t, s, stamp + 1)
        cdr.check_canonical(raw, ZeroJacobian)
        got_stamp, q, values = franka_cdr.zero_jacobian_fields(raw)
        assert got_stamp == stamp + 1 and np.array_equal(q, s.q)
        assert np.array_equal(values.reshape((6, 7), order='F'), s.J)   # column-major, libfranka


def test_a_truncated_message_is_refused():
    state_t, mode_at = franka_cdr.state_template(FrankaRobotState(), ARM_JOINT_NAMES, 'panda_link0')
    raw = franka_cdr.fill_state_template(state_t, mode_at, _sample(np.random.default_rng(1)), 5)
    with pytest.raises((ValueError, struct.error)):
        franka_cdr.robot_state_fields(raw[:len(raw) // 2])
