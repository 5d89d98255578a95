"""What the simulated Panda reports each cycle, as libfranka does (ROS-free).

:class:`RobotSample` is one cycle's robot state; :func:`fill_kinematics` fills its zero
Jacobian, TCP pose and gravity torques at the measured joints (Pinocchio, one pass);
:class:`TorqueSensor` its measured torques ``tau_J = g(q) + J(q)^T w_on_robot + bias + noise``,
the filtered external torque ``tau_ext_hat_filtered`` (a first-order low-pass of tau_J - g(q))
and the external wrench estimate ``O_F_ext_hat_K`` through pinv(J^T).

Frames: ``b`` robot base (panda_link0), ``e`` hand TCP (panda_hand_tcp: the frame of o_t_ee and
of the zero Jacobian, linear rows at the TCP, base axes: LOCAL_WORLD_ALIGNED); wrenches on the
robot are at the TCP in base axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np
import pinocchio as pin

from bioplan_safety.robot.panda import PandaModel

from .limb_load import LoadState
from .modes import ROBOT_MODE_IDLE

__all__ = ['RobotSample', 'TorqueSensor', 'fill_kinematics']


@dataclass
class RobotSample:
    """One control cycle's robot state (the arrays are reused from cycle to cycle).

    Attributes
    ----------
    stamp_ns : sample time (ROS clock) [ns]; time_s : robot time since start [s]
    q, dq : measured joints; q_d, dq_d : desired joints
    tau_J : measured torques; tau_J_d : noise- and bias-free torques at q; gravity : g(q)
    tau_ext : filtered external torque estimate tau_J - g(q)
    o_f_ext : external wrench estimate on the robot at the TCP, base axes (from tau_ext)
    wrench_true : the simulated wrench on the robot at the TCP, base axes (ground truth)
    J : zero Jacobian (6x7); bMe, bMe_d : measured and desired TCP pose
    ee_pose, ee_pose_d : the same as (x, y, z, qx, qy, qz, qw), qw >= 0
    robot_mode : franka robot mode; load : LoadState used this cycle
    """

    stamp_ns: int = 0
    time_s: float = 0.0
    q: np.ndarray = field(default_factory=lambda: np.zeros(7))
    dq: np.ndarray = field(default_factory=lambda: np.zeros(7))
    q_d: np.ndarray = field(default_factory=lambda: np.zeros(7))
    dq_d: np.ndarray = field(default_factory=lambda: np.zeros(7))
    tau_J: np.ndarray = field(default_factory=lambda: np.zeros(7))
    tau_J_d: np.ndarray = field(default_factory=lambda: np.zeros(7))
    gravity: np.ndarray = field(default_factory=lambda: np.zeros(7))
    tau_ext: np.ndarray = field(default_factory=lambda: np.zeros(7))
    o_f_ext: np.ndarray = field(default_factory=lambda: np.zeros(6))
    wrench_true: np.ndarray = field(default_factory=lambda: np.zeros(6))
    J: np.ndarray = field(default_factory=lambda: np.zeros((6, 7)))
    bMe: np.ndarray = field(default_factory=lambda: np.eye(4))
    bMe_d: np.ndarray = field(default_factory=lambda: np.eye(4))
    ee_pose: np.ndarray = field(default_factory=lambda: np.array([0, 0, 0, 0, 0, 0, 1.0]))
    ee_pose_d: np.ndarray = field(default_factory=lambda: np.array([0, 0, 0, 0, 0, 0, 1.0]))
    robot_mode: int = ROBOT_MODE_IDLE
    load: LoadState = field(default_factory=LoadState)


def _pose7(M: 'pin.SE3', out: np.ndarray) -> None:
    """(x, y, z, qx, qy, qz, qw) of an SE3 into ``out``, with qw >= 0 (geometry_msgs order)."""
    out[:3] = M.translation
    out[3:] = pin.Quaternion(M.rotation).coeffs()
    if out[6] < 0.0:
        out[3:] *= -1.0


def fill_kinematics(panda: PandaModel, data: 'pin.Data', desired_data: Optional['pin.Data'],
                    s: RobotSample) -> None:
    """Zero Jacobian, TCP pose and gravity at ``s.q``; the desired TCP pose at ``s.q_d`` when
    ``desired_data`` is given (a tracking lag), else the measured one."""
    model = panda.model
    q = s.q
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    s.J[:] = pin.getFrameJacobian(model, data, panda.tcp_fid, pin.LOCAL_WORLD_ALIGNED)
    tcp = data.oMf[panda.tcp_fid]
    s.bMe[:] = tcp.homogeneous
    _pose7(tcp, s.ee_pose)
    s.gravity[:] = pin.computeGeneralizedGravity(model, data, q)
    if desired_data is not None:
        pin.framesForwardKinematics(model, desired_data, s.q_d)
        tcp_d = desired_data.oMf[panda.tcp_fid]
        s.bMe_d[:] = tcp_d.homogeneous
        _pose7(tcp_d, s.ee_pose_d)
    else:
        s.bMe_d[:] = s.bMe
        s.ee_pose_d[:] = s.ee_pose


class TorqueSensor:
    """The joint torque sensor and libfranka's external-torque estimate.

    Parameters
    ----------
    seed : noise seed (-1: from the OS)
    """

    def __init__(self, seed: int = -1):
        self.reseed(seed)
        self._filter_init = False
        self._tau_ext_state = np.zeros(7)

    def reseed(self, seed: int) -> None:
        """A new noise generator (the noise already drawn is dropped)."""
        self._rng = np.random.default_rng(None if seed < 0 else seed)
        self.drop_noise()

    def drop_noise(self) -> None:
        """Draw the noise anew at the next sample (after a change of its standard deviation)."""
        self._noise = np.zeros((0, 7))
        self._noise_i = 0

    def measure(self, s: RobotSample, bias: Sequence[float], noise_std: float, filter_hz: float,
                dt: float) -> None:
        """``s.tau_J``, ``s.tau_ext`` and ``s.o_f_ext`` from ``s.tau_J_d``, ``s.gravity``, ``s.J``.

        Parameters
        ----------
        s : the sample (noise- and bias-free torques, gravity and Jacobian filled in)
        bias : constant offset (7) [N*m]; noise_std : Gaussian noise std per joint [N*m]
        filter_hz : cut-off of the first-order filter of tau_ext [Hz]; dt : the period [s]
        """
        # Noise pre-drawn in blocks: one generator call per 1000 cycles.
        s.tau_J[:] = s.tau_J_d
        s.tau_J += bias
        if noise_std > 0.0:
            if self._noise_i >= len(self._noise):
                self._noise = self._rng.standard_normal((1000, 7)) * noise_std
                self._noise_i = 0
            s.tau_J += self._noise[self._noise_i]
            self._noise_i += 1
        # The filter state lives apart from the sample, which fault injection may overwrite.
        raw = s.tau_J - s.gravity
        if not self._filter_init:
            self._tau_ext_state[:] = raw
            self._filter_init = True
        else:
            alpha = 1.0 - math.exp(-2.0 * math.pi * filter_hz * dt)
            self._tau_ext_state += alpha * (raw - self._tau_ext_state)
        s.tau_ext[:] = self._tau_ext_state
        J = s.J
        try:
            s.o_f_ext[:] = np.linalg.solve(J @ J.T, J @ s.tau_ext)
        except np.linalg.LinAlgError:
            s.o_f_ext[:] = np.linalg.lstsq(J.T, s.tau_ext, rcond=None)[0]
