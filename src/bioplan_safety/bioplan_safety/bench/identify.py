"""Identification benchmark: how fast and how well the monitor weighs the arm, and how early the
predictive stop comes.

Usage::

    ros2 run bioplan_safety identify_bench --json FILE [--ratios 0.6,0.8,...] [--noise 0.0,0.05]

For every default scenario (start -> goal of the planner's scenario file, interpolated in joint
space: the Fig. 4 lift is exactly that), every ratio of true to assumed segment masses (both
segments scaled, Table I assumed) and every joint-torque noise level, the measured wrench of the
true arm (the mock driver's default distribution, min_reaction) plus noise is fed at 1 kHz
through the monitor's own :class:`~bioplan_safety.monitor.casualty_tracker.CasualtyTracker` (the same
decimation and batches). Torque noise becomes wrench noise through ``pinv(J^T)`` of the Panda at
its neutral configuration (the monitor's wrench recovery), so 0.05 N*m on each joint gives the
wrench noise the monitor sees; the Panda's own configuration change along the motion is not
modelled.

Reported per run: the relative error of each mass over time (at 10 % steps of the motion) and
at mid-motion, when each became observable, and the final standard errors. Summary:
``mid_lift_mass_error_max`` is the largest relative error of either mass at mid-motion over the
grid at 0.05 N*m (runs where a mass is never observable, an arm that stays on the ground, are
counted in ``not_observable_runs`` and left out).

Predictive stop: a second grid with the shoulder limit lowered to 40 N (the end-to-end test's
setup: Table I plan, true arm heavier, the plan's own distribution, balanced, so the true force
follows the prediction) on the ``raised_to_abducted_90`` motion, whose forces peak late, when
the arm nears the ground. The lead time is the time from the predictive STOP to the moment the
true force would have crossed the limit (at the motion's timing); a crossing reached without a
stop is counted in ``predictive_stop_missed``. ``predictive_stop_lead_s_min`` is the smallest lead
over the runs that cross.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from typing import List, Optional

import numpy as np

from bioplan_safety.biomech import (DEFAULT_FORCE_MODEL, DEFAULT_TRUE_FORCE_MODEL, ArmModel,
                                    SafetyLimits, evaluate_safety_batch, solve_reactions_batch)
from bioplan_safety.monitor.casualty_tracker import CasualtyTracker, TrackerParams

__all__ = ['run', 'main']

_NS = 1_000_000_000
_DEG = math.pi / 180.0
#: joint speed of the interpolated motions [rad/s]: the Fig. 4 lift then takes 15.7 s, as long
#: as the main job's executed lift (~16 s)
JOINT_SPEED = 0.1


def _scenarios() -> List[tuple]:
    """[(name, start, goal)] of the planner's packaged scenario file (radians)."""
    import yaml
    from ament_index_python.packages import get_package_share_directory
    path = os.path.join(get_package_share_directory('bioplan_planner'), 'config', 'scenarios.yaml')
    with open(path, encoding='utf-8') as f:
        data = yaml.safe_load(f)
    scale = _DEG if data.get('units', 'deg') == 'deg' else 1.0
    poses = {k: np.asarray(v['positions'], float) * scale for k, v in data['poses'].items()}
    return [(s['name'], poses[s['start']], poses[s['goal']]) for s in data['scenarios']]


def _motion(start, goal, rate_hz=1000.0):
    """Joint-space straight line at JOINT_SPEED: (thetas (N, 5), waypoints (21, 5), times (21,))."""
    duration = float(np.max(np.abs(goal - start))) / JOINT_SPEED
    n = max(2, int(duration * rate_hz))
    s = np.linspace(0.0, 1.0, n)[:, None]
    waypoints = start + np.linspace(0.0, 1.0, 21)[:, None] * (goal - start)
    return start + s * (goal - start), waypoints, np.linspace(0.0, duration, 21)


def _wrench_noise(sigma: float, n: int, rng) -> np.ndarray:
    if sigma <= 0:
        return np.zeros((n, 6))
    from bioplan_safety.robot.panda import PandaModel
    panda = PandaModel.load()
    J = panda.zero_jacobian(panda.q_neutral, panda.create_data())
    P = np.linalg.pinv(J.T)                            # (6, 7)
    return rng.normal(0.0, sigma, (n, 7)) @ P.T


def _one(plan_arm, true_arm, thetas, waypoints, times, model_true, model_plan, limits, noise,
         rng, params) -> dict:
    w = solve_reactions_batch(true_arm, thetas, model_true).wrench + _wrench_noise(noise,
                                                                                    len(thetas), rng)
    tr = CasualtyTracker(plan_arm, waypoints, times, model_plan, limits, params)
    n = len(thetas)
    duration = times[-1]
    true_m = np.array([true_arm.upper_mass, true_arm.fore_mass])
    errors, observable_at, stop_t = [], [None, None], None
    checkpoints = {int(round(f * (n - 1))): f for f in np.linspace(0.1, 1.0, 10)}
    t0 = time.perf_counter()
    for i in range(n):
        t_s = i / 1000.0
        if tr.add(i * 1_000_000, thetas[i], w[i]):
            e = tr.estimate
            for k, ok in enumerate((e.upper_observable, e.fore_observable)):
                if ok and observable_at[k] is None:
                    observable_at[k] = t_s
            if stop_t is None and tr.level == 2:
                stop_t = t_s
        if i in checkpoints:
            e = tr.estimate
            m = np.array([e.upper_mass, e.fore_mass])
            rel = np.abs(m - true_m) / true_m
            errors.append({'fraction': round(checkpoints[i], 2), 't_s': t_s,
                           'upper_rel_error': None if not math.isfinite(rel[0]) else float(rel[0]),
                           'fore_rel_error': None if not math.isfinite(rel[1]) else float(rel[1])})
    elapsed = time.perf_counter() - t0
    e = tr.estimate
    mid = next(x for x in errors if x['fraction'] == 0.5)
    return {'errors': errors, 'mid': mid, 'observable_at_s': observable_at,
            'final': {'upper_mass': e.upper_mass, 'upper_se': e.upper_se, 'fore_mass': e.fore_mass,
                      'fore_se': e.fore_se, 'samples': e.samples,
                      'residual_rms': e.residual_rms},
            'predictive_stop_t_s': stop_t, 'duration_s': float(duration),
            'tracker_us_per_sample': 1e6 * elapsed / n}


def run(ratios, noises, seed: int = 0, log=print) -> dict:
    """The two grids (module docstring); returns the JSON-ready report."""
    rng = np.random.default_rng(seed)
    plan_arm = ArmModel.default()
    params = TrackerParams()
    limits = SafetyLimits()
    ident = []
    for name, start, goal in _scenarios():
        thetas, waypoints, times = _motion(start, goal)
        for ratio in ratios:
            true_arm = ArmModel.default(upper_mass=5.0 * ratio, fore_mass=3.0 * ratio)
            for noise in noises:
                r = _one(plan_arm, true_arm, thetas, waypoints, times, DEFAULT_TRUE_FORCE_MODEL,
                         DEFAULT_FORCE_MODEL, limits, noise, rng, params)
                r.update(scenario=name, ratio=ratio, noise_nm=noise)
                ident.append(r)
                mid = r['mid']
                log(f'  {name:30s} ratio {ratio:4.2f} noise {noise:4.2f}: mid-motion error upper '
                    f'{_pct(mid["upper_rel_error"])} fore {_pct(mid["fore_rel_error"])}')
    # predictive stop grid
    low = SafetyLimits(shoulder_force_max=40.0)
    stops = []
    start, goal = next((s, g) for n, s, g in _scenarios() if n == 'raised_to_abducted_90')
    thetas, waypoints, times = _motion(start, goal)
    for ratio in [r for r in ratios if r >= 1.0]:
        true_arm = ArmModel.default(upper_mass=5.0 * ratio, fore_mass=3.0 * ratio)
        margin = evaluate_safety_batch(true_arm, thetas, DEFAULT_FORCE_MODEL, low).margin
        over = np.flatnonzero(margin <= 0)
        cross_t = float(over[0]) / 1000.0 if over.size else None
        if cross_t is not None and cross_t < 1.0:
            continue     # over the limit from the start: the measured check stops that at once
        for noise in noises:
            r = _one(plan_arm, true_arm, thetas, waypoints, times, DEFAULT_FORCE_MODEL,
                     DEFAULT_FORCE_MODEL, low, noise, rng, params)
            stop_t = r['predictive_stop_t_s']
            lead = None if cross_t is None or stop_t is None else cross_t - stop_t
            stops.append({'ratio': ratio, 'noise_nm': noise, 'crossing_t_s': cross_t,
                          'stop_t_s': stop_t, 'lead_s': lead,
                          'missed': cross_t is not None and (stop_t is None or stop_t >= cross_t),
                          'false_stop': cross_t is None and stop_t is not None})
            log(f'  predictive stop ratio {ratio:4.2f} noise {noise:4.2f}: crossing '
                f'{_s(cross_t)} stop {_s(stop_t)} lead {_s(lead)}')
    at_ref = [r for r in ident if abs(r['noise_nm'] - 0.05) < 1e-12] or ident
    mids = [max(v for v in (r['mid']['upper_rel_error'], r['mid']['fore_rel_error'])
                if v is not None) for r in at_ref
            if r['mid']['upper_rel_error'] is not None and r['mid']['fore_rel_error'] is not None]
    leads = [s['lead_s'] for s in stops if s['lead_s'] is not None]
    summary = {
        'mid_lift_mass_error_max': max(mids) if mids else None,
        'mid_lift_runs': len(mids),
        'not_observable_runs': len(at_ref) - len(mids),
        'predictive_stop_lead_s_min': min(leads) if leads else None,
        'predictive_stop_runs_crossing': sum(1 for s in stops if s['crossing_t_s'] is not None),
        'predictive_stop_missed': sum(1 for s in stops if s['missed']),
        'predictive_stop_false': sum(1 for s in stops if s['false_stop']),
        'tracker_us_per_sample_mean': float(np.mean([r['tracker_us_per_sample'] for r in ident])),
    }
    return {'config': {'ratios': list(ratios), 'noise_nm': list(noises), 'seed': seed,
                       'joint_speed_rad_s': JOINT_SPEED, 'tracker': params.__dict__,
                       'assumed': {'upper_mass': 5.0, 'fore_mass': 3.0},
                       'true_model': DEFAULT_TRUE_FORCE_MODEL, 'predictive_limit_shoulder_n': 40.0},
            'summary': summary, 'identification': ident, 'predictive_stop': stops}


def _pct(v: Optional[float]) -> str:
    return '   n/o' if v is None else f'{100 * v:5.1f} %'


def _s(v: Optional[float]) -> str:
    return '-' if v is None else f'{v:.2f} s'


def _floats(text: str) -> list:
    return [float(v) for v in text.split(',') if v.strip()]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='identify_bench', description=__doc__.split('\n')[0])
    parser.add_argument('--json', required=True, help='write the report here')
    parser.add_argument('--ratios', type=_floats, default=[0.6, 0.8, 1.0, 1.2, 1.4, 1.6],
                        help='true / assumed mass ratios (comma-separated)')
    parser.add_argument('--noise', type=_floats, default=[0.0, 0.05],
                        help='joint torque noise std [N*m] (comma-separated)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--quiet', action='store_true')
    args = parser.parse_args(argv)
    if not args.ratios or any(r <= 0 for r in args.ratios) or any(n < 0 for n in args.noise):
        print('identify_bench: ratios must be > 0 and noise >= 0', file=sys.stderr)
        return 2
    report = run(args.ratios, args.noise, args.seed,
                 log=(lambda *_: None) if args.quiet else print)
    s = report['summary']
    print(f"mid-motion mass error max (0.05 N*m): {_pct(s['mid_lift_mass_error_max'])} over "
          f"{s['mid_lift_runs']} runs ({s['not_observable_runs']} never observable: the arm stays "
          f"on the ground); predictive stop lead min {_s(s['predictive_stop_lead_s_min'])}, "
          f"missed {s['predictive_stop_missed']} of {s['predictive_stop_runs_crossing']} crossings, "
          f"false stops {s['predictive_stop_false']}; tracker "
          f"{s['tracker_us_per_sample_mean']:.1f} us per sample")
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    with open(args.json, 'w', encoding='utf-8') as f:
        json.dump(report, f, indent=1, allow_nan=True)
    print(f'wrote {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
