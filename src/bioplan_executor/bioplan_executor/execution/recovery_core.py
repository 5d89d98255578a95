"""Recovery motions while the robot holds the casualty's arm (ROS-free).

After a STOP, FAULT or cancel the robot holds the limb where it was. The motions here keep the
grasp and the base as they are: they start from the robot's current joints (no approach move),
the base pose is the one of the executed plan, and the monitor watches them like any execution.

- ``resume``: the rest of the interrupted plan, from the nearest waypoint ahead of the robot;
- ``retreat``: the executed part of the plan in reverse, to its start: configurations that were
  already checked and, up to the stop, measured safe;
- ``recover``: a new limb path (planned by the planner from the monitor's limb configuration)
  followed with the base fixed: Panda IK along it warm-started at the current joints;
- ``release``: the arm rests on the ground: the hand opens and backs away along its approach
  axis, then up, on a collision-checked path.

Admission (:func:`admit`, numbered rules, the first that applies refuses):

1. no live monitor                                                  -> NO_MONITOR
2. no live driver                                                   -> DRIVER_STALE;
   a non-finite joint position or velocity in its state (a NaN speed is no rest)
                                                                    -> SAFETY_FAULT
3. nothing held (no executed plan, or the arm was released)         -> NOT_HOLDING
4. the robot still moves                                            -> BUSY
5. (resume, retreat) the plan asked for is for the other arm        -> WRONG_SIDE
6. (resume, retreat) its base pose is not the robot's               -> BASE_MOVE_NEEDED
7. (resume) the monitor is latched: reset it first (resume runs under the plain limits; retreat
   and recover enter the monitor's recovery rule instead)           -> SAFETY_STOP / SAFETY_FAULT
8. (resume, retreat) the robot is further than ``path_tolerance`` from the plan's joint path, or
   the monitor's limb configuration further than ``limb_tolerance`` from the limb path
                                                                    -> LIMB_MISMATCH
9. (release) the arm does not rest on the ground                    -> NOT_RESTING
10. (recover) the fixed base cannot follow the new path             -> UNREACHABLE (planning)

Frames: world = casualty frame, b = panda_link0, e = hand TCP, g = grasp (aMb: pose of b in a).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from bioplan_safety.params import param
from bioplan_safety.robot.panda import PandaModel

from bioplan_safety.names import SafetyState

from bioplan_executor.errors import UnreachableError
from bioplan_executor.execution.core import ExecutionError
from bioplan_executor.robot.collision import CollisionParams, RobotCollisionChecker
from bioplan_executor.robot.ik import IKParams, IKSolver, pose_errors
from bioplan_executor.robot.planner import CasualtyScene, densify_joint_path
from bioplan_executor.robot.timing import TimedTrajectory, TimingParams, time_parameterize

__all__ = ['MODES', 'RecoveryParams', 'HeldContext', 'RecoveryObservation', 'RecoveryMotion',
           'nearest_on_path', 'admit', 'RecoveryPlanner']

MODES = ('resume', 'retreat', 'recover', 'release')


@dataclass
class RecoveryParams:
    """Tolerances and the release path.

    path_tolerance : robot joints to the plan's joint path, largest joint [rad]
    limb_tolerance : monitor's limb joints to the plan's limb path, largest joint [rad]
    base_tolerance : two base poses are the same within this [m] and [rad]
    release_retreat : the hand backs away along its approach axis by this [m]
    release_lift : then rises by this [m] (world z)
    release_step : waypoint spacing of the release path [m]
    rest_velocity : the robot is at rest below this joint speed [rad/s]
    """

    path_tolerance: float = param(0.05, 'resume/retreat: robot joints to the plan path, largest '
                                  'joint [rad]', range=(0.0, 1e9))
    limb_tolerance: float = param(0.1, "resume/retreat: monitor's limb joints to the limb path "
                                  '[rad]', range=(0.0, 1e9))
    base_tolerance: float = param(1e-3, 'same base pose within this [m, rad]', range=(0.0, 1e9))
    release_retreat: float = param(0.10, 'release: back the hand away along its approach axis by '
                                   'this [m]', range=(0.0, 1e9))
    release_lift: float = param(0.10, 'release: then raise it by this [m]', range=(0.0, 1e9))
    release_step: float = 0.01
    rest_velocity: float = 0.05

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> 'RecoveryParams':
        """Return self if every value is admissible, else raise (naming the value)."""
        for name in ('path_tolerance', 'limb_tolerance', 'base_tolerance', 'release_step',
                     'rest_velocity'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ExecutionError('INVALID_ARGUMENT', f'recovery.{name} must be > 0, got {v}')
        for name in ('release_retreat', 'release_lift'):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 0.5):
                raise ExecutionError('INVALID_ARGUMENT', f'recovery.{name} must be in [0, 0.5] m')
        return self


@dataclass
class HeldContext:
    """What the robot holds: the plan it executed (or followed last) and its frames.

    plan_id, side : the plan and the arm held
    wMb, eMg : base pose in the world and the hand-to-grasp transform (4x4)
    robot_path : (N, 7) the plan's Panda joint waypoints (plan joint order)
    limb_path : (M, 5) the plan's limb waypoints
    joint_names : the Panda joint names of robot_path's columns
    arm : the ArmModel (casualty) the plan was made for; recovery plans keep it
    """

    plan_id: str
    side: str
    wMb: np.ndarray
    eMg: np.ndarray
    robot_path: np.ndarray
    limb_path: np.ndarray
    joint_names: tuple = ()
    arm: object = None


@dataclass
class RecoveryObservation:
    """What admission looks at: the monitor, the driver, the limb."""

    monitor_live: bool
    driver_live: bool
    q: Optional[np.ndarray]
    dq: Optional[np.ndarray]
    safety_state: Optional[int] = None
    safety_reason: str = ''
    limb_joints: Optional[np.ndarray] = None     # the monitor's reconstruction
    ground_supported: bool = False               # the monitor's measured ground-support flag


@dataclass
class RecoveryMotion:
    """A recovery trajectory: it starts at the measured joints, at rest."""

    mode: str
    trajectory: TimedTrajectory
    planning_time: float
    start_index: float = 0.0                         # position on the plan's path (resume/retreat)
    limb_path: Optional[np.ndarray] = None           # recover: the new limb path (densified)
    details: dict = field(default_factory=dict)


def nearest_on_path(P: np.ndarray, x: np.ndarray) -> tuple[float, float]:
    """(s, distance): the point of the polyline P (N, n) nearest to x, as a fractional waypoint
    index, and its largest-joint distance to x."""
    P = np.asarray(P, dtype=float)
    x = np.asarray(x, dtype=float)
    if len(P) == 1:
        return 0.0, float(np.max(np.abs(P[0] - x)))
    A, B = P[:-1], P[1:]
    d = B - A
    n2 = np.einsum('ij,ij->i', d, d)
    s = np.where(n2 > 1e-18, np.einsum('ij,ij->i', x - A, d) / np.maximum(n2, 1e-18), 0.0)
    s = np.clip(s, 0.0, 1.0)
    closest = A + s[:, None] * d
    gap = np.max(np.abs(closest - x), axis=1)
    k = int(np.argmin(gap))
    return k + float(s[k]), float(gap[k])


def _same_pose(A: np.ndarray, B: np.ndarray, tol: float) -> bool:
    dp, dr = pose_errors(np.asarray(A, float), np.asarray(B, float))
    return dp <= tol and dr <= tol


def admit(mode: str, ctx: Optional[HeldContext], obs: RecoveryObservation,
          params: RecoveryParams, plan: Optional[HeldContext] = None) -> Optional[tuple[float, float]]:
    """Refuse (raise ExecutionError) by the numbered rules of the module docstring.

    ``plan``: the plan asked for (resume/retreat; None: the held one). Returns, for resume and
    retreat, (s, distance) of the robot on the plan's joint path; None otherwise.
    """
    if mode not in MODES:
        raise ExecutionError('INVALID_ARGUMENT', f'unknown recovery mode {mode!r} (one of {MODES})')
    if not obs.monitor_live:                                             # 1
        raise ExecutionError('NO_MONITOR', 'no live safety monitor: a recovery moves the held arm '
                             'and needs one; start the safety_monitor, then ask again')
    if not obs.driver_live or obs.q is None:                             # 2
        raise ExecutionError('DRIVER_STALE', 'no live robot state: check the driver')
    if not np.all(np.isfinite(obs.q)) or (obs.dq is not None and not np.all(np.isfinite(obs.dq))):
        raise ExecutionError('SAFETY_FAULT', 'the driver reports non-finite joint positions or '
                             'velocities: check the driver, then ask again')
    if ctx is None:                                                      # 3
        raise ExecutionError('NOT_HOLDING', 'the robot holds no limb (nothing executed, or the arm '
                             'was released): plan and execute instead')
    if obs.dq is not None and float(np.max(np.abs(obs.dq))) > params.rest_velocity:   # 4
        raise ExecutionError('BUSY', 'the robot is moving: wait until it holds still')
    target = plan or ctx
    if mode in ('resume', 'retreat'):
        if target.side != ctx.side:                                      # 5
            raise ExecutionError('WRONG_SIDE', f'plan {target.plan_id} is for the {target.side} arm '
                                 f'but the robot holds the {ctx.side} arm: use recover --to POSE')
        if not _same_pose(target.wMb, ctx.wMb, params.base_tolerance):   # 6
            raise ExecutionError('BASE_MOVE_NEEDED', f'plan {target.plan_id} needs another base pose; '
                                 'the base does not move while the arm is held: use recover --to '
                                 'POSE (fixed base), or release the arm first')
    if mode == 'resume' and obs.safety_state in (SafetyState.STOP, SafetyState.FAULT):   # 7
        name = 'SAFETY_STOP' if obs.safety_state == SafetyState.STOP else 'SAFETY_FAULT'
        raise ExecutionError(name, f'the monitor is latched ({obs.safety_reason or name}): reset it '
                             'before resuming, or retreat / recover, which run under the recovery rule')
    if mode in ('resume', 'retreat'):                                    # 8
        s, gap = nearest_on_path(target.robot_path, obs.q)
        if gap > params.path_tolerance:
            raise ExecutionError('LIMB_MISMATCH', f'the robot is {gap:.3f} rad from the path of plan '
                                 f'{target.plan_id} (tolerance {params.path_tolerance:.3f} rad): '
                                 'use recover --to POSE from where it is')
        if obs.limb_joints is not None and len(obs.limb_joints) == 5:
            _, limb_gap = nearest_on_path(target.limb_path, obs.limb_joints)
            if limb_gap > params.limb_tolerance:
                raise ExecutionError('LIMB_MISMATCH', f'the limb is {math.degrees(limb_gap):.1f} deg '
                                     f'from the limb path of plan {target.plan_id} (tolerance '
                                     f'{math.degrees(params.limb_tolerance):.1f} deg): use '
                                     'recover --to POSE from where it is')
        return s, gap
    if mode == 'release' and not obs.ground_supported:                   # 9
        raise ExecutionError('NOT_RESTING', 'the arm is not resting on the ground: the hand may '
                             'not let go; retreat or recover --to a pose on the ground first')
    return None


class RecoveryPlanner:
    """Builds the recovery trajectories (one per thread: it owns an IK solver).

    Parameters
    ----------
    panda : PandaModel
    params : RecoveryParams
    timing, ik, collision : the stage-3 parameters the motions are timed and checked with
    """

    def __init__(self, panda: PandaModel, params: Optional[RecoveryParams] = None,
                 timing: Optional[TimingParams] = None, ik: Optional[IKParams] = None,
                 collision: Optional[CollisionParams] = None, check_collisions: bool = True,
                 max_limb_step: float = 0.05):
        self.panda = panda
        self.params = params or RecoveryParams()
        self.timing = timing or TimingParams()
        self.collision = collision or CollisionParams()
        self.check_collisions = check_collisions
        self.max_limb_step = float(max_limb_step)
        self.solver = IKSolver(panda, ik)
        self._data = panda.create_data()

    def retime(self, Q: np.ndarray, eMg: np.ndarray, joint_names: Sequence[str]) -> TimedTrajectory:
        """Quasi-static timing of a joint path (the grasp speed limits of stage 3)."""
        panda = self.panda.with_hand_to_grasp(eMg)
        d = self._data

        def grasp_speeds(Qs, DQs):
            lin, ang = np.empty(len(Qs)), np.empty(len(Qs))
            for i, (q, dq) in enumerate(zip(Qs, DQs)):
                v = panda.grasp_jacobian(q, d) @ dq
                lin[i], ang[i] = np.linalg.norm(v[:3]), np.linalg.norm(v[3:])
            return lin, ang
        G = np.array([panda.grasp_pose(q, d)[:3, 3] for q in Q])
        return time_parameterize(Q, self.panda.dq_max, self.timing, grasp_positions=G,
                                 grasp_speed_fn=grasp_speeds, joint_names=tuple(joint_names))

    def along_plan(self, mode: str, ctx: HeldContext, q_now: np.ndarray, s: float) -> RecoveryMotion:
        """resume (the waypoints ahead of s) or retreat (those behind, reversed, to the start)."""
        t0 = time.perf_counter()
        P = np.asarray(ctx.robot_path, dtype=float)
        eps = 1e-6
        if mode == 'resume':
            rest = P[int(math.floor(s + eps)) + 1:]
        else:
            rest = P[:int(math.ceil(s - eps))][::-1]
        if len(rest) == 0:
            end = 'end' if mode == 'resume' else 'start'
            raise ExecutionError('INVALID_ARGUMENT', f'the robot is already at the plan\'s {end}')
        Q = np.vstack([q_now, rest])
        traj = self.retime(Q, ctx.eMg, ctx.joint_names or self.panda.joint_names)
        return RecoveryMotion(mode, traj, time.perf_counter() - t0, start_index=s,
                              details={'waypoints_left': len(rest)})

    def recover(self, ctx: HeldContext, q_now: np.ndarray, arm, limb_path: np.ndarray) -> RecoveryMotion:
        """Fixed-base Panda IK along a new limb path that starts at the current limb.

        Raises
        ------
        UnreachableError
            The fixed base cannot follow it (IK, joint limits, continuity or collision).
        ExecutionError
            LIMB_MISMATCH when the path's first grasp needs other robot joints than the current.
        """
        from bioplan_safety.biomech.model import grasp_pose_batch
        from bioplan_executor.robot.ik import tcp_targets_from_grasp_path

        t0 = time.perf_counter()
        th, _ = densify_joint_path(np.asarray(limb_path, dtype=float), self.max_limb_step)
        wMg = grasp_pose_batch(arm, th)
        bMe = tcp_targets_from_grasp_path(wMg, ctx.wMb, ctx.eMg)
        panda = self.panda.with_hand_to_grasp(ctx.eMg)
        checker = None
        if self.check_collisions:
            scene = CasualtyScene.from_arm(arm, th)
            checker = RobotCollisionChecker(panda, ctx.wMb, scene.static, scene.limb,
                                            self.collision, scene.boxes, scene.sweep())
        res = self.solver.solve_path(bMe, q_seed=np.asarray(q_now, float), collision_fn=checker)
        if not res.success:
            raise UnreachableError(f'the fixed base cannot follow the recovery path: {res.message} '
                                   '(try another goal pose; a base move needs the arm released)')
        Q = res.q
        jump = float(np.max(np.abs(Q[0] - q_now)))
        if jump > self.params.path_tolerance:
            raise ExecutionError('LIMB_MISMATCH', f'the recovery path starts {jump:.3f} rad from the '
                                 'robot\'s joints: the limb is not where the monitor reconstructs it')
        Q = np.vstack([q_now, Q[1:]]) if len(Q) > 1 else np.vstack([q_now, Q])
        traj = self.retime(Q, ctx.eMg, ctx.joint_names or self.panda.joint_names)
        return RecoveryMotion('recover', traj, time.perf_counter() - t0, limb_path=th,
                              details={'robot_path': Q})

    def release(self, ctx: HeldContext, q_now: np.ndarray, arm,
                limb_theta: np.ndarray) -> RecoveryMotion:
        """Back the open hand away along its approach axis, then up, checked against the casualty
        (the limb lying at ``limb_theta``), the ground and the platform.

        Raises
        ------
        UnreachableError
            No collision-free IK along the back-away path.
        """
        t0 = time.perf_counter()
        p = self.params
        d = self._data
        bMe0 = np.array(self.panda.tcp_pose(np.asarray(q_now, float), d), dtype=float)
        approach = bMe0[:3, 2]                           # TCP z: the hand's approach axis (base)
        up = ctx.wMb[:3, :3].T @ np.array([0.0, 0.0, 1.0])   # world up in base axes
        offsets = []
        n1 = max(1, int(math.ceil(p.release_retreat / p.release_step)))
        for k in range(1, n1 + 1):
            offsets.append(-approach * p.release_retreat * k / n1)
        n2 = max(1, int(math.ceil(p.release_lift / p.release_step))) if p.release_lift > 0 else 0
        for k in range(1, n2 + 1):
            offsets.append(-approach * p.release_retreat + up * p.release_lift * k / n2)
        targets = [bMe0.copy()]
        for off in offsets:
            T = bMe0.copy()
            T[:3, 3] += off
            targets.append(T)
        bMe = np.array(targets)
        checker = None
        if self.check_collisions:
            th = np.asarray(limb_theta, dtype=float)[None, :]
            scene = CasualtyScene.from_arm(arm, th)
            checker = RobotCollisionChecker(self.panda, ctx.wMb, scene.static,
                                            lambda k: scene.limb(0), self.collision, scene.boxes,
                                            scene.sweep())
        res = self.solver.solve_path(bMe, q_seed=np.asarray(q_now, float), collision_fn=checker)
        if not res.success:
            raise UnreachableError(f'no checked path to back the hand away: {res.message}')
        Q = np.vstack([q_now, res.q[1:]])
        traj = self.retime(Q, ctx.eMg, ctx.joint_names or self.panda.joint_names)
        return RecoveryMotion('release', traj, time.perf_counter() - t0)
