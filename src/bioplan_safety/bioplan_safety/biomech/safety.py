"""Biomechanical safety evaluation: limits (paper Eq. 16), margin, safe/unsafe with a reason.

margin = min over the limits of (1 - value / limit) with the values |r1|, |r2| and |t2|; a state
is safe when margin > 0 (the limits are strict) and its prediction is defined. A divergent
prediction (paper model, humerus horizontal, not resting on the ground) is unsafe with margin
-inf (the limit of the forces as the singularity is approached; clip it if an optimiser needs a
finite value). A removable straight-arm rank deficiency is usable and judged by its values. The
ground-support rule of :mod:`.forces` makes a limb lying on the ground safe.

For optimisers: the margin is continuous in theta wherever the prediction is defined, except at
the boundary of the ground-support rule (the humerus leaving the ground), where it jumps from the
ground-supported value to the model's value, and it tends to -inf at a divergent state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from bioplan_safety.params import param

from .errors import InvalidArgumentError
from .force_models import DEFAULT_FORCE_MODEL, MEASURED
from .forces import (
    DEFAULT_GROUND_TOLERANCE,
    DEFAULT_LIMITS,
    Reactions,
    ReactionsBatch,
    solve_reactions,
    solve_reactions_batch,
)
from .measured import solve_measured, solve_measured_batch
from .model import ArmModel

__all__ = [
    "SafetyLimits",
    "SafetyResult",
    "SafetyBatch",
    "LIMIT_NAMES",
    "evaluate_safety",
    "evaluate_safety_batch",
    "evaluate_reactions",
]

#: index of ``SafetyResult.limiting`` / ``SafetyBatch.limiting`` -> name
LIMIT_NAMES = ("shoulder_force", "elbow_force", "elbow_torque", "ill_posed")


@dataclass(frozen=True)
class SafetyLimits:
    """Biomechanical limits (paper Eq. 16; the paper's "N/m" for the torque is a typo)."""

    shoulder_force_max: float = param(DEFAULT_LIMITS[0], 'limit on |r1| [N] (paper Eq. 16)',
                                      range=(1.0, 5000.0))
    elbow_force_max: float = param(DEFAULT_LIMITS[1], 'limit on |r2| [N] (paper Eq. 16)',
                                   range=(1.0, 5000.0))
    elbow_torque_max: float = param(DEFAULT_LIMITS[2], 'limit on |t2| [N*m] (paper Eq. 16)',
                                    range=(0.1, 500.0))
    warn_fraction: float = param(0.8, 'WARN above this fraction of any limit', range=(0.01, 1.0))

    def __post_init__(self) -> None:
        for name in ("shoulder_force_max", "elbow_force_max", "elbow_torque_max"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InvalidArgumentError(f"SafetyLimits.{name} must be finite and > 0")
        if not 0.0 < self.warn_fraction <= 1.0:
            raise InvalidArgumentError("SafetyLimits.warn_fraction must be in (0, 1]")

    @property
    def warn_margin(self) -> float:
        """Margin below which a state is WARN: 1 - warn_fraction."""
        return 1.0 - self.warn_fraction


_DEFAULT = SafetyLimits()
_UNITS = ("N", "N", "N*m")
_LABELS = ("shoulder force", "elbow force", "elbow torque")


@dataclass
class SafetyResult:
    """Safety of one configuration.

    Attributes
    ----------
    safe : bool, every value strictly below its limit and the prediction defined
    warn : bool, some value above warn_fraction of its limit (or unsafe)
    margin : float, min over limits of (1 - value/limit); -inf when ill-posed
    limiting : str, the limit that sets the margin (one of :data:`LIMIT_NAMES`)
    reason : str, human readable; "" when safe and not warn
    reactions : Reactions
    """

    safe: bool
    warn: bool
    margin: float
    limiting: str
    reason: str
    reactions: Reactions


def evaluate_reactions(rx: Reactions, limits: SafetyLimits = _DEFAULT) -> SafetyResult:
    """Judge already solved reactions against ``limits``."""
    r1 = rx.shoulder_force
    r2 = rx.elbow_force
    v = (math.sqrt(r1[0] * r1[0] + r1[1] * r1[1] + r1[2] * r1[2]),
         math.sqrt(r2[0] * r2[0] + r2[1] * r2[1] + r2[2] * r2[2]),
         abs(rx.elbow_torque))
    lim = (limits.shoulder_force_max, limits.elbow_force_max, limits.elbow_torque_max)
    m = (1.0 - v[0] / lim[0], 1.0 - v[1] / lim[1], 1.0 - v[2] / lim[2])
    i = 0 if m[0] <= m[1] else 1
    if m[2] < m[i]:
        i = 2
    margin = m[i]
    if not rx.well_posed:
        return SafetyResult(False, True, -math.inf, "ill_posed",
                            f"ill-posed: the {rx.model} model is singular here (humerus "
                            f"horizontal, not resting on the ground)", rx)
    if not math.isfinite(margin):
        return SafetyResult(False, True, -math.inf, LIMIT_NAMES[i],
                            f"{_LABELS[i]} is not finite", rx)
    safe = margin > 0.0
    warn = margin < limits.warn_margin
    if not safe:
        reason = f"{_LABELS[i]} {v[i]:.1f} {_UNITS[i]} reaches the limit {lim[i]:g} {_UNITS[i]}"
    elif warn:
        reason = (f"{_LABELS[i]} {v[i]:.1f} {_UNITS[i]} above {limits.warn_fraction:.0%} of "
                  f"{lim[i]:g} {_UNITS[i]}")
    else:
        reason = ""
    return SafetyResult(safe, warn, margin, LIMIT_NAMES[i], reason, rx)


def evaluate_safety(arm: ArmModel, theta: Sequence[float], model: str = DEFAULT_FORCE_MODEL,
                    limits: Optional[SafetyLimits] = None, *, wrench=None,
                    ground_support: bool = True,
                    ground_tolerance: float = DEFAULT_GROUND_TOLERANCE) -> SafetyResult:
    """Safety of one configuration under a prediction model, or of a measured wrench.

    Parameters
    ----------
    arm : ArmModel
    theta : (5,) joint angles [rad]
    model : a name of ``FORCE_MODELS``, or ``"measured"`` (then ``wrench`` is required)
    limits : SafetyLimits (paper defaults)
    wrench : (6,) measured robot wrench on the forearm about the grasp point (measured mode)
    ground_support, ground_tolerance : the ground-support rule (predictions), the ground's forces
        as unknowns (measured)

    Returns
    -------
    SafetyResult
    """
    limits = limits or _DEFAULT
    if model == MEASURED:
        if wrench is None:
            raise InvalidArgumentError("model 'measured' needs the measured wrench")
        rx = solve_measured(arm, theta, wrench, limits=limits, ground_support=ground_support,
                            ground_tolerance=ground_tolerance)
    else:
        rx = solve_reactions(arm, theta, model, limits=limits, ground_support=ground_support,
                             ground_tolerance=ground_tolerance)
    return evaluate_reactions(rx, limits)


@dataclass
class SafetyBatch:
    """Safety of N configurations (arrays); ``reason(i)`` formats the reason of row i."""

    safe: np.ndarray       # (N,) bool
    warn: np.ndarray       # (N,) bool
    margin: np.ndarray     # (N,) float, -inf where ill-posed
    limiting: np.ndarray   # (N,) int index into LIMIT_NAMES
    values: np.ndarray     # (N,3) |r1|, |r2|, |t2|
    reactions: ReactionsBatch
    limits: SafetyLimits

    def __len__(self) -> int:
        return int(self.safe.shape[0])

    def __getitem__(self, i: int) -> SafetyResult:
        return evaluate_reactions(self.reactions[i], self.limits)

    def reason(self, i: int) -> str:
        return self[i].reason


def evaluate_safety_batch(arm: ArmModel, thetas, model: str = DEFAULT_FORCE_MODEL,
                          limits: Optional[SafetyLimits] = None, *, wrenches=None,
                          ground_support: bool = True,
                          ground_tolerance: float = DEFAULT_GROUND_TOLERANCE) -> SafetyBatch:
    """Vectorised :func:`evaluate_safety` for thetas (N, 5) (and wrenches (N, 6) if measured)."""
    limits = limits or _DEFAULT
    if model == MEASURED:
        if wrenches is None:
            raise InvalidArgumentError("model 'measured' needs the measured wrenches")
        rx = solve_measured_batch(arm, thetas, wrenches, limits=limits,
                                  ground_support=ground_support, ground_tolerance=ground_tolerance)
    else:
        rx = solve_reactions_batch(arm, thetas, model, limits=limits,
                                   ground_support=ground_support,
                                   ground_tolerance=ground_tolerance)
    values = np.empty((len(rx), 3))
    values[:, 0] = np.sqrt(np.einsum("ij,ij->i", rx.shoulder_force, rx.shoulder_force))
    values[:, 1] = np.sqrt(np.einsum("ij,ij->i", rx.elbow_force, rx.elbow_force))
    values[:, 2] = np.abs(rx.elbow_torque)
    lim = np.array([limits.shoulder_force_max, limits.elbow_force_max, limits.elbow_torque_max])
    m = 1.0 - values / lim
    limiting = np.argmin(m, axis=1)
    margin = m[np.arange(len(rx)), limiting]
    ill = ~rx.well_posed | ~np.isfinite(margin)
    margin = np.where(ill, -np.inf, margin)
    limiting = np.where(~rx.well_posed, 3, limiting)
    safe = ~ill & (margin > 0.0)
    warn = ~safe | (margin < limits.warn_margin)
    return SafetyBatch(safe, warn, margin, limiting, values, rx, limits)
