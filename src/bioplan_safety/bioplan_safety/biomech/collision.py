"""Collision model of the casualty's arm against its own body, the ground and robot links.

Geometry (world frame, see :mod:`.model`)
-----------------------------------------
- arm: each segment is two spheres and a cylinder of the segment radius (Table I: upper arm
  0.095 m, forearm 0.075 m), i.e. exactly a capsule around the segment axis (S->E, E->W);
- torso: axis-aligned box, head: sphere, ground: the plane z = 0 (see :class:`.CasualtyBody`);
- obstacles: any python-fcl geometry with a pose (robot links), added with
  :meth:`CollisionModel.add_obstacle` and moved with :meth:`CollisionModel.set_obstacle_pose`.

Excluded contacts (explicit, by design)
---------------------------------------
- The shoulder joint: the upper arm's proximal sphere is centred on the joint centre and rests on
  the ground / against the trunk by construction. For the body (torso, head, ground) the upper arm
  is therefore checked as the capsule from S + ``shoulder_exclusion`` * h to E (default: one
  upper-arm radius); contacts closer to the joint are the joint itself.
- Upper arm vs forearm (adjacent at the elbow, overlapping there by construction; folding is
  bounded by the elbow's range of motion), and torso vs head.
Robot obstacles are checked against the complete arm (both segments, no exclusion) unless the
obstacle lists parts to ``exclude`` (e.g. the fingers that hold the forearm at the grasp).

Tolerance
---------
A limb resting on the ground or the body touches it (signed distance 0) and soft tissue may
yield a little: body contacts count as collisions only beyond ``contact_tolerance`` of
penetration (default 1 cm). Obstacles have their own tolerance (default 0).

Distances
---------
``signed_distance`` is the minimum signed distance over all checked pairs [m] (negative =
penetration depth). Body pairs are computed in closed form -- exact capsule vs plane, sphere and
box (piecewise-quadratic minimisation when separated, separating-axis penetration depth when
overlapping) -- so the value is continuous and its finite differences are clean for SLSQP.
FCL's GJK/EPA answers carry ~1e-7 m of error on the same pairs (finite-difference slopes off by
a factor of 3 were measured) and python-fcl 0.7 crashes on cylinder-halfspace distance, so FCL
is used where it is needed -- arbitrary robot-link geometry -- and the same body is also built as
FCL objects (:meth:`CollisionModel.fcl_body_distance`) to cross-check the closed forms (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Iterable, Optional, Sequence, Tuple

import numpy as np

from .errors import InvalidArgumentError
from .forces import _consts, _kin
from .model import ArmModel, CasualtyBody, arm_points_batch, as_theta, as_thetas

__all__ = ["CollisionModel", "ARM_PARTS", "BODY_PARTS", "segment_box_signed_distance"]

ARM_PARTS = ("upper_arm", "forearm")
BODY_PARTS = ("torso", "head", "ground")


# --------------------------------------------------------------------------- closed forms
def _point_box_sd(px, py, pz, c, e):
    """Signed distance of a point to an axis-aligned box (centre c, half extents e)."""
    qx = abs(px - c[0]) - e[0]
    qy = abs(py - c[1]) - e[1]
    qz = abs(pz - c[2]) - e[2]
    ox = qx if qx > 0.0 else 0.0
    oy = qy if qy > 0.0 else 0.0
    oz = qz if qz > 0.0 else 0.0
    inside = qx if qx > qy else qy
    if qz > inside:
        inside = qz
    if inside > 0.0:
        inside = 0.0
    return math.sqrt(ox * ox + oy * oy + oz * oz) + inside


def segment_box_signed_distance(p0: Sequence[float], p1: Sequence[float],
                                center: Sequence[float], half: Sequence[float]) -> float:
    """Exact signed distance between the segment p0-p1 and an axis-aligned box [m].

    Separated: the squared distance along the segment is convex and piecewise quadratic
    (breakpoints where a coordinate crosses a box face), minimised piece by piece.
    Overlapping: minus the penetration depth, the smallest projection overlap over the separating
    axes of a box and a segment (3 face normals and segment x edge directions).
    """
    a = (p0[0] - center[0], p0[1] - center[1], p0[2] - center[2])
    v = (p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2])
    ts = [0.0, 1.0]
    for i in range(3):
        if v[i] != 0.0:
            for s in (half[i], -half[i]):
                t = (s - a[i]) / v[i]
                if 0.0 < t < 1.0:
                    ts.append(t)
    ts.sort()
    best = math.inf
    for k in range(len(ts) - 1):
        ta, tb = ts[k], ts[k + 1]
        if tb <= ta:
            continue
        tm = 0.5 * (ta + tb)
        A = B = C = 0.0
        for i in range(3):
            q = a[i] + tm * v[i]
            if q > half[i]:
                w, g = a[i] - half[i], v[i]
            elif q < -half[i]:
                w, g = -a[i] - half[i], -v[i]
            else:
                continue
            A += g * g
            B += 2.0 * w * g
            C += w * w
        t = ta
        if A > 0.0:
            t = -B / (2.0 * A)
            t = ta if t < ta else (tb if t > tb else t)
        val = (A * t + B) * t + C
        if val < best:
            best = val
    if best > 1e-24:
        return math.sqrt(best)
    # overlapping: separating-axis penetration depth
    depth = math.inf
    axes = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0),
            (0.0, v[2], -v[1]), (-v[2], 0.0, v[0]), (v[1], -v[0], 0.0)]  # v x e_i
    for n in axes:
        nn = math.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
        if nn < 1e-12:
            continue
        nx, ny, nz = n[0] / nn, n[1] / nn, n[2] / nn
        r = half[0] * abs(nx) + half[1] * abs(ny) + half[2] * abs(nz)
        s0 = nx * a[0] + ny * a[1] + nz * a[2]
        s1 = s0 + nx * v[0] + ny * v[1] + nz * v[2]
        lo, hi = (s0, s1) if s0 < s1 else (s1, s0)
        ov = min(hi + r, r - lo)
        if ov < depth:
            depth = ov
    return -max(depth, 0.0)


def _segment_point_distance(p0, p1, c):
    vx, vy, vz = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
    wx, wy, wz = c[0] - p0[0], c[1] - p0[1], c[2] - p0[2]
    vv = vx * vx + vy * vy + vz * vz
    t = (wx * vx + wy * vy + wz * vz) / vv if vv > 0.0 else 0.0
    t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    dx, dy, dz = wx - t * vx, wy - t * vy, wz - t * vz
    return math.sqrt(dx * dx + dy * dy + dz * dz)


def _axis_rotation(axis: np.ndarray) -> np.ndarray:
    """A rotation whose z column is ``axis`` (FCL cylinders lie along their local z)."""
    z = axis / np.linalg.norm(axis)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    return np.column_stack((x, np.cross(z, x), z))


def _segment_box_sd_batch(p0: np.ndarray, p1: np.ndarray, center, half) -> np.ndarray:
    """Exact signed distance of N segments to one axis-aligned box (vectorised).

    Separated: the squared distance along a segment is convex and piecewise quadratic with
    breakpoints where a coordinate crosses a face plane; each piece is minimised in closed form.
    Overlapping: minus the penetration depth, the smallest projection overlap over the
    separating axes (3 face normals, segment x each edge direction). Same method as
    :func:`segment_box_signed_distance`, tested equal.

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


def _segment_point_distance_batch(p0: np.ndarray, p1: np.ndarray, c: np.ndarray) -> np.ndarray:
    v = p1 - p0
    w = c - p0
    vv = np.sum(v * v, axis=1)
    with np.errstate(divide='ignore', invalid='ignore'):
        t = np.where(vv > 0.0, np.sum(w * v, axis=1) / vv, 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(w - t[:, None] * v, axis=1)



@dataclass
class _Obstacle:
    name: str
    obj: object          # fcl.CollisionObject
    tolerance: float
    exclude: Tuple[str, ...]


class CollisionModel:
    """Arm-vs-body/ground/obstacle collision checks and signed distances.

    Parameters
    ----------
    arm : ArmModel
    body : CasualtyBody, default ``arm.body``
    contact_tolerance : allowed penetration of body contacts (resting contact) [m]
    shoulder_exclusion : length of the upper arm next to the shoulder centre excluded from body
        contacts [m] (default ``arm.upper_radius``; see the module docstring)
    """

    def __init__(self, arm: ArmModel, body: Optional[CasualtyBody] = None,
                 contact_tolerance: float = 0.01, shoulder_exclusion: Optional[float] = None):
        self.arm = arm
        self.body = body or arm.body
        if not (contact_tolerance >= 0.0 and math.isfinite(contact_tolerance)):
            raise InvalidArgumentError("contact_tolerance must be finite and >= 0")
        self.contact_tolerance = float(contact_tolerance)
        self.shoulder_exclusion = float(arm.upper_radius if shoulder_exclusion is None
                                        else shoulder_exclusion)
        b = self.body
        self._torso_c = tuple(b.torso_center)
        self._torso_e = tuple(0.5 * b.torso_size)
        self._head_c = tuple(b.head_center)
        self._head_r = b.head_radius
        self._obstacles: Dict[str, _Obstacle] = {}
        self._fcl_arm = None

    # ------------------------------------------------------------------ obstacles
    def add_obstacle(self, name: str, geometry, wMo=None, tolerance: float = 0.0,
                     exclude: Iterable[str] = ()) -> None:
        """Add (or replace) an obstacle: any ``fcl.CollisionGeometry`` at pose wMo (4x4).

        ``exclude`` lists arm parts ("upper_arm", "forearm") not checked against it.
        """
        import fcl

        exclude = tuple(exclude)
        bad = [p for p in exclude if p not in ARM_PARTS]
        if bad:
            raise InvalidArgumentError(f"unknown arm parts in exclude: {bad}")
        obj = fcl.CollisionObject(geometry, self._fcl_tf(wMo))
        self._obstacles[name] = _Obstacle(name, obj, float(tolerance), exclude)

    def set_obstacle_pose(self, name: str, wMo) -> None:
        """Move obstacle ``name`` to pose wMo (4x4)."""
        self._obstacles[name].obj.setTransform(self._fcl_tf(wMo))

    def remove_obstacle(self, name: str) -> None:
        self._obstacles.pop(name, None)

    def clear_obstacles(self) -> None:
        self._obstacles.clear()

    @property
    def obstacles(self) -> Tuple[str, ...]:
        return tuple(self._obstacles)

    @staticmethod
    def _fcl_tf(wMo):
        import fcl

        if wMo is None:
            return fcl.Transform()
        M = np.asarray(wMo, dtype=float)
        if M.shape != (4, 4) or not np.all(np.isfinite(M)):
            raise InvalidArgumentError("obstacle pose must be a finite 4x4 matrix")
        return fcl.Transform(M[:3, :3], M[:3, 3])

    # ------------------------------------------------------------------ geometry of a state
    def _segments(self, th):
        c = _consts(self.arm)
        La, Lb, S = c.La, c.Lb, c.S
        hx, hy, hz, fx, fy, fz = _kin(c, th)[:6]
        E = (S[0] + La * hx, S[1] + La * hy, S[2] + La * hz)
        W = (E[0] + Lb * fx, E[1] + Lb * fy, E[2] + Lb * fz)
        x = self.shoulder_exclusion
        S1 = (S[0] + x * hx, S[1] + x * hy, S[2] + x * hz)
        return S, S1, E, W

    def _body_pairs(self, th, stop_below: float = -math.inf):
        """Signed distances of the body pairs, {(part, body): sd}.

        When ``stop_below`` is finite, pairs that provably stay above it are skipped (their
        lower bound is reported instead), which is all a yes/no check needs.
        """
        S, S1, E, W = self._segments(th)
        ra, rb = self.arm.upper_radius, self.arm.fore_radius
        out = {}
        out[("upper_arm", "ground")] = min(S1[2], E[2]) - ra
        out[("forearm", "ground")] = min(E[2], W[2]) - rb
        out[("upper_arm", "head")] = _segment_point_distance(S1, E, self._head_c) - ra - self._head_r
        out[("forearm", "head")] = _segment_point_distance(E, W, self._head_c) - rb - self._head_r
        c, e = self._torso_c, self._torso_e
        for part, p0, p1, r in (("upper_arm", S1, E, ra), ("forearm", E, W, rb)):
            mx, my, mz = 0.5 * (p0[0] + p1[0]), 0.5 * (p0[1] + p1[1]), 0.5 * (p0[2] + p1[2])
            half_len = 0.5 * math.sqrt((p1[0] - p0[0]) ** 2 + (p1[1] - p0[1]) ** 2
                                       + (p1[2] - p0[2]) ** 2)
            lb = _point_box_sd(mx, my, mz, c, e) - half_len - r
            if lb > stop_below > -math.inf:
                out[(part, "torso")] = lb
            else:
                out[(part, "torso")] = segment_box_signed_distance(p0, p1, c, e) - r
        return out

    def _fcl_arm_objects(self):
        if self._fcl_arm is None:
            import fcl

            ra, rb = self.arm.upper_radius, self.arm.fore_radius
            La, Lb = self.arm.upper_length, self.arm.fore_length
            self._fcl_arm = {
                "upper_arm": [fcl.CollisionObject(fcl.Sphere(ra)), fcl.CollisionObject(fcl.Sphere(ra)),
                              fcl.CollisionObject(fcl.Cylinder(ra, La))],
                "forearm": [fcl.CollisionObject(fcl.Sphere(rb)), fcl.CollisionObject(fcl.Sphere(rb)),
                            fcl.CollisionObject(fcl.Cylinder(rb, Lb))],
            }
        return self._fcl_arm

    def _place_fcl_arm(self, th, full_upper: bool = True):
        import fcl

        S, S1, E, W = self._segments(th)
        objs = self._fcl_arm_objects()
        p_start = S if full_upper else S1
        for part, p0, p1 in (("upper_arm", p_start, E), ("forearm", E, W)):
            a, b = np.array(p0), np.array(p1)
            s0, s1, cyl = objs[part]
            s0.setTranslation(a)
            s1.setTranslation(b)
            if full_upper or part == "forearm":
                axis = b - a
                cyl.setTransform(fcl.Transform(_axis_rotation(axis), 0.5 * (a + b)))
        return objs

    def _obstacle_pairs(self, th):
        if not self._obstacles:
            return {}
        import fcl

        objs = self._place_fcl_arm(th)
        req = fcl.DistanceRequest(enable_signed_distance=True)
        out = {}
        for ob in self._obstacles.values():
            for part in ARM_PARTS:
                if part in ob.exclude:
                    continue
                d = min(fcl.distance(o, ob.obj, req, fcl.DistanceResult()) for o in objs[part])
                out[(part, ob.name)] = d
        return out

    # ------------------------------------------------------------------ public queries
    def distances(self, theta: Sequence[float]) -> Dict[Tuple[str, str], float]:
        """Signed distance of every checked (arm part, body part / obstacle) pair [m]."""
        th = as_theta(theta)
        out = self._body_pairs(th)
        out.update(self._obstacle_pairs(th))
        return out

    def signed_distance(self, theta: Sequence[float]) -> float:
        """Minimum signed distance over all checked pairs [m]; negative = penetration depth."""
        return min(self.distances(theta).values())

    def clearance(self, theta: Sequence[float]) -> float:
        """Minimum over pairs of (signed distance + allowed penetration) [m].

        >= 0 exactly when :meth:`is_collision_free`; continuous, a ready SLSQP inequality.
        """
        th = as_theta(theta)
        tol = self.contact_tolerance
        best = min(self._body_pairs(th).values()) + tol
        if self._obstacles:
            for (part, name), d in self._obstacle_pairs(th).items():
                best = min(best, d + self._obstacles[name].tolerance)
        return best

    def is_collision_free(self, theta: Sequence[float]) -> bool:
        """True when no pair penetrates beyond its tolerance (resting contact allowed)."""
        th = as_theta(theta)
        limit = -self.contact_tolerance
        for d in self._body_pairs(th, stop_below=limit).values():
            if d < limit:
                return False
        if self._obstacles:
            import fcl

            objs = self._place_fcl_arm(th)
            req = fcl.DistanceRequest(enable_signed_distance=True)
            creq = fcl.CollisionRequest()
            for ob in self._obstacles.values():
                for part in ARM_PARTS:
                    if part in ob.exclude:
                        continue
                    for o in objs[part]:
                        if not fcl.collide(o, ob.obj, creq, fcl.CollisionResult()):
                            continue
                        if ob.tolerance <= 0.0 or fcl.distance(o, ob.obj, req,
                                                               fcl.DistanceResult()) < -ob.tolerance:
                            return False
        return True

    def is_collision_free_batch(self, thetas) -> np.ndarray:
        """(N,) bool, :meth:`is_collision_free` of each row."""
        return np.array([self.is_collision_free(t) for t in as_thetas(thetas)], dtype=bool)

    def signed_distance_batch(self, thetas) -> np.ndarray:
        """(N,) float, :meth:`signed_distance` of each row."""
        return np.array([self.signed_distance(t) for t in as_thetas(thetas)])

    def clearance_batch(self, thetas) -> np.ndarray:
        """(N,) float, :meth:`clearance` of each row.

        The body pairs take the same closed forms vectorised over the rows (the trajectory
        optimiser evaluates ~150 configurations per SLSQP iteration, where the scalar method cost
        30-160 us each); obstacles, if any, are added row by row through FCL.
        """
        th = as_thetas(thetas)
        best = self._body_clearance_batch(th)
        if self._obstacles:
            for i, t in enumerate(th):
                for (part, name), d in self._obstacle_pairs(t).items():
                    best[i] = min(best[i], d + self._obstacles[name].tolerance)
        return best

    def _body_clearance_batch(self, th: np.ndarray) -> np.ndarray:
        """Minimum over the body pairs of the signed distance, plus the contact tolerance, (N,)."""
        pts = arm_points_batch(self.arm, th)
        S, E, W, h = pts["shoulder"], pts["elbow"], pts["wrist"], pts["humerus_axis"]
        S1 = S + self.shoulder_exclusion * h
        ra, rb = self.arm.upper_radius, self.arm.fore_radius
        head_c, head_r = np.array(self._head_c), self._head_r
        torso_c, torso_e = np.array(self._torso_c), np.array(self._torso_e)
        pairs = np.stack([
            np.minimum(S1[:, 2], E[:, 2]) - ra,
            np.minimum(E[:, 2], W[:, 2]) - rb,
            _segment_point_distance_batch(S1, E, head_c) - ra - head_r,
            _segment_point_distance_batch(E, W, head_c) - rb - head_r,
            _segment_box_sd_batch(S1, E, torso_c, torso_e) - ra,
            _segment_box_sd_batch(E, W, torso_c, torso_e) - rb,
        ], axis=1)
        return np.min(pairs, axis=1) + self.contact_tolerance

    # ------------------------------------------------------------------ FCL cross-check
    def fcl_body_distance(self, theta: Sequence[float]) -> Dict[Tuple[str, str], float]:
        """Torso/head pairs computed by FCL (GJK/EPA) on two-spheres-plus-cylinder geometry.

        The upper arm is the shoulder-excluded segment S + shoulder_exclusion * h -> E. For
        cross-checking the closed forms (accuracy ~1e-6 m); not used by the checks.
        """
        import fcl

        th = as_theta(theta)
        objs = self._place_fcl_arm(th, full_upper=False)
        S, S1, E, W = self._segments(th)
        # the shortened upper-arm cylinder
        a, b = np.array(S1), np.array(E)
        ra = self.arm.upper_radius
        ucyl = fcl.CollisionObject(fcl.Cylinder(ra, float(np.linalg.norm(b - a))),
                                   fcl.Transform(_axis_rotation(b - a), 0.5 * (a + b)))
        parts = {"upper_arm": [objs["upper_arm"][0], objs["upper_arm"][1], ucyl],
                 "forearm": objs["forearm"]}
        torso = fcl.CollisionObject(fcl.Box(*(2.0 * np.array(self._torso_e))),
                                    fcl.Transform(np.array(self._torso_c)))
        head = fcl.CollisionObject(fcl.Sphere(self._head_r), fcl.Transform(np.array(self._head_c)))
        req = fcl.DistanceRequest(enable_signed_distance=True)
        out = {}
        for part, lst in parts.items():
            for name, ob in (("torso", torso), ("head", head)):
                out[(part, name)] = min(fcl.distance(o, ob, req, fcl.DistanceResult()) for o in lst)
        return out
