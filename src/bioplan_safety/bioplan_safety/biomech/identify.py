"""The casualty's segment masses from the robot's measured wrench, and safety over a mass box.

Identification (ROS-free, O(1) memory)
--------------------------------------
The robot measures its wrench on the forearm at the grasp, (f, t) (world frame, torque about the
grasp point G, the convention of :func:`.forces.solve_measured`); the limb configuration theta
(from the limb IK of the measured grasp pose) gives the geometry. For a passive arm in
quasi-static equilibrium two moment balances contain neither the shoulder reaction r1 nor the
elbow reaction r2 (symbols as in :mod:`.forces`, gravity vector g = (0, 0, -9.81)):

- the whole arm about the shoulder S (r1 acts at S, r2 and t2 are internal)::

      (G - S) x f + t + m_a (C_a - S) x g + m_b (C_b - S) x g = 0                    (A, 3 rows)

- the forearm about the elbow E, projected on the plane perpendicular to the elbow torque axis
  u (P_u = I - u u^T removes the unknown reaction torque t2 u)::

      P_u [(G - E) x f + t] + m_b P_u (C_b - E) x g = 0                               (B, 3 rows)

Both are linear in the masses: X m = y with m = (m_a, m_b). Neither depends on the axial push
that the force models leave open (the null space f -= d h, t += d (G - E) x h cancels in both),
so the masses are identified whatever distribution the robot's controller produced. The
estimator accumulates the normal equations X^T X, X^T y, y^T y over the samples (least squares
over all samples so far in constant memory and O(1) per sample), the estimate is
m = (X^T X)^-1 X^T y and its covariance s^2 (X^T X)^-1 with s^2 the residual variance per row.

Observability: a mass is observable when, with the other mass free, its weight has enough
moment arm in the samples: ``lever_i = sqrt(Schur_i / n) / g`` [m] (n samples, Schur_i =
1 / (X^T X)^-1_ii, the information on m_i once the other mass is fitted too). In a sagittal lift
every moment is about the flexion axis, one useful row per balance and sample, and the two
masses are strongly correlated in A (both weights act along the nearly straight arm): B, the
forearm alone, is what separates them, which is why the elbow bend matters.
It vanishes for m_a when the humerus is vertical in every sample, for both when the forearm is
vertical too (A then only sees m_a c_a L_a + m_b L_a), and nothing is observable while the arm
rests: samples with a resting humerus (ground-support rule) give no A rows (the ground pushes on
the humerus), samples whose forearm's distal end rests give no B rows. The ground's push under the
elbow end of the forearm acts through E and does not enter B.

Model error (muscle tone, dynamics, a wrong geometry) appears as residual: ``residual_rms``
[N*m] against the torque noise level says how far the data are from the passive model, and the
standard errors grow with it, so a biased estimate is reported with a large error instead of
hidden behind a small one.

Safety over a box of casualties
-------------------------------
For fixed geometry every prediction model's reactions are linear in (m_a, m_b) (homogeneous 13th
equation, right-hand side linear in the masses), so |r1|, |r2|, |t2| over a box of masses peak
at its corners (a norm of a linear map is convex). The reactions of every model at a given theta
do not depend on the segment lengths (they depend on the humerus direction, m_a and c_a only,
:mod:`.forces`); lengths enter through the ground-support rule (heights of the segment ends)
and, outside this module, collision. :func:`evaluate_safety_box` therefore evaluates the mass
corners crossed with the length corners and reports the worst margin.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from typing import List, Optional, Tuple

import numpy as np

from .errors import InvalidArgumentError
from .force_models import DEFAULT_FORCE_MODEL
from .forces import DEFAULT_GROUND_TOLERANCE, solve_reactions, solve_reactions_batch
from .model import ArmModel, arm_points_batch, as_thetas
from .safety import SafetyLimits, evaluate_safety_batch

__all__ = [
    "IdentificationRows",
    "MassEstimate",
    "MassIdentifier",
    "identification_rows",
    "box_arms",
    "BoxSafety",
    "evaluate_safety_box",
    "first_unsafe_index",
    "BoxValues",
    "box_values",
]

#: Default minimum effective moment arm [m] for a mass to count as observable: below it the
#: weight's moment (5 mm x 30 N = 0.15 N*m for a heavy segment) is of the order of the noise of
#: a wrench recovered from joint torques. Above it the standard errors tell the rest.
DEFAULT_MIN_LEVER = 0.005


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack((a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), axis=1)


def identification_rows(arm: ArmModel, thetas, wrenches, *,
                        ground_tolerance: float = DEFAULT_GROUND_TOLERANCE) -> "IdentificationRows":
    """Regressor rows of the two moment balances (module docstring) for N samples.

    Parameters
    ----------
    arm : the assumed geometry (lengths, centres of mass, shoulder, radii); its masses are unused
    thetas : (N, 5) limb configurations [rad]
    wrenches : (N, 6) robot wrench ON the forearm: force [N], torque about the grasp [N*m], world

    Returns
    -------
    IdentificationRows: the whole-arm rows (A: 3 per valid sample, in (m_a, m_b)) and the
    forearm rows (B: 3 per valid sample, in m_b alone) [N*m/kg and N*m]. Samples where a balance
    is not valid (resting humerus for A, resting forearm end for B) give no rows of it.
    """
    th = as_thetas(thetas)
    w = np.asarray(wrenches, dtype=float)
    if w.ndim != 2 or w.shape != (th.shape[0], 6) or not np.all(np.isfinite(w)):
        raise InvalidArgumentError("wrenches must be a finite (N, 6) array matching thetas")
    p = arm_points_batch(arm, th)
    n = th.shape[0]
    gv = np.zeros((n, 3))
    gv[:, 2] = -arm.gravity
    f, t = w[:, :3], w[:, 3:]
    S, E, G = p["shoulder"], p["elbow"], p["grasp"]
    Ca, Cb, u = p["com_upper"], p["com_fore"], p["elbow_torque_axis"]
    # which balances hold (the ground-support rule's geometry)
    a_ok = ~((S[:, 2] - arm.upper_radius <= ground_tolerance)
             & (E[:, 2] - arm.upper_radius <= ground_tolerance))
    b_ok = p["wrist"][:, 2] - arm.fore_radius > ground_tolerance
    # (A) whole arm about S
    XA = np.stack((_cross(Ca - S, gv), _cross(Cb - S, gv)), axis=2)[a_ok].reshape(-1, 2)
    yA = (-(_cross(G - S, f) + t))[a_ok].reshape(-1)
    # (B) forearm about E, perpendicular to u
    mB = _cross(G - E, f) + t
    aB = _cross(Cb - E, gv)
    mB = mB - np.einsum("ij,ij->i", mB, u)[:, None] * u
    aB = aB - np.einsum("ij,ij->i", aB, u)[:, None] * u
    return IdentificationRows(XA, yA, aB[b_ok].reshape(-1), (-mB)[b_ok].reshape(-1),
                              int(np.count_nonzero(a_ok | b_ok)))


@dataclass(frozen=True)
class IdentificationRows:
    """Rows of :func:`identification_rows`: ``XA`` (M, 2), ``yA`` (M,), ``xB`` (K,), ``yB`` (K,)."""

    XA: np.ndarray
    yA: np.ndarray
    xB: np.ndarray
    yB: np.ndarray
    samples: int


@dataclass(frozen=True)
class MassEstimate:
    """The identified segment masses and how well the data determine them.

    ``upper_mass``/``fore_mass`` [kg] and their standard errors are NaN while not observable;
    ``upper_lever``/``fore_lever`` [m] are the effective moment arms (module docstring);
    ``samples`` counts the samples with at least one valid balance, ``rows`` the equations used;
    ``residual_rms`` [N*m] is the root mean square of the equation residuals of the fit.
    """

    upper_mass: float
    fore_mass: float
    upper_se: float
    fore_se: float
    upper_observable: bool
    fore_observable: bool
    upper_lever: float
    fore_lever: float
    samples: int
    rows: int
    residual_rms: float

    @property
    def observable(self) -> bool:
        """Both masses observable."""
        return self.upper_observable and self.fore_observable

    def upper_bound(self, k: float = 2.0) -> Tuple[float, float]:
        """Upper confidence bounds m + k * se of (upper, fore); NaN where not observable."""
        return self.upper_mass + k * self.upper_se, self.fore_mass + k * self.fore_se

    def explain(self) -> str:
        """One line for a status reason or a log: the estimate, or why it is not observable."""
        if self.samples == 0:
            return "no samples off the ground yet"
        parts = []
        for name, obs, m, se, lev in (("upper arm", self.upper_observable, self.upper_mass,
                                       self.upper_se, self.upper_lever),
                                      ("forearm+hand", self.fore_observable, self.fore_mass,
                                       self.fore_se, self.fore_lever)):
            if obs:
                parts.append(f"{name} {m:.2f} +- {se:.2f} kg")
            else:
                parts.append(f"{name} not observable yet (lever {100 * lev:.1f} cm: segment "
                             "vertical or resting)")
        fit = (f", residual {self.residual_rms:.3f} N*m" if math.isfinite(self.residual_rms)
               else "")
        return f"{'; '.join(parts)} from {self.samples} samples{fit}"


class MassIdentifier:
    """Running least squares of the segment masses (module docstring).

    Parameters
    ----------
    arm : the assumed geometry (its masses are not used)
    min_lever : effective moment arm [m] a mass needs to count as observable
    ground_tolerance : resting-contact tolerance of the ground-support rule [m]

    Call :meth:`add` with batches of samples as they arrive and :meth:`estimate` when a value
    is wanted; both are cheap (the state is the normal equations of the two balances: a 2x2
    matrix, a 2-vector and a few scalars).
    """

    def __init__(self, arm: ArmModel, *, min_lever: float = DEFAULT_MIN_LEVER,
                 ground_tolerance: float = DEFAULT_GROUND_TOLERANCE) -> None:
        if not (math.isfinite(min_lever) and min_lever > 0.0):
            raise InvalidArgumentError(f"min_lever must be finite and > 0, got {min_lever}")
        self.arm = arm
        self.min_lever = float(min_lever)
        self.ground_tolerance = float(ground_tolerance)
        self.reset()

    def reset(self) -> None:
        """Forget every sample (a new run, a new casualty)."""
        self._AtA = np.zeros((2, 2)); self._Aty = np.zeros(2); self._yA2 = 0.0; self._nA = 0
        self._btb = 0.0; self._bty = 0.0; self._yB2 = 0.0; self._nB = 0
        self._samples = 0

    @property
    def samples(self) -> int:
        return self._samples

    def add(self, thetas, wrenches) -> int:
        """Add N samples (thetas (N, 5), wrenches (N, 6)); returns how many had a valid balance."""
        r = identification_rows(self.arm, thetas, wrenches, ground_tolerance=self.ground_tolerance)
        self._AtA += r.XA.T @ r.XA
        self._Aty += r.XA.T @ r.yA
        self._yA2 += float(r.yA @ r.yA)
        self._nA += int(r.yA.shape[0])
        self._btb += float(r.xB @ r.xB)
        self._bty += float(r.xB @ r.yB)
        self._yB2 += float(r.yB @ r.yB)
        self._nB += int(r.yB.shape[0])
        self._samples += r.samples
        return r.samples

    def estimate(self) -> MassEstimate:
        """The least-squares masses, their standard errors and observability."""
        nan = float("nan")
        g = self.arm.gravity
        # normal equations of all rows: B rows only carry m_b
        N = self._AtA.copy()
        N[1, 1] += self._btb
        b = self._Aty + np.array((0.0, self._bty))
        yy = self._yA2 + self._yB2
        rows = self._nA + self._nB
        if rows < 3:
            return MassEstimate(nan, nan, nan, nan, False, False, 0.0, 0.0, self._samples, rows,
                                nan)
        det = N[0, 0] * N[1, 1] - N[0, 1] * N[1, 0]
        # effective moment arm per mass with the other one free (Schur complements), RMS per
        # sample
        n = max(self._samples, 1)
        lever_a = math.sqrt(max(det / N[1, 1], 0.0) / n) / g if N[1, 1] > 0 else 0.0
        lever_b = math.sqrt(max(det / N[0, 0], 0.0) / n) / g if N[0, 0] > 0 else 0.0
        if self._nA and lever_a >= self.min_lever and lever_b >= self.min_lever:
            cov_unit = np.linalg.inv(N)
            m = cov_unit @ b
            rss = max(yy - 2.0 * float(m @ b) + float(m @ N @ m), 0.0)
            s2 = rss / max(rows - 2, 1)
            se = np.sqrt(np.maximum(np.diag(cov_unit) * s2, 0.0))
            return MassEstimate(float(m[0]), float(m[1]), float(se[0]), float(se[1]), True, True,
                                lever_a, lever_b, self._samples, rows, math.sqrt(rss / rows))
        # m_a not separable (humerus vertical or resting throughout): the forearm's own balance
        # (B rows, free of m_a) may still fix m_b
        lever_fb = math.sqrt(self._btb / n) / g if self._nB else 0.0
        if lever_fb >= self.min_lever:
            mb = self._bty / self._btb
            rss = max(self._yB2 - 2.0 * mb * self._bty + mb * mb * self._btb, 0.0)
            se_b = math.sqrt(rss / max(self._nB - 1, 1) / self._btb)
            return MassEstimate(nan, mb, nan, se_b, False, True, lever_a, lever_fb,
                                self._samples, self._nB, math.sqrt(rss / self._nB))
        return MassEstimate(nan, nan, nan, nan, False, False, lever_a, max(lever_b, lever_fb),
                            self._samples, rows, nan)


# ----------------------------------------------------------------------------- mass box


def box_arms(arm: ArmModel, mass_uncertainty: float, length_uncertainty: float = 0.0
             ) -> List[ArmModel]:
    """The corner casualties of a relative uncertainty box around ``arm``.

    Masses (m_a, m_b) at (1 -+ mass_uncertainty) each, lengths (L_a, L_b) at
    (1 -+ length_uncertainty) each (grasp distance scaled with the forearm, radii kept), so 4 mass
    corners times 4 length corners (one when ``length_uncertainty`` is 0). The nominal arm is not
    included.
    """
    for name, v in (("mass_uncertainty", mass_uncertainty),
                    ("length_uncertainty", length_uncertainty)):
        if not (math.isfinite(v) and 0.0 <= v < 1.0):
            raise InvalidArgumentError(f"{name} must be in [0, 1), got {v}")
    ms = (1.0 - mass_uncertainty, 1.0 + mass_uncertainty) if mass_uncertainty > 0 else (1.0,)
    ls = (1.0 - length_uncertainty, 1.0 + length_uncertainty) if length_uncertainty > 0 else (1.0,)
    arms = []
    for ka, kb in itertools.product(ms, ms):
        for la, lb in itertools.product(ls, ls):
            arms.append(replace(arm, upper_mass=arm.upper_mass * ka, fore_mass=arm.fore_mass * kb,
                                upper_length=arm.upper_length * la,
                                fore_length=arm.fore_length * lb,
                                grasp_distance=arm.grasp_distance * lb))
    return arms


@dataclass(frozen=True)
class BoxSafety:
    """Safety of N configurations over a casualty box.

    ``safe`` (N,) is True where every corner is safe, ``margin`` (N,) the worst corner's margin,
    ``nominal_margin`` (N,) the nominal arm's, ``worst_corner`` (N,) the index into the corners
    of :func:`box_arms` that limits (-1 where the nominal arm is the worst).
    """

    safe: np.ndarray
    margin: np.ndarray
    nominal_margin: np.ndarray
    nominal_safe: np.ndarray
    worst_corner: np.ndarray


def evaluate_safety_box(arm: ArmModel, thetas, model: str = DEFAULT_FORCE_MODEL,
                        limits: Optional[SafetyLimits] = None, *, mass_uncertainty: float = 0.0,
                        length_uncertainty: float = 0.0,
                        ground_tolerance: float = DEFAULT_GROUND_TOLERANCE) -> BoxSafety:
    """Worst-case safety of thetas (N, 5) over the corners of the casualty box (module docstring)."""
    th = as_thetas(thetas)
    nominal = evaluate_safety_batch(arm, th, model, limits, ground_tolerance=ground_tolerance)
    margin = nominal.margin.copy()
    worst = np.full(th.shape[0], -1, dtype=int)
    for k, corner in enumerate(box_arms(arm, mass_uncertainty, length_uncertainty)
                               if (mass_uncertainty > 0 or length_uncertainty > 0) else []):
        b = evaluate_safety_batch(corner, th, model, limits, ground_tolerance=ground_tolerance)
        lower = b.margin < margin
        margin = np.where(lower, b.margin, margin)
        worst = np.where(lower, k, worst)
    safe = np.isfinite(margin) & (margin > 0.0)
    return BoxSafety(safe, margin, nominal.margin, nominal.safe, worst)


def first_unsafe_index(arm: ArmModel, thetas, model: str, limits: Optional[SafetyLimits] = None,
                       *, upper_mass: float, fore_mass: float,
                       ground_tolerance: float = DEFAULT_GROUND_TOLERANCE) -> int:
    """Index of the first configuration that is unsafe for a casualty of the given masses, or -1.

    The predictive check of a running plan: ``thetas`` are the remaining waypoints, the masses an
    upper confidence bound of the identified ones (:meth:`MassEstimate.upper_bound`).
    """
    if not (math.isfinite(upper_mass) and math.isfinite(fore_mass)
            and upper_mass > 0 and fore_mass > 0):
        raise InvalidArgumentError("masses must be finite and > 0")
    b = evaluate_safety_batch(replace(arm, upper_mass=upper_mass, fore_mass=fore_mass),
                              as_thetas(thetas), model, limits, ground_tolerance=ground_tolerance)
    bad = np.flatnonzero(~b.safe)
    return int(bad[0]) if bad.size else -1


@dataclass(frozen=True)
class BoxValues:
    """Force values over a casualty box (:func:`box_values`), N configurations.

    ``ratios`` (N, 3): the largest value / limit over the box's corners for |r1|, |r2|, |t2|
    (+inf where the model is ill-posed); ``margin`` (N,) the worst corner's margin
    (min over limits and corners of 1 - value/limit, -inf ill-posed); ``nominal_margin`` (N,).
    """

    ratios: np.ndarray
    margin: np.ndarray
    nominal_margin: np.ndarray


def _vectors(arm: ArmModel, th: np.ndarray, model: str, limits, ground_tolerance):
    """(r1 (N,3), r2 (N,3), t2 (N,), well_posed (N,)) of the arm; scalar solver for few rows
    (the batched one has ~150 us of fixed cost)."""
    if th.shape[0] <= 8:
        rows = [solve_reactions(arm, t, model, limits=limits, ground_tolerance=ground_tolerance)
                for t in th]
        return (np.array([r.shoulder_force for r in rows]).reshape(-1, 3),
                np.array([r.elbow_force for r in rows]).reshape(-1, 3),
                np.array([r.elbow_torque for r in rows], dtype=float),
                np.array([r.well_posed for r in rows], dtype=bool))
    rx = solve_reactions_batch(arm, th, model, limits=limits, ground_tolerance=ground_tolerance)
    return rx.shoulder_force, rx.elbow_force, np.asarray(rx.elbow_torque, float), rx.well_posed


def box_values(arm: ArmModel, thetas, model: str = DEFAULT_FORCE_MODEL,
               limits: Optional[SafetyLimits] = None, *, mass_uncertainty: float = 0.0,
               length_uncertainty: float = 0.0,
               ground_tolerance: float = DEFAULT_GROUND_TOLERANCE) -> BoxValues:
    """Worst force values of thetas (N, 5) over the casualty box, two solves per length corner.

    At fixed geometry the reactions are linear in the masses, R(k_a m_a, k_b m_b) =
    k_a R_a + k_b R_b, so one solve at the nominal masses and one with the forearm's mass
    doubled give R_b = R(m_a, 2 m_b) - R(m_a, m_b) and R_a = R(m_a, m_b) - R_b, and every mass
    corner is a linear combination (exact, not an approximation; the ground rule and
    well-posedness depend on the geometry alone). Length corners change the geometry and are
    solved each (module docstring). Same result as :func:`evaluate_safety_box`, at half the
    solves for a mass box.
    """
    th = as_thetas(thetas)
    limits = limits or SafetyLimits()
    lim = np.array([limits.shoulder_force_max, limits.elbow_force_max, limits.elbow_torque_max])
    ms = (1.0 - mass_uncertainty, 1.0 + mass_uncertainty) if mass_uncertainty > 0 else (1.0,)
    ls = (1.0 - length_uncertainty, 1.0 + length_uncertainty) if length_uncertainty > 0 else (1.0,)
    if not (math.isfinite(mass_uncertainty) and 0.0 <= mass_uncertainty < 1.0
            and math.isfinite(length_uncertainty) and 0.0 <= length_uncertainty < 1.0):
        raise InvalidArgumentError("uncertainties must be in [0, 1)")
    n = th.shape[0]
    ratios = np.zeros((n, 3))
    nominal_margin = None
    geometries = [(1.0, 1.0)] + [(la, lb) for la in ls for lb in ls if (la, lb) != (1.0, 1.0)]
    for la, lb in geometries:
        g_arm = replace(arm, upper_length=arm.upper_length * la,
                        fore_length=arm.fore_length * lb,
                        grasp_distance=arm.grasp_distance * lb)
        r1, r2, t2, ok = _vectors(g_arm, th, model, limits, ground_tolerance)
        combos = [(1.0, 1.0)] + [(ka, kb) for ka in ms for kb in ms]
        if len(ms) > 1:
            r1b, r2b, t2b, _ = _vectors(replace(g_arm, fore_mass=2.0 * arm.fore_mass), th, model,
                                        limits, ground_tolerance)
            parts = ((r1 - (r1b - r1), r1b - r1), (r2 - (r2b - r2), r2b - r2),
                     (t2 - (t2b - t2), t2b - t2))
        else:
            parts = ((r1, 0.0 * r1), (r2, 0.0 * r2), (t2, 0.0 * t2))
        for ka, kb in combos:
            c1 = ka * parts[0][0] + kb * parts[0][1]
            c2 = ka * parts[1][0] + kb * parts[1][1]
            c3 = ka * parts[2][0] + kb * parts[2][1]
            v = np.stack((np.sqrt(np.einsum("ij,ij->i", c1, c1)),
                          np.sqrt(np.einsum("ij,ij->i", c2, c2)), np.abs(c3)), axis=1) / lim
            v = np.where(ok[:, None] & np.isfinite(v), v, np.inf)
            if nominal_margin is None:
                nominal_margin = 1.0 - np.max(v, axis=1)
            ratios = np.maximum(ratios, v)
    margin = 1.0 - np.max(ratios, axis=1)
    return BoxValues(ratios, margin, nominal_margin)
