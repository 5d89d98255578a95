"""Where the limb IK's null space is resolved: a reference configuration for the measured grasp.

With the arm straight (elbow flexion ~ 0) shoulder rotation and forearm pronation turn about one
axis, so the grasp pose fixes only their sum: a warm-started IK on measured (noisy) grasps walks
along rotation = -pronation, while the robot holds still, up to the range-of-motion bound
(docs/decisions.md, issue 15). :func:`bioplan_safety.biomech.limb_ik` resolves that freedom towards ``theta_ref``;
:class:`LimbReference` says which configuration that is, in this order:

1. the executed limb plan's configuration at the measured grasp: the plan waypoint nearest to it
   (grasp position, plus rotation weighted by ``rot_weight`` m/rad), interpolated on the
   adjacent segment, when it lies within ``plan_distance`` of the grasp: the robot follows the
   plan, so that is where the arm was put;
2. else the last well-observed estimate: the latest configuration with the elbow bent by at
   least ``observed_flexion`` (there the grasp fixes all five joints), or the plan's start;
3. else none (the damped IK alone).

Only the null-space part of that reference is handed to the IK (:meth:`LimbReference.reference`):
the current estimate with its rotation - pronation difference replaced by the reference's. With
the arm straight the shoulder-rotation and pronation columns of the grasp Jacobian are equal
(both sides), so the grasp fixes their sum and leaves their difference free: pulling on the
difference alone resolves the null space without biasing any joint the grasp does fix, however
far the reference is (a plan waypoint 1 cm away, or an estimate from before a long straight-arm
move). Once the elbow bends the difference is observed too, so the pull fades out with the
flexion (:meth:`LimbReference.weight`, zero from ``observed_flexion`` on) and a bent arm's
estimate is the IK's alone.

Frames: world (casualty) frame, grasp poses ``wMg`` 4x4. ROS-free.
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np

from bioplan_safety.biomech.model import ArmModel, grasp_pose_batch

__all__ = ['LimbReference', 'null_space_reference', 'null_space_weight']

_ELBOW = 3  # elbow_flexion in biomech.JOINT_NAMES


def null_space_reference(theta: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``theta`` with its shoulder-rotation - pronation difference replaced by ``ref``'s (the
    straight arm's null space; the sum, which the grasp fixes, stays ``theta``'s)."""
    total = float(theta[2]) + float(theta[4])
    diff = float(ref[2]) - float(ref[4])
    out = np.array(theta, dtype=float)
    out[2] = 0.5 * (total + diff)
    out[4] = 0.5 * (total - diff)
    return out


def null_space_weight(theta: np.ndarray, full: float, observed_flexion: float) -> float:
    """``full`` with the elbow straight, fading linearly to 0 at ``observed_flexion`` [rad]."""
    return full * max(0.0, 1.0 - abs(float(theta[_ELBOW])) / observed_flexion)


class LimbReference:
    """Reference configuration for the limb IK (module docstring).

    Parameters
    ----------
    arm : ArmModel
    waypoints : (N, 5) executed limb plan, or None
    plan_distance : a plan configuration is the reference only within this grasp distance [m]
    observed_flexion : elbow flexion above which an estimate is well observed [rad]
    rot_weight : metres per radian of grasp rotation when comparing grasp poses
    period : the plan look-up runs every ``period``-th call (the reference moves slowly; the
        result in between is the last one)
    settled : no pull while the estimate's rotation - pronation difference is within this of
        the reference's [rad]
    """

    def __init__(self, arm: ArmModel, waypoints: Optional[np.ndarray] = None,
                 plan_distance: float = 0.03, observed_flexion: float = 0.15,
                 rot_weight: float = 0.1, period: int = 10, settled: float = 1e-4) -> None:
        self.arm = arm
        self.plan_distance = float(plan_distance)
        self.observed_flexion = float(observed_flexion)
        self.rot_weight = float(rot_weight)
        self.period = max(1, int(period))
        self.settled = float(settled)
        self._calls = 0
        self._cached: Optional[np.ndarray] = None
        self.observed: Optional[np.ndarray] = None   # last well-observed estimate
        self.thetas = None
        if waypoints is not None and len(waypoints):
            self.thetas = np.asarray(waypoints, dtype=float).reshape(-1, 5)
            poses = grasp_pose_batch(arm, self.thetas)
            self._p = poses[:, :3, 3].copy()
            self._R = poses[:, :3, :3].copy()
            self.observed = self.thetas[0].copy()

    def observe(self, theta: np.ndarray) -> None:
        """Take a new estimate; kept as the fallback reference when the elbow is bent enough."""
        if abs(float(theta[_ELBOW])) >= self.observed_flexion:
            self.observed = np.array(theta, dtype=float)

    def reference(self, wMg: np.ndarray, theta: Optional[np.ndarray]) -> Optional[np.ndarray]:
        """The IK's reference for the measured grasp ``wMg`` from the estimate ``theta``:
        ``theta`` with the rotation - pronation difference of :meth:`configuration` (None:
        no reference known, or no estimate yet)."""
        ref = self.configuration(wMg)
        if ref is None or theta is None:
            return None
        # Already there: no pull, so an exact fit still ends the IK before any solve (the
        # monitor's common case while the robot holds still; a pull costs one more iteration).
        if abs((float(theta[2]) - float(theta[4])) - (float(ref[2]) - float(ref[4]))) < self.settled:
            return None
        return null_space_reference(theta, ref)

    def weight(self, theta: Optional[np.ndarray], full: float) -> float:
        """The IK's ``ref_weight`` at the estimate ``theta``: ``full`` with the elbow straight,
        fading linearly to 0 at ``observed_flexion``."""
        if theta is None:
            return 0.0
        return null_space_weight(theta, full, self.observed_flexion)

    def configuration(self, wMg: np.ndarray) -> Optional[np.ndarray]:
        """The whole reference configuration for ``wMg`` (rules 1-3 of the module docstring)."""
        self._calls += 1
        if self._cached is not None and self._calls % self.period:
            return self._cached
        ref = self.plan_reference(wMg)
        self._cached = ref if ref is not None else self.observed
        return self._cached

    def plan_reference(self, wMg: np.ndarray) -> Optional[np.ndarray]:
        """The plan's configuration at ``wMg`` (rule 1), None when the grasp is off the plan."""
        if self.thetas is None:
            return None
        p = wMg[:3, 3]
        d = self._p - p
        pos = np.sqrt(np.einsum('ij,ij->i', d, d))
        cos = np.clip(0.5 * (np.einsum('ijk,jk->i', self._R, wMg[:3, :3]) - 1.0), -1.0, 1.0)
        cost = pos + self.rot_weight * np.arccos(cos)
        k = int(np.argmin(cost))
        if pos[k] > self.plan_distance:
            return None
        best_theta, best = self.thetas[k], math.inf
        for a, b in ((k - 1, k), (k, k + 1)):
            if a < 0 or b >= len(self.thetas):
                continue
            seg = self._p[b] - self._p[a]
            n2 = float(seg @ seg)
            s = 0.0 if n2 <= 1e-12 else min(1.0, max(0.0, float((p - self._p[a]) @ seg) / n2))
            gap = float(np.linalg.norm(self._p[a] + s * seg - p))
            if gap < best:
                best = gap
                best_theta = self.thetas[a] + s * (self.thetas[b] - self.thetas[a])
        return np.array(best_theta, dtype=float)
