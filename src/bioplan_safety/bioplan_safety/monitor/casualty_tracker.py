"""The monitor's view of the casualty it carries: online mass identification and the predictive
check of the rest of the plan (ROS-free; :class:`bioplan_safety.monitor.core.MonitorCore` holds
one per limb plan).

Identification
--------------
Every ``decimation``-th attached sample (limb configuration from the limb IK, measured wrench on
the forearm at the grasp, world frame) is buffered; every ``batch`` buffered samples go into
:class:`~bioplan_safety.biomech.identify.MassIdentifier` at once (vectorised rows, normal
equations), and the estimate is refreshed. At 1 kHz with the defaults (10, 10) that is one
least-squares update of 10 samples every 100 ms: the per-sample cost of the monitor's hot path is
an append, the batch ~0.2 ms.

Predictive check (after each update)
------------------------------------
With both masses observable and their relative standard errors below ``max_relative_se`` (an
early, poorly determined estimate has a wide bound and would stop every lift), the rest of the
plan (densified to ``resolution`` per joint, as the planner checks it: a force peak between two
waypoints is not missed) is evaluated under the plan's force model and limits for the upper
confidence bound m + k * se of each mass
(:func:`~bioplan_safety.biomech.identify.first_unsafe_index`). The first unsafe point is the
predicted crossing; it is reported as the first waypoint at or after it. Its lead time is the plan's time from the current position to that waypoint
(the LimbTrajectory's time_from_start, interpolated at the measured configuration) divided by the
measured rate of progress along the plan (plan seconds per wall second, smoothed over the
updates; the executor re-times the plan, so the nominal times alone do not say when the robot
gets there). :meth:`CasualtyTracker.verdict` turns that into WARN (crossing predicted) or STOP
(the crossing point is less than one waypoint ahead, or closer than ``stop_lead`` seconds).

Times are integer nanoseconds of the sample stamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import List, Optional

import numpy as np

from bioplan_safety.biomech import ArmModel, SafetyLimits, evaluate_safety
from bioplan_safety.biomech.identify import MassEstimate, MassIdentifier, _vectors
from bioplan_safety.biomech.forces import DEFAULT_GROUND_TOLERANCE
from bioplan_safety.errors import BioplanError
from bioplan_safety.params import param

__all__ = ['TrackerParams', 'Prediction', 'CasualtyTracker']

_NS = 1_000_000_000


@dataclass(frozen=True)
class TrackerParams:
    """Identification and predictive-stop settings (monitor parameters ``identify_*`` and
    ``predictive_*`` under the same names without the prefix).

    enabled : identify at all (False: no tracker, the monitor as before; for measuring its cost)
    decimation : every n-th attached sample is used (>= 1)
    batch : used samples per least-squares update (>= 1)
    confidence : k of the upper confidence bound m + k * se (>= 0)
    max_relative_se : the predictive check waits until se / m is below this for both masses
    min_lever : effective moment arm a mass needs to count as observable [m]
    predictive_stop : enable the predictive WARN/STOP
    stop_lead : STOP when the predicted crossing is this close in time [s]
    rate_smoothing : weight of a new progress-rate measurement (0, 1]
    resolution : largest joint step of the densified plan the prediction checks [rad]
    """

    enabled: bool = param(True, 'identify the carried casualty (and the predictive stop); false: '
                          'the monitor without it', name='identify')
    decimation: int = param(10, 'identification uses every n-th attached sample', range=(1, 1000),
                            name='identify_decimation')
    batch: int = param(10, 'used samples per least-squares update', range=(1, 10000),
                       name='identify_batch')
    confidence: float = param(2.0, "k of the masses' upper confidence bound m + k*se of the "
                              'predictive check', range=(0.0, 10.0), name='identify_confidence')
    max_relative_se: float = param(0.1, 'the predictive check waits until se/m of both masses is '
                                   'below this', range=(1e-4, 10.0), name='identify_max_relative_se')
    min_lever: float = param(0.005, 'effective moment arm a mass needs to be observable [m]',
                             range=(1e-5, 1.0), name='identify_min_lever')
    predictive_stop: bool = param(True, 'WARN and STOP before a waypoint that the identified '
                                  'casualty makes unsafe')
    stop_lead: float = param(1.0, 'predictive STOP when the crossing is this close [s] (or the next '
                             'waypoint)', range=(0.0, 60.0), name='predictive_stop_lead')
    rate_smoothing: float = 0.3
    resolution: float = math.radians(1.0)

    def __post_init__(self) -> None:
        for name in ('decimation', 'batch'):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise BioplanError(f'{name} must be an integer >= 1, got {v}', 'INVALID_ARGUMENT')
        for name in ('confidence', 'max_relative_se', 'min_lever', 'stop_lead', 'resolution'):
            v = getattr(self, name)
            zero_ok = name in ('confidence', 'stop_lead')
            if not (math.isfinite(v) and (v >= 0.0 if zero_ok else v > 0.0)):
                raise BioplanError(f'{name} must be finite and {">=" if zero_ok else ">"} 0, '
                                   f'got {v}', 'INVALID_ARGUMENT')
        if not 0.0 < self.rate_smoothing <= 1.0:
            raise BioplanError('rate_smoothing must be in (0, 1]', 'INVALID_ARGUMENT')


@dataclass(frozen=True)
class Prediction:
    """The predictive check's result: ``waypoint`` the first waypoint that would cross a limit
    (-1: none), ``lead_time`` [s] until it at the measured progress rate (inf while the robot
    does not progress, NaN without a crossing), ``reason`` the limit it would cross, the masses
    used [kg], ``current`` the plan position [waypoint, fractional]."""

    waypoint: int = -1
    crossing: float = math.nan       # fractional plan position of the crossing point
    lead_time: float = math.nan
    reason: str = ''
    upper_mass: float = math.nan
    fore_mass: float = math.nan
    current: float = -1.0
    stamp_ns: int = 0


class CasualtyTracker:
    """Identification + predictive check for one limb plan (module docstring).

    Parameters
    ----------
    arm : the plan's arm (its geometry; its masses are the plan's assumption)
    waypoints : (N, 5) the plan's limb waypoints
    times : (N,) their time_from_start [s] (non-decreasing); None: one second per waypoint
    force_model, limits : the plan's prediction model and the monitor's limits
    params : TrackerParams
    """

    def __init__(self, arm: ArmModel, waypoints: np.ndarray, times: Optional[np.ndarray],
                 force_model: str, limits: SafetyLimits, params: TrackerParams = TrackerParams()):
        self.arm = arm
        self.waypoints = np.asarray(waypoints, float).reshape(-1, 5)
        n = len(self.waypoints)
        t = np.arange(n, dtype=float) if times is None or len(times) != n else np.asarray(times, float)
        self.times = t
        # the densified plan (resolution per joint) and each point's fractional position
        dense, where = [self.waypoints[:1]], [np.zeros(1)]
        for k in range(n - 1):
            a, b = self.waypoints[k], self.waypoints[k + 1]
            m = max(1, int(math.ceil(float(np.max(np.abs(b - a))) / params.resolution)))
            f = np.arange(1, m + 1) / m
            dense.append(a + f[:, None] * (b - a))
            where.append(k + f)
        self.dense = np.concatenate(dense) if n else np.zeros((0, 5))
        self.dense_position = np.concatenate(where) if n else np.zeros(0)
        self.model = force_model
        self.limits = limits
        # The reactions along the plan are linear in the masses (fixed geometry): two solves now
        # give every later prediction as a linear combination (microseconds instead of a solve).
        self._basis = self._mass_basis() if len(self.dense) else None
        self.limits = limits
        self.params = params
        self.identifier = MassIdentifier(arm, min_lever=params.min_lever)
        self.estimate: MassEstimate = self.identifier.estimate()
        self.prediction = Prediction()
        #: the latest :meth:`verdict` (refreshed with each update; read per sample)
        self.level, self.reason = 0, ''
        self.updates = 0
        self._count = 0
        self._thetas: List[np.ndarray] = []
        self._wrenches: List[np.ndarray] = []
        self._last_stamp_ns: Optional[int] = None
        self._last_position: Optional[float] = None
        self._rate: Optional[float] = None     # plan seconds per second of stamp time

    # ------------------------------------------------------------------------- samples
    def add(self, stamp_ns: int, theta: np.ndarray, wrench: np.ndarray) -> bool:
        """One attached sample; True when it completed a batch (the estimate was refreshed)."""
        self._count += 1
        if self._count % self.params.decimation:
            return False
        self._thetas.append(theta)
        self._wrenches.append(wrench)
        if len(self._thetas) < self.params.batch:
            return False
        self.identifier.add(np.array(self._thetas), np.array(self._wrenches))
        self._thetas.clear()
        self._wrenches.clear()
        self.estimate = self.identifier.estimate()
        self.updates += 1
        self.prediction = self._predict(stamp_ns, theta)
        self.level, self.reason = self.verdict(self.prediction.current)
        return True

    # ------------------------------------------------------------------------- prediction
    def _mass_basis(self):
        """Per dense point: reactions per unit of each mass scale, and well-posedness."""
        arm = self.arm
        r1, r2, t2, ok = _vectors(arm, self.dense, self.model, self.limits,
                                  DEFAULT_GROUND_TOLERANCE)
        r1b, r2b, t2b, _ = _vectors(replace(arm, fore_mass=2.0 * arm.fore_mass), self.dense,
                                    self.model, self.limits, DEFAULT_GROUND_TOLERANCE)
        b = (r1b - r1, r2b - r2, t2b - t2)          # fore mass x 1
        a = (r1 - b[0], r2 - b[1], t2 - b[2])       # upper mass x 1
        return a, b, ok

    def unsafe_points(self, upper_mass: float, fore_mass: float) -> np.ndarray:
        """Dense plan points unsafe for a casualty of these masses, (M,) bool (the plan's model
        and limits; :func:`bioplan_safety.biomech.identify.first_unsafe_index` in closed form)."""
        (a1, a2, a3), (b1, b2, b3), ok = self._basis
        ka, kb = upper_mass / self.arm.upper_mass, fore_mass / self.arm.fore_mass
        c1, c2, c3 = ka * a1 + kb * b1, ka * a2 + kb * b2, ka * a3 + kb * b3
        lim = self.limits
        return ~ok | ~((np.einsum('ij,ij->i', c1, c1) < lim.shoulder_force_max ** 2)
                       & (np.einsum('ij,ij->i', c2, c2) < lim.elbow_force_max ** 2)
                       & (np.abs(c3) < lim.elbow_torque_max))

    def position(self, theta: np.ndarray) -> float:
        """Fractional plan position of ``theta``: nearest waypoint k, projected onto the segment
        towards its better neighbour (k + s with s in [-1, 1])."""
        w = self.waypoints
        if not len(w):
            return -1.0
        d = w - theta
        k = int(np.argmin(np.einsum('ij,ij->i', d, d)))
        best = float(k)
        for j in (k - 1, k + 1):
            if 0 <= j < len(w):
                seg = w[j] - w[k]
                L2 = float(seg @ seg)
                if L2 > 0:
                    s = float((theta - w[k]) @ seg) / L2
                    if s > 0:
                        return k + min(s, 1.0) * (j - k)
        return best

    def plan_time(self, position: float) -> float:
        """time_from_start [s] at a fractional plan position."""
        n = len(self.times)
        if n == 0:
            return 0.0
        k = min(max(position, 0.0), n - 1.0)
        return float(np.interp(k, np.arange(n, dtype=float), self.times))

    def bound_masses(self) -> Optional[tuple[float, float]]:
        """Upper confidence bounds of (upper, fore) when trusted for prediction, else None."""
        e = self.estimate
        if not e.observable:
            return None
        p = self.params
        for m, se in ((e.upper_mass, e.upper_se), (e.fore_mass, e.fore_se)):
            if not (math.isfinite(m) and m > 0 and se / m <= p.max_relative_se):
                return None
        return e.upper_bound(p.confidence)

    def _predict(self, stamp_ns: int, theta: np.ndarray) -> Prediction:
        position = self.position(theta)
        now = self.plan_time(position)
        if self._last_stamp_ns is not None and stamp_ns > self._last_stamp_ns:
            rate = (now - self._last_position) / ((stamp_ns - self._last_stamp_ns) / _NS)
            rate = max(rate, 0.0)
            a = self.params.rate_smoothing
            self._rate = rate if self._rate is None else (1 - a) * self._rate + a * rate
        self._last_stamp_ns, self._last_position = stamp_ns, now
        masses = self.bound_masses()
        if masses is None or position < 0:
            return Prediction(current=position, stamp_ns=stamp_ns)
        ahead = np.flatnonzero(self.dense_position > position)
        if not len(ahead):
            return Prediction(current=position, upper_mass=masses[0], fore_mass=masses[1],
                              stamp_ns=stamp_ns)
        bad = np.flatnonzero(self.unsafe_points(*masses)[ahead])
        if not len(bad):
            return Prediction(current=position, upper_mass=masses[0], fore_mass=masses[1],
                              stamp_ns=stamp_ns)
        point = int(ahead[bad[0]])
        crossing = float(self.dense_position[point])
        waypoint = int(math.ceil(crossing - 1e-9))
        heavy = replace(self.arm, upper_mass=masses[0], fore_mass=masses[1])
        reason = evaluate_safety(heavy, self.dense[point], self.model, self.limits).reason
        dt = self.plan_time(crossing) - now
        rate = self._rate
        lead = dt / rate if rate is not None and rate > 1e-6 else math.inf
        return Prediction(waypoint, crossing, lead, reason, masses[0], masses[1], position,
                          stamp_ns)

    def verdict(self, position: float) -> tuple[int, str]:
        """(0 nothing, 1 WARN, 2 STOP) and the reason, for the latest prediction and the current
        plan ``position`` (the waypoint the robot is at, fractional)."""
        p = self.prediction
        if not self.params.predictive_stop or p.waypoint < 0:
            return 0, ''
        e = self.estimate
        masses = (f'identified upper arm {e.upper_mass:.2f} +- {e.upper_se:.2f} kg, forearm+hand '
                  f'{e.fore_mass:.2f} +- {e.fore_se:.2f} kg; bound {p.upper_mass:.2f} / '
                  f'{p.fore_mass:.2f} kg')
        lead = f'{p.lead_time:.1f} s' if math.isfinite(p.lead_time) else 'unknown time (no progress)'
        text = (f'{p.reason} at waypoint {p.waypoint} under {self.model} in {lead} ({masses})')
        if p.crossing - position <= 1.0 or p.lead_time <= self.params.stop_lead:
            return 2, f'predictive stop, lead time {lead}: {text}'
        return 1, f'predicted: {text}'
