"""Measured mode: the arm's reactions from a measured robot wrench on the forearm.

Signs, frames and the free bodies are those of :mod:`.forces` (world frame, SI units; r1 torso on
upper arm at S, r2 upper arm on forearm at E, t2 about u on the forearm, the robot's wrench (f, t)
ON the forearm with the torque about the grasp point G).

With the wrench measured, the 12 free-body equations are solved for (r1, r2, t2) by least
squares (moments weighted by 1 / upper_length so every row is in N); r1 is exact from the
upper-arm forces and the 9 x 4 remainder has a closed-form solution. ``residual`` is the norm of
the 12 unweighted equation residuals [N and N*m]: how far the measurement is from passive
quasi-static equilibrium (muscle tone, dynamics, model error).

On a resting humerus (the geometric test of the ground-support rule) the ground pushes on the arm
and the 12 equations above cannot balance: the upper arm's weight would be charged to the
shoulder (about 50 N for Table I's arm, with a 28 N residual). There the ground's vertical forces
become unknowns too: N_E under the elbow end of the humerus (in the upper-arm moments), N_W under
the wrist when the forearm's distal sphere also rests (in the forearm forces and moments), N_F
under the forearm's elbow end (forearm forces only; among equally good fits the one with the
least elbow reaction), all >= 0 (the ground only pushes; a small active set picks the feasible
contacts with the least residual), and N_S under the shoulder end, which only enters the
upper-arm forces with r1: it takes what it can, N_S = max(0, r2_z + m_a g - N_E), the least
shoulder reaction. Against the
predictions' ground rule this recovers r1 = r2 = 0 exactly and ``ground_force`` = the weight the
robot does not carry (tested). What no wrench can observe: N_S enters only with r1, so if the
humerus in fact hovers within the tolerance (lifted by the robot, not touching), the vertical
part of r1 is reported low by at most the upper arm's weight (m_a g, 49 N for Table I) -- the same
blind spot as the predictions' ground rule there; horizontal parts (an axial push along a lying
humerus) are not affected. The elbow-end contact is put on the humerus; on the forearm it
would shift r2 by N_E, an ambiguity no wrench measurement can resolve.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .errors import InvalidArgumentError
from .forces import (
    DEFAULT_GROUND_TOLERANCE,
    MEASURED,
    Reactions,
    ReactionsBatch,
    _axial_band,
    _axial_band_batch,
    _consts,
    _cross,
    _kin,
    _kin_batch,
    _limits_tuple,
)
from .model import ArmModel, as_theta, as_thetas

__all__ = ["solve_measured", "solve_measured_batch"]


def solve_measured(arm: ArmModel, theta: Sequence[float], wrench: Sequence[float], *,
                   limits=None, ground_support: bool = True,
                   ground_tolerance: float = DEFAULT_GROUND_TOLERANCE) -> Reactions:
    """Reactions from a measured robot wrench on the forearm (least squares, module docstring).

    Parameters
    ----------
    arm, theta : as :func:`solve_reactions`
    wrench : (6,) robot ON the forearm: force [N], torque about the grasp point [N*m], world.
        This is minus the external wrench the robot measures on itself (tau_ext = J^T w_on_robot),
        moved from the flange/TCP to the grasp point.
    limits : as :func:`solve_reactions`
    ground_support : on a resting humerus, solve with the ground's forces as unknowns
    ground_tolerance : resting-contact tolerance [m]

    Returns
    -------
    Reactions with ``model = "measured"``, ``residual`` and ``ground_force`` set.
    """
    th = as_theta(theta)
    w = np.asarray(wrench, dtype=float)
    if w.shape != (6,) or not np.all(np.isfinite(w)):
        raise InvalidArgumentError("wrench must be a finite 6-vector (force, torque)")
    c = _consts(arm)
    Wa, Wb, La, Lb, ca, cbL, dg, S, ra, rb, sg = c
    hx, hy, hz, fx, fy, fz, ux, uy, uz, s4 = _kin(c, th)
    Ez = S[2] + La * hz
    h = (hx, hy, hz)
    supported = ground_support and (S[2] - ra <= ground_tolerance) and (Ez - ra <= ground_tolerance)
    if supported:
        fore_rests = (Ez + Lb * fz) - rb <= ground_tolerance
        r1, r2, t2, res, ground = _measured_on_ground(c, (hx, hy, hz, fx, fy, fz, ux, uy, uz), w,
                                                      fore_rests)
        band = _axial_band(r1, r2, t2, h, _limits_tuple(limits))
        return Reactions(MEASURED, np.array(r1), np.array(r2), t2, np.array((ux, uy, uz)),
                         w.copy(), True, False, 13, True, band, res, np.array(h),
                         ground_force=ground)
    f0, f1, f2, t0, t1, t2w = (float(v) for v in w)
    # forearm force rows:  r2 = -f - m_b g
    bx, by, bz = -f0, -f1, -f2 + Wb
    # upper-arm moment rows / La:  -h x r2 - u tau = -ca h x m_a g  (tau = t2 / La); their
    # contribution to the normal equations' right-hand side for r2 is ca (m_a g)_perp.
    # Normal matrix [[2I - h h^T, -w], [-w^T, 2]] with w = h x u has the closed-form inverse
    # used below: r2 = (b + (h.b) h + w tau) / 2, tau = (beta + w.b / 2) / (2 - |w|^2 / 2).
    bx += ca * Wa * hz * hx
    by += ca * Wa * hz * hy
    bz += ca * Wa * (hz * hz - 1.0)
    # forearm moment rows / La: u tau = m2 / La, m2 = -(G-E) x f - t - (C_b-E) x m_b g
    qx = dg * f0; qy = dg * f1; qz = dg * f2 - cbL * Wb  # -(G-E)x f -(C_b-E)x m_b g = q x fhat
    m2x = qy * fz - qz * fy - t0
    m2y = qz * fx - qx * fz - t1
    m2z = qx * fy - qy * fx - t2w
    # right-hand side of the t2 / La unknown: ca u.(h x m_a g) + u.m2 / La
    hgx, hgy = -Wa * hy, Wa * hx  # h x (0,0,-Wa)
    beta = ca * (ux * hgx + uy * hgy) + (ux * m2x + uy * m2y + uz * m2z) / La
    wx = hy * uz - hz * uy; wy = hz * ux - hx * uz; wz = hx * uy - hy * ux  # w = h x u
    ww = wx * wx + wy * wy + wz * wz
    wb = wx * bx + wy * by + wz * bz
    tau = (beta + 0.5 * wb) / (2.0 - 0.5 * ww)
    hb = hx * bx + hy * by + hz * bz
    r2 = (0.5 * (bx + hb * hx + wx * tau), 0.5 * (by + hb * hy + wy * tau),
          0.5 * (bz + hb * hz + wz * tau))
    t2 = La * tau
    r1 = (r2[0], r2[1], r2[2] + Wa)
    # residuals of the 12 unweighted equations (upper-arm forces are exact)
    eF = (r2[0] + f0, r2[1] + f1, r2[2] + f2 - Wb)
    # upper moment: La h x (-r2) - u t2 + ca La h x Ga
    e1 = (La * (-(hy * r2[2] - hz * r2[1]) + ca * hgx) - ux * t2,
          La * (-(hz * r2[0] - hx * r2[2]) + ca * hgy) - uy * t2,
          La * (-(hx * r2[1] - hy * r2[0])) - uz * t2)
    e2 = (-m2x + ux * t2, -m2y + uy * t2, -m2z + uz * t2)
    res = math.sqrt(sum(v * v for v in eF) + sum(v * v for v in e1) + sum(v * v for v in e2))
    band = _axial_band(r1, r2, t2, h, _limits_tuple(limits))
    return Reactions(
        MEASURED, np.array(r1), np.array(r2), t2, np.array((ux, uy, uz)), w.copy(),
        True, False, 13, False, band, res, np.array(h),
    )


def _measured_on_ground(c, kin, w: np.ndarray, fore_rests: bool):
    """Measured mode with the ground's forces as unknowns (module docstring, "Measured mode").

    The scalar twin of :func:`_measured_on_ground_batch` (same rows, same active set; tested
    equal), for the monitor's 1 kHz path. Returns (r1, r2, t2, residual, ground_force).
    """
    Wa, Wb, La, Lb, ca, cbL, dg = c.Wa, c.Wb, c.La, c.Lb, c.ca, c.cbL, c.dg
    hx, hy, hz, fx, fy, fz, ux, uy, uz = kin
    f0, f1, f2, t0, t1, t2w = (float(v) for v in w)
    qx, qy, qz = dg * f0, dg * f1, dg * f2 - cbL * Wb
    k = Lb / La
    # columns: r2x r2y r2z tau N_E N_W (h x ez = (hy, -hx, 0), fhat x ez = (fy, -fx, 0))
    A = np.array((
        (1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        (0.0, 1.0, 0.0, 0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0, 0.0, 0.0, 1.0),
        (0.0, hz, -hy, -ux, hy, 0.0),
        (-hz, 0.0, hx, -uy, -hx, 0.0),
        (hy, -hx, 0.0, -uz, 0.0, 0.0),
        (0.0, 0.0, 0.0, ux, 0.0, k * fy),
        (0.0, 0.0, 0.0, uy, 0.0, -k * fx),
        (0.0, 0.0, 0.0, uz, 0.0, 0.0),
    ))
    # -ca h x (0, 0, -Wa) = ca Wa (hy, -hx, 0); forearm moments (q x fhat - t) / La
    b = np.array((-f0, -f1, -f2 + Wb, ca * Wa * hy, -ca * Wa * hx, 0.0,
                  (qy * fz - qz * fy - t0) / La, (qz * fx - qx * fz - t1) / La,
                  (qx * fy - qy * fx - t2w) / La))
    normal = A.T @ A
    rhs = A.T @ b
    best = None
    for active in (((4, 5), (4,), (5,), ()) if fore_rests else ((4,), ())):
        if active == (5,):
            cols = [0, 1, 2, 3, 5]
            xs = np.linalg.solve(normal[np.ix_(cols, cols)], rhs[cols])
        else:  # the others are leading blocks: slices, not fancy indexing (the hot path)
            n = 4 + len(active)
            cols = slice(0, n)
            xs = np.linalg.solve(normal[:n, :n], rhs[:n])
        if (len(xs) > 4 and xs[4] < -1e-9) or (len(xs) > 5 and xs[5] < -1e-9):
            continue
        x = np.zeros(6)
        x[cols] = xs
        e = A @ x - b
        cost = float(e @ e)
        if best is None or cost < best[1] - 1e-15:
            best = (x, cost, e)
        if len(active) == (2 if fore_rests else 1):
            break  # every contact pushes: a smaller set never fits better
    x, _, e = best  # the empty contact set is always feasible
    res = math.sqrt(float(e[0:3] @ e[0:3]) + La * La * float(e[3:9] @ e[3:9]))
    r2x, r2y, r2z, tau, n_elbow, n_wrist = x.tolist()
    n_fore = min(max(r2z, 0.0), n_elbow)  # _split_elbow_contact, in scalars
    r2z -= n_fore
    n_elbow -= n_fore
    n_shoulder = max(0.0, r2z + Wa - n_elbow)
    r1 = (r2x, r2y, r2z + Wa - n_shoulder - n_elbow)
    ground = np.array((0.0, 0.0, n_shoulder + n_elbow + n_fore + n_wrist))
    return r1, (r2x, r2y, r2z), La * tau, res, ground


def _split_elbow_contact(r2z, n_elbow):
    """Share the ground's push under the elbow between the humerus (N_E) and the forearm's elbow
    end (N_F) so that |r2_z| is least: moving t from N_E to N_F changes r2_z by -t and leaves
    every equation balanced, so no measurement can tell them apart. Scalars or arrays."""
    moved = np.clip(r2z, 0.0, n_elbow)
    return r2z - moved, n_elbow - moved, moved


def _ground_system(c, h, fhat, u, w, fore_rests):
    """Stacked least-squares systems (N, 9, 6), (N, 9) of measured mode on the ground.

    Unknowns x = (r2, t2 / La, N_E, N_W); rows in N: forearm forces, upper-arm moments about
    S / La, forearm moments about E / La (the rows of the free-arm solution). Rows whose forearm
    does not rest get no N_W column.
    """
    Wa, Wb, La, Lb, ca, cbL, dg = c.Wa, c.Wb, c.La, c.Lb, c.ca, c.cbL, c.dg
    n = h.shape[0]
    ez = np.broadcast_to(np.array((0.0, 0.0, 1.0)), h.shape)
    f, t = w[:, :3], w[:, 3:]
    A = np.zeros((n, 9, 6))
    b = np.zeros((n, 9))
    A[:, 0:3, 0:3] = np.eye(3)
    A[:, 2, 5] = fore_rests
    b[:, 0:3] = -f
    b[:, 2] += Wb
    # -h x r2 as a matrix: -skew(h)
    A[:, 3, 1], A[:, 3, 2] = h[:, 2], -h[:, 1]
    A[:, 4, 0], A[:, 4, 2] = -h[:, 2], h[:, 0]
    A[:, 5, 0], A[:, 5, 1] = h[:, 1], -h[:, 0]
    A[:, 3:6, 3] = -u
    A[:, 3:6, 4] = _cross(h, ez)
    b[:, 3:6] = -ca * _cross(h, -Wa * ez)
    A[:, 6:9, 3] = u
    A[:, 6:9, 5] = (Lb / La) * _cross(fhat, ez) * np.asarray(fore_rests)[:, None]
    q = dg * f
    q[:, 2] -= cbL * Wb
    b[:, 6:9] = (_cross(q, fhat) - t) / La
    return A, b


def _measured_on_ground_batch(c, h, fhat, u, w, fore_rests):
    """Stacked measured mode on the ground: (r1, r2, t2, residual, ground_force) arrays.

    Every contact active first: more columns never fit worse, so where all its ground forces are
    pushes it is the answer (the usual case). Where one would pull, the smaller contact sets are
    tried and the best feasible fit is kept; the empty set always is feasible.
    """
    Wa, La = c.Wa, c.La
    has_wrist = np.asarray(fore_rests, dtype=bool)
    A, b = _ground_system(c, h, fhat, u, w, has_wrist)
    normal = np.einsum("nki,nkj->nij", A, A)
    rhs = np.einsum("nki,nk->ni", A, b)
    x = _masked_solve(normal, rhs, (4, 5), has_wrist)
    pulls = np.flatnonzero(np.any(x[:, 4:] < -1e-9, axis=1))
    if pulls.size:
        best_x = np.zeros((pulls.size, 6))
        best_cost = np.full(pulls.size, np.inf)
        for active in ((4,), (5,), ()):
            xs = _masked_solve(normal[pulls], rhs[pulls], active, has_wrist[pulls])
            e = np.einsum("nij,nj->ni", A[pulls], xs) - b[pulls]
            cost = np.einsum("ij,ij->i", e, e)
            better = np.all(xs[:, 4:] >= -1e-9, axis=1) & (cost < best_cost - 1e-15)
            best_x[better], best_cost[better] = xs[better], cost[better]
        x[pulls] = best_x
    e = np.einsum("nij,nj->ni", A, x) - b
    # unweighted residual of the 12 equations: force rows as they are, moment rows times La
    res = np.sqrt(np.einsum("ij,ij->i", e[:, 0:3], e[:, 0:3])
                  + La * La * np.einsum("ij,ij->i", e[:, 3:9], e[:, 3:9]))
    r2 = x[:, 0:3].copy()
    r2[:, 2], n_elbow, n_fore = _split_elbow_contact(x[:, 2], x[:, 4])
    n_shoulder = np.maximum(0.0, r2[:, 2] + Wa - n_elbow)  # the least shoulder reaction
    r1 = r2.copy()
    r1[:, 2] += Wa - n_shoulder - n_elbow
    ground = np.zeros_like(r1)
    ground[:, 2] = n_shoulder + n_elbow + n_fore + x[:, 5]
    return r1, r2, La * x[:, 3], res, ground


def _masked_solve(normal, rhs, active, has_wrist):
    """Normal equations with the contacts not in ``active`` (and N_W where the forearm does not
    rest) held at zero."""
    normal = normal.copy()
    rhs = rhs.copy()
    for k in (4, 5):
        off = np.ones(len(rhs), dtype=bool) if k not in active else (~has_wrist if k == 5 else None)
        if off is None or not off.any():
            continue
        normal[off, k, :] = 0.0
        normal[off, :, k] = 0.0
        normal[off, k, k] = 1.0
        rhs[off, k] = 0.0
    return np.linalg.solve(normal, rhs[..., None])[..., 0]


def solve_measured_batch(arm: ArmModel, thetas, wrenches, *, limits=None, ground_support: bool = True,
                         ground_tolerance: float = DEFAULT_GROUND_TOLERANCE) -> ReactionsBatch:
    """Vectorised :func:`solve_measured`: thetas (N,5), wrenches (N,6)."""
    th = as_thetas(thetas)
    w = np.asarray(wrenches, dtype=float)
    if w.shape != (th.shape[0], 6) or not np.all(np.isfinite(w)):
        raise InvalidArgumentError("wrenches must be finite and of shape (N, 6)")
    g = arm.gravity
    Wa = arm.upper_mass * g
    Wb = arm.fore_mass * g
    La = arm.upper_length
    ca = arm.upper_com_fraction
    cbL = arm.fore_com_fraction * arm.fore_length
    dg = arm.grasp_distance
    h, fhat, u, _ = _kin_batch(arm, th)
    f = w[:, :3]
    t = w[:, 3:]
    hz = h[:, 2]
    b = -f.copy()
    b[:, 2] += Wb
    b += (ca * Wa * hz)[:, None] * h
    b[:, 2] -= ca * Wa
    q = dg * f
    q[:, 2] -= cbL * Wb
    m2 = _cross(q, fhat) - t
    hg = np.zeros_like(h)
    hg[:, 0] = -Wa * h[:, 1]
    hg[:, 1] = Wa * h[:, 0]
    beta = ca * np.einsum("ij,ij->i", u, hg) + np.einsum("ij,ij->i", u, m2) / La
    wv = _cross(h, u)
    ww = np.einsum("ij,ij->i", wv, wv)
    wb = np.einsum("ij,ij->i", wv, b)
    tau = (beta + 0.5 * wb) / (2.0 - 0.5 * ww)
    hb = np.einsum("ij,ij->i", h, b)
    r2 = 0.5 * (b + hb[:, None] * h + wv * tau[:, None])
    t2 = La * tau
    r1 = r2.copy()
    r1[:, 2] += Wa
    eF = r2 + f
    eF[:, 2] -= Wb
    e1 = La * (-_cross(h, r2) + ca * hg) - u * t2[:, None]
    e2 = -m2 + u * t2[:, None]
    res = np.sqrt(np.einsum("ij,ij->i", eF, eF) + np.einsum("ij,ij->i", e1, e1)
                  + np.einsum("ij,ij->i", e2, e2))
    Sz = arm.shoulder_position[2]
    Ez = Sz + La * hz
    supported = (Sz - arm.upper_radius <= ground_tolerance) & (Ez - arm.upper_radius <= ground_tolerance)
    supported &= bool(ground_support)
    ground = np.zeros_like(r1)
    if np.any(supported):
        rows = np.flatnonzero(supported)
        fore_rests = (Ez[rows] + arm.fore_length * fhat[rows, 2]) - arm.fore_radius <= ground_tolerance
        (r1[rows], r2[rows], t2[rows], res[rows],
         ground[rows]) = _measured_on_ground_batch(_consts(arm), h[rows], fhat[rows], u[rows],
                                                   w[rows], fore_rests)
    band = _axial_band_batch(r1, r2, t2, h, _limits_tuple(limits))
    n = th.shape[0]
    return ReactionsBatch(MEASURED, r1, r2, t2, u, w.copy(), np.ones(n, dtype=bool),
                          np.zeros(n, dtype=bool), np.full(n, 13), supported, band, res, h,
                          ground_force=ground)
