"""From the Panda's measured torques to the wrench on the human and the limb configuration (ROS-free).

Frames (aMb = pose of frame b in frame a, 4x4): ``w`` world (casualty frame, z up), ``b`` robot
base (panda_link0), ``e`` hand TCP (the frame of ``o_t_ee`` and of the zero Jacobian), ``g``
grasp frame; the grasp held is ``wMg = wMb @ bMe @ eMg``. The zero Jacobian ``J`` (6x7, base
axes, rows (v, w), linear rows at the TCP) arrives column-major as libfranka hands it out.

From torques to the wrench on the human (:class:`WrenchEstimator`)
------------------------------------------------------------------
Quasi-statically ``tau_J = g(q) + J^T w_on_robot`` (the team's convention, shared with the mock
driver: ``w_on_robot`` is the wrench the human exerts on the robot at the TCP, base axes). So
``tau_ext = tau_J - g(q)`` and ``w_on_robot = pinv(J^T) tau_ext`` (7 equations, 6 unknowns, least
squares through the eigen-decomposition of J J^T; J's condition number is checked because near
a Panda singularity the recovery amplifies torque noise without bound). The wrench ON the human is
``-torque_sign * w_on_robot``; ``torque_sign`` (+1) is there because libfranka's link-side
``tau_J`` is the torque the joints apply, for which statics give ``tau_J - g = J^T w_robot_on_load``:
on a real robot check the sign once with a known load. The reference point then moves from the
TCP E to the grasp point G (``t_G = t_E + (E - G) x f``) and the wrench is rotated into world
axes, which is what :func:`bioplan_safety.biomech.solve_measured` takes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Optional, Sequence

import numpy as np
import pinocchio as pin

from bioplan_safety import biomech
from bioplan_safety.biomech import (ArmModel, Reactions, SafetyLimits, limb_ik,
                                    solve_measured)
from bioplan_safety.biomech.limb_reference import LimbReference
from bioplan_safety.errors import BioplanError
# The one import of the Panda model in the safety package's monitor/analysis code.
from bioplan_safety.robot.panda import PandaModel

if TYPE_CHECKING:
    from bioplan_safety.monitor.core import MonitorParams

__all__ = ['MonitorError', 'Measurement', 'WrenchEstimator', 'load_panda', 'unpack_jacobian']

_GRAVITY_WORLD = np.array([0.0, 0.0, -biomech.GRAVITY])


class MonitorError(BioplanError):
    """Invalid monitor input or parameter; ``code`` names a bioplan_msgs/ErrorCodes constant."""

    code = 'INVALID_ARGUMENT'


def _finite(a: np.ndarray) -> bool:
    """All entries finite (one reduction: a NaN or inf anywhere makes the sum non-finite)."""
    return math.isfinite(float(np.sum(a)))


def load_panda() -> PandaModel:
    """The Panda model the monitor uses for g(q) (example-robot-data URDF via Pinocchio)."""
    return PandaModel.load()


def unpack_jacobian(data: Sequence[float]) -> np.ndarray:
    """42 column-major values (libfranka layout) -> 6x7 matrix (no validation; see the checks)."""
    return np.asarray(data, dtype=float).reshape((6, 7), order='F')


@dataclass
class Measurement:
    """What one paired sample says about the human arm (world frame)."""

    wrench: np.ndarray            # (6,) robot ON the forearm, torque about G, world axes
    wMg: np.ndarray               # (4,4) measured grasp pose
    condition: float              # condition number of J
    theta: Optional[np.ndarray] = None   # limb configuration (None without an arm model)
    ik_position_error: float = 0.0
    ik_orientation_error: float = 0.0
    reactions: Optional[Reactions] = None  # measured mode
    q: Optional[np.ndarray] = None         # (7,) measured robot joints of the sample
    tau_J: Optional[np.ndarray] = None     # (7,) measured joint torques
    stamp_ns: int = 0                      # stamp of the sample (set by MonitorCore)

    def attached(self, params: MonitorParams) -> bool:
        """The grasp lies on the limb model within the IK tolerances."""
        return (self.ik_position_error <= params.ik_position_tolerance
                and self.ik_orientation_error <= params.ik_orientation_tolerance)


class WrenchEstimator:
    """tau_J, q, J, bMe -> the wrench on the human at the grasp and the limb configuration.

    Parameters
    ----------
    panda : PandaModel (its pin.Model is shared, this object keeps its own data and a copy
        whose gravity is the world's gravity in base axes)
    wMb : (4,4) robot base in world
    eMg : (4,4) TCP -> grasp transform
    arm : ArmModel of the casualty's arm (None: wrench only)
    torque_sign : module docstring
    """

    def __init__(self, panda: PandaModel, wMb: np.ndarray, eMg: np.ndarray,
                 arm: Optional[ArmModel] = None, torque_sign: float = 1.0,
                 ik_step_tolerance: float = 1e-10, reference: Optional[LimbReference] = None,
                 reference_weight: float = 0.0) -> None:
        self.wMb = np.array(wMb, dtype=float)
        self.eMg = np.array(eMg, dtype=float)
        for name, pose in (('wMb', self.wMb), ('eMg', self.eMg)):
            if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
                raise MonitorError(f'{name} must be a finite 4x4 transform')
        self.arm = arm
        self.torque_sign = float(torque_sign)
        self.ik_step_tolerance = float(ik_step_tolerance)
        self.wRb = self.wMb[:3, :3]
        self._model = panda.model.copy()
        self._model.gravity.linear = self.wRb.T @ _GRAVITY_WORLD
        self._data = self._model.createData()
        self.theta: Optional[np.ndarray] = None   # warm start of the limb IK
        self.reference = reference                 # resolves the limb IK's null space
        self.reference_weight = float(reference_weight)

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q) [N m] under the world's gravity expressed in the (possibly tilted) base."""
        return pin.computeGeneralizedGravity(self._model, self._data, q)

    def wrench_on_human(self, q: np.ndarray, tau_J: np.ndarray, J: np.ndarray,
                        bMe: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(wrench on the forearm at G in world axes (6), wMg (4,4), condition number of J)."""
        tau_ext = tau_J - self.gravity(q)
        # pinv(J^T) tau = (J J^T)^-1 J tau through the eigen-decomposition of J J^T (its
        # eigenvalues are J's squared singular values): a third cheaper than J's SVD, and below
        # jacobian_condition_max (1e3, so <= 1e6 for J J^T) it loses nothing measurable.
        lam, V = np.linalg.eigh(J @ J.T)          # ascending
        if lam[0] > 0.0:
            condition = math.sqrt(lam[-1] / lam[0])
            w_on_robot = V @ ((V.T @ (J @ tau_ext)) / lam)
        else:
            condition, w_on_robot = math.inf, np.full(6, np.nan)
        w_tcp = -self.torque_sign * w_on_robot            # on the human, at E, base axes
        r = bMe[:3, :3] @ self.eMg[:3, 3]                  # E -> G, base axes
        f = w_tcp[:3]
        # t_G = t_E + (E - G) x f, written out (np.cross costs more than the rest of this line)
        t_g = w_tcp[3:] - (r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2],
                           r[0] * f[1] - r[1] * f[0])
        wrench = np.concatenate([self.wRb @ f, self.wRb @ t_g])
        wMg = self.wMb @ bMe @ self.eMg
        return wrench, wMg, condition

    def measure(self, q: np.ndarray, tau_J: np.ndarray, J: np.ndarray, bMe: np.ndarray,
                limits: Optional[SafetyLimits] = None, solve: bool = True) -> Measurement:
        """Wrench, limb configuration (warm-started IK) and measured reactions of one sample."""
        wrench, wMg, condition = self.wrench_on_human(q, tau_J, J, bMe)
        m = Measurement(wrench, wMg, condition, q=q, tau_J=tau_J)
        if self.arm is None:
            return m
        ref, weight = None, 0.0
        if self.reference is not None:
            weight = self.reference.weight(self.theta, self.reference_weight)
            if weight > 0.0:
                ref = self.reference.reference(wMg, self.theta)
        theta, perr, rerr = limb_ik(self.arm, wMg, self.theta, tol=self.ik_step_tolerance,
                                    theta_ref=ref, ref_weight=weight)
        if self.reference is not None:
            self.reference.observe(theta)
        self.theta = theta
        m.theta, m.ik_position_error, m.ik_orientation_error = theta, perr, rerr
        if solve and _finite(wrench):
            m.reactions = solve_measured(self.arm, theta, wrench, limits=limits)
        return m
