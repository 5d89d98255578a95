"""Planner node: plans biomechanically safe limb trajectories (MP + TO) and keeps them by id.

Interfaces
----------
- service ``/planner/plan_limb_trajectory`` (bioplan_msgs/PlanLimbTrajectory): start and goal
  as named poses of the scenario file or joint values, side, force model, planner, budgets,
  seed, the casualty (bioplan_msgs/CasualtyModel, :mod:`bioplan_safety.biomech.casualty`; empty = Table
  I; with an uncertainty the plan is robust over the box); answers the LimbTrajectory (joints,
  grasp poses, predicted forces and margins per waypoint, MP/TO lengths and times, the resolved
  casualty, nominal and worst-case margins) and its plan id. A robust NO_SOLUTION sets
  ``nominal_plannable``.
- service ``/planner/get_plan`` (bioplan_msgs/GetPlan): a stored plan by id.
- service ``/planner/list_scenarios`` (bioplan_msgs/ListScenarios): poses, scenarios, force
  models, planners, default scenario.

Every answer carries ``success``, ``error_code`` (bioplan_msgs/ErrorCodes) and ``message``; a bad
request (NaN, wrong length, unknown pose/model/planner/side, start or goal outside the range of
motion / in collision / force-unsafe, no solution in budget, a budget out of range) is answered
with its code and the node keeps serving; an unexpected exception is answered INTERNAL_ERROR.
When TO fails (not when it merely cannot improve) the MP path is returned with success = true
and error_code = OPTIMIZATION_FAILED.

Isolation
---------
Planning runs in a persistent worker process (:class:`plan_worker.PlanWorker`, started with the
node), never in the node: a native crash in OMPL takes only the worker.  The node kills a worker
that has not answered within ``(mp + to budget) * worker_deadline_factor +
worker_deadline_grace``.  A crash or an overrun is logged with the planner, how the worker died
and the request's start and goal; the request is then planned again with ``fallback_planner``
(+ TO) and answered success = true, error_code = PLANNER_CRASHED, the message saying what
crashed and that the fallback answered (``fallback_planner`` "" : success = false,
PLANNER_CRASHED).  Queries answer throughout; the worker is respawned at once.

Concurrency
-----------
Planning runs in its own callback group, the other two services in another, on a
MultiThreadedExecutor, so get_plan and list_scenarios answer while a plan is being computed.
One plan at a time: planning is CPU-bound (two cores, the GIL) and a queue would only make every
caller wait longer without telling them.  A plan request that arrives while another is running
is answered at once with ``BUSY`` (retry later); the running plan is not disturbed.  (The plan
service's group is reentrant so the executor can dispatch the second request to be refused;
the lock around the planner is what serialises.)

Parameters (read-only, validated at start; an invalid value stops the node with a message)
--------------------------------------------------------------------------------------------
scenario_file ("" = the packaged config/scenarios.yaml), default_side, force_model, planner,
mp_time_budget, to_time_budget [s], max_time_budget [s] (largest budget a request may ask),
min_force_margin, c_p, c_o, stall_batches, resolution_deg, to_waypoints, the limits
(SafetyLimits' fields and ranges: shoulder_force_max, elbow_force_max [N], elbow_torque_max
[N*m]; its warn_fraction is declared too and unused by planning), max_stored_plans, limb_joint_speed [rad/s] (the
nominal speed that sets time_from_start of the returned trajectory; the executor re-times it),
fallback_planner (rrtconnect; "" = none), worker_deadline_factor (1.5), worker_deadline_grace
[s] (3.0), worker_fault ("" ; drills only: "crash:<planner>" | "hang:<planner>").
"""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback
import uuid
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node

from bioplan_msgs.msg import ErrorCodes, LimbTrajectory, NamedPose as NamedPoseMsg
from bioplan_msgs.msg import Scenario as ScenarioMsg
from bioplan_msgs.srv import GetPlan, ListScenarios, PlanLimbTrajectory
from bioplan_safety import names
from bioplan_safety.ros.convert import joint_trajectory_msg, pose_msg, reaction_forces_msg
from bioplan_safety.ros.lifecycle import run_node
from bioplan_safety.ros.services import code_value
from bioplan_safety.params import group, param
from bioplan_safety.ros.params import declare
from bioplan_safety.biomech import DEFAULT_FORCE_MODEL, FORCE_MODELS, SIDES, ArmModel, SafetyLimits
from bioplan_safety.biomech import errors as biomech_errors
from bioplan_safety.biomech.casualty import CasualtySpec, fill_msg, resolve, spec_from_msg

from .blas_threads import limit_blas_threads
from .errors import (InvalidArgumentError, PlannerCrashedError, PlannerError, UnknownPlanError,
                     UnknownSideError)
from .limb_planner import PlannerConfig, PlanResult, validate_joints
from .mp import available_planners
from .plan_worker import PlanWorker, WorkerOutcome, parse_fault
from .scenarios import ScenarioSet, load_scenarios

_DEG = math.pi / 180.0
_TO_FAILED = ('slsqp_failed', 'recheck_failed', 'error')


@dataclass(frozen=True)
class NodeParams:
    """The node's parameters (see the module docstring); defaults from the paper."""

    scenario_file: str = param(
        '', 'YAML of named poses and scenarios ("" = packaged config/scenarios.yaml)')
    default_side: str = param(
        'right', 'arm side when a request leaves it empty (right | left)', choices=SIDES)
    force_model: str = param(DEFAULT_FORCE_MODEL, 'default force distribution model',
                             choices=FORCE_MODELS)
    planner: str = param('bitstar', 'default OMPL planner')
    mp_time_budget: float = param(1.5, 'default MP wall-time budget [s]', range=(0.01, 600.0))
    to_time_budget: float = param(1.0, 'default TO wall-time budget [s]', range=(0.0, 600.0))
    max_time_budget: float = param(
        60.0, 'largest MP or TO budget a request may ask for [s]', range=(0.01, 3600.0))
    min_force_margin: float = param(
        0.0, 'required force margin, 0 = strictly below the limits (paper)', range=(0.0, 0.99))
    c_p: float = param(
        1.0, 'objective weight of the grasp position length [1/m]', range=(0.0, 100.0))
    c_o: float = param(
        1.0, 'objective weight of the grasp orientation length [1/rad]', range=(0.0, 100.0))
    stall_batches: int = param(3, 'MP early stop: batches without 1 % improvement', range=(0, 1000))
    resolution_deg: float = param(
        1.0, 'edge check / dense re-check step per joint [deg]', range=(0.05, 10.0))
    to_waypoints: int = param(20, 'minimum number of TO waypoints', range=(3, 200))
    #: shoulder_force_max, elbow_force_max, elbow_torque_max (and warn_fraction, unused here)
    limits: SafetyLimits = group(SafetyLimits)
    max_stored_plans: int = param(
        100, 'plans kept for get_plan (oldest dropped first)', range=(1, 100000))
    limb_joint_speed: float = param(
        0.2, 'nominal joint speed for time_from_start of the limb trajectory [rad/s]',
        range=(0.001, 10.0))
    fallback_planner: str = param(
        'rrtconnect', 'planner (+ TO) used when the planning worker crashes or overruns its '
        'budget ("" = none: the request fails with PLANNER_CRASHED)')
    worker_deadline_factor: float = param(
        1.5, 'a request is killed after (mp + to budget) * this + worker_deadline_grace',
        range=(1.0, 10.0))
    worker_deadline_grace: float = param(
        3.0, "seconds added to a request's budgets before its worker is killed [s]",
        range=(0.5, 60.0))
    worker_fault: str = param(
        '', 'fault drill only: "crash:<planner>" (SIGSEGV) or "hang:<planner>" in the worker on '
        'every request with that planner; "" in operation')

    def planner_config(self) -> PlannerConfig:
        """The core's configuration (validates names and ranges)."""
        return PlannerConfig(planner=self.planner, force_model=self.force_model,
                             limits=self.limits,
                             min_force_margin=self.min_force_margin, c_p=self.c_p, c_o=self.c_o,
                             mp_time_budget=self.mp_time_budget,
                             to_time_budget=self.to_time_budget,
                             stall_batches=self.stall_batches,
                             resolution=self.resolution_deg * _DEG,
                             to_waypoints=self.to_waypoints)


class ConfigError(Exception):
    """The node's parameters or scenario file are invalid (the node does not start)."""


class PlannerNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('planner', **kwargs)
        self.params = self._declare_and_read()
        try:
            self.config = self.params.planner_config()
            if self.params.planner not in available_planners():
                raise InvalidArgumentError(f'planner {self.params.planner!r} is not available; '
                                      f'available: {", ".join(available_planners())}')
            if self.params.fallback_planner and \
                    self.params.fallback_planner not in available_planners():
                raise InvalidArgumentError(f'fallback_planner {self.params.fallback_planner!r} is not '
                                      f'available; available: {", ".join(available_planners())}')
            try:
                parse_fault(self.params.worker_fault)
            except ValueError as exc:
                raise InvalidArgumentError(str(exc)) from None
            if self.params.default_side not in SIDES:
                raise InvalidArgumentError(f'default_side must be right or left, '
                                      f'got {self.params.default_side!r}')
            self.scenarios: ScenarioSet = load_scenarios(self.params.scenario_file or None)
        except PlannerError as exc:
            raise ConfigError(str(exc)) from None
        # the default (Table I) arm per side: a request's empty casualty model resolves to it
        self.arms = {side: ArmModel.default(side) for side in SIDES}
        self._plans: OrderedDict[str, LimbTrajectory] = OrderedDict()
        self._plans_lock = threading.Lock()
        self._planning = threading.Lock()
        self._closing = False
        self._counter = 0
        self.worker = PlanWorker(self.params.worker_deadline_factor,
                                 self.params.worker_deadline_grace,
                                 fault=self.params.worker_fault,
                                 log=lambda text: self.get_logger().warn(text))
        self.worker.start()     # pre-started: a request pays only the pipe, not the imports
        self.plan_group = ReentrantCallbackGroup()
        self.query_group = MutuallyExclusiveCallbackGroup()
        self.create_service(PlanLimbTrajectory, names.PLAN_LIMB_SERVICE, self._on_plan,
                            callback_group=self.plan_group)
        self.create_service(GetPlan, names.GET_PLAN_SERVICE, self._on_get_plan,
                            callback_group=self.query_group)
        self.create_service(ListScenarios, names.LIST_SCENARIOS_SERVICE, self._on_list,
                            callback_group=self.query_group)
        self.get_logger().info(
            f'planner ready: {len(self.scenarios.poses)} poses, {len(self.scenarios.scenarios)} '
            f'scenarios from {self.scenarios.source}; default {self.params.planner} / '
            f'{self.params.force_model}, budgets MP {self.params.mp_time_budget} s + TO '
            f'{self.params.to_time_budget} s; planners: {", ".join(available_planners())}; '
            f'planning in worker process {self.worker.pid} (fallback: '
            f'{self.params.fallback_planner or "none"})')

    # ------------------------------------------------------------------------------ parameters
    def _declare_and_read(self) -> NodeParams:
        try:
            return declare(self, NodeParams)
        except Exception as exc:  # out of range, wrong type or choice given on the command line
            raise ConfigError(str(exc)) from None

    # ------------------------------------------------------------------------------ services
    def _on_plan(self, request, response):
        if not self._planning.acquire(blocking=False):
            response.success = False
            response.error_code = ErrorCodes.BUSY
            response.message = 'another plan is being computed; retry when it is done'
            return response
        t0 = time.monotonic()
        try:
            result, side, note, fell_back, casualty = self._plan(request)
            traj = self._trajectory_msg(result, self._new_id(), casualty)
            with self._plans_lock:
                self._plans[traj.plan_id] = traj
                while len(self._plans) > self.params.max_stored_plans:
                    self._plans.popitem(last=False)
            response.success = True
            response.plan_id = traj.plan_id
            response.trajectory = traj
            if fell_back:   # answered by the fallback after a crash
                response.error_code = ErrorCodes.PLANNER_CRASHED
                response.message = (f'{traj.plan_id}: {len(result.path)} waypoints from the '
                                    f'fallback {result.planner}, min force margin '
                                    f'{result.min_force_margin:.3f}')
            elif result.to_status in _TO_FAILED:
                response.error_code = ErrorCodes.OPTIMIZATION_FAILED
                response.message = f'TO failed, MP path returned: {result.to_message}'
            else:
                response.error_code = ErrorCodes.SUCCESS
                response.message = (
                    f'{traj.plan_id}: {len(result.path)} waypoints, MP '
                    f'{result.mp.position_length:.2f} m / {result.mp.orientation_length:.2f} rad '
                    f'in {result.mp.time:.2f} s, TO {result.to.position_length:.2f} m / '
                    f'{result.to.orientation_length:.2f} rad in {result.to.time:.2f} s '
                    f'({result.to_status}); min force margin {result.min_force_margin:.3f}'
                    + (f' over the casualty box (nominal {result.nominal_min_force_margin:.3f})'
                       if casualty.robust else ''))
            response.message += note
            self.get_logger().info(f'plan {traj.plan_id} ({side}, {result.force_model}, '
                                   f'{result.planner}): {response.message}')
        except PlannerError as exc:
            self._fail(response, exc.code, exc.message)
            response.nominal_plannable = bool(exc.nominal_plannable)
        except biomech_errors.InvalidArgumentError as exc:   # the casualty model (names the field)
            self._fail(response, exc.code, exc.message)
        except Exception as exc:  # a bug: say what, keep serving
            self.get_logger().error(f'plan request failed unexpectedly:\n{traceback.format_exc()}')
            code = getattr(exc, 'code', 'INTERNAL_ERROR')
            self._fail(response, code if hasattr(ErrorCodes, str(code)) else 'INTERNAL_ERROR',
                       f'{type(exc).__name__}: {exc}')
        finally:
            self._planning.release()
        if not response.success:
            self.get_logger().warn(f'plan request refused after {time.monotonic() - t0:.2f} s: '
                                   f'{response.message}')
        return response

    def _fail(self, response, code: str, message: str) -> None:
        response.success = False
        response.error_code = code_value(code)
        response.message = f'{code}: {message}'

    def _on_get_plan(self, request, response):
        with self._plans_lock:
            traj = self._plans.get(request.plan_id)
        if traj is None:
            self._fail(response, UnknownPlanError.code,
                       f'no stored plan {request.plan_id!r} ({len(self._plans)} stored)')
            return response
        response.success = True
        response.error_code = ErrorCodes.SUCCESS
        response.message = ''
        response.trajectory = traj
        return response

    def _on_list(self, request, response):
        side = self.params.default_side
        ss = self.scenarios
        response.poses = [NamedPoseMsg(name=p.name, description=p.description, side=side,
                                       joint_names=list(ss.joint_names),
                                       positions=[float(v) for v in p.positions])
                          for p in ss.poses.values()]
        response.scenarios = [ScenarioMsg(name=s.name, description=s.description,
                                          start_pose=s.start, goal_pose=s.goal)
                              for s in ss.scenarios.values()]
        response.force_models = list(FORCE_MODELS)
        response.planners = available_planners()
        response.default_scenario = ss.default_scenario
        response.success = True
        response.error_code = ErrorCodes.SUCCESS
        response.message = (f'{len(response.poses)} poses (valid on both sides), '
                            f'{len(response.scenarios)} scenarios')
        return response

    # ------------------------------------------------------------------------------ planning
    def _budget(self, value: float, default: float, what: str) -> float:
        if not math.isfinite(value) or value < 0.0:
            raise InvalidArgumentError(f'{what} must be >= 0 (0 = node default), got {value}')
        if value > self.params.max_time_budget:
            raise InvalidArgumentError(f'{what} {value} s exceeds max_time_budget '
                                  f'{self.params.max_time_budget} s')
        return default if value == 0.0 else float(value)

    def _joints(self, name: str, values, what: str) -> np.ndarray:
        if name:
            return self.scenarios.pose(name).theta
        return validate_joints(values, len(self.scenarios.joint_names), f'{what}_joints')

    def _plan(self, req) -> tuple[PlanResult, str, str, bool, CasualtySpec]:
        side = req.side or self.params.default_side
        if side not in SIDES:
            raise UnknownSideError(f'unknown side {req.side!r}; expected right or left')
        arm, casualty = resolve(spec_from_msg(req.casualty), side, self.arms[side])
        start = self._joints(req.start_pose, req.start_joints, 'start')
        goal = self._joints(req.goal_pose, req.goal_joints, 'goal')
        config = self.config.with_overrides(
            force_model=req.force_model or None, planner=req.planner or None,
            mp_time_budget=self._budget(req.mp_time_budget, self.config.mp_time_budget,
                                        'mp_time_budget'),
            to_time_budget=self._budget(req.to_time_budget, self.config.to_time_budget,
                                        'to_time_budget'),
            mass_uncertainty=casualty.mass_uncertainty,
            length_uncertainty=casualty.length_uncertainty)
        seed = int(req.seed) if req.seed >= 0 else None
        note = ''
        if req.start_pose and len(req.start_joints):
            note += ' (start_joints ignored: start_pose given)'
        if req.goal_pose and len(req.goal_joints):
            note += ' (goal_joints ignored: goal_pose given)'
        result, crash_note = self._plan_isolated(arm, start, goal, config, seed)
        return (result, side, crash_note + note + f'; casualty: {casualty.describe()}',
                bool(crash_note), casualty)

    def _plan_isolated(self, arm: ArmModel, start, goal, config: PlannerConfig, seed):
        """Plan in the worker; on a crash or overrun, once more with the fallback planner.

        Returns ``(PlanResult, note)``; ``note`` is '' or says what crashed and which planner
        answered.  Raises PlannerError (the worker's typed errors, or PLANNER_CRASHED when
        no planner could answer).
        """
        out = self.worker.plan(arm, start, goal, config, seed)
        if out.status in ('ok', 'error', 'exception'):
            return self._unwrap(out), ''
        what = (f'{config.planner} {"crashed" if out.status == "crashed" else "overran its budget"}'
                f' ({out.message}) on start {np.round(start, 4).tolist()} goal '
                f'{np.round(goal, 4).tolist()} ({arm.side})')
        self.get_logger().error(f'planning worker: {what}')
        fb = self.params.fallback_planner
        if self._closing or not fb or fb == config.planner.lower():
            raise PlannerCrashedError(f'{what}; no fallback planner' + (
                '' if fb else ' configured (fallback_planner "")'))
        fb_config = config.with_overrides(planner=fb, to_enabled=True)
        out2 = self.worker.plan(arm, start, goal, fb_config, seed)
        if out2.status in ('crashed', 'hung'):
            raise PlannerCrashedError(f'{what}; the fallback {fb} failed too ({out2.message})')
        try:
            result = self._unwrap(out2)
        except PlannerError as exc:
            raise PlannerCrashedError(f'{what}; the fallback {fb} + TO answered {exc.code}: '
                                 f'{exc.message}') from None
        return result, f' [{what}; answered by the fallback {fb} + TO]'

    @staticmethod
    def _unwrap(out: WorkerOutcome) -> PlanResult:
        if out.status == 'ok':
            return out.result
        if out.status == 'error':
            err = PlannerError(out.message, out.code)
            err.nominal_plannable = out.nominal_plannable
            raise err
        raise RuntimeError(f'planning worker raised:\n{out.message}')

    def _new_id(self) -> str:
        self._counter += 1
        return f'limb-{self._counter:04d}-{uuid.uuid4().hex[:8]}'

    def _trajectory_msg(self, r: PlanResult, plan_id: str,
                        casualty: CasualtySpec) -> LimbTrajectory:
        stamp = self.get_clock().now().to_msg()
        msg = LimbTrajectory()
        msg.header.stamp = stamp
        msg.header.frame_id = names.WORLD_FRAME
        msg.plan_id = plan_id
        msg.side = r.side
        msg.force_model = r.force_model
        msg.planner = r.planner
        steps = np.max(np.abs(np.diff(r.path, axis=0)), axis=1) if len(r.path) > 1 else []
        times = np.concatenate([[0.0], np.cumsum(steps) / self.params.limb_joint_speed])
        msg.trajectory = joint_trajectory_msg(r.joint_names, times, r.path,
                                              frame_id=names.WORLD_FRAME)
        msg.trajectory.header.stamp = stamp
        msg.grasp_poses = [pose_msg(T) for T in r.grasp_poses]
        rx = r.reactions
        msg.predicted_forces = [
            reaction_forces_msg(rx[i], r.force_model, stamp=stamp, frame_id=names.WORLD_FRAME,
                                axis=rx.elbow_torque_axis[i])
            for i in range(len(r.path))]
        msg.force_margins = [float(m) for m in r.force_margins]
        msg.min_force_margin = float(r.min_force_margin)
        msg.mp_position_length = float(r.mp.position_length)
        msg.mp_orientation_length = float(r.mp.orientation_length)
        msg.mp_time = float(r.mp.time)
        msg.to_position_length = float(r.to.position_length)
        msg.to_orientation_length = float(r.to.orientation_length)
        msg.to_time = float(r.to.time)
        msg.to_improved = bool(r.to_improved)
        msg.to_message = f'{r.to_status}: {r.to_message}'
        fill_msg(msg.casualty, casualty)
        msg.nominal_min_force_margin = float(r.nominal_min_force_margin)
        msg.robust_min_force_margin = float(r.robust_min_force_margin)
        return msg

    def shutdown(self) -> None:
        """Make a running plan stop at its next check (MP fails, TO keeps the MP path)."""
        self._closing = True
        self.worker.close()


def main(args=None) -> int:
    limit_blas_threads(1)   # tiny matrices: OpenBLAS threads only spin (see blas_threads)
    return run_node('planner', PlannerNode, lambda: MultiThreadedExecutor(num_threads=3),
                    (ConfigError,), args)


if __name__ == '__main__':
    sys.exit(main())
