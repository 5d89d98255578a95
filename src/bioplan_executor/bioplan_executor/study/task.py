"""One study task -> one result row (ROS-free, a pure function of its inputs and settings).

The limb is planned exactly as the planner node plans it: :func:`limb_planner.plan_limb_path`
(MP + TO + the planner's dense re-check) with a :class:`PlannerConfig` built from the study's
settings; only the arm differs: :meth:`ArmModel.from_anthropometry` of the task's person (de
Leva's fractions) instead of the node's Table I arm.  As the node does, a TO failure keeps the
MP path: success with error code OPTIMIZATION_FAILED.  The returned path is then re-checked
independently at <= 1 degree per joint (range of motion, collision, force model), which also
names the constraint that sets the minimum margin.

The tightest constraint (column ``tightest``), one of :data:`CONSTRAINTS`:

- success: the force limit that sets the path's minimum margin (shoulder_force, elbow_force,
  elbow_torque);
- START_INVALID / GOAL_INVALID: what makes that configuration invalid, checked in the
  planner's order (rom, collision, then the force limit that fails: shoulder_force, elbow_force,
  elbow_torque, ill_posed for a divergent paper model);
- NO_SOLUTION: a probe of the tube around the direct joint path from start to goal
  (:data:`PROBE_SAMPLES` configurations: uniform along the line, Gaussian off it with
  :data:`PROBE_SIGMA` per joint, clipped to the range of motion, seeded by the task's seed): the
  constraint that alone rejects the most of them (the one whose relaxation would free the most
  space), else the one violated most often.  It is a diagnosis of where the free space ends,
  not a proof of what the planner ran into.
"""

from __future__ import annotations

import math
import os
import socket
import time
import traceback

import numpy as np

from bioplan_safety.biomech import (LIMIT_NAMES, ArmModel, CollisionModel, SafetyLimits,
                                    evaluate_safety, evaluate_safety_batch)

from bioplan_planner.errors import PlannerError
from bioplan_planner.limb_planner import PlannerConfig, plan_limb_path
from bioplan_planner.objective import dense_path

__all__ = ['run_task', 'make_arm', 'planner_config', 'CONSTRAINTS', 'ROW_FIELDS']

_DEG = math.pi / 180.0
#: TO statuses the planner node reports as OPTIMIZATION_FAILED (MP path returned).
TO_FAILED = ('slsqp_failed', 'recheck_failed', 'error')
CONSTRAINTS = ('shoulder_force', 'elbow_force', 'elbow_torque', 'ill_posed', 'collision', 'rom')
PROBE_SAMPLES = 400
PROBE_SIGMA = 0.25   # [rad]

#: Column order of a row (the Parquet schema lives in :mod:`.store`).
ROW_FIELDS = (
    'task_id', 'key', 'sex', 'body_mass_kg', 'height_m', 'mass_percentile', 'height_percentile',
    'side', 'scenario', 'force_model', 'limits', 'shoulder_force_max', 'elbow_force_max',
    'elbow_torque_max', 'seed', 'planner', 'upper_mass_kg', 'fore_mass_kg', 'upper_length_m',
    'fore_length_m', 'success', 'limb_success', 'error_code', 'message', 'tightest',
    'min_force_margin', 'min_clearance_m', 'recheck_valid', 'mp_pos_len_m', 'mp_ori_len_rad',
    'to_pos_len_m', 'to_ori_len_rad', 'mp_cost', 'to_cost', 'lower_bound', 'to_status',
    'mp_time_s', 'to_time_s', 'plan_time_s', 'robot_enabled', 'robot_success',
    'robot_error_code', 'robot_time_s', 'robot_samples', 'robot_ik_error_m', 'task_time_s',
    'host', 'worker_pid', 'finished_at')

_ROBOT_PLANNERS: dict = {}


def make_arm(task: dict) -> ArmModel:
    """The task's arm: de Leva's fractions of its body mass, height and sex."""
    return ArmModel.from_anthropometry(task['body_mass_kg'], task['height_m'], task['sex'],
                                       task['side'])


def planner_config(task: dict, settings: dict) -> PlannerConfig:
    """The PlannerConfig of a task: the study's planner settings, its force model and limits."""
    limits = SafetyLimits(task['shoulder_force_max'], task['elbow_force_max'],
                          task['elbow_torque_max'])
    return PlannerConfig().with_overrides(force_model=task['force_model'], limits=limits,
                                          **settings.get('planner', {}))


def _violations(arm: ArmModel, cm: CollisionModel, thetas: np.ndarray, cfg: PlannerConfig):
    """(N, len(CONSTRAINTS)) bool: which constraints each configuration violates."""
    lo, hi = np.asarray(arm.lower), np.asarray(arm.upper)
    v = np.zeros((len(thetas), len(CONSTRAINTS)), bool)
    v[:, 5] = ~np.all((thetas >= lo - 1e-12) & (thetas <= hi + 1e-12), axis=1)
    v[:, 4] = [not cm.is_collision_free(t) for t in thetas]
    sb = evaluate_safety_batch(arm, thetas, cfg.force_model, cfg.limits,
                               ground_tolerance=cfg.ground_tolerance)
    lim = np.array([cfg.limits.shoulder_force_max, cfg.limits.elbow_force_max,
                    cfg.limits.elbow_torque_max])
    ratio = sb.values / lim
    wp = sb.reactions.well_posed
    v[:, 0:3] = wp[:, None] & (1.0 - ratio <= cfg.min_force_margin)
    v[:, 3] = ~wp & ~sb.safe
    return v


def _endpoint_constraint(arm, cm, theta, cfg) -> str:
    """The first failing constraint of one configuration, in the planner's order."""
    v = _violations(arm, cm, np.asarray(theta, float)[None], cfg)[0]
    for name in ('rom', 'collision'):
        if v[CONSTRAINTS.index(name)]:
            return name
    s = evaluate_safety(arm, theta, cfg.force_model, cfg.limits,
                        ground_tolerance=cfg.ground_tolerance)
    return s.limiting


def _probe_constraint(arm, cm, start, goal, cfg, seed: int) -> str:
    """The constraint that blocks the tube around the direct path (see the module docstring)."""
    rng = np.random.default_rng(1000003 + seed)
    s = rng.uniform(0.0, 1.0, PROBE_SAMPLES)[:, None]
    th = start + s * (goal - start) + rng.normal(0.0, PROBE_SIGMA, (PROBE_SAMPLES, len(start)))
    th = np.clip(th, np.asarray(arm.lower), np.asarray(arm.upper))
    v = _violations(arm, cm, th, cfg)
    if not v.any():
        return 'none'
    sole = v & (v.sum(axis=1) == 1)[:, None]
    counts = sole.sum(axis=0) if sole.any() else v.sum(axis=0)
    return CONSTRAINTS[int(np.argmax(counts))]


def _recheck(arm, cm, path, cfg):
    """Independent dense re-check at <= 1 deg: (valid, min margin, limit at the min margin)."""
    dense = dense_path(path, 1.0 * _DEG)
    v = _violations(arm, cm, dense, cfg)
    sb = evaluate_safety_batch(arm, dense, cfg.force_model, cfg.limits,
                               ground_tolerance=cfg.ground_tolerance)
    i = int(np.argmin(sb.margin))
    return not bool(v.any()), float(sb.margin[i]), LIMIT_NAMES[int(sb.limiting[i])]


def _robot_planner(settings: dict):
    from bioplan_executor.robot.planner import RobotPlanner   # Pinocchio: loaded only when used
    key = 'default'
    if key not in _ROBOT_PLANNERS:
        _ROBOT_PLANNERS[key] = RobotPlanner()
    return _ROBOT_PLANNERS[key]


def run_task(task: dict, settings: dict) -> dict:
    """Plan one task; return its row (every :data:`ROW_FIELDS` key).

    Never raises for a planning outcome: a refused or failed plan is a row with
    ``success = False`` and its error code; an unexpected exception is a row with
    INTERNAL_ERROR and the exception in ``message``.
    """
    t0 = time.perf_counter()
    row = {k: None for k in ROW_FIELDS}
    for k in ('task_id', 'key', 'sex', 'body_mass_kg', 'height_m', 'mass_percentile',
              'height_percentile', 'side', 'scenario', 'force_model', 'limits',
              'shoulder_force_max', 'elbow_force_max', 'elbow_torque_max', 'seed'):
        row[k] = task[k]
    robot = settings.get('robot', {})
    row.update(host=socket.gethostname(), worker_pid=os.getpid(), success=False,
               limb_success=False, robot_enabled=bool(robot.get('enabled')), message='')
    try:
        arm = make_arm(task)
        cfg = planner_config(task, settings)
        row.update(planner=cfg.planner, upper_mass_kg=arm.upper_mass, fore_mass_kg=arm.fore_mass,
                   upper_length_m=arm.upper_length, fore_length_m=arm.fore_length)
        start, goal = np.asarray(task['start'], float), np.asarray(task['goal'], float)
        cm = CollisionModel(arm, contact_tolerance=cfg.contact_tolerance)
        t1 = time.perf_counter()
        try:
            r = plan_limb_path(arm, start, goal, cfg, seed=int(task['seed']))
        except PlannerError as exc:
            row.update(error_code=exc.code, message=exc.message,
                       plan_time_s=time.perf_counter() - t1)
            if exc.code == 'START_INVALID':
                row['tightest'] = _endpoint_constraint(arm, cm, start, cfg)
            elif exc.code == 'GOAL_INVALID':
                row['tightest'] = _endpoint_constraint(arm, cm, goal, cfg)
            elif exc.code == 'NO_SOLUTION':
                row['tightest'] = _probe_constraint(arm, cm, start, goal, cfg, int(task['seed']))
        else:
            valid, margin, limiting = _recheck(arm, cm, r.path, cfg)
            row.update(
                limb_success=True, success=True,
                error_code='OPTIMIZATION_FAILED' if r.to_status in TO_FAILED else 'SUCCESS',
                message=r.to_message if r.to_status in TO_FAILED else '',
                tightest=limiting, min_force_margin=margin, min_clearance_m=r.min_clearance,
                recheck_valid=valid, mp_pos_len_m=r.mp.position_length,
                mp_ori_len_rad=r.mp.orientation_length, to_pos_len_m=r.to.position_length,
                to_ori_len_rad=r.to.orientation_length, mp_cost=r.mp.cost, to_cost=r.to.cost,
                lower_bound=r.lower_bound, to_status=r.to_status, mp_time_s=r.mp.time,
                to_time_s=r.to.time, plan_time_s=r.total_time)
            if row['robot_enabled']:
                _robot_side(row, arm, r.path, int(task['seed']), robot, settings)
    except Exception as exc:   # a bug must not end the study: report it in the row
        row.update(success=False, error_code=getattr(exc, 'code', None) or 'INTERNAL_ERROR',
                   message=f'{type(exc).__name__}: {exc} | '
                           f'{traceback.format_exc(limit=3).splitlines()[-2].strip()}')
    row['task_time_s'] = time.perf_counter() - t0
    row['finished_at'] = time.time()
    return row


def _robot_side(row: dict, arm, path, seed: int, robot: dict, settings: dict) -> None:
    from bioplan_safety.robot.panda import RobotCoreError
    t = time.perf_counter()
    try:
        rr = _robot_planner(settings).plan_limb(arm, path, seed=seed,
                                                max_samples=robot.get('max_samples'),
                                                time_budget=robot.get('time_budget'))
    except RobotCoreError as exc:
        res = getattr(exc, 'result', None)
        row.update(robot_success=False, robot_error_code=exc.code, success=False,
                   robot_samples=int(res.samples_tried) if res is not None else 0,
                   message=f'robot: {exc}')
    else:
        row.update(robot_success=True, robot_error_code='SUCCESS',
                   robot_samples=int(rr.samples_tried),
                   robot_ik_error_m=float(rr.max_ik_position_error))
    row['robot_time_s'] = time.perf_counter() - t
