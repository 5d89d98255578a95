"""Limb inverse kinematics: the arm configuration whose grasp frame matches a measured wMg.

Used by the safety monitor and the mock driver at up to 1 kHz with a warm start (the previous
solution), so it is a small damped Gauss-Newton in closed form: 6D error (position, and rotation
vector log(R_target R^T) weighted by ``rot_weight`` metres per radian), analytic 6x5 Jacobian
(revolute axes n_i through o_i: [n_i x (g - o_i); n_i]), Levenberg damping, projection onto the
range of motion after every step. 5 DOF cannot follow an arbitrary 6D pose: the result is the
weighted least-squares fit, and its residual errors are returned.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import numpy as np

from .errors import InvalidArgumentError
from .model import ArmModel, _fk_scalar as _fk, as_theta, reference_poses

__all__ = ["limb_ik", "grasp_frame_and_jacobian"]

#: Lever arm [m] that turns the joint-step tolerance into a grasp-motion tolerance (limb_ik).
_POSE_STEP_SCALE = 0.1


def _jac(g, axes, S, E) -> list:
    """6x5 geometric Jacobian [n_i x (g - o_i); n_i] as nested lists."""
    rows = [[0.0] * 5 for _ in range(6)]
    for i, n in enumerate(axes):
        o = S if i < 3 else E
        rx, ry, rz = g[0] - o[0], g[1] - o[1], g[2] - o[2]
        rows[0][i] = n[1] * rz - n[2] * ry
        rows[1][i] = n[2] * rx - n[0] * rz
        rows[2][i] = n[0] * ry - n[1] * rx
        rows[3][i] = n[0]
        rows[4][i] = n[1]
        rows[5][i] = n[2]
    return rows


def grasp_frame_and_jacobian(arm: ArmModel, theta: Sequence[float]):
    """Grasp pose wMg (4,4) and its world-frame geometric Jacobian (6,5): [linear; angular]."""
    g, R, axes, S, E = _fk(arm, as_theta(theta))
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = g
    return M, np.array(_jac(g, axes, S, E))


def _rot_error(Rt: np.ndarray, R: list) -> tuple:
    """Rotation vector of Rt R^T (world frame), robust near 0 and pi, plain floats."""
    # E = Rt R^T
    E = [[Rt[i][0] * R[j][0] + Rt[i][1] * R[j][1] + Rt[i][2] * R[j][2] for j in range(3)]
         for i in range(3)]
    vx, vy, vz = E[2][1] - E[1][2], E[0][2] - E[2][0], E[1][0] - E[0][1]
    cos = 0.5 * (E[0][0] + E[1][1] + E[2][2] - 1.0)
    cos = -1.0 if cos < -1.0 else (1.0 if cos > 1.0 else cos)
    if cos > 0.999999:
        return 0.5 * vx, 0.5 * vy, 0.5 * vz  # exact to O(angle^3)
    ang = math.acos(cos)
    if cos > -0.99:
        k = ang / (2.0 * math.sin(ang))
        return k * vx, k * vy, k * vz
    # near pi: axis from the symmetric part
    B = [[0.5 * (E[i][j] + E[j][i]) - (cos if i == j else 0.0) for j in range(3)] for i in range(3)]
    i = max(range(3), key=lambda j: B[j][j])
    nrm = math.sqrt(max(B[i][i], 1e-300))
    ax = [B[0][i] / nrm, B[1][i] / nrm, B[2][i] / nrm]
    if ax[0] * vx + ax[1] * vy + ax[2] * vz < 0.0:
        ax = [-a for a in ax]
    return ax[0] * ang, ax[1] * ang, ax[2] * ang


def limb_ik(arm: ArmModel, wMg_target, theta0: Optional[Sequence[float]] = None, *,
            max_iter: int = 30, tol: float = 1e-10, rot_weight: float = 0.1,
            damping: float = 1e-4, grasp_tol: Optional[float] = None,
            theta_ref: Optional[Sequence[float]] = None, ref_weight: float = 0.0
            ) -> Tuple[np.ndarray, float, float]:
    """Arm configuration whose grasp frame best matches ``wMg_target``.

    Parameters
    ----------
    arm : ArmModel
    wMg_target : (4,4) target grasp pose in world
    theta0 : (5,) warm start (e.g. the previous solution); None tries every reference pose as a
        seed and keeps the best fit (slow path, for a cold start)
    max_iter : iteration cap (a warm start at 1 kHz converges in 1-3)
    tol : stop when the largest joint step falls below tol [rad]
    grasp_tol : also stop when the step moves the grasp by less than this (position, plus
        rotation times ``rot_weight``) [m]: in the null space of a (nearly) straight arm the
        joints can move without moving the grasp. None: 0.1 m * tol, the motion a ``tol`` step
        gives a point 10 cm from its axis; 0: joint steps only
    rot_weight : metres of position error equivalent to one radian of rotation error
    damping : Levenberg damping added to J^T W J [m^2]. Not tiny on purpose: with the arm
        straight, shoulder rotation and forearm pronation share one axis, J^T W J is (nearly)
        singular along rotation = -pronation, and an undamped warm-started solve lets sensor
        noise walk both joints to their range-of-motion bounds, where the grasp can no longer
        be tracked (the mock driver dropped the arm that way: docs/decisions.md).
    theta_ref : (5,) reference configuration that resolves the null space (e.g. the executed
        plan's configuration at this grasp): each step minimises
        ``|J d - e|_W^2 + ref_weight^2 |theta + d - theta_ref|^2``. Where the grasp fixes the
        joints this biases them by ~``ref_weight^2 / sigma^2`` of their distance to the
        reference (sigma: the Jacobian's singular values, ~0.1-0.5 m/rad: <= 1e-3 for the
        default weight of the monitor); along the straight-arm null space (sigma ~ 0), where
        damping alone lets noise walk the split rotation / pronation, it holds the reference's.
        None: no reference (the damped solve alone)
    ref_weight : metres of grasp error equivalent to one radian from ``theta_ref`` [m/rad]

    Returns
    -------
    theta : (5,) inside the range of motion [rad]
    pos_err : float, |p_target - p(theta)| [m]
    rot_err : float, angle of R_target R(theta)^T [rad]
    """
    T = np.asarray(wMg_target, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InvalidArgumentError("wMg_target must be a finite 4x4 matrix")
    if theta0 is None:
        best = None
        for seed in reference_poses(arm.side).values():
            sol = limb_ik(arm, T, seed, max_iter=max_iter, tol=tol, rot_weight=rot_weight,
                          damping=damping, grasp_tol=grasp_tol)
            cost = sol[1] ** 2 + (rot_weight * sol[2]) ** 2
            if best is None or cost < best[0]:
                best = (cost, sol)
        return best[1]
    lo = arm.lower
    hi = arm.upper
    th = [min(max(float(v), lo[i]), hi[i]) for i, v in enumerate(as_theta(theta0))]
    pt = (float(T[0, 3]), float(T[1, 3]), float(T[2, 3]))
    Rt = T[:3, :3].tolist()
    w2 = rot_weight * rot_weight
    wvec = np.array((1.0, 1.0, 1.0, w2, w2, w2))
    lam = damping * np.eye(5)
    ref = None
    if theta_ref is not None and ref_weight > 0.0:
        ref = np.asarray(theta_ref, dtype=float)
        mu2 = float(ref_weight) ** 2
        lam_ref = mu2 * np.eye(5)
    err_tol2 = (1e-3 * tol) ** 2  # [m^2]
    pose_tol2 = (_POSE_STEP_SCALE * tol if grasp_tol is None else float(grasp_tol)) ** 2
    for it in range(max_iter + 1):
        g, R, axes, S, E = _fk(arm, th)
        ep = (pt[0] - g[0], pt[1] - g[1], pt[2] - g[2])
        eo = _rot_error(Rt, R)
        if it == max_iter:
            break
        e = np.array(ep + eo)
        J = np.array(_jac(g, axes, S, E))
        JtW = J.T * wvec
        if ep[0] * ep[0] + ep[1] * ep[1] + ep[2] * ep[2] + w2 * (
                eo[0] * eo[0] + eo[1] * eo[1] + eo[2] * eo[2]) < err_tol2:
            break  # exact fit (avoids one more solve when warm-started on target)
        # Levenberg damping that fades with the error: full damping against noise-sized errors
        # (the straight-arm null space, see `damping`), none left near an exact fit so the last
        # iterations converge quadratically.
        err_norm = math.sqrt(ep[0] * ep[0] + ep[1] * ep[1] + ep[2] * ep[2]
                             + w2 * (eo[0] * eo[0] + eo[1] * eo[1] + eo[2] * eo[2]))
        if ref is None:
            step_vec = np.linalg.solve(JtW @ J + lam * min(1.0, err_norm / 1e-4), JtW @ e)
        else:
            step_vec = np.linalg.solve(JtW @ J + lam * min(1.0, err_norm / 1e-4) + lam_ref,
                                       JtW @ e + mu2 * (ref - th))
        pose_step = J @ step_vec
        step = step_vec.tolist()
        moved = 0.0
        for i in range(5):
            v = th[i] + step[i]
            v = lo[i] if v < lo[i] else (hi[i] if v > hi[i] else v)
            d = abs(v - th[i])
            moved = d if d > moved else moved
            th[i] = v
        # Also stop when the step no longer moves the grasp (weighted, as the error): with the
        # arm (nearly) straight the damped solve creeps along the rotation = -pronation null
        # space by more than ``tol`` per iteration while the fit does not change, and would run
        # to max_iter (how often it did: docs/decisions.md).
        pose_moved2 = float(np.dot(wvec, pose_step * pose_step))
        if moved < tol or pose_moved2 < pose_tol2:
            g, R, axes, S, E = _fk(arm, th)
            ep = (pt[0] - g[0], pt[1] - g[1], pt[2] - g[2])
            eo = _rot_error(Rt, R)
            break
    pos_err = math.sqrt(ep[0] ** 2 + ep[1] ** 2 + ep[2] ** 2)
    rot_err = math.sqrt(eo[0] ** 2 + eo[1] ** 2 + eo[2] ** 2)
    return np.array(th), pos_err, rot_err
