"""Franka Emika Panda model for bioplan (ROS-free).

The kinematics and dynamics come from the example-robot-data Panda URDF through Pinocchio. The
two finger joints are locked, so the model is the 7-DOF arm with the hand (and the fingers at a
fixed opening) as a rigid end body. Pinocchio's model/data split is kept: one immutable
:class:`PandaModel` holds the ``pin.Model``; every caller (thread, solver, node) creates its own
``pin.Data`` with :meth:`PandaModel.create_data` and passes it in.

Frame conventions (aMb = pose of frame b in frame a, a 4x4 homogeneous matrix; points p_a = aMb p_b):

- ``b``  : robot base, ``panda_link0``. Every pose and Jacobian of this module is expressed in it.
- ``f``  : flange, ``panda_link8`` (0.107 m beyond the joint-7 axis origin).
- ``h``  : hand, ``panda_hand`` (flange rotated by -45 deg about z).
- ``e``  : end effector = hand TCP, ``panda_hand_tcp`` (0.1034 m along the hand z axis, between
  the finger tips). z_e is the approach direction (out of the hand), y_e the direction in which
  the fingers open/close, x_e completes the frame. This is the frame of o_t_ee and of the zero
  Jacobian (libfranka's "EE" frame with the franka hand TCP configured).
- ``g``  : grasp frame on the casualty's forearm; ``eMg`` is the fixed hand-to-grasp transform.
  The grasp pose of the robot is ``bMg = bMe @ eMg``.

Zero Jacobian: ``J = zero_jacobian(q)`` is the 6x7 geometric Jacobian at the TCP, rows
(vx, vy, vz, wx, wy, wz) in base-frame axes, linear rows referring to the TCP point (Pinocchio's
LOCAL_WORLD_ALIGNED), i.e. libfranka's ``Model::zeroJacobian(Frame::kEndEffector)``. libfranka
hands it out as 42 doubles in column-major order: ``J[r, c] = data[6 * c + r]``
(:func:`pack_column_major`, :func:`unpack_column_major`).

Gravity: ``gravity_torques(q)`` is g(q), the joint torques that hold the arm (with the hand) still
under gravity; the measured link-side torque of a static robot loaded by a wrench w on its TCP
(force, torque; base axes, at the TCP) is ``tau = g(q) + J(q)^T w``.

Collision geometry: each link is approximated by capsules taken from the sphere/cylinder
approximation in example-robot-data's ``panda_collision.urdf`` (franka_ros' coarse collision
model: one cylinder closed by two spheres = one capsule). :meth:`PandaModel.capsules_in_base`
returns their segments in the base frame for FCL or analytic distance checks.
"""
from __future__ import annotations

import glob
import importlib.util
import os
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import pinocchio as pin

from bioplan_safety.errors import BioplanError, finite_array

__all__ = [
    'RobotCoreError', 'InvalidArgumentError', 'ModelUnavailableError',
    'Capsule', 'PandaModel', 'find_panda_urdf', 'pack_column_major', 'unpack_column_major',
    'default_hand_to_grasp', 'pose_from_xyz_rpy', 'xyz_rpy_from_pose', 'ARM_JOINT_NAMES',
    'Q_NEUTRAL',
]

ARM_JOINT_NAMES: Tuple[str, ...] = tuple(f'panda_joint{i}' for i in range(1, 8))
FINGER_JOINT_NAMES: Tuple[str, ...] = ('panda_finger_joint1', 'panda_finger_joint2')
# Franka's "ready" configuration (srdf default group state) [rad]
Q_NEUTRAL: Tuple[float, ...] = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)
FLANGE_FRAME = 'panda_link8'
HAND_FRAME = 'panda_hand'
TCP_FRAME = 'panda_hand_tcp'
BASE_FRAME = 'panda_link0'


# --------------------------------------------------------------------------------------------
# Errors (codes are the names of bioplan_msgs/msg/ErrorCodes constants)
# --------------------------------------------------------------------------------------------
class RobotCoreError(BioplanError):
    """Base of the robot-side core errors; ``code`` is a bioplan_msgs/ErrorCodes constant name."""


class InvalidArgumentError(RobotCoreError, ValueError):
    """Malformed input: NaN/inf, wrong shape, value out of its allowed range."""

    code = 'INVALID_ARGUMENT'


class ModelUnavailableError(RobotCoreError):
    """The Panda description (URDF) could not be found or loaded."""

    code = 'NOT_READY'


# --------------------------------------------------------------------------------------------
# Small pose helpers
# --------------------------------------------------------------------------------------------
def pose_from_xyz_rpy(xyz: Sequence[float], rpy: Sequence[float]) -> np.ndarray:
    """4x4 pose from a translation and roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll), as URDF)."""
    T = np.eye(4)
    T[:3, :3] = pin.rpy.rpyToMatrix(np.asarray(rpy, dtype=float))
    T[:3, 3] = np.asarray(xyz, dtype=float)
    return T


def xyz_rpy_from_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pose_from_xyz_rpy`: (x, y, z, roll, pitch, yaw)."""
    T = np.asarray(T, dtype=float)
    return np.concatenate([T[:3, 3], pin.rpy.matrixToRpy(T[:3, :3])])


def _check_finite(name: str, a, shape: Optional[Tuple[int, ...]] = None) -> np.ndarray:
    return finite_array(name, a, shape, InvalidArgumentError)


#: Default lateral tilt of the hand about the forearm axis [rad] (see default_hand_to_grasp).
DEFAULT_LATERAL_TILT = 0.6


def default_hand_to_grasp(side: str = 'right', lateral_tilt: float = DEFAULT_LATERAL_TILT,
                          offset: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Default eMg: the hand comes from above (tilted outwards), fingers closing across the forearm.

    The grasp frame of bioplan_safety.biomech is built for the Panda hand: x_g along the forearm
    towards the wrist, z_g the approach direction of the hand, y_g = z_g x x_g; at the rest pose
    (arm beside the body) wRg = diag(-1, 1, -1), i.e. straight from above, for both sides. The
    TCP has z_e = approach and y_e = finger direction, so with eMg = I the fingers close across
    the forearm (y_e perpendicular to it) and the TCP sits on the forearm axis at the grasp point.

    Straight from above, the 0.2 m wide hand straddling a forearm that rests 2.5 cm beside the
    torso (default CasualtyBody) overlaps the torso. So the hand is rolled about the forearm axis
    by ``lateral_tilt`` to come from above *and outside*: eMg = Rx(s * lateral_tilt), s = +1 for
    the right arm (z_e then points medially, towards +y, and the hand body sits laterally at -y),
    -1 for the left arm (mirror image). The fingers stay across the forearm.

    Parameters
    ----------
    side : {'right', 'left'}
    lateral_tilt : float
        Roll of the approach away from the body about the forearm axis [rad] (0: from above).
    offset : (3,)
        Position of the grasp point in the TCP frame [m] (0: TCP on the forearm axis).
    """
    if side not in ('right', 'left'):
        raise InvalidArgumentError(f"side must be 'right' or 'left', got {side!r}", 'UNKNOWN_SIDE')
    s = 1.0 if side == 'right' else -1.0
    return pose_from_xyz_rpy(offset, (s * float(lateral_tilt), 0.0, 0.0))


# --------------------------------------------------------------------------------------------
# Column-major packing of the zero Jacobian (libfranka layout)
# --------------------------------------------------------------------------------------------
def pack_column_major(J: np.ndarray) -> np.ndarray:
    """Pack a 6x7 Jacobian into libfranka's 42 column-major values: data[6c + r] = J[r, c]."""
    J = _check_finite('J', J, (6, 7))
    return np.asarray(J, dtype=float).reshape(-1, order='F').copy()


def unpack_column_major(data: Sequence[float]) -> np.ndarray:
    """Inverse of :func:`pack_column_major`: 42 column-major values -> 6x7 matrix."""
    a = _check_finite('zero_jacobian data', np.asarray(data, dtype=float), (42,))
    return a.reshape((6, 7), order='F').copy()


# --------------------------------------------------------------------------------------------
# Finding the URDF
# --------------------------------------------------------------------------------------------
_ERD_REL = os.path.join('share', 'example-robot-data', 'robots', 'panda_description', 'urdf')


def _candidate_prefixes() -> List[str]:
    prefixes: List[str] = []
    # The cmeel wheels (pin, example-robot-data) install under site-packages/cmeel.prefix.
    spec = importlib.util.find_spec('pinocchio')
    if spec is not None and spec.origin:
        d = os.path.dirname(os.path.abspath(spec.origin))
        for _ in range(6):
            d = os.path.dirname(d)
            prefixes.append(d)
    for p in sys.path:
        if p and os.path.isdir(p):
            prefixes.append(os.path.join(p, 'cmeel.prefix'))
    prefixes += [sys.prefix, '/opt/openrobots', '/usr', '/usr/local']
    prefixes += sorted(glob.glob('/opt/ros/*'))
    seen, out = set(), []
    for p in prefixes:
        if p not in seen:
            seen.add(p)
            out.append(p)
    return out


def find_panda_urdf(collision: bool = False) -> str:
    """Path of example-robot-data's Panda URDF.

    Parameters
    ----------
    collision : bool
        False: ``panda.urdf`` (kinematics, inertias). True: ``panda_collision.urdf`` (the same
        kinematics with sphere/cylinder collision primitives).

    Returns
    -------
    str
        Absolute path. The environment variable ``BIOPLAN_PANDA_URDF`` (pointing to panda.urdf;
        the collision file is looked up next to it) overrides the search.

    Raises
    ------
    ModelUnavailableError
        When no installed copy is found.
    """
    name = 'panda_collision.urdf' if collision else 'panda.urdf'
    env = os.environ.get('BIOPLAN_PANDA_URDF')
    if env:
        path = os.path.join(os.path.dirname(env), name) if collision else env
        if os.path.isfile(path):
            return path
        raise ModelUnavailableError(f'BIOPLAN_PANDA_URDF is set but {path} does not exist')
    for prefix in _candidate_prefixes():
        path = os.path.join(prefix, _ERD_REL, name)
        if os.path.isfile(path):
            return path
    raise ModelUnavailableError(
        f'{name} of example-robot-data not found (install the example-robot-data wheel or set '
        'BIOPLAN_PANDA_URDF)')


# --------------------------------------------------------------------------------------------
# Collision capsules
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Capsule:
    """A capsule rigidly attached to a robot frame: segment a-b (in that frame) swept by radius."""

    link: str
    frame_id: int
    a: np.ndarray
    b: np.ndarray
    radius: float


def _parse_collision_capsules(path: str) -> List[Tuple[str, np.ndarray, np.ndarray, float]]:
    """Read (link, a, b, radius) capsules from panda_collision.urdf.

    Each capsule appears as a cylinder followed by its two end spheres; the spheres give the
    segment end points directly (no rpy of the cylinder to interpret).
    """
    root = ET.parse(path).getroot()
    caps = []
    for link in root.findall('link'):
        spheres = []
        for col in link.findall('collision'):
            geom = col.find('geometry')
            if geom is None or len(geom) == 0:
                continue
            shape = geom[0]
            if shape.tag != 'sphere':
                continue
            origin = col.find('origin')
            xyz = np.zeros(3)
            if origin is not None and origin.get('xyz'):
                xyz = np.array([float(v) for v in origin.get('xyz').split()])
            spheres.append((xyz, float(shape.get('radius'))))
        # Spheres come in pairs (the two caps of one capsule).
        for i in range(0, len(spheres) - 1, 2):
            (pa, ra), (pb, rb) = spheres[i], spheres[i + 1]
            caps.append((link.get('name'), pa, pb, max(ra, rb)))
    return caps


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------
@dataclass
class PandaModel:
    """The Panda arm (7 DOF, fingers locked) with its limits, frames and collision capsules.

    Build it with :meth:`PandaModel.load`. Immutable after construction; per-use state lives in
    a ``pin.Data`` from :meth:`create_data`.

    Attributes
    ----------
    model : pin.Model
        Reduced 7-DOF model (finger joints locked at ``finger_opening``).
    q_min, q_max : np.ndarray
        Joint position limits [rad] (URDF).
    dq_max : np.ndarray
        Joint velocity limits [rad/s] (URDF).
    tau_max : np.ndarray
        Joint torque limits [N m] (URDF).
    eMg : np.ndarray
        Hand TCP -> grasp transform (4x4).
    capsules : list of Capsule
        Collision capsules of the links.
    """

    model: pin.Model
    eMg: np.ndarray
    capsules: List[Capsule]
    finger_opening: float
    urdf_path: str
    q_min: np.ndarray = field(init=False)
    q_max: np.ndarray = field(init=False)
    dq_max: np.ndarray = field(init=False)
    tau_max: np.ndarray = field(init=False)
    joint_names: Tuple[str, ...] = field(init=False)
    frame_ids: Dict[str, int] = field(init=False)

    def __post_init__(self) -> None:
        m = self.model
        self.q_min = np.array(m.lowerPositionLimit, dtype=float)
        self.q_max = np.array(m.upperPositionLimit, dtype=float)
        self.dq_max = np.array(m.velocityLimit, dtype=float)
        self.tau_max = np.array(m.effortLimit, dtype=float)
        self.joint_names = tuple(m.names[i] for i in range(1, m.njoints))
        self.frame_ids = {key: m.getFrameId(name) for key, name in
                          (('flange', FLANGE_FRAME), ('hand', HAND_FRAME), ('tcp', TCP_FRAME),
                           ('base', BASE_FRAME))}
        self.eMg = _check_finite('eMg', self.eMg, (4, 4)).copy()
        self.gMe = np.linalg.inv(self.eMg)
        self.tcp_fid = self.frame_ids['tcp']
        # Joint-7 frame -> TCP offset and the shoulder, for the reachability prefilter of the IK.
        d = self.create_data()
        pin.framesForwardKinematics(m, d, self.q_neutral)
        self._j2_in_base = d.oMi[2].translation.copy()
        self._tcp_in_j7 = (d.oMi[7].inverse() * d.oMf[self.tcp_fid]).homogeneous.copy()

    # ----------------------------------------------------------------------------------------
    @classmethod
    def load(cls, urdf_path: Optional[str] = None, eMg: Optional[np.ndarray] = None,
             finger_opening: float = 0.04) -> 'PandaModel':
        """Load the Panda from example-robot-data.

        Parameters
        ----------
        urdf_path : str, optional
            panda.urdf to load; default :func:`find_panda_urdf`.
        eMg : (4, 4) array, optional
            Hand TCP -> grasp transform; default :func:`default_hand_to_grasp`.
        finger_opening : float
            Locked position of each finger joint [m], 0 .. 0.04 (open: the forearm is wide).

        Raises
        ------
        ModelUnavailableError, InvalidArgumentError
        """
        path = urdf_path or find_panda_urdf()
        if not 0.0 <= finger_opening <= 0.04:
            raise InvalidArgumentError('finger_opening must be in [0, 0.04] m')
        try:
            full = pin.buildModelFromUrdf(path)
        except Exception as exc:  # pinocchio raises plain RuntimeError/ValueError
            raise ModelUnavailableError(f'cannot load {path}: {exc}') from exc
        q_ref = pin.neutral(full)
        lock = []
        for name in FINGER_JOINT_NAMES:
            if full.existJointName(name):
                jid = full.getJointId(name)
                lock.append(jid)
                q_ref[full.joints[jid].idx_q] = finger_opening
        model = pin.buildReducedModel(full, lock, q_ref)
        if model.nq != 7:
            raise ModelUnavailableError(f'expected a 7-DOF arm after locking fingers, got {model.nq}')
        col_path = os.path.join(os.path.dirname(path), 'panda_collision.urdf')
        caps = []
        if os.path.isfile(col_path):
            for link, a, b, r in _parse_collision_capsules(col_path):
                if model.existFrame(link):
                    a, b = a.copy(), b.copy()
                    # Fingers move along their y axis with the opening; the collision file gives
                    # them at the frame of the (locked) finger joint, which already includes it.
                    caps.append(Capsule(link, model.getFrameId(link), a, b, r))
        return cls(model=model, eMg=default_hand_to_grasp() if eMg is None else np.asarray(eMg),
                   capsules=caps, finger_opening=finger_opening, urdf_path=path)

    def with_hand_to_grasp(self, eMg: np.ndarray) -> 'PandaModel':
        """Copy of this model with another hand->grasp transform (the pin.Model is shared)."""
        return PandaModel(model=self.model, eMg=np.asarray(eMg, dtype=float), capsules=self.capsules,
                          finger_opening=self.finger_opening, urdf_path=self.urdf_path)

    def create_data(self) -> pin.Data:
        """A fresh ``pin.Data`` for this model (one per thread / solver)."""
        return self.model.createData()

    # ----------------------------------------------------------------------------------------
    @property
    def nq(self) -> int:
        return 7

    @property
    def q_neutral(self) -> np.ndarray:
        """Franka's "ready" configuration (srdf default group state): :data:`Q_NEUTRAL`."""
        return np.array(Q_NEUTRAL)

    @property
    def q_mid(self) -> np.ndarray:
        return 0.5 * (self.q_min + self.q_max)

    def within_limits(self, q: np.ndarray, tol: float = 0.0) -> bool:
        """True when every joint of ``q`` is inside [q_min - tol, q_max + tol]."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.q_min - tol) and np.all(q <= self.q_max + tol))

    def check_q(self, q: np.ndarray) -> np.ndarray:
        """Validate a joint vector (shape 7, finite)."""
        return _check_finite('q', q, (7,))

    # ----------------------------------------------------------------------------------------
    def frame_pose(self, q: np.ndarray, frame: str = 'tcp', data: Optional[pin.Data] = None,
                   ) -> np.ndarray:
        """Base-frame pose bMx (4x4) of ``frame`` in {'flange', 'hand', 'tcp', 'base'} or a link name."""
        q = self.check_q(q)
        data = data or self.create_data()
        fid = self.frame_ids.get(frame)
        if fid is None:
            if not self.model.existFrame(frame):
                raise InvalidArgumentError(f'unknown frame {frame!r}')
            fid = self.model.getFrameId(frame)
        pin.framesForwardKinematics(self.model, data, q)
        return data.oMf[fid].homogeneous.copy()

    def tcp_pose(self, q: np.ndarray, data: Optional[pin.Data] = None) -> np.ndarray:
        """bMe, the hand TCP pose in the base frame (o_t_ee)."""
        return self.frame_pose(q, 'tcp', data)

    def grasp_pose(self, q: np.ndarray, data: Optional[pin.Data] = None) -> np.ndarray:
        """bMg = bMe @ eMg, the grasp frame held by the robot, in the base frame."""
        return self.tcp_pose(q, data) @ self.eMg

    def tcp_target_from_grasp(self, bMg: np.ndarray) -> np.ndarray:
        """The TCP pose bMe = bMg @ gMe that holds the grasp frame at bMg."""
        return np.asarray(bMg, dtype=float) @ self.gMe

    def gravity_torques(self, q: np.ndarray, data: Optional[pin.Data] = None,
                        gravity: Optional[Sequence[float]] = None) -> np.ndarray:
        """g(q) [N m]: joint torques balancing the arm's weight (hand and locked fingers included).

        Parameters
        ----------
        gravity : (3,), optional
            Gravity in the BASE frame; default (0, 0, -9.81). Pass bRw @ (0, 0, -9.81) for a
            tilted base.
        """
        q = self.check_q(q)
        data = data or self.create_data()
        if gravity is None:
            return pin.computeGeneralizedGravity(self.model, data, q).copy()
        g = _check_finite('gravity', gravity, (3,))
        model = self.model.copy()  # rare path (tilted base): keep the shared model untouched
        model.gravity.linear = g
        return pin.computeGeneralizedGravity(model, model.createData(), q).copy()

    def zero_jacobian(self, q: np.ndarray, data: Optional[pin.Data] = None,
                      frame: str = 'tcp') -> np.ndarray:
        """6x7 zero Jacobian at ``frame`` (default the TCP): base axes, linear rows at the frame origin."""
        q = self.check_q(q)
        data = data or self.create_data()
        fid = self.frame_ids.get(frame)
        if fid is None:
            raise InvalidArgumentError(f'unknown frame {frame!r}')
        pin.computeJointJacobians(self.model, data, q)
        pin.updateFramePlacements(self.model, data)
        return pin.getFrameJacobian(self.model, data, fid, pin.LOCAL_WORLD_ALIGNED).copy()

    def grasp_jacobian(self, q: np.ndarray, data: Optional[pin.Data] = None) -> np.ndarray:
        """6x7 Jacobian of the grasp frame's origin (base axes), from the TCP one by a shift."""
        q = self.check_q(q)
        data = data or self.create_data()
        J = pin.computeFrameJacobian(self.model, data, q, self.tcp_fid, pin.LOCAL_WORLD_ALIGNED)
        r = data.oMf[self.tcp_fid].rotation @ self.eMg[:3, 3]  # TCP -> grasp point, base axes
        if not np.any(r):
            return J.copy()
        Jg = J.copy()
        Jg[:3] = J[:3] + np.cross(J[3:].T, r).T  # v_g = v_e + w x r
        return Jg

    # ----------------------------------------------------------------------------------------
    def capsules_in_base(self, q: np.ndarray, data: Optional[pin.Data] = None,
                         links: Optional[Sequence[str]] = None,
                         ) -> Tuple[List[str], np.ndarray, np.ndarray, np.ndarray]:
        """Collision capsules at configuration q, in the base frame.

        Returns
        -------
        names : list of str
            Link of each capsule.
        a, b : (n, 3) arrays
            Segment end points.
        radius : (n,) array
        """
        q = self.check_q(q)
        data = data or self.create_data()
        pin.framesForwardKinematics(self.model, data, q)
        return self.capsules_from_data(data, links)

    def capsules_from_data(self, data: pin.Data, links: Optional[Sequence[str]] = None,
                           ) -> Tuple[List[str], np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`capsules_in_base`, reading frame placements already in ``data.oMf``."""
        names, A, B, R = [], [], [], []
        for c in self.capsules:
            if links is not None and c.link not in links:
                continue
            M = data.oMf[c.frame_id]
            Rm, p = M.rotation, M.translation
            names.append(c.link)
            A.append(Rm @ c.a + p)
            B.append(Rm @ c.b + p)
            R.append(c.radius)
        return names, np.array(A).reshape(-1, 3), np.array(B).reshape(-1, 3), np.array(R)

    # ----------------------------------------------------------------------------------------
    def reach_bounds(self) -> Tuple[float, float]:
        """(min, max) distance [m] from the joint-2 centre to the joint-7 origin.

        A cheap necessary condition for IK: the joint-7 origin of a TCP target (bMe times the
        inverse of the fixed joint7->TCP offset) must lie within ``max`` of the shoulder. The
        bound is conservative: the sum of the link offsets (0.316/0.0825, 0.384/0.0825, 0.088)
        plus 1 cm; the minimum is reported as 0 (no lower bound is used).
        """
        upper = np.hypot(0.316, 0.0825) + np.hypot(0.384, 0.0825) + 0.088 + 0.01
        return 0.0, float(upper)

    @property
    def j7_to_tcp(self) -> np.ndarray:
        """Fixed pose of the TCP in the joint-7 frame (4x4)."""
        return self._tcp_in_j7.copy()

    def j7_origin_for_tcp(self, bMe: np.ndarray) -> np.ndarray:
        """Position of the joint-7 frame origin when the TCP is at bMe (fixed link7->TCP offset)."""
        bMj7 = np.asarray(bMe) @ np.linalg.inv(self._tcp_in_j7)
        return bMj7[:3, 3]

    @property
    def shoulder_in_base(self) -> np.ndarray:
        """Joint-2 origin in the base frame (centre of the arm's reachable sphere)."""
        return self._j2_in_base.copy()
