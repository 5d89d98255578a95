"""The casualty's passive arm hanging on the grasp: its configuration and its wrench (ROS-free).

The arm is :mod:`bioplan_safety.biomech`'s: its configuration is the limb IK of the grasp frame
the hand holds, its wrench the chosen "true" force-distribution model (``LoadParams.model``),
plus passive muscle tone, an injected axial push along the humerus, and ground support.

Frames (aMb = pose of frame b in frame a, 4x4): ``w`` world (casualty frame, z up, ground
z = 0), ``b`` robot base (panda_link0), ``e`` hand TCP (panda_hand_tcp), ``g`` grasp frame on the
forearm. The limb's wrench (:func:`bioplan_safety.biomech.solve_reactions`) is the robot's wrench
ON the forearm, world axes, torque about the grasp point G. The robot feels its negative; moved
to the TCP and expressed in base axes (:func:`wrench_on_robot_at_tcp`) it is ``w_on_robot``
(force, torque about the TCP), the wrench that ``tau_J - g(q) = J^T w_on_robot`` refers to.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence, Tuple

import numpy as np

from bioplan_safety import biomech
from bioplan_safety.biomech import limb_ik
from bioplan_safety.biomech.limb_reference import null_space_reference, null_space_weight

from .params import LoadParams

__all__ = ['LoadState', 'LimbLoadModel', 'limb_jacobian', 'wrench_on_robot_at_tcp']

#: elbow flexion above which the grasp fixes the limb's rotation / pronation split [rad]
_OBSERVED_FLEXION = 0.15


def limb_jacobian(arm: 'biomech.ArmModel', theta: np.ndarray) -> np.ndarray:
    """6x5 Jacobian of the grasp frame (world axes, linear rows at the grasp point) w.r.t. theta.

    Columns are the joint twists: angular part the world joint axis a_i, linear part
    a_i x (G - o_i) for a point o_i on the axis.
    """
    axes, origins = biomech.joint_axes_world(arm, theta)
    G = biomech.arm_points(arm, theta)['grasp']
    J = np.empty((6, 5))
    J[3:] = axes.T
    J[:3] = np.cross(axes, G - origins).T
    return J


@dataclass(frozen=True)
class LoadState:
    """Result of one load update (immutable: the control loop reads it without a lock).

    Attributes
    ----------
    stamp_ns : sample time of the q it was computed from
    attached : the hand holds the arm (IK residual within the attach tolerances)
    theta : limb configuration (5) [rad] (where the arm lies when not attached)
    position_error, orientation_error : limb IK residual [m, rad]
    wrench_world : robot ON the forearm (6), world axes, torque about the grasp point [N, N*m]
        (zero when not attached)
    reactions : biomech.Reactions of the true model (None when not attached); shoulder/elbow
        forces include the axial push and the muscle relief (force balance)
    ground_supported, well_posed : of the true model at theta
    muscle_torques : tau_m (5) the muscles exert on the limb [N*m]
    """

    stamp_ns: int = 0
    attached: bool = False
    theta: np.ndarray = field(default_factory=lambda: np.zeros(5))
    position_error: float = math.inf
    orientation_error: float = math.inf
    wrench_world: np.ndarray = field(default_factory=lambda: np.zeros(6))
    reactions: Optional[object] = None
    ground_supported: bool = False
    well_posed: bool = True
    muscle_torques: np.ndarray = field(default_factory=lambda: np.zeros(5))


def _ik_result(result) -> Tuple[np.ndarray, float, float]:
    """(theta, position error, orientation error) of a biomech.limb_ik result."""
    if isinstance(result, tuple):
        theta, perr, aerr = result[0], result[1], result[2]
        return np.asarray(theta, dtype=float), float(perr), float(aerr)
    return (np.asarray(result.theta, dtype=float), float(result.position_error),
            float(result.orientation_error))


def true_arm(params: LoadParams, side: str = 'right') -> 'biomech.ArmModel':
    """The simulated casualty's arm: Table I with the load's masses and lengths (the grasp at
    the same fraction of the forearm's length as Table I's, radii and CoM fractions kept)."""
    ref = biomech.ArmModel
    return biomech.ArmModel.default(
        side=side, upper_mass=params.upper_mass, fore_mass=params.fore_mass,
        upper_length=params.upper_length, fore_length=params.fore_length,
        grasp_distance=params.fore_length * ref.grasp_distance / ref.fore_length)


class LimbLoadModel:
    """The casualty's passive arm attached at the grasp: configuration and wrench on the robot.

    Parameters
    ----------
    params : LoadParams
    side : the arm's side (from the limb plan or the parameter)
    theta_rest : where the arm lies when it is not held (IK warm start)
    """

    def __init__(self, params: LoadParams, side: str = 'right',
                 theta_rest: Optional[Sequence[float]] = None):
        self.params = params.validate()
        self.side = side
        self.arm = true_arm(params, side)
        self.theta = np.asarray(params.initial_joints if theta_rest is None else theta_rest,
                                dtype=float).copy()
        self.attached = False

    def place(self, theta: Sequence[float]) -> None:
        """Put the (unheld) arm at ``theta`` (e.g. the limb plan's first configuration)."""
        self.theta = biomech.as_theta(theta).copy()
        self.attached = False

    def update(self, wMg: np.ndarray, stamp_ns: int = 0) -> LoadState:
        """Limb state and wrench for the grasp frame the hand holds (world pose wMg).

        An arm that is not held lies still: the hand picks it up only when its grasp frame is
        within the attach tolerances of the arm's own grasp frame (the hand really is at the
        grasp). A held arm follows the hand through the limb IK (warm-started); when the hand
        leaves the arm's reach (IK residual over the tolerances) the arm is released and stays
        where it was (the gripper itself is not modelled).
        """
        p = self.params
        if not p.enabled:
            self.attached = False
            return LoadState(stamp_ns=stamp_ns, theta=self.theta.copy())
        if not self.attached:
            perr, aerr = _pose_errors(biomech.grasp_pose(self.arm, self.theta), wMg)
            if perr > p.attach_position_tolerance or aerr > p.attach_orientation_tolerance:
                return LoadState(stamp_ns=stamp_ns, theta=self.theta.copy(), position_error=perr,
                                 orientation_error=aerr)
        weight = null_space_weight(self.theta, p.null_space_weight, _OBSERVED_FLEXION)
        ref = null_space_reference(self.theta, p.muscle_rest) if weight > 0.0 else None
        theta, perr, aerr = _ik_result(limb_ik(self.arm, wMg, self.theta,
                                               max_iter=int(p.ik_max_iterations),
                                               theta_ref=ref, ref_weight=weight))
        attached = (perr <= p.attach_position_tolerance and aerr <= p.attach_orientation_tolerance
                    and bool(np.all(np.isfinite(theta))))
        self.attached = attached
        if not attached:
            return LoadState(stamp_ns=stamp_ns, theta=self.theta.copy(), position_error=perr,
                             orientation_error=aerr)
        self.theta = theta
        return self.loaded_state(theta, stamp_ns, perr, aerr)

    def loaded_state(self, theta: np.ndarray, stamp_ns: int = 0, perr: float = 0.0,
                     aerr: float = 0.0) -> LoadState:
        """LoadState of the arm held at configuration ``theta`` (no IK)."""
        p = self.params
        rx = biomech.solve_reactions(self.arm, theta, p.model, ground_tolerance=p.ground_tolerance)
        w = np.array(rx.wrench, dtype=float)
        tau_m = np.zeros(5)
        if not rx.ground_supported:
            k = np.asarray(p.muscle_stiffness)
            shift = np.zeros(3)
            if np.any(k > 0.0):
                tau_m = -k * (theta - np.asarray(p.muscle_rest))
                # Equilibrium in joint space: J_l^T w + Q_gravity + tau_m = 0. The model's wrench
                # balances gravity alone, so the muscles change it by dw with J_l^T dw = -tau_m;
                # the minimum-norm dw leaves the axial (null-space) push unchanged.
                J_l = limb_jacobian(self.arm, theta)
                dw = np.linalg.lstsq(J_l.T, -tau_m, rcond=None)[0]
                w += dw
                shift -= dw[:3]  # forearm force balance: r2 = -f - m_b g
            if p.axial_push != 0.0:
                pts = biomech.arm_points(self.arm, theta)
                h = pts['humerus_axis']
                d = p.axial_push
                # The statics' null space: r1, r2 += d h, f -= d h, t += d (G - E) x h.
                w[:3] -= d * h
                w[3:] += d * np.cross(pts['grasp'] - pts['elbow'], h)
                shift += d * h
            if np.any(shift != 0.0):
                rx = _shifted_reactions(rx, shift, w)
        return LoadState(stamp_ns=stamp_ns, attached=True, theta=np.array(theta, dtype=float),
                         position_error=perr, orientation_error=aerr, wrench_world=w,
                         reactions=rx, ground_supported=bool(rx.ground_supported),
                         well_posed=bool(rx.well_posed), muscle_torques=tau_m)


def _pose_errors(A: np.ndarray, B: np.ndarray) -> Tuple[float, float]:
    """(position distance [m], rotation angle [rad]) between two poses."""
    R = A[:3, :3].T @ B[:3, :3]
    cos = max(-1.0, min(1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3])), math.acos(cos)


def _shifted_reactions(rx, shift: np.ndarray, wrench: np.ndarray):
    """A copy of biomech Reactions with r1, r2 += shift and the wrench replaced."""
    return biomech.Reactions(rx.model, rx.shoulder_force + shift, rx.elbow_force + shift,
                             rx.elbow_torque, rx.elbow_torque_axis, wrench, rx.well_posed,
                             rx.rank_deficient, rx.rank, rx.ground_supported, rx.axial_band,
                             rx.residual, rx.humerus_axis)


def wrench_on_robot_at_tcp(wrench_on_forearm_world: np.ndarray, bRw: np.ndarray,
                           r_tcp_to_grasp_base: np.ndarray) -> np.ndarray:
    """The wrench the forearm exerts on the robot, base axes, torque about the TCP.

    Parameters
    ----------
    wrench_on_forearm_world : (6,) robot ON the forearm, world axes, torque about the grasp point
    bRw : (3, 3) rotation of world axes into base axes
    r_tcp_to_grasp_base : (3,) grasp point minus TCP, base axes
    """
    f = -(bRw @ wrench_on_forearm_world[:3])
    t = -(bRw @ wrench_on_forearm_world[3:])
    r = r_tcp_to_grasp_base
    out = np.empty(6)
    out[:3] = f
    # t + r x f written out: np.cross's call overhead on 3-vectors is a large share of a cycle
    out[3] = t[0] + r[1] * f[2] - r[2] * f[1]
    out[4] = t[1] + r[2] * f[0] - r[0] * f[2]
    out[5] = t[2] + r[0] * f[1] - r[1] * f[0]
    return out
