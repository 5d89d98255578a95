"""Quasi-static reaction forces of the casualty's arm held by the robot at the grasp.

Unknowns and sign conventions (world frame, SI units)
-----------------------------------------------------
- ``shoulder_force`` r1: force of the torso ON the upper arm at the shoulder centre S;
- ``elbow_force`` r2: force of the upper arm ON the forearm at the elbow centre E;
- ``elbow_torque`` t2: scalar reaction torque about the unit axis u (``elbow_torque_axis``,
  u = elbow flexion axis x forearm axis), acting ON the forearm (-t2 u on the upper arm); the
  elbow has two free axes (flexion, pronation) so it transmits this one torque component;
- ``wrench`` (f, t): the robot's wrench ON the forearm, torque taken about the grasp point.

Free bodies (m_a, m_b segment masses, C_a, C_b centres of mass, G the grasp point,
gravity vector g = (0, 0, -9.81)):

    upper arm, forces:          r1 - r2 + m_a g = 0
    upper arm, moments about S: (E - S) x (-r2) - t2 u + (C_a - S) x m_a g = 0
    forearm, forces:            r2 + f + m_b g = 0
    forearm, moments about E:   (G - E) x f + t + t2 u + (C_b - E) x m_b g = 0

12 equations, 13 unknowns. The null space is the axial push along the humerus h:
r1, r2 += d h, f -= d h, t += d (G - E) x h. With the centres of mass on the segment axes (this
model, as the paper) the upper-arm moment along h gives t2 (u . h) = 0, so t2 = 0 wherever the arm
is bent, and r2 = c_a (m_a g)_perp + d h (perpendicular part fixed by the upper arm alone).

Distribution models (the 13th equation fixes d)
-----------------------------------------------
One record per model in :mod:`.force_models` (``shoulder_relief``, ``elbow_relief`` and
``balanced`` from the paper, ``min_reaction`` beyond it): its closing equation and its closed-form
axial push d, which the scalar and the batched solver below share. The sign convention of
``balanced``, and why, is written there.

Reproducing the force-model note: r1 and r2 depend only on the humerus direction, m_a and c_a
(r2 is fixed by the upper-arm free body and the rule), not on the forearm, the grasp point or
the elbow bend. With c_a = 0.5 (Table I arm, mid-segment CoM) and the humerus elevated by e in
the sagittal plane (theta = (e, 0, 0, bend, 0)) every number of the note is reproduced
(tested): e = 10 deg shoulder relief 139.1 / 147.5 N, balanced 28.1 / 33.3 N; e = 2 deg
702 / 704 N and 116.5 / 118.1 N; e = 45 deg straight arm balanced 23.57 / 25.51 N; straight arm
at 3 deg 468 / 77 N, at 0.5 deg 2810 / 477 N; min_reaction 24.525 N at both joints.

Every paper rule reads r2z = k, so d = (k - P_z) / h_z with P = c_a (m_a g)_perp: it is singular
when the humerus is horizontal (h_z = 0; ``ForceModel.horizontal_singular``). That singularity
is DIVERGENT (the rule contradicts equilibrium, forces grow like 1/h_z): the result says
``well_posed = False`` and the safety evaluation counts it unsafe. The straight arm (u . h = 0)
adds a second null direction to the 13x13 system (rank deficiency) but it is REMOVABLE: the
system stays consistent, and the solution used (t2 = 0, d from the rule) is the continuous limit
of the bent-arm solutions -- in fact constant along the bend, because d and r2 depend on the
humerus only. It is flagged ``rank_deficient`` and stays usable. (For a straight arm in a
vertical plane through the shoulder -- the note's check -- it equals the minimum-norm
least-squares solution of the 13x13 system; out of that plane the minimum-norm solution takes a
spurious t2 != 0 and jumps away from the bent-arm limit, so it is NOT used. Both facts are
tested.)

Ground support rule
-------------------
A casualty's arm lying on the ground is carried by the ground, not by the robot. When the humerus
rests on the ground -- both its end spheres (at S and E) within ``ground_tolerance`` of the
ground plane -- the predictions are replaced by the ground-supported state: r1 = r2 = 0, t2 = 0;
if the forearm's distal sphere (at W) also rests on the ground the robot wrench is zero, otherwise
the robot carries the lifted forearm alone (f = -m_b g, t from the forearm's moments, elbow
unloaded). This is exactly the horizontal-humerus configuration in which every paper rule
diverges, so the start pose of a supine casualty is safe instead of undefined. Measured mode
cannot replace its answer by a rule (the wrench is measured); it adds the ground's forces as
unknowns instead (:mod:`.measured`).

Measured mode
-------------
With the wrench measured rather than predicted, :mod:`.measured` solves the same free bodies for
(r1, r2, t2) by least squares and reports the residual; its results are :class:`Reactions` too
(``model = "measured"``).

Admissible axial band
---------------------
Each limit |r_i + d h| <= limit_i is a quadratic in the axial push d, so the safe pushes form an
interval per joint; ``axial_band`` = (d_min, d_max) is their intersection relative to the
reported solution (d = 0 is the solution itself); d_min > d_max (+inf, -inf) means no axial push
keeps every limit (also when |t2| exceeds its limit, which d does not change).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Sequence, Tuple

import numpy as np

from .force_models import (
    DEFAULT_FORCE_MODEL,
    FORCE_MODELS,
    MEASURED,
    PAPER_MODELS,
    check_model,
    force_model,
)
from .model import ArmModel, _frames_right, as_theta, as_thetas

__all__ = [
    "FORCE_MODELS",
    "PAPER_MODELS",
    "MEASURED",
    "DEFAULT_FORCE_MODEL",
    "DEFAULT_GROUND_TOLERANCE",
    "DEFAULT_SINGULAR_TOL",
    "Reactions",
    "ReactionsBatch",
    "solve_reactions",
    "solve_reactions_batch",
    "is_ground_supported",
    "is_ground_supported_batch",
    "check_model",
]

#: Resting-contact tolerance of the ground-support rule [m]. Table I's forearm is 2 cm thinner
#: than the upper arm, so a forearm lying in line with a grounded humerus floats 2 cm above the
#: ground; 2.5 cm accepts it and a little soft-tissue compliance.
DEFAULT_GROUND_TOLERANCE = 0.025
#: |h_z| (sine of humerus elevation) and |u . h| (sine of elbow flexion) below which the square
#: system is treated as singular.
DEFAULT_SINGULAR_TOL = 1e-9

#: The paper's limits (Eq. 16): |r1| [N], |r2| [N], |t2| [N*m]; the one place they are spelled
#: (SafetyLimits' defaults are these).
DEFAULT_LIMITS = (150.0, 400.0, 10.0)


def _limits_tuple(limits) -> Tuple[float, float, float]:
    if limits is None:
        return DEFAULT_LIMITS
    return (float(limits.shoulder_force_max), float(limits.elbow_force_max),
            float(limits.elbow_torque_max))


class ForceConsts(NamedTuple):
    """Per-arm constants of the solvers (SI), cached on the frozen :class:`ArmModel`."""

    Wa: float         #: upper-arm weight m_a g [N]
    Wb: float         #: forearm weight m_b g [N]
    La: float         #: upper-arm length |E - S| [m]
    Lb: float         #: forearm length |W - E| [m]
    ca: float         #: upper-arm CoM fraction from S
    cbL: float        #: forearm CoM distance from E [m]
    dg: float         #: grasp distance from E [m]
    S: tuple          #: shoulder centre (x, y, z) [m]
    ra: float         #: upper-arm radius [m]
    rb: float         #: forearm radius [m]
    sign: float       #: +1 right arm, -1 left arm (mirror in y)


def _consts(arm: ArmModel) -> ForceConsts:
    """The :class:`ForceConsts` of ``arm``, computed once per (frozen) model instance."""
    c = arm.__dict__.get("_force_consts")
    if c is None:
        g = arm.gravity
        c = ForceConsts(
            Wa=arm.upper_mass * g, Wb=arm.fore_mass * g, La=arm.upper_length,
            Lb=arm.fore_length, ca=arm.upper_com_fraction,
            cbL=arm.fore_com_fraction * arm.fore_length, dg=arm.grasp_distance,
            S=tuple(arm.shoulder_position), ra=arm.upper_radius, rb=arm.fore_radius,
            sign=arm.sign)
        object.__setattr__(arm, "_force_consts", c)
    return c


# --------------------------------------------------------------------------- result types
def _reduced_matrix(model: str, h: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Dimensionless reduced system(s) whose condition number is reported, (..., m, 4).

    Unknowns (r2, t2 / upper_length); rows: upper-arm moments / upper_length (3) and the model's
    13th equation (its ``closing_row``: e_z for the paper rules, h for min_reaction's optimality
    condition). For measured mode the 9 x 4 least-squares matrix.
    """
    h = np.asarray(h, dtype=float)
    u = np.asarray(u, dtype=float)
    shape = h.shape[:-1]
    hx = np.zeros(shape + (3, 3))
    hx[..., 0, 1] = -h[..., 2]
    hx[..., 0, 2] = h[..., 1]
    hx[..., 1, 0] = h[..., 2]
    hx[..., 1, 2] = -h[..., 0]
    hx[..., 2, 0] = -h[..., 1]
    hx[..., 2, 1] = h[..., 0]
    if model == MEASURED:
        A = np.zeros(shape + (9, 4))
        A[..., 0:3, 0:3] = np.eye(3)
        A[..., 3:6, 0:3] = -hx
        A[..., 3:6, 3] = -u
        A[..., 6:9, 3] = u
        return A
    A = np.zeros(shape + (4, 4))
    A[..., 0:3, 0:3] = hx
    A[..., 0:3, 3] = u
    A[..., 3, 0:3] = force_model(model).closing_row(h)
    return A


def _condition(model: str, h, u) -> np.ndarray:
    A = _reduced_matrix(model, h, u)
    sv = np.linalg.svd(A, compute_uv=False)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = sv[..., 0] / sv[..., -1]
    return np.where(sv[..., -1] <= 1e-15 * sv[..., 0], np.inf, cond)


class Reactions:
    """Reaction forces of one configuration (see the module docstring for signs).

    Attributes
    ----------
    model : str
        a name of :data:`FORCE_MODELS`, or ``measured``
    shoulder_force : (3,) r1, torso on upper arm [N]
    elbow_force : (3,) r2, upper arm on forearm [N]
    elbow_torque : float, t2 about ``elbow_torque_axis``, on the forearm [N*m]
    elbow_torque_axis : (3,) unit u
    wrench : (6,) robot on forearm: force [N] then torque about the grasp point [N*m]
    well_posed : bool, False where the model's prediction is undefined (divergent, humerus
        horizontal); a removable straight-arm rank deficiency keeps it True
    rank_deficient : bool, the square system lost rank (divergent or removable)
    rank : int, rank of the 13 x 13 system (13 regular; 12 or 11 singular)
    condition : float, 2-norm condition number of the dimensionless reduced system of the
        model (computed on first access; also reported where the ground rule replaced the
        prediction, so it can be inf with ``well_posed`` True)
    ground_supported : bool, the ground-support rule applied (predictions) / holds (measured)
    axial_band : (d_min, d_max) admissible axial push along the humerus [N]
    residual : float, measured mode: norm of the equilibrium residual [N, N*m]; 0 otherwise
    ground_force : (3,) total force of the ground on the arm [N], measured mode on a resting
        humerus (module docstring, "Measured mode"); zero otherwise (the predictions' ground rule
        carries the resting segments without naming the force)
    """

    __slots__ = ("model", "shoulder_force", "elbow_force", "elbow_torque", "elbow_torque_axis",
                 "wrench", "well_posed", "rank_deficient", "rank", "ground_supported",
                 "axial_band", "residual", "humerus_axis", "ground_force", "_condition")

    def __init__(self, model, shoulder_force, elbow_force, elbow_torque, elbow_torque_axis,
                 wrench, well_posed, rank_deficient, rank, ground_supported, axial_band,
                 residual, humerus_axis, condition=None, ground_force=None):
        self.model = model
        self.shoulder_force = shoulder_force
        self.elbow_force = elbow_force
        self.elbow_torque = elbow_torque
        self.elbow_torque_axis = elbow_torque_axis
        self.wrench = wrench
        self.well_posed = well_posed
        self.rank_deficient = rank_deficient
        self.rank = rank
        self.ground_supported = ground_supported
        self.axial_band = axial_band
        self.residual = residual
        self.humerus_axis = humerus_axis
        self.ground_force = np.zeros_like(shoulder_force) if ground_force is None else ground_force
        self._condition = condition

    @property
    def condition(self) -> float:
        if self._condition is None:
            self._condition = float(_condition(self.model, self.humerus_axis,
                                               self.elbow_torque_axis))
        return self._condition

    @property
    def shoulder_force_norm(self) -> float:
        return float(math.sqrt(float(self.shoulder_force @ self.shoulder_force)))

    @property
    def elbow_force_norm(self) -> float:
        return float(math.sqrt(float(self.elbow_force @ self.elbow_force)))

    def __repr__(self) -> str:
        return (f"Reactions(model={self.model!r}, |r1|={self.shoulder_force_norm:.3f} N, "
                f"|r2|={self.elbow_force_norm:.3f} N, t2={self.elbow_torque:.4f} N*m, "
                f"well_posed={self.well_posed}, rank={self.rank}, "
                f"ground_supported={self.ground_supported})")


class ReactionsBatch:
    """Reaction forces of N configurations: the fields of :class:`Reactions` as arrays.

    shoulder_force, elbow_force, elbow_torque_axis, humerus_axis (N,3); elbow_torque,
    residual, condition (N,); wrench (N,6); well_posed, rank_deficient, ground_supported (N,)
    bool; rank (N,) int; axial_band (N,2); ground_force (N,3). ``batch[i]`` gives the
    :class:`Reactions` of row i.
    """

    __slots__ = Reactions.__slots__

    def __init__(self, model, shoulder_force, elbow_force, elbow_torque, elbow_torque_axis,
                 wrench, well_posed, rank_deficient, rank, ground_supported, axial_band,
                 residual, humerus_axis, condition=None, ground_force=None):
        Reactions.__init__(self, model, shoulder_force, elbow_force, elbow_torque,
                           elbow_torque_axis, wrench, well_posed, rank_deficient, rank,
                           ground_supported, axial_band, residual, humerus_axis, condition,
                           ground_force)

    @property
    def condition(self) -> np.ndarray:
        if self._condition is None:
            self._condition = _condition(self.model, self.humerus_axis, self.elbow_torque_axis)
        return self._condition

    @property
    def shoulder_force_norm(self) -> np.ndarray:
        return np.linalg.norm(self.shoulder_force, axis=-1)

    @property
    def elbow_force_norm(self) -> np.ndarray:
        return np.linalg.norm(self.elbow_force, axis=-1)

    def __len__(self) -> int:
        return int(self.elbow_torque.shape[0])

    def __getitem__(self, i: int) -> Reactions:
        cond = None if self._condition is None else float(self._condition[i])
        return Reactions(
            self.model, self.shoulder_force[i].copy(), self.elbow_force[i].copy(),
            float(self.elbow_torque[i]), self.elbow_torque_axis[i].copy(), self.wrench[i].copy(),
            bool(self.well_posed[i]), bool(self.rank_deficient[i]), int(self.rank[i]),
            bool(self.ground_supported[i]), (float(self.axial_band[i, 0]),
                                             float(self.axial_band[i, 1])),
            float(self.residual[i]), self.humerus_axis[i].copy(), cond,
            self.ground_force[i].copy())


# --------------------------------------------------------------------------- scalar core
def _kin(c, th):
    """Scalar closed-form kinematics: (h, fhat, u) unit tuples and heights Ez, Wz."""
    c1 = math.cos(th[0]); s1 = math.sin(th[0])
    c2 = math.cos(th[1]); s2 = math.sin(th[1])
    c3 = math.cos(th[2]); s3 = math.sin(th[2])
    c4 = math.cos(th[3]); s4 = math.sin(th[3])
    hx = -c1 * c2; hy = -s2; hz = s1 * c2
    zx = -c1 * s2 * s3 + s1 * c3; zy = c2 * s3; zz = s1 * s2 * s3 + c1 * c3
    fx = c4 * hx + s4 * zx; fy = c4 * hy + s4 * zy; fz = c4 * hz + s4 * zz
    ux = c4 * zx - s4 * hx; uy = c4 * zy - s4 * hy; uz = c4 * zz - s4 * hz
    if c.sign < 0:  # left arm: mirror y of proper vectors
        hy = -hy; fy = -fy; uy = -uy
    return hx, hy, hz, fx, fy, fz, ux, uy, uz, s4


def _band(r, h, lim):
    """Interval of d with |r + d h| <= lim (None if empty)."""
    p = r[0] * h[0] + r[1] * h[1] + r[2] * h[2]
    disc = p * p - (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) + lim * lim
    if disc < 0.0:
        return None
    q = math.sqrt(disc)
    return -p - q, -p + q


def _axial_band(r1, r2, t2, h, lims):
    b1 = _band(r1, h, lims[0])
    b2 = _band(r2, h, lims[1])
    if b1 is None or b2 is None or abs(t2) > lims[2]:
        return (math.inf, -math.inf)
    lo = max(b1[0], b2[0])
    hi = min(b1[1], b2[1])
    if lo > hi:
        return (math.inf, -math.inf)
    return (lo, hi)


def is_ground_supported(arm: ArmModel, theta: Sequence[float],
                        tolerance: float = DEFAULT_GROUND_TOLERANCE) -> bool:
    """True when the humerus rests on the ground (module docstring, "Ground support rule").

    Both end spheres of the upper arm (centres S and E, radius upper_radius) are within
    ``tolerance`` of the ground plane z = 0.
    """
    th = as_theta(theta)
    c = _consts(arm)
    hz = _kin(c, th)[2]
    Sz = c.S[2]
    Ez = Sz + c.La * hz
    return bool(Sz - c.ra <= tolerance and Ez - c.ra <= tolerance)


def _finish_wrench(c, r2, fhat, supported, fore_rests):
    """Robot wrench (f, t about G) from the forearm free body with t2 = 0."""
    Wb, cbL, dg = c.Wb, c.cbL, c.dg
    if supported:
        if fore_rests:
            return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        f = (0.0, 0.0, Wb)
    else:
        f = (-r2[0], -r2[1], -r2[2] + Wb)
    # t = -(G-E) x f - (C_b-E) x m_b g = q x fhat with q = dg f + cbL m_b g
    qx = dg * f[0]; qy = dg * f[1]; qz = dg * f[2] - cbL * Wb
    t = (qy * fhat[2] - qz * fhat[1], qz * fhat[0] - qx * fhat[2], qx * fhat[1] - qy * fhat[0])
    return f, t


def solve_reactions(arm: ArmModel, theta: Sequence[float], model: str = DEFAULT_FORCE_MODEL, *,
                    limits=None, ground_support: bool = True,
                    ground_tolerance: float = DEFAULT_GROUND_TOLERANCE,
                    singular_tol: float = DEFAULT_SINGULAR_TOL) -> Reactions:
    """Predicted reaction forces of one configuration under a distribution model.

    Parameters
    ----------
    arm : ArmModel
    theta : (5,) joint angles [rad], order ``arm.joint_names``
    model : one of :data:`FORCE_MODELS`
    limits : SafetyLimits, optional; only used for ``axial_band`` (paper defaults)
    ground_support : apply the ground-support rule (module docstring)
    ground_tolerance : resting-contact tolerance of that rule [m]
    singular_tol : sine threshold of the singular configurations

    Returns
    -------
    Reactions

    Raises
    ------
    UnknownModelError
        ``model`` is not in :data:`FORCE_MODELS`.
    InvalidArgumentError
        theta has the wrong shape or is not finite.
    """
    fm = force_model(model)
    th = as_theta(theta)
    c = _consts(arm)
    Wa, Wb, La, Lb, ca, cbL, dg, S, ra, rb, sg = c
    hx, hy, hz, fx, fy, fz, ux, uy, uz, s4 = _kin(c, th)
    Ez = S[2] + La * hz
    supported = ground_support and (S[2] - ra <= ground_tolerance) and (Ez - ra <= ground_tolerance)
    straight = abs(s4) < singular_tol
    divergent = fm.horizontal_singular and abs(hz) < singular_tol
    # divergent: d = 0, the least-squares / minimum-norm value of an inconsistent rule
    d = 0.0 if divergent else fm.axial(hz, Wa, ca)
    rank = 13 - int(divergent) - int(straight)
    if supported:
        r1 = r2 = (0.0, 0.0, 0.0)
        fore_rests = (Ez + Lb * fz) - rb <= ground_tolerance
    else:
        # r2 = c_a (m_a g)_perp + d h ; (m_a g)_perp = Wa * (hz h - e_z)
        a = ca * Wa * hz + d
        r2 = (a * hx, a * hy, a * hz - ca * Wa)
        r1 = (r2[0], r2[1], r2[2] + Wa)
        fore_rests = False
    h = (hx, hy, hz)
    fhat = (fx, fy, fz)
    f, t = _finish_wrench(c, r2, fhat, supported, fore_rests)
    band = _axial_band(r1, r2, 0.0, h, _limits_tuple(limits))
    return Reactions(
        model, np.array(r1), np.array(r2), 0.0, np.array((ux, uy, uz)),
        np.array(f + t), supported or not divergent, rank < 13, rank, bool(supported), band,
        0.0, np.array(h),
    )


# --------------------------------------------------------------------------- batched core
def _kin_batch(arm: ArmModel, th: np.ndarray):
    h, yU, zU, fhat, _, _ = _frames_right(th)
    c4 = np.cos(th[:, 3:4])
    s4 = np.sin(th[:, 3])
    u = c4 * zU - s4[:, None] * h
    if arm.sign < 0:
        h[:, 1] *= -1.0
        fhat[:, 1] *= -1.0
        u[:, 1] *= -1.0
    return h, fhat, u, s4


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _axial_band_batch(r1, r2, t2, h, lims):
    lo = np.full(h.shape[0], -np.inf)
    hi = np.full(h.shape[0], np.inf)
    ok = np.abs(t2) <= lims[2]
    for r, lim in ((r1, lims[0]), (r2, lims[1])):
        p = np.einsum("ij,ij->i", r, h)
        disc = p * p - np.einsum("ij,ij->i", r, r) + lim * lim
        ok &= disc >= 0.0
        q = np.sqrt(np.maximum(disc, 0.0))
        lo = np.maximum(lo, -p - q)
        hi = np.minimum(hi, -p + q)
    ok &= lo <= hi
    band = np.empty((h.shape[0], 2))
    band[:, 0] = np.where(ok, lo, np.inf)
    band[:, 1] = np.where(ok, hi, -np.inf)
    return band


def is_ground_supported_batch(arm: ArmModel, thetas, tolerance: float = DEFAULT_GROUND_TOLERANCE):
    """Vectorised :func:`is_ground_supported`, (N,) bool."""
    th = as_thetas(thetas)
    h, _, _, _ = _kin_batch(arm, th)
    Sz = arm.shoulder_position[2]
    Ez = Sz + arm.upper_length * h[:, 2]
    return (Sz - arm.upper_radius <= tolerance) & (Ez - arm.upper_radius <= tolerance)


def _wrench_batch(arm, r2, fhat, supported, fore_rests):
    Wb = arm.fore_mass * arm.gravity
    cbL = arm.fore_com_fraction * arm.fore_length
    f = -r2
    f[:, 2] += Wb
    if np.any(supported):
        f[supported] = (0.0, 0.0, Wb)
        f[supported & fore_rests] = 0.0
    q = arm.grasp_distance * f
    q[:, 2] -= np.where(supported & fore_rests, 0.0, cbL * Wb)
    t = _cross(q, fhat)
    return np.concatenate((f, t), axis=1)


def solve_reactions_batch(arm: ArmModel, thetas, model: str = DEFAULT_FORCE_MODEL, *, limits=None,
                          ground_support: bool = True,
                          ground_tolerance: float = DEFAULT_GROUND_TOLERANCE,
                          singular_tol: float = DEFAULT_SINGULAR_TOL) -> ReactionsBatch:
    """Vectorised :func:`solve_reactions` for thetas (N, 5); equal to the scalar path (tested)."""
    fm = force_model(model)
    th = as_thetas(thetas)
    n = th.shape[0]
    g = arm.gravity
    Wa = arm.upper_mass * g
    ca = arm.upper_com_fraction
    Sz = arm.shoulder_position[2]
    h, fhat, u, s4 = _kin_batch(arm, th)
    hz = h[:, 2]
    Ez = Sz + arm.upper_length * hz
    if ground_support:
        supported = (Sz - arm.upper_radius <= ground_tolerance) & (Ez - arm.upper_radius <= ground_tolerance)
    else:
        supported = np.zeros(n, dtype=bool)
    straight = np.abs(s4) < singular_tol
    if fm.horizontal_singular:
        divergent = np.abs(hz) < singular_tol
    else:
        divergent = np.zeros(n, dtype=bool)
    if divergent.any():  # as the scalar path: d = 0 there
        d = np.where(divergent, 0.0, fm.axial(np.where(divergent, 1.0, hz), Wa, ca))
    else:
        d = fm.axial(hz, Wa, ca)
    a = ca * Wa * hz + d
    r2 = a[:, None] * h
    r2[:, 2] -= ca * Wa
    r2[supported] = 0.0
    r1 = r2.copy()
    r1[:, 2] += Wa
    r1[supported] = 0.0
    fore_rests = supported & ((Ez + arm.fore_length * fhat[:, 2]) - arm.fore_radius <= ground_tolerance)
    wrench = _wrench_batch(arm, r2, fhat, supported, fore_rests)
    t2 = np.zeros(n)
    band = _axial_band_batch(r1, r2, t2, h, _limits_tuple(limits))
    rank = 13 - divergent.astype(int) - straight.astype(int)
    return ReactionsBatch(model, r1, r2, t2, u, wrench, supported | ~divergent, rank < 13, rank,
                          supported, band, np.zeros(n), h)


