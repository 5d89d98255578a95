"""Parameterised model of a supine casualty's arm: geometry, masses, range of motion, kinematics.

Frames and conventions
----------------------
``world`` is the casualty frame: ground plane z = 0, z up, gravity (0, 0, -g). The casualty lies
supine with the body's long axis along +x (head towards +x); the origin is on the ground below the
midpoint between the two shoulder joint centres. The right arm is on the -y side, the left arm on
the +y side. Poses are written aMb = pose of frame b in frame a (4x4 homogeneous), aRb for
rotations, so ``wMg`` is the grasp frame in world.

Anatomical directions of a supine body in world: superior = +x, anterior = +z (the face looks up),
lateral = -y for the right arm and +y for the left arm.

Joint coordinates ``theta`` (radians), order of :attr:`ArmModel.joint_names`:

====  ====================  ==========================================================
 i    name                  positive direction (both sides, anatomical terms)
====  ====================  ==========================================================
 0    shoulder_flexion      humerus from inferior towards anterior (up)
 1    shoulder_abduction    humerus from inferior towards lateral
 2    shoulder_rotation     internal rotation (forearm of a bent elbow turns medially)
 3    elbow_flexion         forearm from the humerus line towards anterior (0 = straight)
 4    forearm_pronation     pronation; negative = supination; 0 = neutral (thumb anterior)
====  ====================  ==========================================================

theta = 0 is the anatomical rest pose of a lying casualty: the arm straight beside the body along
-x, resting on the ground, forearm in neutral rotation. The shoulder is a Cardan chain
flexion -> abduction -> rotation (gimbal lock with the humerus along the flexion axis, i.e. at
90 deg abduction; the positions are unaffected, only the joint parameterisation degenerates).

Right-arm chain (the left arm is its mirror image in the x-z plane, see below), joint axes in the
frame of the previous link, all joint origins at the shoulder centre S except where noted:
flexion about +y, abduction about +z, rotation about -x (the humerus points along -x at
theta = 0), elbow flexion about +y at E = S + L_a * h, pronation about -x of the forearm. The
upper-arm frame U (after the rotation joint) has its -x axis along the humerus h = (E - S)/L_a;
the forearm frame F (after pronation) has its -x axis along the forearm.

Left arm: with M = diag(1, -1, 1), every point is mirrored as M p, proper vectors (segment
axes, forces) as M v, axial vectors (joint axes, torques) as -M v, rotations as M R M. The same
theta therefore gives mirror-image poses, and the anatomical meaning of each sign is the same on
both sides.

Points: S (shoulder centre), E (elbow centre), W (wrist, end of the forearm segment), grasp
G = E + grasp_distance * forearm axis, centres of mass on the segment axes at
``upper_com_fraction`` of S->E and ``fore_com_fraction`` of E->W (the paper's geometry: centres
of mass and grasp on the segment axes, the 2D example of Sec. III-D uses L/2).

Grasp frame g (rigid on the pronated forearm, the Panda hand matches it): x_g along the forearm
towards the wrist, z_g the approach direction of the hand, y_g = z_g x x_g. At theta = 0 the
hand approaches from above: wRg = diag(-1, 1, -1) (both sides).

Elbow torque axis u = flexion axis x forearm axis (normalised); closed form
u = cos(theta_3) * z_U - sin(theta_3) * h, hence u . h = -sin(theta_3): the straight arm is exactly
where u is perpendicular to the humerus (the removable singularity of the force model).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Dict, Sequence, Tuple

import numpy as np

from bioplan_safety.errors import finite_array
from .errors import InvalidArgumentError, UnknownSideError

__all__ = [
    "JOINT_NAMES",
    "SIDES",
    "GRAVITY",
    "CasualtyBody",
    "ArmModel",
    "arm_points",
    "arm_points_batch",
    "grasp_pose",
    "grasp_pose_batch",
    "segment_frames",
    "joint_axes_world",
    "reference_poses",
    "as_theta",
    "as_thetas",
]

JOINT_NAMES: Tuple[str, ...] = (
    "shoulder_flexion",
    "shoulder_abduction",
    "shoulder_rotation",
    "elbow_flexion",
    "forearm_pronation",
)
SIDES: Tuple[str, ...] = ("right", "left")
GRAVITY: float = 9.81

_DEG = math.pi / 180.0


def _check_side(side: str) -> str:
    if side not in SIDES:
        raise UnknownSideError(f"unknown arm side {side!r}; expected 'right' or 'left'")
    return side


@dataclass(frozen=True)
class CasualtyBody:
    """Collision geometry of the supine casualty's trunk and head (world frame, metres).

    The torso is an axis-aligned box resting on the ground (z from 0 to ``torso_height``),
    spanning x in [``torso_x_min``, ``torso_x_max``] and |y| <= ``torso_half_width``. The head is a
    sphere of radius ``head_radius`` at (``head_x``, 0, ``head_radius``) (resting on the ground).
    The shoulder joint centres are at (``shoulder_x``, -/+ ``shoulder_half_width``, z) with z equal
    to the upper-arm radius, so an arm lying straight along the ground has its humerus axis
    horizontal and touches the ground (see :meth:`ArmModel.default`).

    Defaults are a medium adult chosen together with Table I's (thick) segment radii so that the
    reference poses of :func:`reference_poses` are collision-free: the shoulder centre sits
    ``upper_radius + 5 mm`` beside the torso so the arm can rest along the body.
    """

    torso_x_min: float = -0.55
    torso_x_max: float = 0.06
    torso_half_width: float = 0.15
    torso_height: float = 0.20
    head_x: float = 0.24
    head_radius: float = 0.10
    shoulder_x: float = 0.0
    shoulder_half_width: float = 0.25

    def shoulder_position(self, side: str, height: float) -> np.ndarray:
        """World position of the ``side`` shoulder joint centre at ``height`` above ground."""
        sign = -1.0 if _check_side(side) == "right" else 1.0
        return np.array([self.shoulder_x, sign * self.shoulder_half_width, height])

    @property
    def torso_center(self) -> np.ndarray:
        return np.array([0.5 * (self.torso_x_min + self.torso_x_max), 0.0, 0.5 * self.torso_height])

    @property
    def torso_size(self) -> np.ndarray:
        return np.array(
            [self.torso_x_max - self.torso_x_min, 2.0 * self.torso_half_width, self.torso_height]
        )

    @property
    def head_center(self) -> np.ndarray:
        return np.array([self.head_x, 0.0, self.head_radius])


# AAOS passive range of motion (force-model note), radians. Adduction is not in the note: 30 deg
# lets the arm cross the chest when flexed; the body's collision model is what really limits it
# near the side.
_ROM_LOWER_DEG = (-60.0, -30.0, -90.0, 0.0, -80.0)
_ROM_UPPER_DEG = (180.0, 180.0, 70.0, 150.0, 80.0)

# de Leva (1996) segment parameters: fraction of body mass, length as fraction of stature
# (from his mean segment lengths / mean stature), CoM fraction from the proximal joint.
_DE_LEVA = {
    "male": dict(
        stature=1.741,
        upper_mass=0.0271, upper_len=0.2817, upper_com=0.5772,
        fore_mass=0.0162, fore_len=0.2689, fore_com=0.4574,
        hand_mass=0.0061, hand_len=0.0862, hand_com=0.7900,
    ),
    "female": dict(
        stature=1.735,
        upper_mass=0.0255, upper_len=0.2751, upper_com=0.5754,
        fore_mass=0.0138, fore_len=0.2643, fore_com=0.4559,
        hand_mass=0.0056, hand_len=0.0780, hand_com=0.7474,
    ),
}


@dataclass(frozen=True)
class ArmModel:
    """Two-segment arm of a supine casualty (Table I of the paper by default).

    Parameters
    ----------
    side : {"right", "left"}
    shoulder_position : (3,) world position of the shoulder joint centre S [m]
    upper_length, fore_length : segment lengths S->E and E->W [m] (Table I: 0.22, 0.25)
    upper_radius, fore_radius : radius of each segment's two spheres and cylinder [m]
        (Table I: 0.095, 0.075)
    upper_mass, fore_mass : segment masses [kg] (Table I: 5, 3; the forearm includes the hand)
    upper_com_fraction, fore_com_fraction : CoM position along S->E and E->W (0.5: mid-segment,
        the geometry that reproduces the force-model note's numbers)
    grasp_distance : distance E->grasp along the forearm axis [m] (near the wrist: 0.22 of 0.25)
    lower, upper : (5,) passive range of motion [rad] (AAOS defaults)
    gravity : magnitude of g [m/s^2]
    body : the casualty body the arm belongs to (collision model, reference poses)
    """

    side: str = "right"
    shoulder_position: Tuple[float, float, float] = (0.0, -0.25, 0.095)
    upper_length: float = 0.22
    fore_length: float = 0.25
    upper_radius: float = 0.095
    fore_radius: float = 0.075
    upper_mass: float = 5.0
    fore_mass: float = 3.0
    upper_com_fraction: float = 0.5
    fore_com_fraction: float = 0.5
    grasp_distance: float = 0.22
    lower: Tuple[float, ...] = tuple(d * _DEG for d in _ROM_LOWER_DEG)
    upper: Tuple[float, ...] = tuple(d * _DEG for d in _ROM_UPPER_DEG)
    gravity: float = GRAVITY
    body: CasualtyBody = field(default_factory=CasualtyBody)

    joint_names: Tuple[str, ...] = field(default=JOINT_NAMES, init=False)

    def __post_init__(self) -> None:
        _check_side(self.side)
        pos = tuple(float(v) for v in np.asarray(self.shoulder_position, dtype=float).reshape(3))
        object.__setattr__(self, "shoulder_position", pos)
        lo = tuple(float(v) for v in np.asarray(self.lower, dtype=float).reshape(5))
        hi = tuple(float(v) for v in np.asarray(self.upper, dtype=float).reshape(5))
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        for name in ("upper_length", "fore_length", "upper_radius", "fore_radius",
                     "upper_mass", "fore_mass", "gravity"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InvalidArgumentError(f"ArmModel.{name} must be finite and > 0, got {v}")
        if not 0.0 <= self.grasp_distance <= self.fore_length:
            raise InvalidArgumentError("grasp_distance must lie on the forearm [0, fore_length]")
        if any(a > b for a, b in zip(lo, hi)):
            raise InvalidArgumentError("range of motion: lower > upper")

    # ----------------------------------------------------------------- constructors
    @classmethod
    def default(cls, side: str = "right", body: CasualtyBody | None = None, **overrides) -> "ArmModel":
        """Table I arm on the ``side`` shoulder of ``body`` (default :class:`CasualtyBody`)."""
        body = body or CasualtyBody()
        radius = overrides.get("upper_radius", cls.upper_radius)
        kw = dict(side=_check_side(side), body=body,
                  shoulder_position=tuple(body.shoulder_position(side, radius)))
        kw.update(overrides)
        return cls(**kw)

    @classmethod
    def from_anthropometry(
        cls,
        body_mass: float,
        height: float,
        sex: str = "male",
        side: str = "right",
        body: CasualtyBody | None = None,
        **overrides,
    ) -> "ArmModel":
        """Arm scaled from body mass [kg], stature [m] and sex with de Leva (1996) fractions.

        The lower segment is forearm + hand (the robot carries both): its mass is the sum and its
        CoM the combined one; its length is the forearm's (elbow to wrist). Radii scale from
        Table I by sqrt(mass / length) (same density and shape). Table I's arm (5 + 3 kg) is
        heavier than de Leva's for usual body masses (74 kg male: 2.0 + 1.7 kg), so these arms are
        lighter and thinner than the default. The shoulder stays where ``body`` puts it.
        """
        if sex not in _DE_LEVA:
            raise InvalidArgumentError(f"sex must be 'male' or 'female', got {sex!r}")
        if not (body_mass > 0 and height > 0 and math.isfinite(body_mass) and math.isfinite(height)):
            raise InvalidArgumentError("body_mass and height must be finite and > 0")
        p = _DE_LEVA[sex]
        scale = height / p["stature"]
        la = p["upper_len"] * scale
        lf = p["fore_len"] * scale
        lh = p["hand_len"] * scale
        ma = p["upper_mass"] * body_mass
        mf = p["fore_mass"] * body_mass
        mh = p["hand_mass"] * body_mass
        mb = mf + mh
        com_b = (mf * p["fore_com"] * lf + mh * (lf + p["hand_com"] * lh)) / mb
        ref = cls()
        ra = ref.upper_radius * math.sqrt((ma / ref.upper_mass) / (la / ref.upper_length))
        rb = ref.fore_radius * math.sqrt((mb / ref.fore_mass) / (lf / ref.fore_length))
        kw = dict(
            upper_length=la, fore_length=lf, upper_mass=ma, fore_mass=mb,
            upper_radius=ra, fore_radius=rb,
            upper_com_fraction=p["upper_com"], fore_com_fraction=com_b / lf,
            grasp_distance=lf * ref.grasp_distance / ref.fore_length,
        )
        kw.update(overrides)
        return cls.default(side=side, body=body, **kw)

    def mirrored(self) -> "ArmModel":
        """The same arm on the other side of the body."""
        other = "left" if self.side == "right" else "right"
        sx, sy, sz = self.shoulder_position
        return replace(self, side=other, shoulder_position=(sx, -sy, sz))

    # ----------------------------------------------------------------- derived constants
    @property
    def sign(self) -> float:
        """+1 for the right arm, -1 for the left arm (the mirror flips world y)."""
        return 1.0 if self.side == "right" else -1.0

    @property
    def total_mass(self) -> float:
        return self.upper_mass + self.fore_mass

    @property
    def lower_array(self) -> np.ndarray:
        return np.array(self.lower)

    @property
    def upper_array(self) -> np.ndarray:
        return np.array(self.upper)

    @property
    def shoulder(self) -> np.ndarray:
        return np.array(self.shoulder_position)

    def within_rom(self, theta: Sequence[float], tol: float = 1e-9) -> bool:
        """True when every joint is inside its passive range of motion (inclusive, +-tol)."""
        th = as_theta(theta)
        return bool(np.all(th >= self.lower_array - tol) and np.all(th <= self.upper_array + tol))

    def clip(self, theta: Sequence[float]) -> np.ndarray:
        """theta clipped into the range of motion."""
        return np.clip(as_theta(theta), self.lower_array, self.upper_array)


# --------------------------------------------------------------------------- input checks
def as_theta(theta: Sequence[float]) -> np.ndarray:
    """Validate one configuration: finite (5,) float array."""
    return finite_array("theta", theta, (5,), InvalidArgumentError)


def as_thetas(thetas: Sequence[Sequence[float]]) -> np.ndarray:
    """Validate a batch: finite (N, 5) float array."""
    th = np.asarray(thetas, dtype=float)
    if th.ndim != 2 or th.shape[1] != 5:
        raise InvalidArgumentError(f"thetas must have shape (N, 5), got {th.shape}")
    return finite_array("thetas", th, None, InvalidArgumentError)


# --------------------------------------------------------------------------- kinematics
def _frames_right(th: np.ndarray):
    """Right-arm-chain unit vectors for a batch (N,5): h, yU, zU, fhat, yF, zF (each (N,3)).

    Closed form of R_U = Ry(t0) Rz(t1) Rx(-t2) and R_F = R_U Ry(t3) Rx(-t4); h = -x_U,
    fhat = -x_F (see the module docstring). Pure numpy, no 3x3 products.
    """
    c = np.cos(th)
    s = np.sin(th)
    c1, c2, c3, c4, c5 = c.T
    s1, s2, s3, s4, s5 = s.T
    h = np.stack((-c1 * c2, -s2, s1 * c2), axis=-1)
    yU = np.stack((-c1 * s2 * c3 - s1 * s3, c2 * c3, s1 * s2 * c3 - c1 * s3), axis=-1)
    zU = np.stack((-c1 * s2 * s3 + s1 * c3, c2 * s3, s1 * s2 * s3 + c1 * c3), axis=-1)
    c4 = c4[:, None]
    s4 = s4[:, None]
    c5 = c5[:, None]
    s5 = s5[:, None]
    fhat = c4 * h + s4 * zU
    k = c4 * zU - s4 * h  # = Ry(t3) e_z in world = s4 x_U + c4 z_U
    yF = c5 * yU - s5 * k
    zF = s5 * yU + c5 * k
    return h, yU, zU, fhat, yF, zF


def _mirror(v: np.ndarray, sign: float) -> np.ndarray:
    """Proper vector (or point offset) of the right chain -> this side (M v for the left)."""
    if sign > 0:
        return v
    out = v.copy()
    out[..., 1] = -out[..., 1]
    return out


def _mirror_axial(v: np.ndarray, sign: float) -> np.ndarray:
    """Axial vector (joint axis) of the right chain -> this side (-M v for the left)."""
    if sign > 0:
        return v
    out = -v
    out[..., 1] = -out[..., 1]
    return out


def arm_points_batch(arm: ArmModel, thetas: Sequence[Sequence[float]]) -> Dict[str, np.ndarray]:
    """World-frame points and unit vectors of N configurations.

    Parameters
    ----------
    arm : ArmModel
    thetas : (N, 5) joint angles [rad]

    Returns
    -------
    dict of (N, 3) arrays: "shoulder", "elbow", "wrist", "grasp", "com_upper", "com_fore"
    (points), "humerus_axis" (S->E unit), "forearm_axis" (E->W unit), "flexion_axis" (elbow
    flexion axis, unit), "elbow_torque_axis" (u = flexion axis x forearm axis, unit).
    """
    th = as_thetas(thetas)
    h, yU, zU, fhat, _, _ = _frames_right(th)
    sg = arm.sign
    u = _mirror(np.cos(th[:, 3:4]) * zU - np.sin(th[:, 3:4]) * h, sg)
    h = _mirror(h, sg)
    fhat = _mirror(fhat, sg)
    flex = _mirror_axial(yU, sg)
    S = np.broadcast_to(arm.shoulder, h.shape)
    E = S + arm.upper_length * h
    return {
        "shoulder": S.copy(),
        "elbow": E,
        "wrist": E + arm.fore_length * fhat,
        "grasp": E + arm.grasp_distance * fhat,
        "com_upper": S + (arm.upper_com_fraction * arm.upper_length) * h,
        "com_fore": E + (arm.fore_com_fraction * arm.fore_length) * fhat,
        "humerus_axis": h,
        "forearm_axis": fhat,
        "flexion_axis": flex,
        "elbow_torque_axis": u,
    }


def arm_points(arm: ArmModel, theta: Sequence[float]) -> Dict[str, np.ndarray]:
    """World-frame points/vectors of one configuration (see :func:`arm_points_batch`).

    Returns a dict of (3,) arrays with keys "shoulder", "elbow", "wrist", "grasp", "com_upper",
    "com_fore", "humerus_axis", "forearm_axis", "flexion_axis", "elbow_torque_axis".
    """
    th = as_theta(theta)
    c1 = math.cos(th[0]); s1 = math.sin(th[0])
    c2 = math.cos(th[1]); s2 = math.sin(th[1])
    c3 = math.cos(th[2]); s3 = math.sin(th[2])
    c4 = math.cos(th[3]); s4 = math.sin(th[3])
    h = np.array((-c1 * c2, -s2, s1 * c2))
    yU = np.array((-c1 * s2 * c3 - s1 * s3, c2 * c3, s1 * s2 * c3 - c1 * s3))
    zU = np.array((-c1 * s2 * s3 + s1 * c3, c2 * s3, s1 * s2 * s3 + c1 * c3))
    f = c4 * h + s4 * zU
    u = c4 * zU - s4 * h
    if arm.sign < 0:
        h[1] = -h[1]; f[1] = -f[1]; u[1] = -u[1]
        yU[0] = -yU[0]; yU[2] = -yU[2]
    S = np.array(arm.shoulder_position)
    E = S + arm.upper_length * h
    return {
        "shoulder": S,
        "elbow": E,
        "wrist": E + arm.fore_length * f,
        "grasp": E + arm.grasp_distance * f,
        "com_upper": S + (arm.upper_com_fraction * arm.upper_length) * h,
        "com_fore": E + (arm.fore_com_fraction * arm.fore_length) * f,
        "humerus_axis": h,
        "forearm_axis": f,
        "flexion_axis": yU,
        "elbow_torque_axis": u,
    }


def segment_frames(arm: ArmModel, thetas: Sequence[Sequence[float]]) -> Tuple[np.ndarray, np.ndarray]:
    """World rotations of the upper-arm frame U and the (pronated) forearm frame F, (N,3,3) each."""
    th = as_thetas(thetas)
    h, yU, zU, fhat, yF, zF = _frames_right(th)
    RU = np.stack((-h, yU, zU), axis=-1)
    RF = np.stack((-fhat, yF, zF), axis=-1)
    if arm.sign < 0:
        M = np.diag([1.0, -1.0, 1.0])
        RU = M @ RU @ M
        RF = M @ RF @ M
    return RU, RF


def _fk_scalar(arm: ArmModel, th) -> tuple:
    """Scalar closed form (plain floats): grasp point g, rotation rows R, axes n_i, S, E.

    Right-chain formulas of :mod:`.model` mirrored for the left arm (points/proper vectors M v,
    axial vectors -M v, rotations M R M).
    """
    c1 = math.cos(th[0]); s1 = math.sin(th[0])
    c2 = math.cos(th[1]); s2 = math.sin(th[1])
    c3 = math.cos(th[2]); s3 = math.sin(th[2])
    c4 = math.cos(th[3]); s4 = math.sin(th[3])
    c5 = math.cos(th[4]); s5 = math.sin(th[4])
    hx, hy, hz = -c1 * c2, -s2, s1 * c2
    yx, yy, yz = -c1 * s2 * c3 - s1 * s3, c2 * c3, s1 * s2 * c3 - c1 * s3
    zx, zy, zz = -c1 * s2 * s3 + s1 * c3, c2 * s3, s1 * s2 * s3 + c1 * c3
    fx, fy, fz = c4 * hx + s4 * zx, c4 * hy + s4 * zy, c4 * hz + s4 * zz
    kx, ky, kz = c4 * zx - s4 * hx, c4 * zy - s4 * hy, c4 * zz - s4 * hz
    Yx, Yy, Yz = c5 * yx - s5 * kx, c5 * yy - s5 * ky, c5 * yz - s5 * kz      # y_F
    Zx, Zy, Zz = -(s5 * yx + c5 * kx), -(s5 * yy + c5 * ky), -(s5 * yz + c5 * kz)  # -z_F
    # rotation rows of wRg = [f, y_F, -z_F]
    R = [[fx, Yx, Zx], [fy, Yy, Zy], [fz, Yz, Zz]]
    axes = [(0.0, 1.0, 0.0), (s1, 0.0, c1), (hx, hy, hz), (yx, yy, yz), (fx, fy, fz)]
    if arm.sign < 0:
        hy = -hy; fy = -fy
        axes = [(-a, b, -c) for a, b, c in axes]
        R = [[R[0][0], -R[0][1], R[0][2]], [-R[1][0], R[1][1], -R[1][2]],
             [R[2][0], -R[2][1], R[2][2]]]
    S = arm.shoulder_position
    La, dg = arm.upper_length, arm.grasp_distance
    E = (S[0] + La * hx, S[1] + La * hy, S[2] + La * hz)
    g = (E[0] + dg * fx, E[1] + dg * fy, E[2] + dg * fz)
    return g, R, axes, S, E


def grasp_pose_batch(arm: ArmModel, thetas: Sequence[Sequence[float]]) -> np.ndarray:
    """Homogeneous grasp poses wMg, (N, 4, 4), of N configurations (see module docstring)."""
    th = as_thetas(thetas)
    h, yU, zU, fhat, yF, zF = _frames_right(th)
    n = th.shape[0]
    out = np.zeros((n, 4, 4))
    sg = arm.sign
    # wRg = wRF * Ry(pi): x_g = -x_F = fhat, y_g = y_F, z_g = -z_F; left: M R M
    out[:, :3, 0] = _mirror(fhat, sg)
    out[:, :3, 1] = _mirror_axial(yF, sg)
    out[:, :3, 2] = _mirror(-zF, sg)
    hw = _mirror(h, sg)
    fw = _mirror(fhat, sg)
    out[:, :3, 3] = arm.shoulder + arm.upper_length * hw + arm.grasp_distance * fw
    out[:, 3, 3] = 1.0
    return out


def grasp_pose(arm: ArmModel, theta: Sequence[float]) -> np.ndarray:
    """Homogeneous grasp pose wMg (4, 4) of one configuration."""
    g, R, _, _, _ = _fk_scalar(arm, as_theta(theta))
    return np.array((R[0] + [g[0]], R[1] + [g[1]], R[2] + [g[2]], (0.0, 0.0, 0.0, 1.0)))


def joint_axes_world(arm: ArmModel, theta: Sequence[float]) -> Tuple[np.ndarray, np.ndarray]:
    """World joint axes (5,3) and a point on each axis (5,3) at ``theta``.

    Axes: flexion, abduction, rotation (through S), elbow flexion, pronation (through E).
    Used for the analytic Jacobian of the grasp frame.
    """
    th = as_theta(theta)
    h, yU, zU, fhat, _, _ = _frames_right(th[None, :])
    c1, s1 = math.cos(th[0]), math.sin(th[0])
    axes_r = np.array([
        [0.0, 1.0, 0.0],
        [s1, 0.0, c1],          # Ry(t0) e_z
        h[0],                   # R_y R_z (-e_x)
        yU[0],
        fhat[0],
    ])
    axes = _mirror_axial(axes_r, arm.sign)
    S = arm.shoulder
    E = S + arm.upper_length * _mirror(h[0], arm.sign)
    origins = np.array([S, S, S, E, E])
    return axes, origins


# --------------------------------------------------------------------------- named poses
def reference_poses(side: str = "right") -> Dict[str, np.ndarray]:
    """Named reference configurations of the default arm and body (radians, joint_names order).

    All are inside the range of motion and collision-free within the resting-contact tolerance
    for :meth:`ArmModel.default` on the default :class:`CasualtyBody` (tested), and the same theta
    is valid on both sides (mirror symmetry). Names:

    - ``rest``: straight arm beside the body on the ground, along -x (the found pose);
    - ``abducted_90``: straight arm abducted 90 deg, lying on the ground along -y/+y;
    - ``raised_vertical``: straight arm flexed 90 deg, humerus pointing up;
    - ``across_chest``: humerus up, elbow 90 deg, internal rotation 70 deg: forearm held
      across above the chest;
    - ``above_head``: straight arm flexed 180 deg, lying on the ground beside and beyond the
      head along +x;
    - ``elbow_bent_90_raised``: humerus up, elbow bent 90 deg, forearm horizontal towards the
      head (over the shoulder);
    - ``elbow_bent_90_ground``: abducted 90 deg on the ground with the elbow bent 90 deg, forearm
      raised vertically (a recovery-position step).
    """
    _check_side(side)
    d = _DEG
    poses = {
        "rest": (0.0, 0.0, 0.0, 0.0, 0.0),
        "abducted_90": (0.0, 90 * d, 0.0, 0.0, 0.0),
        "raised_vertical": (90 * d, 0.0, 0.0, 0.0, 0.0),
        "across_chest": (90 * d, 0.0, 70 * d, 90 * d, 0.0),
        "above_head": (180 * d, 0.0, 0.0, 0.0, 0.0),
        "elbow_bent_90_raised": (90 * d, 0.0, 0.0, 90 * d, 0.0),
        "elbow_bent_90_ground": (0.0, 90 * d, 0.0, 90 * d, 0.0),
    }
    return {k: np.array(v) for k, v in poses.items()}
