"""Registry of the force distribution models: the 13th equation that closes the free bodies.

The 12 free-body equations (:mod:`.forces`) leave one null direction, the axial push d along the
humerus h: r2 = P + d h with P = c_a (m_a g)_perp = c_a W_a (h_z h - e_z), r1 = r2 + W_a e_z
(W_a = m_a g). A distribution model is the equation that fixes d. One :class:`ForceModel` record
per model holds that equation (its text, its residual and its row in the reduced system whose
condition number is reported) and its closed-form solution d (``axial``), written once for floats
and numpy arrays: :mod:`.forces` calls the same function on the scalar path (the OMPL validity
checker, the monitor's 1 kHz path) and on the batched path. Adding a model is adding one record
to :data:`REGISTRY`; :data:`FORCE_MODELS`, the parameter choices of the nodes and the tests that
check equilibrium, total weight and the closing equation of every model follow from it.

Distribution models
-------------------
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

Every paper rule fixes a vertical component, r2z = k, so d = (k - P_z) / h_z
(:func:`vertical_rule`): singular where the humerus is horizontal (``horizontal_singular``); the
module docstring of :mod:`.forces` says how that divergent case is reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Dict, Tuple

import numpy as np

from .errors import UnknownModelError

__all__ = [
    "ForceModel",
    "REGISTRY",
    "FORCE_MODELS",
    "PAPER_MODELS",
    "MEASURED",
    "DEFAULT_FORCE_MODEL",
    "DEFAULT_TRUE_FORCE_MODEL",
    "check_model",
    "force_model",
    "vertical_rule",
]


def _sqrt(x):
    """Square root of a float (math.sqrt: exact and fast on the scalar path) or of an array."""
    return math.sqrt(x) if isinstance(x, float) else np.sqrt(x)


def _z(v):
    return v[..., 2]


def _e_z(h):
    return np.broadcast_to(np.array((0.0, 0.0, 1.0)), np.shape(h))


def _identity(h):
    return h


@dataclass(frozen=True)
class ForceModel:
    """One distribution model: the closing (13th) equation and its closed-form axial push.

    Attributes
    ----------
    name : str
        The name used everywhere (parameters, messages, bags).
    description : str
        One line for parameter descriptions and reports.
    closing_equation : str
        The 13th equation as written in the docs.
    residual : callable (r1, r2, h) -> residual
        The closing equation as a residual (0 where it holds) [N]; arrays (..., 3), vectorised
        over the leading axes. Not on a hot path: tests check that ``axial`` solves it.
    axial : callable (hz, Wa, ca) -> d
        Axial push d [N] along the humerus that satisfies the closing equation, from the
        humerus' vertical component hz, the upper arm's weight Wa [N] and its CoM fraction ca.
        Floats or arrays of one shape; arithmetic only (``_sqrt`` for a root), so the scalar and
        batched solvers share it. Called only where the model is regular (hz replaced by 1 where
        ``horizontal_singular`` and the humerus is horizontal).
    closing_row : callable h (..., 3) -> (..., 3)
        The closing equation's coefficients on r2 (e_z for a rule r2z = k, h for
        min_reaction's h . r2 = k): the last row of the reduced system whose condition number
        :attr:`.forces.Reactions.condition` reports.
    horizontal_singular : bool
        The rule fixes a vertical component, so it cannot fix d where the humerus is horizontal
        (h_z = 0): divergent there (``well_posed`` False).
    paper : bool
        One of the paper's three rules.
    """

    name: str
    description: str
    closing_equation: str
    residual: Callable
    axial: Callable
    closing_row: Callable
    horizontal_singular: bool
    paper: bool


def vertical_rule(name: str, description: str, closing_equation: str, residual: Callable,
                  elbow_z: Callable, paper: bool = True) -> ForceModel:
    """A paper-style rule that fixes the elbow force's vertical component, r2z = elbow_z(hz, Wa).

    r2 = P + d h has r2z = P_z + d h_z with P_z = -c_a W_a (1 - h_z^2), so d = (k - P_z) / h_z.
    """
    def axial(hz, Wa, ca):
        pz = -ca * Wa * (1.0 - hz * hz)
        return (elbow_z(hz, Wa) - pz) / hz

    return ForceModel(name, description, closing_equation, residual, axial, _e_z,
                      horizontal_singular=True, paper=paper)


REGISTRY: Tuple[ForceModel, ...] = (
    vertical_rule(
        "shoulder_relief", "paper: the shoulder carries no vertical force", "r1z = 0",
        residual=lambda r1, r2, h: _z(r1),
        elbow_z=lambda hz, Wa: -Wa),
    vertical_rule(
        "elbow_relief", "paper: the elbow carries no vertical force", "r2z = 0",
        residual=lambda r1, r2, h: _z(r2),
        elbow_z=lambda hz, Wa: 0.0),
    vertical_rule(
        "balanced", "paper, Eq. 7: the shoulder carries sin(theta/2) of the elbow's vertical force",
        "r1z = sin(theta/2) (-r2z), sin(theta/2) = sqrt((1 + h_z) / 2)",
        residual=lambda r1, r2, h: _z(r1) + _sqrt(0.5 * (1.0 + _z(h))) * _z(r2),
        elbow_z=lambda hz, Wa: -Wa / (1.0 + _sqrt(0.5 * (1.0 + hz)))),
    ForceModel(
        "min_reaction", "beyond the paper: least |r1|^2 + |r2|^2, well-posed everywhere",
        "h . (r1 + r2) = 0",
        residual=lambda r1, r2, h: np.einsum("...i,...i->...", h, r1 + r2),
        axial=lambda hz, Wa, ca: -0.5 * Wa * hz,
        closing_row=_identity, horizontal_singular=False, paper=False),
)

_BY_NAME: Dict[str, ForceModel] = {m.name: m for m in REGISTRY}
if len(_BY_NAME) != len(REGISTRY):
    raise RuntimeError("force model names must be unique")

FORCE_MODELS: Tuple[str, ...] = tuple(m.name for m in REGISTRY)
PAPER_MODELS: Tuple[str, ...] = tuple(m.name for m in REGISTRY if m.paper)
#: ``Reactions.model`` of measured mode (not a prediction model, not in the registry)
MEASURED = "measured"
#: The prediction model when a request or a limb plan names none: the paper's choice.
DEFAULT_FORCE_MODEL = "balanced"
#: The load a passive arm puts on a position-controlled grasp (the mock driver's "true" arm):
#: the tissues' compliance settles the axial push where the squared reactions are least.
DEFAULT_TRUE_FORCE_MODEL = "min_reaction"


def force_model(name: str) -> ForceModel:
    """The registry record of ``name``; UnknownModelError if it is not a prediction model."""
    try:
        return _BY_NAME[name]
    except (KeyError, TypeError):
        raise UnknownModelError(
            f"unknown force model {name!r}; expected one of {', '.join(FORCE_MODELS)}"
        ) from None


def check_model(model: str) -> str:
    """Return ``model`` if it is a known prediction model, else raise UnknownModelError."""
    force_model(model)
    return model


for _default in (DEFAULT_FORCE_MODEL, DEFAULT_TRUE_FORCE_MODEL):
    check_model(_default)
del _default
