"""Limb-planning benchmark: the scenarios x seeds, a table like the paper's Table II, JSON.

Usage::

    plan_bench --json FILE [--scenarios FILE] [--seeds N] [--planner NAME ...]
               [--model NAME] [--mp-budget S] [--to-budget S] [--side right|left]
               [--mass-uncertainty F] [--length-uncertainty F]
    plan_bench --json FILE --random-pairs N --seed S [--planner NAME ...] [--fallback NAME]
               [--compare-inprocess K] [--model NAME] [--mp-budget S] [--to-budget S]

``--planner`` may be repeated (or comma-separated) to compare planners side by side in one run.
Every run is planned with :func:`limb_planner.plan_limb_path` (MP then TO, the node's defaults
unless overridden) and its returned path is re-checked here, independently of the planner's own
checker, at <= 1 degree per joint: range of motion, ``CollisionModel.is_collision_free`` and
``evaluate_safety_batch``.

``--mass-uncertainty F`` (and ``--length-uncertainty F``) adds robust planning over that
casualty box beside the nominal runs of each planner, in the same run (variant label
``<planner>+robust``); robust paths are re-checked at every corner of the box too, and a
``robust_vs_nominal`` table gives success and median time per scenario side by side.

JSON: ``{"config", "machine", "planners", "scenarios": [...], "targets"}``; each scenario entry
(one per scenario and planner) has "name", "planner", "runs", "successes", "total_time_s"
{"median", "p95"}, "mp" and "to" {"pos_len_m", "ori_len_rad", "time_s"} (medians over the
successful runs), "min_force_margin" (minimum over the dense re-checks of all returned paths),
"cost_ratio_to_lower_bound" (median of J_TO / LB, LB = c_p |p_goal - p_start| + c_o
angle(R_start^-1 R_goal) of the grasp pose), plus the per-run records and the paper's column.

Random-pairs mode (issue 16): N start/goal pairs drawn uniformly from the valid set
(:mod:`random_pairs`, seed S), each planned the way the node plans it: in the supervised worker
process (:class:`plan_worker.PlanWorker`), with the fallback planner (default rrtconnect + TO)
after a crash or an overrun.  Per planner: answered / success / crash (isolated) / hung /
fallback counts, error codes, the share of returned paths valid on the independent re-check, the
distribution of the request time seen by the caller, and the isolation overhead per request
(caller's wall time minus the time inside ``plan_limb_path``).  The first K pairs
(``--compare-inprocess``) are planned a second time in this process with the same seed, so the
two wall times stand side by side.  JSON: ``{"mode": "random_pairs", "config", "machine",
"planners": {name: summary}, "records"}``.

The paper's numbers (Table II) come from ~100 s of BIT* and 2-72 s of SLSQP per trajectory on
other hardware and an unpublished model; only trajectory 1's start and goal are known (Fig. 4).
They are printed beside ours for scale, not as a like-for-like comparison.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from typing import Optional

import numpy as np

from bioplan_safety.biomech import (DEFAULT_FORCE_MODEL, FORCE_MODELS, ArmModel, CollisionModel,
                                    evaluate_safety_batch)
from bioplan_safety.biomech.identify import box_arms

from .blas_threads import limit_blas_threads
from .errors import PlannerError
from .limb_planner import PlannerConfig, plan_limb_path
from .mp import available_planners
from .objective import dense_path
from .scenarios import load_scenarios

__all__ = ['PAPER_TABLE_II', 'run_benchmark', 'main']

#: The paper's Table II, trajectory k -> stage -> (pos. length m, ori. length rad, run time s).
PAPER_TABLE_II = {
    1: {'mp': (1.47, 3.16, 100.69), 'to': (1.18, 1.37, 2.37)},
    2: {'mp': (1.18, 1.23, 104.45), 'to': (0.44, 0.38, 31.0)},
    3: {'mp': (1.47, 2.09, 102.95), 'to': (0.91, 0.98, 31.36)},
    4: {'mp': (3.1, 4.13, 101.82), 'to': (1.28, 1.2, 47.66)},
    5: {'mp': (1.82, 2.99, 111.61), 'to': (1.55, 2.39, 72.64)},
}

_DEG = math.pi / 180.0


def _recheck(arm: ArmModel, cm: CollisionModel, path: np.ndarray, model: str, limits,
             min_margin: float) -> tuple[bool, float]:
    """Independent dense re-check (<= 1 deg per joint): (all valid, minimum force margin)."""
    dense = dense_path(path, 1.0 * _DEG)
    lo, hi = np.asarray(arm.lower), np.asarray(arm.upper)
    ok = bool(np.all(dense >= lo - 1e-12) and np.all(dense <= hi + 1e-12))
    ok = ok and all(cm.is_collision_free(t) for t in dense)
    sb = evaluate_safety_batch(arm, dense, model, limits)
    ok = ok and bool(np.all(sb.safe & (sb.margin > min_margin)))
    return ok, float(np.min(sb.margin))


def _median(values) -> Optional[float]:
    return float(np.median(values)) if len(values) else None


def _p95(values) -> Optional[float]:
    return float(np.percentile(values, 95)) if len(values) else None


def _variants(planners: list, base: PlannerConfig, mass_uncertainty: float,
              length_uncertainty: float) -> list:
    """[(label, config)]: each planner nominal, and robust beside it when an uncertainty is set."""
    out = []
    for planner in planners:
        nominal = base.with_overrides(planner=planner, mass_uncertainty=0.0, length_uncertainty=0.0)
        out.append((planner, nominal))
        if mass_uncertainty > 0 or length_uncertainty > 0:
            out.append((f'{planner}+robust', base.with_overrides(
                planner=planner, mass_uncertainty=mass_uncertainty,
                length_uncertainty=length_uncertainty)))
    return out


def run_benchmark(scenario_file: Optional[str], seeds: int, planners: list,
                  base: PlannerConfig, side: str = 'right', log=print,
                  mass_uncertainty: float = 0.0, length_uncertainty: float = 0.0) -> dict:
    """Plan every scenario with every planner (nominal, and robust over the casualty box when an
    uncertainty is given) and seed; return the JSON-ready report."""
    ss = load_scenarios(scenario_file)
    arm = ArmModel.default(side)
    cm = CollisionModel(arm, contact_tolerance=base.contact_tolerance)
    entries = []
    variants = _variants(planners, base, mass_uncertainty, length_uncertainty)
    for planner, cfg in variants:
        corners = [arm] + (box_arms(arm, cfg.mass_uncertainty, cfg.length_uncertainty)
                           if cfg.robust else [])
        for sc in ss.scenarios.values():
            start, goal = ss.pose(sc.start).theta, ss.pose(sc.goal).theta
            runs = []
            for seed in range(seeds):
                t0 = time.monotonic()
                rec = {'seed': seed}
                try:
                    r = plan_limb_path(arm, start, goal, cfg, seed=seed)
                except PlannerError as exc:
                    rec.update(success=False, code=exc.code, message=exc.message,
                               total_time_s=time.monotonic() - t0)
                    runs.append(rec)
                    log(f'  {sc.name:32s} {planner:12s} seed {seed}: {exc.code}')
                    continue
                wall = time.monotonic() - t0
                checks = [_recheck(a, cm, r.path, cfg.force_model, cfg.limits,
                                   cfg.min_force_margin) for a in corners]
                valid = all(v for v, _ in checks)
                margin = min(m for _, m in checks)
                rec.update(
                    success=True, total_time_s=wall, recheck_valid=valid,
                    min_force_margin=margin, min_clearance_m=r.min_clearance,
                    mp={'pos_len_m': r.mp.position_length, 'ori_len_rad': r.mp.orientation_length,
                        'time_s': r.mp.time, 'cost': r.mp.cost, 'stop': r.mp_stop_reason,
                        'vertices': int(len(r.mp_path))},
                    to={'pos_len_m': r.to.position_length, 'ori_len_rad': r.to.orientation_length,
                        'time_s': r.to.time, 'cost': r.to.cost, 'status': r.to_status,
                        'improved': r.to_improved, 'message': r.to_message},
                    lower_bound=r.lower_bound,
                    cost_ratio_to_lower_bound=r.to.cost / r.lower_bound,
                    mp_cost_ratio_to_lower_bound=r.mp.cost / r.lower_bound,
                    to_reduction=1.0 - r.to.cost / r.mp.cost if r.mp.cost > 0 else 0.0)
                runs.append(rec)
                log(f'  {sc.name:32s} {planner:12s} seed {seed}: MP {r.mp.cost:.3f} -> TO '
                    f'{r.to.cost:.3f} (LB {r.lower_bound:.3f}) {wall:.2f} s '
                    f'{"valid" if valid else "INVALID"} {r.to_status}')
            ok = [x for x in runs if x['success']]
            paper = PAPER_TABLE_II.get(sc.paper_trajectory or -1)

            def stage(key):
                return {k: _median([x[key][k] for x in ok])
                        for k in ('pos_len_m', 'ori_len_rad', 'time_s')}

            entries.append({
                'name': sc.name, 'planner': planner, 'start': sc.start, 'goal': sc.goal,
                'runs': len(runs), 'successes': len(ok),
                'total_time_s': {'median': _median([x['total_time_s'] for x in ok]),
                                 'p95': _p95([x['total_time_s'] for x in ok])},
                'mp': stage('mp'), 'to': stage('to'),
                'min_force_margin': min((x['min_force_margin'] for x in ok), default=None),
                'cost_ratio_to_lower_bound': _median([x['cost_ratio_to_lower_bound'] for x in ok]),
                'mp_cost_ratio_to_lower_bound': _median([x['mp_cost_ratio_to_lower_bound']
                                                         for x in ok]),
                'to_reduction': {'median': _median([x['to_reduction'] for x in ok]),
                                 'min': min((x['to_reduction'] for x in ok), default=None),
                                 'max': max((x['to_reduction'] for x in ok), default=None)},
                'to_never_worse': all(x['to']['cost'] <= x['mp']['cost'] + 1e-12 for x in ok),
                'all_recheck_valid': all(x['recheck_valid'] for x in ok),
                'paper_trajectory': sc.paper_trajectory,
                'paper': None if paper is None else {
                    stage_name: dict(zip(('pos_len_m', 'ori_len_rad', 'time_s'), vals))
                    for stage_name, vals in paper.items()},
                'records': runs,
            })
    labels = [label for label, _ in variants]
    return {
        'config': {'seeds': seeds, 'side': side, 'force_model': base.force_model,
                   'mass_uncertainty': mass_uncertainty, 'length_uncertainty': length_uncertainty,
                   'mp_time_budget': base.mp_time_budget, 'to_time_budget': base.to_time_budget,
                   'c_p': base.c_p, 'c_o': base.c_o, 'resolution_deg': base.resolution / _DEG,
                   'scenario_file': ss.source},
        'machine': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                    'platform': platform.platform(),
                    'load_avg_at_end': list(os.getloadavg()) if hasattr(os, 'getloadavg') else None},
        'planners': labels,
        'scenarios': entries,
        'targets': {p: _targets([e for e in entries if e['planner'] == p]) for p in labels},
        'robust_vs_nominal': _robust_vs_nominal(entries, planners),
    }


def _dist(values) -> Optional[dict]:
    if not len(values):
        return None
    v = np.asarray(values, float)
    return {'n': int(v.size), 'median': float(np.median(v)), 'p90': float(np.percentile(v, 90)),
            'p99': float(np.percentile(v, 99)), 'max': float(v.max()), 'mean': float(v.mean())}


def run_random_pairs(count: int, seed: int, planners: list, base: PlannerConfig,
                     fallback: str = 'rrtconnect', compare_inprocess: int = 20,
                     side: str = 'right', log=print, worker_fault: str = '') -> dict:
    """The random-pairs benchmark (see the module docstring); returns the JSON-ready report."""
    from .limb_planner import SafetyProblem
    from .plan_worker import PlanWorker
    from .random_pairs import random_pairs

    arm = ArmModel.default(side)
    cm = CollisionModel(arm, contact_tolerance=base.contact_tolerance)
    problem = SafetyProblem(arm, base.force_model, base.limits, None, base.min_force_margin,
                            base.contact_tolerance, base.ground_tolerance)
    pairs = random_pairs(problem, count, seed)
    worker = PlanWorker(fault=worker_fault)
    worker.start()
    if not worker.wait_ready():
        raise RuntimeError(f'planning worker did not start: {worker.start_error}')
    records, summaries = [], {}
    try:
        probe = _overhead_probe(worker, arm, pairs[0][0], base, side)
        for planner in planners:
            cfg = base.with_overrides(planner=planner)
            recs = []
            for i, (start, goal) in enumerate(pairs):
                rec = {'pair': i, 'planner': planner, 'start': start.tolist(),
                       'goal': goal.tolist()}
                out = worker.plan(side, start, goal, cfg, seed=seed * 100_003 + i)
                rec['status'] = out.status
                rec['time_s'] = out.elapsed
                answered_by = planner
                if out.status in ('crashed', 'hung') and fallback and fallback != planner:
                    rec['crash_message'] = out.message
                    out = worker.plan(side, start, goal,
                                      cfg.with_overrides(planner=fallback, to_enabled=True),
                                      seed=seed * 100_003 + i)
                    rec['fallback_status'] = out.status
                    rec['time_s'] += out.elapsed
                    answered_by = fallback
                rec['answered_by'] = answered_by
                if out.status == 'ok':
                    r = out.result
                    valid, margin = _recheck(arm, cm, r.path, cfg.force_model, cfg.limits,
                                             cfg.min_force_margin)
                    rec.update(success=True, recheck_valid=valid, min_force_margin=margin,
                               plan_time_s=r.total_time, overhead_s=out.elapsed - r.total_time,
                               cost=r.to.cost, lower_bound=r.lower_bound)
                else:
                    rec.update(success=False, code=out.code or out.status.upper(),
                               message=out.message[:300])
                if i < compare_inprocess and out.status == 'ok' and answered_by == planner:
                    t0 = time.monotonic()
                    try:
                        plan_limb_path(arm, start, goal, cfg, seed=seed * 100_003 + i)
                        rec['inprocess_time_s'] = time.monotonic() - t0
                    except PlannerError as exc:
                        rec['inprocess_time_s'] = time.monotonic() - t0
                        rec['inprocess_code'] = exc.code
                recs.append(rec)
                log(f'  pair {i:4d} {planner:11s} {rec["status"]:8s} '
                    f'{"ok" if rec["success"] else rec.get("code")} {rec["time_s"]:.2f} s'
                    + ('' if not rec.get('success') else
                       f' {"valid" if rec["recheck_valid"] else "INVALID"}'))
            records += recs
            summaries[planner] = _random_summary(recs)
    finally:
        worker.close()
    return {
        'mode': 'random_pairs',
        'config': {'pairs': count, 'seed': seed, 'side': side, 'force_model': base.force_model,
                   'mp_time_budget': base.mp_time_budget, 'to_time_budget': base.to_time_budget,
                   'fallback': fallback, 'compare_inprocess': compare_inprocess},
        'machine': {'cpus': os.cpu_count(), 'python': platform.python_version(),
                    'platform': platform.platform(),
                    'load_avg_at_end': list(os.getloadavg()) if hasattr(os, 'getloadavg') else None},
        'overhead_probe': probe,
        'planners': summaries,
        'records': records,
    }


def _overhead_probe(worker, arm, theta, cfg, side: str, n: int = 40) -> dict:
    """Isolation overhead on fixed work: a start == goal request (the checks, the dense
    re-check, no search) ``n`` times in the worker and ``n`` times in this process."""
    t_worker, t_local = [], []
    for _ in range(n):
        t0 = time.monotonic()
        out = worker.plan(side, theta, theta, cfg, seed=1)
        t_worker.append(time.monotonic() - t0)
        assert out.status == 'ok', out.message
        t0 = time.monotonic()
        plan_limb_path(arm, theta, theta, cfg, seed=1)
        t_local.append(time.monotonic() - t0)
    w, loc = _dist(t_worker), _dist(t_local)
    return {'requests': n, 'worker_s': w, 'inprocess_s': loc,
            'overhead_median_s': w['median'] - loc['median']}


def _random_summary(recs: list) -> dict:
    ok = [r for r in recs if r['success']]
    codes: dict = {}
    for r in recs:
        if not r['success']:
            codes[r['code']] = codes.get(r['code'], 0) + 1
    side = [r for r in recs if 'inprocess_time_s' in r]
    return {
        'requests': len(recs),
        'answered': len(recs),      # every call returned an outcome (the worker never hangs us)
        'success': len(ok),
        'crashed': sum(r['status'] == 'crashed' for r in recs),
        'hung': sum(r['status'] == 'hung' for r in recs),
        'fallback_answered': sum(r['success'] and r['answered_by'] != r['planner'] for r in recs),
        'failed_codes': codes,
        'valid_paths': sum(r['recheck_valid'] for r in ok),
        'all_valid': all(r['recheck_valid'] for r in ok),
        'time_s': _dist([r['time_s'] for r in recs]),
        # per request answered by its own planner (after a crash the fallback's time includes
        # the wait for the restarted worker)
        'overhead_s': _dist([r['overhead_s'] for r in ok if r['answered_by'] == r['planner']]),
        'side_by_side': {
            'pairs': len(side),
            'worker_time_s': _dist([r['time_s'] for r in side]),
            'inprocess_time_s': _dist([r['inprocess_time_s'] for r in side]),
            'difference_s': _dist([r['time_s'] - r['inprocess_time_s'] for r in side]),
        },
    }


def print_random_pairs(report: dict, out=None) -> None:
    out = out or sys.stdout
    c = report['config']
    print(f'\nrandom pairs: {c["pairs"]} valid start/goal pairs (seed {c["seed"]}), model '
          f'{c["force_model"]}, budgets MP {c["mp_time_budget"]} s + TO {c["to_time_budget"]} s, '
          f'in the worker process, fallback {c["fallback"] or "none"}', file=out)
    p = report['overhead_probe']
    print(f'isolation overhead on fixed work ({p["requests"]} start == goal requests): worker '
          f'median {1000 * p["worker_s"]["median"]:.1f} ms (p90 {1000 * p["worker_s"]["p90"]:.1f}),'
          f' in-process {1000 * p["inprocess_s"]["median"]:.1f} ms (p90 '
          f'{1000 * p["inprocess_s"]["p90"]:.1f}): {1000 * p["overhead_median_s"]:.1f} ms per '
          f'request', file=out)
    print(f'{"planner":12s}{"answered":>9s}{"success":>9s}{"crash":>7s}{"hung":>6s}'
          f'{"fallbk":>7s}{"valid":>7s}{"t p50":>7s}{"t p90":>7s}{"t p99":>7s}{"t max":>7s}'
          f'{"ovh p50 ms":>11s}{"ovh p95/max ms":>15s}  failed codes', file=out)
    for name, s in report['planners'].items():
        t, o = s['time_s'] or {}, s['overhead_s'] or {}
        o95 = None
        if o:
            vals = [r['overhead_s'] for r in report['records']
                    if r['planner'] == name and r['success'] and r['answered_by'] == name]
            o95 = float(np.percentile(vals, 95))
        ms = (lambda v: '-' if v is None else f'{1000 * v:.1f}')
        print(f'{name:12s}{s["answered"]:>9d}{s["success"]:>9d}{s["crashed"]:>7d}{s["hung"]:>6d}'
              f'{s["fallback_answered"]:>7d}{s["valid_paths"]:>7d}{_fmt(t.get("median")):>7s}'
              f'{_fmt(t.get("p90")):>7s}{_fmt(t.get("p99")):>7s}{_fmt(t.get("max")):>7s}'
              f'{ms(o.get("median")):>11s}{ms(o95) + "/" + ms(o.get("max")):>15s}  '
              f'{s["failed_codes"] or "-"}', file=out)
        sb = s['side_by_side']
        if sb['pairs']:
            print(f'{"":12s}side by side on {sb["pairs"]} pairs (same seed): worker median '
                  f'{_fmt(sb["worker_time_s"]["median"], 3)} s, in-process median '
                  f'{_fmt(sb["inprocess_time_s"]["median"], 3)} s, worker - in-process median '
                  f'{ms(sb["difference_s"]["median"])} ms', file=out)
def _robust_vs_nominal(entries: list, planners: list) -> list:
    """Per planner and scenario: success and median time, nominal and robust side by side."""
    rows = []
    for planner in planners:
        for e in [x for x in entries if x['planner'] == planner]:
            r = next((x for x in entries if x['planner'] == f'{planner}+robust'
                      and x['name'] == e['name']), None)
            if r is None:
                continue
            tn, tr = e['total_time_s']['median'], r['total_time_s']['median']
            rows.append({'planner': planner, 'scenario': e['name'],
                         'nominal_success': f"{e['successes']}/{e['runs']}",
                         'robust_success': f"{r['successes']}/{r['runs']}",
                         'nominal_median_s': tn, 'robust_median_s': tr,
                         'time_ratio': tr / tn if tn and tr else None,
                         'nominal_min_margin': e['min_force_margin'],
                         'robust_min_margin': r['min_force_margin']})
    return rows


def _targets(entries: list) -> dict:
    ok = [e for e in entries]
    runs = sum(e['runs'] for e in ok)
    succ = sum(e['successes'] for e in ok)
    reductions = [r['to_reduction'] for e in ok for r in e['records'] if r['success']]
    med_times = [e['total_time_s']['median'] for e in ok if e['total_time_s']['median'] is not None]
    return {
        'success_rate': succ / runs if runs else None,
        'max_median_total_time_s': max(med_times) if med_times else None,
        'to_never_worse': all(e['to_never_worse'] for e in ok),
        'median_to_reduction': _median(reductions),
        'all_recheck_valid': all(e['all_recheck_valid'] for e in ok),
    }


def _fmt(v, nd=2) -> str:
    return '-' if v is None else f'{v:.{nd}f}'


def print_table(report: dict, out=None) -> None:
    """Table II layout: one column per scenario, ours (paper) in each cell."""
    out = out or sys.stdout
    for planner in report['planners']:
        cols = [e for e in report['scenarios'] if e['planner'] == planner]
        width = 17
        print(f'\nplanner {planner}, model {report["config"]["force_model"]}, '
              f'{report["config"]["seeds"]} seeds, budgets MP {report["config"]["mp_time_budget"]}'
              f' s + TO {report["config"]["to_time_budget"]} s; cells: ours median (paper '
              f'Table II)', file=out)
        print(f'{"Table II trajectory":24s}' + ''.join(
            f'{"#" + str(e["paper_trajectory"] or "-"):>{width}s}' for e in cols), file=out)
        print(f'{"scenario":24s}' + ''.join(f'{e["name"][:width - 2]:>{width}s}' for e in cols),
              file=out)
        rows = [('MP pos. length (m)', 'mp', 'pos_len_m', 0), ('MP ori. length (rad)', 'mp', 'ori_len_rad', 1),
                ('MP run time (s)', 'mp', 'time_s', 2), ('TO pos. length (m)', 'to', 'pos_len_m', 0),
                ('TO ori. length (rad)', 'to', 'ori_len_rad', 1), ('TO run time (s)', 'to', 'time_s', 2)]
        for label, stage, key, idx in rows:
            cells = []
            for e in cols:
                paper = e['paper'][stage][key] if e['paper'] else None
                cells.append(f'{_fmt(e[stage][key])} ({_fmt(paper)})')
            print(f'{label:24s}' + ''.join(f'{c:>{width}s}' for c in cells), file=out)
        extra = [('success', lambda e: f'{e["successes"]}/{e["runs"]}'),
                 ('total median/p95 (s)', lambda e: f'{_fmt(e["total_time_s"]["median"])}/'
                                                    f'{_fmt(e["total_time_s"]["p95"])}'),
                 ('TO reduction median',
                  lambda e: f'{_fmt(None if e["to_reduction"]["median"] is None else 100 * e["to_reduction"]["median"], 1)} %'),
                 ('J_MP / LB', lambda e: _fmt(e['mp_cost_ratio_to_lower_bound'], 3)),
                 ('J_TO / LB', lambda e: _fmt(e['cost_ratio_to_lower_bound'], 3)),
                 ('min force margin', lambda e: _fmt(e['min_force_margin'], 3)),
                 ('feasible (re-check)', lambda e: 'yes' if e['all_recheck_valid'] and e['successes'] else 'NO')]
        for label, fn in extra:
            print(f'{label:24s}' + ''.join(f'{fn(e):>{width}s}' for e in cols), file=out)
        t = report['targets'][planner]
        pct = (lambda v: None if v is None else 100 * v)
        print(f'targets ({planner}): success {_fmt(pct(t["success_rate"]), 1)} % (100 %), '
              f'worst median MP+TO {_fmt(t["max_median_total_time_s"])} s (<= 2 s), '
              f'TO <= MP on every run: {t["to_never_worse"]}, median TO reduction '
              f'{_fmt(pct(t["median_to_reduction"]), 1)} % (>= 20 %), every path safe on the '
              f're-check: {t["all_recheck_valid"]}', file=out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='plan_bench', description=__doc__.split('\n')[0])
    parser.add_argument('--json', required=True, help='write the report here')
    parser.add_argument('--scenarios', default=None, help='scenario YAML (default: packaged)')
    parser.add_argument('--seeds', type=int, default=10, help='seeds per scenario (default 10)')
    parser.add_argument('--planner', action='append', default=None,
                        help='planner (repeat or comma-separate to compare; default bitstar)')
    parser.add_argument('--model', default=None, choices=FORCE_MODELS,
                        help=f'force model (default {DEFAULT_FORCE_MODEL})')
    parser.add_argument('--mp-budget', type=float, default=None, help='MP budget [s]')
    parser.add_argument('--to-budget', type=float, default=None, help='TO budget [s]')
    parser.add_argument('--side', default='right', choices=('right', 'left'))
    parser.add_argument('--quiet', action='store_true', help='no per-run lines')
    parser.add_argument('--random-pairs', type=int, default=0, metavar='N',
                        help='random-pairs mode: N valid start/goal pairs (see above)')
    parser.add_argument('--seed', type=int, default=1, help='seed of the random pairs')
    parser.add_argument('--fallback', default='rrtconnect',
                        help='fallback planner after a worker crash ("" = none)')
    parser.add_argument('--compare-inprocess', type=int, default=20, metavar='K',
                        help='plan the first K pairs in-process too (side by side)')
    parser.add_argument('--worker-fault', default='', help=argparse.SUPPRESS)  # drills, tests
    parser.add_argument('--mass-uncertainty', type=float, default=0.0, metavar='F',
                        help='also plan robustly over masses x (1 +- F), side by side')
    parser.add_argument('--length-uncertainty', type=float, default=0.0, metavar='F',
                        help='... and lengths x (1 +- F)')
    args = parser.parse_args(argv)
    limit_blas_threads(1)   # tiny matrices: OpenBLAS threads only spin (see blas_threads)
    planners = []
    for p in args.planner or ['bitstar']:
        planners += [x.strip().lower() for x in p.split(',') if x.strip()]
    unknown = [p for p in planners if p not in available_planners()]
    if unknown:
        print(f'plan_bench: planners not available: {unknown}; available: '
              f'{available_planners()}', file=sys.stderr)
        return 2
    if args.seeds < 1:
        print('plan_bench: --seeds must be >= 1', file=sys.stderr)
        return 2
    if args.random_pairs < 0 or (args.fallback and args.fallback not in available_planners()):
        print('plan_bench: --random-pairs must be >= 0 and --fallback an available planner',
              file=sys.stderr)
        return 2
    try:
        base = PlannerConfig().with_overrides(force_model=args.model,
                                              mp_time_budget=args.mp_budget,
                                              to_time_budget=args.to_budget)
        if args.random_pairs:
            report = run_random_pairs(args.random_pairs, args.seed, planners, base,
                                      args.fallback, args.compare_inprocess, args.side,
                                      log=(lambda *_: None) if args.quiet else print,
                                      worker_fault=args.worker_fault)
            print_random_pairs(report)
            return _write(report, args.json)
        base.with_overrides(mass_uncertainty=args.mass_uncertainty,
                            length_uncertainty=args.length_uncertainty)   # validates them
        report = run_benchmark(args.scenarios, args.seeds, planners, base, args.side,
                               log=(lambda *_: None) if args.quiet else print,
                               mass_uncertainty=args.mass_uncertainty,
                               length_uncertainty=args.length_uncertainty)
    except PlannerError as exc:
        print(f'plan_bench: {exc}', file=sys.stderr)
        return 2
    print_table(report)
    if report['robust_vs_nominal']:
        print(f'\nrobust (masses +-{100 * args.mass_uncertainty:g} %, lengths '
              f'+-{100 * args.length_uncertainty:g} %) vs nominal:')
        print(f'{"planner":10s} {"scenario":30s} {"success":>13s} {"median s":>15s} {"ratio":>6s} '
              f'{"min margin (box)":>18s}')
        for row in report['robust_vs_nominal']:
            print(f'{row["planner"]:10s} {row["scenario"]:30s} {row["nominal_success"]:>6s} / '
                  f'{row["robust_success"]:<6s} {_fmt(row["nominal_median_s"]):>7s} / '
                  f'{_fmt(row["robust_median_s"]):<7s} {_fmt(row["time_ratio"]):>6s} '
                  f'{_fmt(row["nominal_min_margin"], 3):>8s} / {_fmt(row["robust_min_margin"], 3)}')
    return _write(report, args.json)


def _write(report: dict, path: str) -> int:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, 'w', encoding='utf-8') as fh:
        json.dump(report, fh, indent=1, allow_nan=True)
    print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
