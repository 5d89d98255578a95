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
- ``shoulder_relief`` (paper): r1z = 0.
- ``elbow_relief`` (paper): r2z = 0.
- ``balanced`` (paper, Eq. 7): the shoulder carries sin(theta/2) of what the elbow carries,
  both taken as vertical forces ON THE UPPER ARM: r1z = sin(theta/2) * (-r2z), theta = angle
  between the gravity direction (0, 0, -1) and the humerus S->E, so sin(theta/2) =
  sqrt((1 + h_z)/2). Why this reading: with r2 taken on the forearm instead
  (r1z = +sin(theta/2) r2z) the rule gives r2z = -m_a g / (1 - sin(theta/2)), which diverges as
  the humerus points up (|r| > 800 N at 45 deg elevation) and contradicts the paper's Fig. 4;
  with the reading above r2z = -m_a g / (1 + sin(theta/2)) lies between the two relief models
  (tested) and reproduces the force-model note (elevation 10 deg, elbow 10 deg: 28.1 / 33.3 N).
- ``min_reaction`` (beyond the paper): d minimises |r1|^2 + |r2|^2 (t2 is already fixed
  by equilibrium, so its weight does not matter): h . (r1 + r2) = 0, d = h . (m_a g) / 2.
  Well-posed everywhere; r2 = c_a (m_a g)_perp + (m_a g)_par / 2, so |r1| = |r2| = m_a g / 2
  everywhere for the mid-segment CoM (the note's 24.5 N).

Reproducing the force-model note: r1 and r2 depend only on the humerus direction, m_a and c_a
(r2 is fixed by the upper-arm free body and the rule), not on the forearm, the grasp point or
the elbow bend. With c_a = 0.5 (Table I arm, mid-segment CoM) and the humerus elevated by e in
the sagittal plane (theta = (e, 0, 0, bend, 0)) every number of the note is reproduced
(tested): e = 10 deg shoulder relief 139.1 / 147.5 N, balanced 28.1 / 33.3 N; e = 2 deg
702 / 704 N and 116.5 / 118.1 N; e = 45 deg straight arm balanced 23.57 / 25.51 N; straight arm
at 3 deg 468 / 77 N, at 0.5 deg 2810 / 477 N; min_reaction 24.525 N at both joints.

Every paper rule reads r2z = k, so d = (k - P_z) / h_z with P = c_a (m_a g)_perp: it is singular
when the humerus is horizontal (h_z = 0). That singularity is DIVERGENT (the rule contradicts
equilibrium, forces grow like 1/h_z): the result says ``well_posed = False`` and the safety
evaluation counts it unsafe. The straight arm (u . h = 0) adds a second null direction to the
13x13 system (rank deficiency) but it is REMOVABLE: the system stays consistent, and the
solution used (t2 = 0, d from the rule) is the continuous limit of the bent-arm solutions -- in
fact constant along the bend, because d and r2 depend on the humerus only. It is flagged
``rank_deficient`` and stays usable. (For a straight arm in a vertical plane through the
shoulder -- the note's check -- it equals the minimum-norm least-squares solution of the 13x13
system; out of that plane the minimum-norm solution takes a spurious t2 != 0 and jumps away from
the bent-arm limit, so it is NOT used. Both facts are tested.)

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
unknowns instead (below).

Measured mode
-------------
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
contacts with the least residual), and N_S under the shoulder end, which only enters the upper-arm forces with r1: it
takes what it can, N_S = max(0, r2_z + m_a g - N_E), the least shoulder reaction. Against the
predictions' ground rule this recovers r1 = r2 = 0 exactly and ``ground_force`` = the weight the
robot does not carry (tested). What no wrench can observe: N_S enters only with r1, so if the
humerus in fact hovers within the tolerance (lifted by the robot, not touching), the vertical
part of r1 is reported low by at most the upper arm's weight (m_a g, 49 N for Table I) -- the same
blind spot as the predictions' ground rule there; horizontal parts (an axial push along a lying
humerus) are not affected. The elbow-end contact is put on the humerus; on the forearm it
would shift r2 by N_E, an ambiguity no wrench measurement can resolve.

Admissible axial band
---------------------
Each limit |r_i + d h| <= limit_i is a quadratic in the axial push d, so the safe pushes form an
interval per joint; ``axial_band`` = (d_min, d_max) is their intersection relative to the
reported solution (d = 0 is the solution itself); d_min > d_max (+inf, -inf) means no axial push
keeps every limit (also when |t2| exceeds its limit, which d does not change).
"""

from __future__ import annotations

import math
from typing import Sequence, Tuple

import numpy as np

from .errors import InvalidArgumentError, UnknownModelError
from .model import ArmModel, _frames_right, as_theta, as_thetas

__all__ = [
    "FORCE_MODELS",
    "PAPER_MODELS",
    "MEASURED",
    "DEFAULT_GROUND_TOLERANCE",
    "DEFAULT_SINGULAR_TOL",
    "Reactions",
    "ReactionsBatch",
    "solve_reactions",
    "solve_reactions_batch",
    "solve_measured",
    "solve_measured_batch",
    "is_ground_supported",
    "is_ground_supported_batch",
    "check_model",
]

FORCE_MODELS: Tuple[str, ...] = ("shoulder_relief", "elbow_relief", "balanced", "min_reaction")
PAPER_MODELS: Tuple[str, ...] = ("shoulder_relief", "elbow_relief", "balanced")
MEASURED = "measured"

#: Resting-contact tolerance of the ground-support rule [m]. Table I's forearm is 2 cm thinner
#: than the upper arm, so a forearm lying in line with a grounded humerus floats 2 cm above the
#: ground; 2.5 cm accepts it and a little soft-tissue compliance.
DEFAULT_GROUND_TOLERANCE = 0.025
#: |h_z| (sine of humerus elevation) and |u . h| (sine of elbow flexion) below which the square
#: system is treated as singular.
DEFAULT_SINGULAR_TOL = 1e-9

_MODEL_INDEX = {m: i for i, m in enumerate(FORCE_MODELS)}
_DEFAULT_LIMITS = (150.0, 400.0, 10.0)


def check_model(model: str) -> str:
    """Return ``model`` if it is a known prediction model, else raise UnknownModelError."""
    if model not in _MODEL_INDEX:
        raise UnknownModelError(
            f"unknown force model {model!r}; expected one of {', '.join(FORCE_MODELS)}"
        )
    return model


def _limits_tuple(limits) -> Tuple[float, float, float]:
    if limits is None:
        return _DEFAULT_LIMITS
    return (float(limits.shoulder_force_max), float(limits.elbow_force_max),
            float(limits.elbow_torque_max))


def _consts(arm: ArmModel) -> tuple:
    """Per-arm constants of the scalar path, cached on the (frozen) model instance."""
    c = arm.__dict__.get("_force_consts")
    if c is None:
        g = arm.gravity
        c = (
            arm.upper_mass * g,                         # Wa
            arm.fore_mass * g,                          # Wb
            arm.upper_length,                           # La
            arm.fore_length,                            # Lb
            arm.upper_com_fraction,                     # ca (fraction)
            arm.fore_com_fraction * arm.fore_length,    # cbL [m]
            arm.grasp_distance,                         # dg [m]
            tuple(arm.shoulder_position),               # S
            arm.upper_radius,
            arm.fore_radius,
            arm.sign,
        )
        object.__setattr__(arm, "_force_consts", c)
    return c


# --------------------------------------------------------------------------- result types
def _reduced_matrix(model: str, h: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Dimensionless reduced system(s) whose condition number is reported, (..., m, 4).

    Unknowns (r2, t2 / upper_length); rows: upper-arm moments / upper_length (3) and the model's
    13th equation (e_z for the paper rules, h for min_reaction's optimality condition). For
    measured mode the 9 x 4 least-squares matrix.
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
    if model == "min_reaction":
        A[..., 3, 0:3] = h
    else:
        A[..., 3, 2] = 1.0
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
        ``shoulder_relief`` | ``elbow_relief`` | ``balanced`` | ``min_reaction`` | ``measured``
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
    if c[10] < 0:  # left arm: mirror y of proper vectors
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


def _axial_d(mi: int, Wa: float, ca: float, hz: float, tol: float):
    """Axial push d of model index mi, and whether the model is divergent here."""
    if mi == 3:  # min_reaction: h . (r1 + r2) = 0
        return -0.5 * Wa * hz, False
    if abs(hz) < tol:
        return 0.0, True  # least-squares / minimum-norm value of an inconsistent rule
    pz = -ca * Wa * (1.0 - hz * hz)
    if mi == 0:
        k = -Wa
    elif mi == 1:
        k = 0.0
    else:
        k = -Wa / (1.0 + math.sqrt(0.5 * (1.0 + hz)))
    return (k - pz) / hz, False


def is_ground_supported(arm: ArmModel, theta: Sequence[float],
                        tolerance: float = DEFAULT_GROUND_TOLERANCE) -> bool:
    """True when the humerus rests on the ground (module docstring, "Ground support rule").

    Both end spheres of the upper arm (centres S and E, radius upper_radius) are within
    ``tolerance`` of the ground plane z = 0.
    """
    th = as_theta(theta)
    c = _consts(arm)
    k = _kin(c, th)
    Sz = c[7][2]
    Ez = Sz + c[2] * k[2]
    return bool(Sz - c[8] <= tolerance and Ez - c[8] <= tolerance)


def _finish_wrench(c, r2, fhat, supported, fore_rests):
    """Robot wrench (f, t about G) from the forearm free body with t2 = 0."""
    Wb, cbL, dg = c[1], c[5], c[6]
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


def solve_reactions(arm: ArmModel, theta: Sequence[float], model: str = "balanced", *,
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
    mi = _MODEL_INDEX.get(model)
    if mi is None:
        check_model(model)
    th = as_theta(theta)
    c = _consts(arm)
    Wa, Wb, La, Lb, ca, cbL, dg, S, ra, rb, sg = c
    hx, hy, hz, fx, fy, fz, ux, uy, uz, s4 = _kin(c, th)
    Ez = S[2] + La * hz
    supported = ground_support and (S[2] - ra <= ground_tolerance) and (Ez - ra <= ground_tolerance)
    straight = abs(s4) < singular_tol
    d, divergent = _axial_d(mi, Wa, ca, hz, singular_tol)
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
    Wa, Wb, La, Lb, ca, cbL, dg = c[:7]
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
    Wa, Wb, La, Lb, ca, cbL, dg = c[:7]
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
    Wa, La = c[0], c[2]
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


def solve_reactions_batch(arm: ArmModel, thetas, model: str = "balanced", *, limits=None,
                          ground_support: bool = True,
                          ground_tolerance: float = DEFAULT_GROUND_TOLERANCE,
                          singular_tol: float = DEFAULT_SINGULAR_TOL) -> ReactionsBatch:
    """Vectorised :func:`solve_reactions` for thetas (N, 5); equal to the scalar path (tested)."""
    mi = _MODEL_INDEX.get(model)
    if mi is None:
        check_model(model)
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
    if mi == 3:
        d = -0.5 * Wa * hz
        divergent = np.zeros(n, dtype=bool)
    else:
        divergent = np.abs(hz) < singular_tol
        pz = -ca * Wa * (1.0 - hz * hz)
        if mi == 0:
            k = -Wa
        elif mi == 1:
            k = 0.0
        else:
            k = -Wa / (1.0 + np.sqrt(0.5 * (1.0 + hz)))
        with np.errstate(divide="ignore", invalid="ignore"):
            d = np.where(divergent, 0.0, (k - pz) / np.where(divergent, 1.0, hz))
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
