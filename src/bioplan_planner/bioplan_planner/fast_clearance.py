"""Vectorised body clearance of the arm, for the optimiser's constraint (ROS-free).

:meth:`bioplan_safety.biomech.CollisionModel.clearance` is exact, closed form and scalar
(~30-160 us per configuration in Python).  SLSQP needs it for every waypoint and every
finite-difference perturbation, ~150 configurations per iteration, which made it the dominant
cost of the trajectory optimisation.  This module evaluates the *same closed forms* on a whole
batch with numpy: the arm's two capsules (upper arm from S + shoulder_exclusion * h to E, forearm
E to W) against the ground plane, the head sphere and the torso box, minimum over the pairs, plus
the resting-contact tolerance.  A test checks it against ``CollisionModel.clearance`` to 1e-9 m
on random configurations (separated and penetrating).

It covers the body only: when the collision model carries obstacles (robot links through FCL),
:func:`body_clearance_batch` is not applicable and callers use the exact scalar method.  The
validity of every returned path is always decided by ``CollisionModel.is_collision_free``.

(Its natural home is ``CollisionModel.clearance_batch`` in bioplan_safety; it lives here until
the biomechanical core vectorises its batch methods.)
"""

from __future__ import annotations

import numpy as np

from bioplan_safety.biomech import CollisionModel, arm_points_batch

__all__ = ['body_clearance_batch', 'segment_box_sd_batch']


def segment_box_sd_batch(p0: np.ndarray, p1: np.ndarray, center, half) -> np.ndarray:
    """Exact signed distance of N segments to one axis-aligned box (vectorised).

    Separated: the squared distance along a segment is convex and piecewise quadratic with
    breakpoints where a coordinate crosses a face plane; each piece is minimised in closed form.
    Overlapping: minus the penetration depth, the smallest projection overlap over the
    separating axes (3 face normals, segment x each edge direction).  Same method as
    ``bioplan_safety.biomech.collision.segment_box_signed_distance``.

    Parameters
    ----------
    p0, p1 : ndarray, shape (N, 3)
    center, half : (3,)
        Box centre and half extents.

    Returns
    -------
    ndarray, shape (N,)
    """
    c = np.asarray(center, float)
    e = np.asarray(half, float)
    a = p0 - c
    v = p1 - p0
    n = a.shape[0]
    with np.errstate(divide='ignore', invalid='ignore'):
        cand = np.concatenate([(e - a) / v, (-e - a) / v], axis=1)          # (N, 6)
    cand = np.where((cand > 0.0) & (cand < 1.0), cand, np.nan)
    ts = np.sort(np.concatenate([np.zeros((n, 1)), np.ones((n, 1)), cand], axis=1), axis=1)
    ta, tb = ts[:, :-1], ts[:, 1:]                                           # (N, 7)
    piece = np.isfinite(ta) & np.isfinite(tb) & (tb > ta)
    ta0 = np.where(piece, ta, 0.0)
    tb0 = np.where(piece, tb, 0.0)
    tm = 0.5 * (ta0 + tb0)
    q = a[:, None, :] + tm[..., None] * v[:, None, :]                        # (N, 7, 3)
    above = q > e
    below = q < -e
    w = np.where(above, a[:, None, :] - e, np.where(below, -a[:, None, :] - e, 0.0))
    g = np.where(above, v[:, None, :], np.where(below, -v[:, None, :], 0.0))
    A = np.sum(g * g, axis=-1)
    B = np.sum(2.0 * w * g, axis=-1)
    C = np.sum(w * w, axis=-1)
    with np.errstate(divide='ignore', invalid='ignore'):
        t = np.where(A > 0.0, np.clip(-B / (2.0 * A), ta0, tb0), ta0)
    val = np.where(piece, (A * t + B) * t + C, np.inf)
    best = np.min(val, axis=1)
    out = np.sqrt(np.maximum(best, 0.0))
    inside = ~(best > 1e-24)
    if np.any(inside):
        ai, vi = a[inside], v[inside]
        zeros = np.zeros(len(ai))
        axes = [np.tile([1.0, 0.0, 0.0], (len(ai), 1)), np.tile([0.0, 1.0, 0.0], (len(ai), 1)),
                np.tile([0.0, 0.0, 1.0], (len(ai), 1)),
                np.stack([zeros, vi[:, 2], -vi[:, 1]], axis=1),
                np.stack([-vi[:, 2], zeros, vi[:, 0]], axis=1),
                np.stack([vi[:, 1], -vi[:, 0], zeros], axis=1)]
        depth = np.full(len(ai), np.inf)
        for nrm in axes:
            nn = np.linalg.norm(nrm, axis=1)
            ok = nn >= 1e-12
            u = nrm / np.where(ok, nn, 1.0)[:, None]
            r = np.abs(u) @ e
            s0 = np.sum(u * ai, axis=1)
            s1 = s0 + np.sum(u * vi, axis=1)
            ov = np.minimum(np.maximum(s0, s1) + r, r - np.minimum(s0, s1))
            depth = np.where(ok, np.minimum(depth, ov), depth)
        out[inside] = -np.maximum(depth, 0.0)
    return out


def _segment_point_distance(p0: np.ndarray, p1: np.ndarray, c: np.ndarray) -> np.ndarray:
    v = p1 - p0
    w = c - p0
    vv = np.sum(v * v, axis=1)
    with np.errstate(divide='ignore', invalid='ignore'):
        t = np.where(vv > 0.0, np.sum(w * v, axis=1) / vv, 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(w - t[:, None] * v, axis=1)


def body_clearance_batch(cm: CollisionModel, thetas: np.ndarray) -> np.ndarray:
    """``CollisionModel.clearance`` of N configurations against the body (no obstacles).

    Parameters
    ----------
    cm : CollisionModel
        Must have no obstacles (``cm.obstacles == ()``).
    thetas : ndarray, shape (N, 5)

    Returns
    -------
    ndarray, shape (N,)
        Minimum over the body pairs of the signed distance, plus ``cm.contact_tolerance`` [m].
    """
    if cm.obstacles:
        raise ValueError('body_clearance_batch covers the body only; this model has obstacles')
    arm, body = cm.arm, cm.body
    pts = arm_points_batch(arm, thetas)
    S, E, W, h = pts['shoulder'], pts['elbow'], pts['wrist'], pts['humerus_axis']
    S1 = S + cm.shoulder_exclusion * h
    ra, rb = arm.upper_radius, arm.fore_radius
    head_c = np.asarray(body.head_center, float)
    torso_c = np.asarray(body.torso_center, float)
    torso_e = 0.5 * np.asarray(body.torso_size, float)
    pairs = np.stack([
        np.minimum(S1[:, 2], E[:, 2]) - ra,
        np.minimum(E[:, 2], W[:, 2]) - rb,
        _segment_point_distance(S1, E, head_c) - ra - body.head_radius,
        _segment_point_distance(E, W, head_c) - rb - body.head_radius,
        segment_box_sd_batch(S1, E, torso_c, torso_e) - ra,
        segment_box_sd_batch(E, W, torso_c, torso_e) - rb,
    ], axis=1)
    return np.min(pairs, axis=1) + cm.contact_tolerance
