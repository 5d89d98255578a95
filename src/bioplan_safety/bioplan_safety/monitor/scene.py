"""The run's 3D scene as geometry (ROS-free): what a viewer draws of casualty, robot, path and base.

Frames: everything is in the world (casualty) frame ``w`` (z up, ground z = 0, see
:mod:`bioplan_safety.biomech.model`); ``wMb`` is the robot base (panda_link0) in world, the Panda's
capsules come in base coordinates from :meth:`PandaModel.capsules_from_data` and are moved by wMb.

The scene is a fixed list of :class:`SceneObject` (namespace, id, shape, colour, size) built once
per plan by :class:`SceneGeometry`, and per update an (n, 7) array of poses (x y z qx qy qz qw)
in that order, plus the two end points of each arrow. Shapes are those of
visualization_msgs/Marker that RViz 2 and Foxglove draw without meshes:

- ``casualty``: 0 torso (cube), 1 head (sphere), 2 upper arm (cylinder S-E), 3 shoulder and 4
  elbow (spheres, upper-arm radius), 5 forearm (cylinder E-W), 6 elbow and 7 wrist (spheres,
  forearm radius), 8 the measured force on the forearm at the grasp (arrow, ``force_scale`` m/N);
- ``panda``: capsule k of :attr:`PandaModel.capsules` (links 0..7, hand, fingers) as 3k a
  cylinder, 3k+1 and 3k+2 its end spheres;
- ``grasp_path``: 0 the planned grasp positions (line strip, identity pose; no points before a
  limb plan), 1 the measured grasp (sphere);
- ``base``: 0 the mobile base under panda_link0 (cube from the ground to the base frame).

A cylinder's pose is its centre with local z along its axis (the Marker convention); size is
(diameter, diameter, length). Ids are stable within a namespace so viewers update in place.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

from bioplan_safety.biomech import ArmModel, arm_points

__all__ = ['SceneObject', 'SceneGeometry', 'SceneState', 'quaternion_z_to', 'CASUALTY', 'PANDA',
           'GRASP_PATH', 'BASE', 'SPHERE', 'CYLINDER', 'CUBE', 'LINE_STRIP', 'ARROW']

CASUALTY, PANDA, GRASP_PATH, BASE = 'casualty', 'panda', 'grasp_path', 'base'
# visualization_msgs/Marker type values (kept as numbers so this module stays ROS-free)
ARROW, CUBE, SPHERE, CYLINDER, LINE_STRIP = 0, 1, 2, 3, 4

_SKIN = (0.91, 0.74, 0.6, 1.0)
_CLOTH = (0.35, 0.45, 0.6, 1.0)
_ROBOT = (0.92, 0.92, 0.94, 1.0)
_ROBOT_DARK = (0.3, 0.3, 0.33, 1.0)
_PATH = (0.1, 0.75, 0.3, 1.0)
_FORCE = (0.9, 0.15, 0.1, 1.0)
_BASE = (0.25, 0.25, 0.28, 1.0)
_IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)
#: footprint of the drawn mobile base [m] (x along the base frame's x, y)
BASE_FOOTPRINT = (0.6, 0.5)


@dataclass(frozen=True)
class SceneObject:
    """One drawn object: Marker namespace, id, type, colour (r g b a) and scale (x y z) [m]."""

    ns: str
    id: int
    shape: int
    color: Tuple[float, float, float, float]
    scale: Tuple[float, float, float]


@dataclass
class SceneState:
    """One update of the scene: poses (n, 7) in object order, arrow end points {index: (2, 3)}."""

    poses: np.ndarray
    arrows: dict


def quaternion_z_to(d: np.ndarray) -> np.ndarray:
    """Unit quaternions (x y z w) turning +z onto the unit vectors ``d`` (n, 3), shortest arc."""
    d = np.atleast_2d(np.asarray(d, dtype=float))
    q = np.stack([-d[:, 1], d[:, 0], np.zeros(len(d)), 1.0 + d[:, 2]], axis=1)
    n = np.linalg.norm(q, axis=1)
    flip = n < 1e-9                      # d = -z: half a turn about x
    q[flip] = (1.0, 0.0, 0.0, 0.0)
    n[flip] = 1.0
    return q / n[:, None]


def _segments_poses(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cylinder poses (n, 7) between the points a and b (n, 3)."""
    axis = b - a
    length = np.linalg.norm(axis, axis=1)
    safe = np.where(length > 1e-12, length, 1.0)
    q = quaternion_z_to(axis / safe[:, None])
    return np.concatenate([0.5 * (a + b), q], axis=1)


class SceneGeometry:
    """The scene of one plan: objects fixed at construction, poses from (theta, q, wrench).

    Parameters
    ----------
    panda : PandaModel (its capsules and kinematics; this object keeps its own pin.Data)
    arm : ArmModel of the plan's casualty (its body gives torso and head)
    wMb : (4, 4) robot base in world (RobotPlan.base_pose)
    grasp_path : (N, 3) planned grasp positions in world (LimbTrajectory.grasp_poses); N < 2: none
    force_scale : arrow length per newton of the measured force [m/N]
    """

    def __init__(self, panda, arm: ArmModel, wMb: np.ndarray,
                 grasp_path: Optional[np.ndarray] = None, force_scale: float = 0.005) -> None:
        self.panda = panda
        self.arm = arm
        self.wMb = np.asarray(wMb, dtype=float).reshape(4, 4)
        self.force_scale = float(force_scale)
        path = (np.zeros((0, 3)) if grasp_path is None
                else np.asarray(grasp_path, float).reshape(-1, 3))
        self.grasp_path = path if len(path) >= 2 else np.zeros((0, 3))
        self._data = panda.create_data()
        body = arm.body
        ru, rf = arm.upper_radius, arm.fore_radius
        objs: List[SceneObject] = [
            SceneObject(CASUALTY, 0, CUBE, _CLOTH, tuple(float(v) for v in body.torso_size)),
            SceneObject(CASUALTY, 1, SPHERE, _SKIN, (2 * body.head_radius,) * 3),
            SceneObject(CASUALTY, 2, CYLINDER, _SKIN, (2 * ru, 2 * ru, arm.upper_length)),
            SceneObject(CASUALTY, 3, SPHERE, _SKIN, (2 * ru,) * 3),
            SceneObject(CASUALTY, 4, SPHERE, _SKIN, (2 * ru,) * 3),
            SceneObject(CASUALTY, 5, CYLINDER, _SKIN, (2 * rf, 2 * rf, arm.fore_length)),
            SceneObject(CASUALTY, 6, SPHERE, _SKIN, (2 * rf,) * 3),
            SceneObject(CASUALTY, 7, SPHERE, _SKIN, (2 * rf,) * 3),
            # arrow with points: scale = (shaft diameter, head diameter, head length)
            SceneObject(CASUALTY, 8, ARROW, _FORCE, (0.012, 0.03, 0.03)),
        ]
        self.force_index = 8
        self._capsule_start = len(objs)
        A, B = self._capsule_ends(panda.q_neutral)
        for k, c in enumerate(panda.capsules):
            dark = c.link in ('panda_hand', 'panda_leftfinger', 'panda_rightfinger')
            color = _ROBOT_DARK if dark else _ROBOT
            d = 2.0 * c.radius
            objs += [SceneObject(PANDA, 3 * k, CYLINDER, color,
                                 (d, d, float(np.linalg.norm(B[k] - A[k])))),
                     SceneObject(PANDA, 3 * k + 1, SPHERE, color, (d, d, d)),
                     SceneObject(PANDA, 3 * k + 2, SPHERE, color, (d, d, d))]
        self._n_capsules = len(panda.capsules)
        # always there (no points before a limb plan), so the set of objects never changes
        self.path_index = len(objs)
        objs.append(SceneObject(GRASP_PATH, 0, LINE_STRIP, _PATH, (0.008, 0.0, 0.0)))
        self.grasp_index = len(objs)
        objs.append(SceneObject(GRASP_PATH, 1, SPHERE, _PATH, (0.03, 0.03, 0.03)))
        height = max(float(self.wMb[2, 3]), 0.02)
        objs.append(SceneObject(BASE, 0, CUBE, _BASE, (*BASE_FOOTPRINT, height)))
        self.objects: Tuple[SceneObject, ...] = tuple(objs)
        if len({(o.ns, o.id) for o in objs}) != len(objs):
            raise ValueError('scene: an (ns, id) twice')  # viewers update objects by (ns, id)
        self._static = np.zeros((len(objs), 7))
        self._static[:, 6] = 1.0
        self._static[0, :3] = body.torso_center
        self._static[1, :3] = body.head_center
        # base box: centred under panda_link0, from the ground (approximately, for a level base)
        from bioplan_safety.robot.transforms import quaternion_from_matrix
        centre = self.wMb @ np.array([0.0, 0.0, -0.5 * height, 1.0])
        self._static[-1, :3] = centre[:3]
        self._static[-1, 3:] = quaternion_from_matrix(self.wMb[:3, :3])

    def _capsule_ends(self, q: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        import pinocchio as pin
        pin.framesForwardKinematics(self.panda.model, self._data, np.asarray(q, dtype=float))
        _, A, B, _ = self.panda.capsules_from_data(self._data)
        return A, B

    def robot_capsules_world(self, q: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """End points (n, 3) of the Panda's capsules at q, in world."""
        A, B = self._capsule_ends(q)
        R, p = self.wMb[:3, :3], self.wMb[:3, 3]
        return A @ R.T + p, B @ R.T + p

    def state(self, theta: Sequence[float], q: Sequence[float],
              wrench: Optional[Sequence[float]] = None,
              grasp: Optional[Sequence[float]] = None) -> SceneState:
        """Poses of every object for limb joints ``theta`` (5), robot joints ``q`` (7), the
        measured wrench on the forearm at the grasp (6, world; None: no arrow) and the measured
        grasp position (3; None: the limb model's grasp)."""
        poses = self._static.copy()
        pts = arm_points(self.arm, theta)
        S, E, W = pts['shoulder'], pts['elbow'], pts['wrist']
        poses[2] = _segments_poses(S[None], E[None])[0]
        poses[5] = _segments_poses(E[None], W[None])[0]
        for i, p in ((3, S), (4, E), (6, E), (7, W)):
            poses[i, :3] = p
        A, B = self.robot_capsules_world(q)
        c0, n = self._capsule_start, self._n_capsules
        idx = c0 + 3 * np.arange(n)
        poses[idx] = _segments_poses(A, B)
        poses[idx + 1, :3] = A
        poses[idx + 2, :3] = B
        G = np.asarray(grasp, dtype=float) if grasp is not None else pts['grasp']
        poses[self.grasp_index, :3] = G
        arrows = {}
        f = np.zeros(3) if wrench is None else np.asarray(wrench, dtype=float)[:3]
        if not np.all(np.isfinite(f)):
            f = np.zeros(3)
        arrows[self.force_index] = np.stack([G, G + self.force_scale * f])
        return SceneState(poses, arrows)

