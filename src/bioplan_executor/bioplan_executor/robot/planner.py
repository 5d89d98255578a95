"""Stage 3 of the paper's Algorithm 1 (ROS-free): base pose, Panda IK along the limb path, timing.

Pipeline of :meth:`RobotPlanner.plan`:

1. the grasp path wMg (N, 4, 4) in the world frame (from the limb plan: ``grasp_pose_batch``);
2. mu of the base pose from where the path lies (:func:`base_sampler.base_mean_facing`), unless
   given;
3. rejection sampling of the base pose wMb ~ N(mu, Sigma) with Panda IK along the whole path
   (accuracy, joint limits, continuity, collision against the casualty and the ground);
4. time parameterisation under the quasi-static speed limits (:mod:`timing`).

:meth:`RobotPlanner.plan_limb` does the same from a limb joint path (ArmModel + thetas): it
densifies the path in limb joint space (so that consecutive grasp poses are close and the
collision checks at the waypoints cover the motion), builds the grasp path and the casualty
scene (torso box, head sphere, the other arm at rest, the moving arm's segments per waypoint).

Frames: world = casualty frame (ground z = 0); b = panda_link0; e = hand TCP; g = grasp.
``bMe = inv(wMb) @ wMg @ inv(eMg)``.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Dict, Optional, Sequence

import numpy as np
import pinocchio as pin

from bioplan_safety.params import group, param
from bioplan_safety.robot.panda import (DEFAULT_LATERAL_TILT, InvalidArgumentError, PandaModel,
                                        RobotCoreError, default_hand_to_grasp, pose_from_xyz_rpy)

from bioplan_executor.errors import UnreachableError
from bioplan_executor.robot.base_sampler import (BaseSamplerParams, base_mean_facing,
                                                 sample_base_pose)
from bioplan_executor.robot.collision import Box, CapsuleSet, CollisionParams, RobotCollisionChecker
from bioplan_executor.robot.ik import IKParams, IKSolver, pose_errors
from bioplan_executor.robot.timing import TimedTrajectory, TimingParams, time_parameterize

__all__ = ['RobotPlannerParams', 'CasualtyScene', 'RobotPlanResult', 'RobotPlanner',
           'densify_joint_path', 'densify_pose_path', 'interpolate_joint_path', 'error_code_of']


@dataclass
class RobotPlannerParams:
    """All parameters of stage 3 (defaults: paper / issue 5)."""

    ik: IKParams = field(default_factory=IKParams)
    sampler: BaseSamplerParams = group(BaseSamplerParams)
    collision: CollisionParams = field(default_factory=CollisionParams)
    timing: TimingParams = group(TimingParams)
    check_collisions: bool = param(True, 'check the robot against the casualty and the ground')
    #: largest limb joint change between consecutive waypoints after densification [rad]
    max_limb_step: float = param(0.05, 'densify the limb path to this joint step [rad]',
                                 range=(1e-6, 1.0))
    #: plan(): grasp poses further apart than this (position [m], angle [rad]) are densified by
    #: SE(3) interpolation, so that the IK steps and the checks at the waypoints stay fine
    max_grasp_step: Sequence[float] = (0.025, 0.06)
    other_arm_at_rest: bool = param(True, 'keep clear of the other arm lying at rest')
    lateral_tilt: float = param(DEFAULT_LATERAL_TILT, 'eMg: roll of the hand about the forearm '
                                'axis away from the body [rad]', range=(-math.pi, math.pi))
    grasp_offset: Sequence[float] = param((0.0, 0.0, 0.0), 'eMg: grasp point in the hand TCP '
                                          'frame [m]')
    #: the parallel gripper holds the forearm the same way turned by pi about its approach axis:
    #: try eMg and Rz(pi) @ eMg per base sample (the one used is fixed along the path, reported)
    symmetric_grasp: bool = True

    def __post_init__(self) -> None:
        offset = np.asarray(self.grasp_offset, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise InvalidArgumentError('grasp_offset must be 3 finite values [m]')


def interpolate_joint_path(a: Sequence[float], b: Sequence[float], n: int) -> np.ndarray:
    """n configurations linearly interpolated from a to b (both included)."""
    if n < 2:
        raise InvalidArgumentError('n must be >= 2')
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def densify_pose_path(wMg: np.ndarray, max_position_step: float, max_angle_step: float):
    """Insert SE(3)-interpolated poses (constant twist) between poses further apart than the bounds.

    Returns
    -------
    dense : (M, 4, 4) array
    source_index : (M,) float array, position of each dense pose on the original path.
    """
    out, idx = [wMg[0]], [0.0]
    for k in range(1, len(wMg)):
        M0 = pin.SE3(wMg[k - 1])
        d = pin.log6(M0.actInv(pin.SE3(wMg[k])))
        dp = float(np.linalg.norm(wMg[k][:3, 3] - wMg[k - 1][:3, 3]))
        m = max(1, int(np.ceil(max(dp / max_position_step,
                                   float(np.linalg.norm(d.angular)) / max_angle_step) - 1e-9)))
        for j in range(1, m):
            out.append((M0 * pin.exp6(d * (j / m))).homogeneous)
            idx.append(k - 1 + j / m)
        out.append(np.asarray(wMg[k], dtype=float))
        idx.append(float(k))
    return np.array(out), np.array(idx)


def densify_joint_path(thetas: np.ndarray, max_step: float):
    """Insert linearly interpolated configurations so no joint moves more than max_step.

    Returns
    -------
    dense : (M, n) array
    source_index : (M,) float array, position of each dense waypoint on the original path
        (integer values at the original waypoints).
    """
    th = np.asarray(thetas, dtype=float)
    if th.ndim != 2 or len(th) < 1 or not np.all(np.isfinite(th)):
        raise InvalidArgumentError('thetas must be a finite (N, n) array')
    if not (np.isfinite(max_step) and max_step > 0):
        raise InvalidArgumentError('max_step must be > 0')
    out, idx = [th[0]], [0.0]
    for k in range(1, len(th)):
        m = max(1, int(np.ceil(np.max(np.abs(th[k] - th[k - 1])) / max_step - 1e-9)))
        for j in range(1, m + 1):
            s = j / m
            out.append(th[k - 1] + s * (th[k] - th[k - 1]))
            idx.append(k - 1 + s)
    return np.array(out), np.array(idx)


@dataclass
class CasualtyScene:
    """World geometry the robot must keep clear of.

    Attributes
    ----------
    static : CapsuleSet
        Head (a sphere = zero-length capsule), the other arm...
    boxes : list of Box
        The torso.
    upper_arm, forearm : list of CapsuleSet, optional
        Per waypoint: the moving arm's segments.
    """

    static: CapsuleSet
    boxes: list
    upper_arm: Optional[list] = None
    forearm: Optional[list] = None

    @classmethod
    def from_arm(cls, arm, thetas: np.ndarray, other_arm_at_rest: bool = True) -> 'CasualtyScene':
        """Scene of a bioplan_safety ArmModel (with its CasualtyBody) moving along thetas."""
        from bioplan_safety.biomech.model import arm_points_batch  # ROS-free science dependency

        body = arm.body
        T = np.eye(4)
        T[:3, 3] = body.torso_center
        boxes = [Box(T, np.asarray(body.torso_size, dtype=float), 'torso')]
        hc = np.asarray(body.head_center, dtype=float)
        A, B, R, names = [hc], [hc], [body.head_radius], ['head']
        if other_arm_at_rest:
            other = arm.mirrored()
            pts = arm_points_batch(other, np.zeros((1, 5)))
            A += [pts['shoulder'][0], pts['elbow'][0]]
            B += [pts['elbow'][0], pts['wrist'][0]]
            R += [other.upper_radius, other.fore_radius]
            names += ['other_upper_arm', 'other_forearm']
        static = CapsuleSet(np.array(A), np.array(B), np.array(R, dtype=float), names)
        pts = arm_points_batch(arm, thetas)
        ups, fos = [], []
        for k in range(len(pts['shoulder'])):
            ups.append(CapsuleSet(pts['shoulder'][k:k + 1], pts['elbow'][k:k + 1],
                                  np.array([arm.upper_radius]), ['upper_arm']))
            fos.append(CapsuleSet(pts['elbow'][k:k + 1], pts['wrist'][k:k + 1],
                                  np.array([arm.fore_radius]), ['forearm']))
        return cls(static, boxes, ups, fos)

    def sweep(self) -> Optional[CapsuleSet]:
        """All limb segments along the path in one set (None without a limb)."""
        if self.upper_arm is None:
            return None
        parts = list(self.upper_arm) + list(self.forearm or [])
        return CapsuleSet(np.concatenate([c.a for c in parts]), np.concatenate([c.b for c in parts]),
                          np.concatenate([c.radius for c in parts]),
                          [n for c in parts for n in c.names])

    def limb(self, k: int):
        empty = CapsuleSet.empty()
        up = self.upper_arm[k] if self.upper_arm is not None else empty
        fo = self.forearm[k] if self.forearm is not None else empty
        return up, fo


@dataclass
class RobotPlanResult:
    """Stage-3 result: what the executor streams and what RobotPlan reports."""

    base_pose: np.ndarray                 #: (x, y, z, roll, pitch, yaw) of panda_link0 in world
    wMb: np.ndarray                       #: 4x4
    eMg: np.ndarray                       #: hand TCP -> grasp transform used
    q: np.ndarray                         #: (N, 7) joint path
    trajectory: TimedTrajectory           #: times, positions, velocities
    grasp_poses: np.ndarray               #: (N, 4, 4) world grasp poses the robot follows
    limb_thetas: Optional[np.ndarray]     #: (N, 5) limb configuration per waypoint (plan_limb)
    source_index: Optional[np.ndarray]    #: (N,) position on the input limb path
    mu: np.ndarray
    samples_tried: int
    rejections: Dict[str, int]
    planning_time: float                  #: [s] total
    sampling_time: float                  #: [s] base sampling + IK
    max_ik_position_error: float          #: [m], re-measured by forward kinematics
    max_ik_orientation_error: float       #: [rad]
    min_clearance: float                  #: [m] above the required clearance (inf: not checked)
    message: str = ''


class RobotPlanner:
    """Stage 3 with a shared Panda model and one IK solver (not thread-safe: one per thread).

    Parameters
    ----------
    panda : PandaModel, optional
        Default: :meth:`PandaModel.load`.
    params : RobotPlannerParams, optional
    """

    def __init__(self, panda: Optional[PandaModel] = None,
                 params: Optional[RobotPlannerParams] = None):
        self.panda = panda or PandaModel.load()
        self.params = params or RobotPlannerParams()
        self.solver = IKSolver(self.panda, self.params.ik)
        self._data = self.panda.create_data()

    # ----------------------------------------------------------------------------------------
    def grasp_speeds(self, Q: np.ndarray, DQ: np.ndarray, panda: Optional[PandaModel] = None):
        """(linear, angular) speed of the grasp frame for joint states (M, 7) and rates (M, 7)."""
        panda = panda or self.panda
        lin = np.empty(len(Q))
        ang = np.empty(len(Q))
        for i, (q, dq) in enumerate(zip(Q, DQ)):
            v = panda.grasp_jacobian(q, self._data) @ dq
            lin[i] = np.linalg.norm(v[:3])
            ang[i] = np.linalg.norm(v[3:])
        return lin, ang

    def plan(self, wMg_path: np.ndarray, scene: Optional[CasualtyScene] = None,
             mu: Optional[Sequence[float]] = None, seed: Optional[int] = None,
             q_seed: Optional[np.ndarray] = None, max_samples: Optional[int] = None,
             time_budget: Optional[float] = None, side_sign: float = -1.0,
             limb_thetas: Optional[np.ndarray] = None,
             source_index: Optional[np.ndarray] = None,
             eMg: Optional[np.ndarray] = None, densify: bool = True) -> RobotPlanResult:
        """Base pose + joint trajectory that carry the grasp along wMg_path.

        Parameters
        ----------
        wMg_path : (N, 4, 4)
            World grasp poses.
        scene : CasualtyScene, optional
            Obstacles; None: only the ground is checked.
        mu : (6,), optional
            Base-pose mean; default :func:`base_mean_facing` of the path.
        seed : int, optional
            Reproducible sampling (same seed, same result).
        q_seed : (7,), optional
            Preferred first IK seed (e.g. the robot's current joints).
        max_samples, time_budget : optional
            Override the sampler parameters (0 or None: keep).
        side_sign : float
            Side of the body to stand on when the path centre is on the body axis (-1: -y).
        eMg : (4, 4), optional
            Hand TCP -> grasp transform; default the model's.
        densify : bool
            Interpolate (SE(3)) between grasp poses further apart than ``params.max_grasp_step``;
            the result's ``source_index`` maps the dense waypoints to the input ones (a scene's
            per-waypoint limb is then taken at the nearest input waypoint).

        Raises
        ------
        InvalidArgumentError
            Malformed input.
        UnreachableError
            No feasible base pose within the budget; ``exc.result`` is the BaseSampleResult with
            the rejection counts.
        """
        t0 = time.perf_counter()
        P = self.params
        panda = self.panda if eMg is None else self.panda.with_hand_to_grasp(eMg)
        wMg = np.asarray(wMg_path, dtype=float)
        if wMg.ndim != 3 or wMg.shape[1:] != (4, 4) or len(wMg) < 1:
            raise InvalidArgumentError(f'grasp path must have shape (N, 4, 4), got {wMg.shape}')
        if not np.all(np.isfinite(wMg)):
            raise InvalidArgumentError('grasp path contains NaN or inf')
        if densify and len(wMg) > 1:
            n_in = len(wMg)
            wMg, idx = densify_pose_path(wMg, *P.max_grasp_step)
            if len(wMg) != n_in:
                near = np.rint(idx).astype(int)
                if scene is not None and scene.upper_arm is not None:
                    scene = CasualtyScene(scene.static, scene.boxes,
                                          [scene.upper_arm[i] for i in near],
                                          [scene.forearm[i] for i in near] if scene.forearm else None)
                src = np.arange(n_in, dtype=float)
                source_index = np.interp(idx, src, source_index) if source_index is not None else idx
                if limb_thetas is not None:
                    lt = np.asarray(limb_thetas, dtype=float)
                    limb_thetas = np.stack([np.interp(idx, src, lt[:, j]) for j in range(lt.shape[1])],
                                           axis=1)
        sp = P.sampler
        if max_samples or time_budget:
            sp = dataclasses.replace(sp, max_samples=max_samples or sp.max_samples,
                                     time_budget=time_budget or sp.time_budget)
        if mu is None:
            mu = base_mean_facing(wMg[:, :3, 3], standoff=sp.standoff, base_height=sp.base_height,
                                  side_sign=side_sign, yaw_offset=sp.yaw_offset,
                                  min_standoff=sp.min_standoff, max_reach=sp.max_reach)
        factory = None
        if P.check_collisions:
            static = scene.static if scene is not None else CapsuleSet.empty()
            limb = scene.limb if scene is not None and scene.upper_arm is not None else None
            boxes = scene.boxes if scene is not None else ()
            sweep = scene.sweep() if scene is not None else None

            def factory(wMb: np.ndarray) -> RobotCollisionChecker:
                return RobotCollisionChecker(panda, wMb, static, limb, P.collision, boxes, sweep)
        options = [panda.eMg]
        if P.symmetric_grasp:
            options.append(pose_from_xyz_rpy((0.0, 0.0, 0.0), (0.0, 0.0, np.pi)) @ panda.eMg)
        res = sample_base_pose(panda, wMg, mu, sp, self.solver, factory, seed, q_seed, options)
        t_sample = time.perf_counter() - t0
        if not res.success:
            err = UnreachableError(res.message)
            err.result = res
            raise err
        panda = panda.with_hand_to_grasp(res.eMg)
        Q = res.ik.q
        # Independent re-measurement of the accuracy by forward kinematics.
        d = self._data
        errs = [pose_errors(res.wMb @ panda.grasp_pose(q, d), T) for q, T in zip(Q, wMg)]
        ep = max(e[0] for e in errs)
        er = max(e[1] for e in errs)
        G = np.array([panda.grasp_pose(q, d)[:3, 3] for q in Q])
        angles = np.array([pose_errors(wMg[k], wMg[k + 1])[1] for k in range(len(wMg) - 1)])
        traj = time_parameterize(Q, self.panda.dq_max, P.timing, grasp_positions=G,
                                 grasp_angles=angles if len(angles) else None,
                                 grasp_speed_fn=lambda Qs, DQs: self.grasp_speeds(Qs, DQs, panda),
                                 joint_names=self.panda.joint_names)
        return RobotPlanResult(
            base_pose=res.base_pose, wMb=res.wMb, eMg=panda.eMg.copy(), q=Q, trajectory=traj,
            grasp_poses=wMg, limb_thetas=limb_thetas, source_index=source_index, mu=np.asarray(mu),
            samples_tried=res.samples_tried, rejections=dict(res.rejections),
            planning_time=time.perf_counter() - t0, sampling_time=t_sample,
            max_ik_position_error=float(ep), max_ik_orientation_error=float(er),
            min_clearance=float(res.ik.min_clearance), message=res.message)

    def plan_limb(self, arm, thetas: np.ndarray, seed: Optional[int] = None,
                  densify: bool = True, **kwargs) -> RobotPlanResult:
        """Stage 3 for a limb joint path of a bioplan_safety ArmModel.

        Parameters
        ----------
        arm : bioplan_safety.biomech.model.ArmModel
        thetas : (N, 5)
            Limb joint path (the planner's output).
        seed : int, optional
        densify : bool
            Insert interpolated limb configurations so no limb joint moves more than
            ``params.max_limb_step`` between waypoints.
        **kwargs
            Passed to :meth:`plan` (mu, q_seed, max_samples, time_budget).
        """
        from bioplan_safety.biomech.model import grasp_pose_batch

        th = np.asarray(thetas, dtype=float)
        if th.ndim != 2 or th.shape[1] != 5 or len(th) < 1 or not np.all(np.isfinite(th)):
            raise InvalidArgumentError('thetas must be a finite (N, 5) array')
        if densify:
            th, idx = densify_joint_path(th, self.params.max_limb_step)
        else:
            idx = np.arange(len(th), dtype=float)
        wMg = grasp_pose_batch(arm, th)
        scene = CasualtyScene.from_arm(arm, th, self.params.other_arm_at_rest)
        kwargs.setdefault('eMg', self.hand_to_grasp(arm.side))
        return self.plan(wMg, scene=scene, seed=seed, side_sign=-arm.sign,
                         limb_thetas=th, source_index=idx, densify=False, **kwargs)

    def hand_to_grasp(self, side: str) -> np.ndarray:
        """eMg used for an arm side (the parameters' lateral tilt and grasp offset)."""
        return default_hand_to_grasp(side, self.params.lateral_tilt, self.params.grasp_offset)


def error_code_of(exc: BaseException) -> str:
    """bioplan_msgs/ErrorCodes name for an exception of the core (INTERNAL_ERROR otherwise)."""
    return exc.code if isinstance(exc, RobotCoreError) else getattr(exc, 'code', 'INTERNAL_ERROR')
