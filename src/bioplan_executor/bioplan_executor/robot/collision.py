"""Robot-vs-casualty collision checking along a Panda joint path (ROS-free).

The Panda's collision capsules (panda_collision.urdf, :class:`PandaModel.capsules`) against the
casualty: capsules and spheres of the body and of the limb (the forearm except at the grasp),
box obstacles (the torso, with FCL), the ground plane z = 0 and the mobile platform under the
base. Frames (aMb = pose of frame b in frame a): ``w`` world/casualty frame (ground z = 0),
``b`` robot base (panda_link0); every obstacle is given in ``w``, the robot is placed by ``wMb``.
:class:`RobotCollisionChecker` is the ``collision_fn`` of :meth:`robot.ik.IKSolver.solve_path`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence

import numpy as np
import pinocchio as pin

from bioplan_safety.robot.panda import InvalidArgumentError, PandaModel

try:  # FCL for the casualty's non-capsule shapes (torso box)
    import fcl
except ImportError:  # pragma: no cover - python-fcl is in the pinned stack
    fcl = None

__all__ = ['segment_distances', 'CollisionParams', 'CapsuleSet', 'Box', 'PathClearance',
           'RobotCollisionChecker']


def _segment_distance(a1, b1, a2, b2) -> np.ndarray:
    """Distance between segments a1-b1 and a2-b2, broadcasting over the leading axes (..., 3).

    Closest points of two segments (Ericson, Real-Time Collision Detection, 5.1.9), vectorised;
    degenerate segments (points) are handled, so spheres are capsules of zero length.
    """
    d1, d2 = b1 - a1, b2 - a2
    r = a1 - a2
    A = np.sum(d1 * d1, -1)
    E = np.sum(d2 * d2, -1)
    F = np.sum(d2 * r, -1)
    C = np.sum(d1 * r, -1)
    B = np.sum(d1 * d2, -1)
    A, E, F, C, B = np.broadcast_arrays(A, E, F, C, B)
    eps = 1e-12
    a_pt, e_pt = A <= eps, E <= eps
    denom = A * E - B * B
    with np.errstate(divide='ignore', invalid='ignore'):
        # general case (parallel segments: start from s = 0)
        s = np.where(denom > eps, np.clip((B * F - C * E) / denom, 0.0, 1.0), 0.0)
        t = (B * s + F) / E
        # t outside [0, 1]: clamp it and recompute s for the clamped t
        t_c = np.clip(t, 0.0, 1.0)
        s = np.where(t != t_c, np.clip((B * t_c - C) / A, 0.0, 1.0), s)
        # first segment a point: s = 0, t from the projection on the second
        s = np.where(a_pt, 0.0, s)
        t_c = np.where(a_pt, np.clip(F / E, 0.0, 1.0), t_c)
        # second segment a point: t = 0, s from the projection on the first
        s = np.where(e_pt & ~a_pt, np.clip(-C / A, 0.0, 1.0), s)
        t_c = np.where(e_pt, 0.0, t_c)
    p1 = a1 + d1 * s[..., None]
    p2 = a2 + d2 * t_c[..., None]
    return np.linalg.norm(p1 - p2, axis=-1)


def segment_distances(a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """Distances between segments a1-b1 (n, 3) and a2-b2 (m, 3), all pairs -> (n, m)."""
    a1, b1 = np.asarray(a1, float)[:, None, :], np.asarray(b1, float)[:, None, :]
    a2, b2 = np.asarray(a2, float)[None, :, :], np.asarray(b2, float)[None, :, :]
    return _segment_distance(a1, b1, a2, b2)


@dataclass
class CollisionParams:
    """Clearances and exemptions of the robot-vs-casualty check."""

    body_clearance: float = 0.02      #: [m] robot capsules vs torso/head/other obstacles
    limb_clearance: float = 0.02      #: [m] robot capsules vs the limb (outside the grasp)
    ground_clearance: float = 0.01    #: [m] robot capsules above the ground plane z = 0
    #: links that hold the forearm: exempt from the forearm check (they touch it at the grasp)
    grasp_links: tuple = ('panda_link7', 'panda_hand', 'panda_leftfinger', 'panda_rightfinger')
    #: links exempt from the ground check (the base sits on its platform)
    ground_exempt_links: tuple = ('panda_link0',)
    #: footprint (x, y) [m] of the mobile platform under panda_link0, centred at
    #: ``platform_offset`` (base frame x, y); it spans from the ground up to the base. (0, 0): none
    platform_size: tuple = (0.45, 0.40)
    platform_offset: tuple = (-0.10, 0.0)
    platform_clearance: float = 0.03  #: [m] platform vs casualty (body and limb along the path)


@dataclass
class CapsuleSet:
    """World-frame capsules: end points a, b (n, 3), radii (n,), a name per capsule."""

    a: np.ndarray
    b: np.ndarray
    radius: np.ndarray
    names: List[str] = field(default_factory=list)

    @staticmethod
    def empty() -> 'CapsuleSet':
        return CapsuleSet(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), [])

    def __len__(self) -> int:
        return len(self.radius)


@dataclass
class Box:
    """A box obstacle: pose wMbox (4x4, centre and axes) and full edge lengths size (3,)."""

    wMbox: np.ndarray
    size: np.ndarray
    name: str = 'box'


def _capsule_transform(a: np.ndarray, b: np.ndarray):
    """(R, centre) placing an FCL capsule (axis z, centred) on segment a-b."""
    d = b - a
    L = math.sqrt(float(d @ d))
    z = d / L if L > 1e-12 else np.array([0.0, 0.0, 1.0])
    # any unit x perpendicular to z
    x = np.array([0.0, -z[2], z[1]]) if abs(z[0]) < 0.9 else np.array([z[2], 0.0, -z[0]])
    x /= math.sqrt(float(x @ x))
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]])
    return np.column_stack([x, y, z]), 0.5 * (a + b)


@dataclass
class PathClearance:
    """Result of a collision check along a joint path."""

    ok: bool
    slack: float                 #: smallest clearance minus the required one [m] (< 0: collision)
    failed_index: int = -1       #: first waypoint in collision (-1: none)
    worst: str = ''              #: obstacle group of the smallest slack
    per_group: Dict[str, float] = field(default_factory=dict)  #: smallest clearance per group [m]


class RobotCollisionChecker:
    """Clearance of the Panda capsules against the casualty, the ground and the robot's platform.

    Parameters
    ----------
    panda : PandaModel
    wMb : (4, 4)
        Robot base in the world frame (ground plane z = 0 of the world).
    body : CapsuleSet
        Static casualty geometry (head, the other arm...) as capsules in the world frame.
    limb : callable, optional
        ``limb(k) -> (upper_arm: CapsuleSet, forearm: CapsuleSet)`` at waypoint k, world frame.
    params : CollisionParams, optional
    boxes : sequence of Box, optional
        Box obstacles (the torso), checked with FCL.
    limb_sweep : CapsuleSet, optional
        The limb's segments at every waypoint: the mobile platform must clear all of them.

    Notes
    -----
    Robot capsules (from panda_collision.urdf) against capsules and spheres: exact
    segment-segment distances minus the radii, vectorised over the whole path. Against boxes:
    FCL distance queries, only where a bounding-sphere bound cannot already prove the clearance
    (box clearances above ``body_clearance + 0.05`` m are therefore lower bounds, not exact).
    The platform (a box from the ground up to panda_link0) is checked with the closed-form
    segment-box distance of bioplan_safety.biomech.collision. Checked at the waypoints: the path
    must be dense (bounded joint steps) for the clearances to cover the motion in between.
    Use as ``collision_fn`` of :meth:`IKSolver.solve_path` (``check_path``).
    """

    def __init__(self, panda: PandaModel, wMb: np.ndarray, body: CapsuleSet,
                 limb: Optional[Callable[[int], 'tuple[CapsuleSet, CapsuleSet]']] = None,
                 params: Optional[CollisionParams] = None, boxes: Sequence[Box] = (),
                 limb_sweep: Optional[CapsuleSet] = None):
        self.panda = panda
        self.wMb = np.asarray(wMb, dtype=float)
        self.body = body
        self.limb = limb
        self.p = params or CollisionParams()
        self.boxes = list(boxes)
        self.limb_sweep = limb_sweep
        self._platform: Optional[float] = None
        if self.boxes and fcl is None:
            raise InvalidArgumentError('box obstacles need python-fcl')
        self._box_objs = []
        for bx in self.boxes:
            M = np.asarray(bx.wMbox, dtype=float)
            obj = fcl.CollisionObject(fcl.Box(*np.asarray(bx.size, dtype=float)),
                                      fcl.Transform(M[:3, :3], M[:3, 3]))
            self._box_objs.append((obj, M[:3, 3], 0.5 * float(np.linalg.norm(bx.size))))
        self._cap_objs = [fcl.CollisionObject(fcl.Capsule(c.radius, float(np.linalg.norm(c.b - c.a))))
                          for c in panda.capsules] if self.boxes else []
        self._req = fcl.DistanceRequest(enable_signed_distance=True) if fcl is not None else None
        names = [c.link for c in panda.capsules]
        self.names = names
        self._ground_mask = np.array([n not in self.p.ground_exempt_links for n in names])
        self._forearm_mask = np.array([n not in self.p.grasp_links for n in names])
        self._radius = np.array([c.radius for c in panda.capsules])
        self._fids = [c.frame_id for c in panda.capsules]
        self._ca = np.array([c.a for c in panda.capsules])
        self._cb = np.array([c.b for c in panda.capsules])
        self._data = panda.create_data()

    # ----------------------------------------------------------------------------------------
    def robot_capsules(self, data: pin.Data) -> CapsuleSet:
        """The robot capsules in the world frame (data.oMf must hold the configuration)."""
        names, A, B, R = self.panda.capsules_from_data(data)
        Rw, pw = self.wMb[:3, :3], self.wMb[:3, 3]
        return CapsuleSet(A @ Rw.T + pw, B @ Rw.T + pw, R, names)

    def capsules_along(self, Q: np.ndarray):
        """World capsule end points along a path: A, B of shape (N, C, 3)."""
        m, d = self.panda.model, self._data
        N, C = len(Q), len(self._fids)
        A = np.empty((N, C, 3))
        B = np.empty((N, C, 3))
        Rw, pw = self.wMb[:3, :3], self.wMb[:3, 3]
        for k, q in enumerate(Q):
            pin.framesForwardKinematics(m, d, q)
            Rs = np.array([d.oMf[f].rotation for f in self._fids])      # (C, 3, 3)
            ps = np.array([d.oMf[f].translation for f in self._fids])   # (C, 3)
            A[k] = np.einsum('cij,cj->ci', Rs, self._ca) + ps
            B[k] = np.einsum('cij,cj->ci', Rs, self._cb) + ps
        return A @ Rw.T + pw, B @ Rw.T + pw

    def path_clearances(self, Q: np.ndarray) -> Dict[str, np.ndarray]:
        """Clearance [m] per obstacle group and waypoint: dict of (N,) arrays."""
        Q = np.asarray(Q, dtype=float)
        N = len(Q)
        A, B = self.capsules_along(Q)
        r = self._radius
        out: Dict[str, np.ndarray] = {}
        if self._ground_mask.any():
            z = np.minimum(A[..., 2], B[..., 2]) - r
            out['ground'] = z[:, self._ground_mask].min(axis=1)
        body = np.full(N, np.inf)
        if len(self.body):
            d = _segment_distance(A[:, :, None], B[:, :, None], self.body.a[None, None],
                                  self.body.b[None, None])
            body = np.minimum(body, (d - r[None, :, None] - self.body.radius[None, None]).min(axis=(1, 2)))
        if self._box_objs:
            body = np.minimum(body, self._box_clearances(A, B))
        if len(self.body) or self._box_objs:
            out['body'] = body
        if self.limb is not None:
            ups = [self.limb(k) for k in range(N)]
            for key, idx, mask in (('upper_arm', 0, None), ('forearm', 1, self._forearm_mask)):
                if not len(ups[0][idx]):
                    continue
                la = np.array([u[idx].a for u in ups])      # (N, L, 3)
                lb = np.array([u[idx].b for u in ups])
                lr = np.array([u[idx].radius for u in ups])  # (N, L)
                Am, Bm, rm = (A, B, r) if mask is None else (A[:, mask], B[:, mask], r[mask])
                if Am.shape[1] == 0:
                    continue
                d = _segment_distance(Am[:, :, None], Bm[:, :, None], la[:, None], lb[:, None])
                out[key] = (d - rm[None, :, None] - lr[:, None, :]).min(axis=(1, 2))
        return out

    def _box_clearances(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        N, C = A.shape[:2]
        best = np.full(N, np.inf)
        r = self._radius
        margin = self.p.body_clearance + 0.05
        for obj, centre, half_diag in self._box_objs:
            # Lower bound: segment-to-box-centre distance minus the box's half diagonal.
            lb = _segment_distance(A, B, centre, centre) - r[None, :] - half_diag
            best = np.minimum(best, np.where(lb >= margin, lb, np.inf).min(axis=1))
            for k, i in zip(*np.nonzero(lb < margin)):
                R, c = _capsule_transform(A[k, i], B[k, i])
                cap = self._cap_objs[i]
                cap.setTransform(fcl.Transform(R, c))
                d = float(fcl.distance(cap, obj, self._req, fcl.DistanceResult()))
                if d < best[k]:
                    best[k] = d
        return best

    # ----------------------------------------------------------------------------------------
    def platform_box(self) -> Optional[Box]:
        """The mobile platform as a world-frame box (None: no platform / base on the ground)."""
        sx, sy = self.p.platform_size
        h = float(self.wMb[2, 3])
        if sx <= 0 or sy <= 0 or h <= 1e-3:
            return None
        bMp = np.eye(4)
        bMp[:3, 3] = (self.p.platform_offset[0], self.p.platform_offset[1], -0.5 * h)
        return Box(self.wMb @ bMp, np.array([sx, sy, h]), 'platform')

    def platform_clearance(self) -> float:
        """Clearance [m] of the platform from the casualty (static shapes, boxes, limb sweep)."""
        if self._platform is not None:
            return self._platform
        from bioplan_safety.biomech.collision import segment_box_signed_distance

        box = self.platform_box()
        best = np.inf
        if box is not None:
            R, c = box.wMbox[:3, :3], box.wMbox[:3, 3]
            half = 0.5 * box.size
            sets = [self.body] + ([self.limb_sweep] if self.limb_sweep is not None else [])
            for cs in sets:
                if not len(cs):
                    continue
                # cheap reject: bounding-sphere bound of the box against each capsule
                lb = (_segment_distance(cs.a, cs.b, c, c) - cs.radius
                      - float(np.linalg.norm(half)))
                A = (cs.a - c) @ R          # into the platform frame
                B = (cs.b - c) @ R
                for a, b, rad, low in zip(A, B, cs.radius, lb):
                    if low >= min(best, 0.2):
                        best = min(best, low)
                        continue
                    best = min(best, segment_box_signed_distance(a, b, (0.0, 0.0, 0.0), half) - rad)
            if self.boxes:
                obj = fcl.CollisionObject(fcl.Box(*box.size), fcl.Transform(R, c))
                for o, _, _ in self._box_objs:
                    best = min(best, float(fcl.distance(obj, o, self._req, fcl.DistanceResult())))
        self._platform = float(best)
        return self._platform

    def required(self) -> Dict[str, float]:
        return {'ground': self.p.ground_clearance, 'body': self.p.body_clearance,
                'upper_arm': self.p.limb_clearance, 'forearm': self.p.limb_clearance,
                'platform': self.p.platform_clearance}

    def check_path(self, Q: np.ndarray) -> PathClearance:
        """Check a whole joint path (N, 7); the first failing waypoint and the worst slack."""
        need = self.required()
        plat = self.platform_clearance()
        per = {'platform': plat}
        if plat - need['platform'] < 0.0:
            return PathClearance(False, plat - need['platform'], 0, 'platform', per)
        cl = self.path_clearances(Q)
        slack = np.full(len(Q), plat - need['platform'])
        worst = np.full(len(Q), 'platform', dtype=object)
        for key, v in cl.items():
            per[key] = float(np.min(v))
            s = v - need[key]
            worse = s < slack
            slack = np.where(worse, s, slack)
            worst[worse] = key
        bad = np.nonzero(slack < 0.0)[0]
        k = int(bad[0]) if len(bad) else -1
        j = k if k >= 0 else int(np.argmin(slack))
        return PathClearance(len(bad) == 0, float(slack.min()), k, str(worst[j]), per)

    def __call__(self, Q: np.ndarray) -> PathClearance:
        return self.check_path(Q)
