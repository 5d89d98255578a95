"""Offline analysis of a recorded run: ``analyze_bag BAG --out DIR [--max-rate HZ] [--json]``.

Reads a bag (directory or .mcap; a truncated one is salvaged and the report says how much),
pairs the robot states with their zero Jacobians by stamp, and recomputes for every analysed
sample exactly what the live monitor computes (:class:`~bioplan_safety.monitor.core.WrenchEstimator`:
wrench on the human at the grasp, limb configuration by warm-started limb IK, measured-mode
reactions with their equilibrium residual) plus every force model's prediction at the same
configuration. The plans in force come from the bag's /bioplan/robot_plan and /bioplan/limb_plan
(the latest received before each sample), the limits from the recorded safety status when there
is one (else the paper's).

Writes to DIR: ``samples.csv`` (one row per analysed sample), ``monitor.csv`` (the live
monitor's recorded status stream), ``summary.json``, and the plots ``forces_models.png`` (the
style of the paper's Fig. 4: shoulder force, elbow force and elbow torque over time under every
model, measured in black, limits dashed) and ``measured_vs_predicted.png`` (Fig. 6: measured
against the plan's prediction model, their difference, the margin and the live monitor's state).
Prints a summary: peaks, minimum margin, time over limit, equilibrium residual, measured vs
predicted error; ``--json`` prints the summary as JSON instead.

Time axis: seconds since the first paired robot sample (header stamps).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import numpy as np

from bioplan_safety.bags.reader import Bag, BagReadError, open_bag
from bioplan_safety.robot.franka_cdr import robot_state_fields, zero_jacobian_fields
from bioplan_safety.biomech.casualty import arm_of, spec_from_msg
from bioplan_safety.biomech import (DEFAULT_FORCE_MODEL, FORCE_MODELS, ArmModel, SafetyLimits,
                                    evaluate_reactions, solve_reactions)
from bioplan_safety.monitor.wrench import WrenchEstimator, load_panda, unpack_jacobian
from bioplan_safety.robot.transforms import pose_matrix
from bioplan_safety.names import (LIMB_PLAN_TOPIC, ROBOT_PLAN_TOPIC, ROBOT_STATE_TOPIC,
                                      SAFETY_STATUS_TOPIC, ZERO_JACOBIAN_TOPIC, SafetyState)

__all__ = ['AnalysisResult', 'analyze', 'main']

_NS = 1_000_000_000
_QUANTITIES = ('r1', 'r2', 't2')  # |shoulder force| [N], |elbow force| [N], |elbow torque| [N m]


@dataclass
class AnalysisResult:
    """What :func:`analyze` computed: the summary dict, per-sample rows, output files."""

    summary: dict
    rows: List[dict]
    files: Dict[str, str] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# Reading the bag
# --------------------------------------------------------------------------------------------
def _pose(p) -> np.ndarray:
    return pose_matrix([p.position.x, p.position.y, p.position.z],
                       [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])


def _plans(bag: Bag) -> List[tuple]:
    """[(log_time_ns, kind, plan dict)] of the recorded robot and limb plans, in time order."""
    out = []
    if ROBOT_PLAN_TOPIC in bag.topics:
        for message, msg in bag.decoded(ROBOT_PLAN_TOPIC):
            out.append((message.log_time_ns, 'robot', {
                'plan_id': msg.plan_id, 'wMb': _pose(msg.base_pose.pose),
                'eMg': _pose(msg.hand_to_grasp)}))
    if LIMB_PLAN_TOPIC in bag.topics:
        for message, msg in bag.decoded(LIMB_PLAN_TOPIC):
            waypoints = [list(p.positions) for p in msg.trajectory.points if len(p.positions) == 5]
            out.append((message.log_time_ns, 'limb', {
                'plan_id': msg.plan_id, 'side': msg.side or 'right',
                'force_model': msg.force_model or DEFAULT_FORCE_MODEL,
                # the casualty the plan was made for (a bag from before CasualtyModel: Table I)
                'casualty': spec_from_msg(getattr(msg, 'casualty', None)),
                'waypoints': np.array(waypoints, dtype=float).reshape(-1, 5)}))
    out.sort(key=lambda item: item[0])
    return out


def _statuses(bag: Bag) -> List[dict]:
    rows = []
    if SAFETY_STATUS_TOPIC not in bag.topics:
        return rows
    for message, msg in bag.decoded(SAFETY_STATUS_TOPIC):
        lim = msg.limits
        rows.append({'log_time_ns': message.log_time_ns,
                     'sample_stamp_ns': msg.sample_stamp.sec * _NS + msg.sample_stamp.nanosec,
                     'state': int(msg.state), 'latched': bool(msg.latched), 'reason': msg.reason,
                     'plan_id': msg.plan_id, 'margin': float(msg.margin),
                     'limits': (lim.shoulder_force_max, lim.elbow_force_max,
                                lim.elbow_torque_max, lim.warn_fraction),
                     # the monitor's identification and predictive check (NaN / -1 in a bag
                     # from before them)
                     'waypoint': int(getattr(msg, 'waypoint', -1)),
                     'identified': tuple(float(getattr(msg, k, math.nan)) for k in (
                         'identified_upper_mass', 'identified_upper_mass_se',
                         'identified_fore_mass', 'identified_fore_mass_se',
                         'identification_residual')),
                     'identification_samples': int(getattr(msg, 'identification_samples', 0)),
                     'crossing_waypoint': int(getattr(msg, 'predicted_crossing_waypoint', -1)),
                     'lead_time': float(getattr(msg, 'predicted_lead_time', math.nan))})
    return rows


def _paired_samples(bag: Bag, max_rate: float) -> tuple[list, int]:
    """[(stamp_ns, log_time_ns, q, tau, pose7, q_jacobian, J)] paired by stamp, decimated."""
    states, jacobians = {}, {}
    decode_state = decode_jac = None
    for message in bag.messages:
        if message.topic == ROBOT_STATE_TOPIC:
            try:
                stamp, q, tau, pose = robot_state_fields(message.data)
            except Exception:  # not plain CDR: decode from the bag's schema
                decode_state = decode_state or bag.decoder(ROBOT_STATE_TOPIC)
                msg = decode_state(message.data)
                p = msg.o_t_ee.pose
                stamp = msg.header.stamp.sec * _NS + msg.header.stamp.nanosec
                q = np.asarray(msg.measured_joint_state.position, float)
                tau = np.asarray(msg.measured_joint_state.effort, float)
                pose = np.array([p.position.x, p.position.y, p.position.z, p.orientation.x,
                                 p.orientation.y, p.orientation.z, p.orientation.w])
            states[stamp] = (message.log_time_ns, q, tau, pose)
        elif message.topic == ZERO_JACOBIAN_TOPIC:
            try:
                stamp, q, values = zero_jacobian_fields(message.data)
            except Exception:
                decode_jac = decode_jac or bag.decoder(ZERO_JACOBIAN_TOPIC)
                msg = decode_jac(message.data)
                stamp = msg.header.stamp.sec * _NS + msg.header.stamp.nanosec
                q, values = np.asarray(msg.q, float), np.asarray(msg.zero_jacobian, float)
            jacobians[stamp] = (q, values)
    paired = sorted(set(states) & set(jacobians))
    out = []
    last = None
    spacing = int(_NS / max_rate) if max_rate > 0 else 0
    for stamp in paired:
        if last is not None and stamp - last < spacing:
            continue
        last = stamp
        log_ns, q, tau, pose = states[stamp]
        qj, values = jacobians[stamp]
        out.append((stamp, log_ns, q, tau, pose, qj, values))
    return out, len(paired)


# --------------------------------------------------------------------------------------------
# Analysis
# --------------------------------------------------------------------------------------------
def _norms(rx) -> tuple[float, float, float]:
    return (float(np.linalg.norm(rx.shoulder_force)), float(np.linalg.norm(rx.elbow_force)),
            abs(float(rx.elbow_torque)))


def _finite(values) -> List[float]:
    return [v for v in values if v is not None and math.isfinite(v)]


def _peak(rows, key) -> dict:
    best = None
    for row in rows:
        v = row.get(key)
        if v is not None and math.isfinite(v) and (best is None or v > best[0]):
            best = (v, row['t'])
    return {'value': best[0], 't': best[1]} if best else {'value': None, 't': None}


def _minimum(rows, key) -> dict:
    best = None
    for row in rows:
        v = row.get(key)
        if v is not None and not math.isnan(v) and (best is None or v < best[0]):
            best = (v, row['t'])
    if best is None:
        return {'value': None, 't': None}
    return {'value': best[0] if math.isfinite(best[0]) else str(best[0]), 't': best[1]}


def _time_over(rows, key, dt_cap) -> float:
    total = 0.0
    for row, following in zip(rows, rows[1:] + [None]):
        v = row.get(key)
        if v is not None and not math.isnan(v) and v <= 0.0:
            dt = (following['t'] - row['t']) if following is not None else 0.0
            total += min(dt, dt_cap)
    return total


def analyze(bag_path: str | os.PathLike, out_dir: str | os.PathLike, *, max_rate: float = 200.0,
            models: Sequence[str] = FORCE_MODELS, limits: Optional[SafetyLimits] = None,
            plots: bool = True, panda=None) -> AnalysisResult:
    """Analyse one bag (module docstring); returns the summary and rows, writes the files.

    Parameters
    ----------
    bag_path : bag directory or .mcap file
    out_dir : where the CSV, JSON and PNG files go (created)
    max_rate : analysed samples per second at most (0: every paired sample)
    models : prediction models to evaluate
    limits : SafetyLimits; default: those of the recorded safety status, else the paper's
    plots : write the PNG plots
    panda : PandaModel (default: loaded)

    Raises
    ------
    BagReadError
        When the bag cannot be read at all.
    """
    bag = open_bag(bag_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    statuses = _statuses(bag)
    if limits is None:
        if statuses:
            s, e, t, w = statuses[0]['limits']
            try:
                limits = SafetyLimits(s, e, t, w)
            except ValueError:
                limits = SafetyLimits()
        else:
            limits = SafetyLimits()
    plans = _plans(bag)
    samples, n_paired = _paired_samples(bag, max_rate)
    t0 = samples[0][0] if samples else 0

    panda = panda or (load_panda() if samples and plans else None)
    rows: List[dict] = []
    robot_plan = limb_plan = None
    estimator = None
    plan_index = 0
    plan_ids = []
    for stamp, log_ns, q, tau, pose7, qj, values in samples:
        changed = False
        while plan_index < len(plans) and plans[plan_index][0] <= log_ns:
            _, kind, plan = plans[plan_index]
            if kind == 'robot':
                robot_plan = plan
            else:
                limb_plan = plan
            plan_index += 1
            changed = True
        if changed and robot_plan is not None:
            side = limb_plan['side'] if limb_plan else 'right'
            side = side if side in ('right', 'left') else 'right'
            arm = (arm_of(limb_plan['casualty'], side) if limb_plan is not None
                   else ArmModel.default(side=side))
            estimator = WrenchEstimator(panda, robot_plan['wMb'], robot_plan['eMg'], arm)
            if limb_plan is not None and len(limb_plan['waypoints']):
                estimator.theta = limb_plan['waypoints'][0].copy()
            plan_id = (limb_plan or robot_plan)['plan_id']
            if plan_id not in plan_ids:
                plan_ids.append(plan_id)
        row = {'t': (stamp - t0) / _NS, 'stamp_ns': stamp, 'plan_id': '',
               'plan_model': limb_plan['force_model'] if limb_plan else ''}
        rows.append(row)
        if estimator is None or q.shape != (7,) or tau.shape != (7,) or values.size != 42:
            continue
        bMe = pose_matrix(pose7[:3], pose7[3:]) if np.all(np.isfinite(pose7)) else None
        if bMe is None or not (np.all(np.isfinite(q)) and np.all(np.isfinite(tau))):
            row['note'] = 'non-finite sample'
            continue
        m = estimator.measure(q, tau, unpack_jacobian(values), bMe, limits)
        row['plan_id'] = (limb_plan or robot_plan)['plan_id']
        row['condition'] = m.condition
        row['ik_position_error'] = m.ik_position_error
        row['ik_orientation_error'] = m.ik_orientation_error
        for i, v in enumerate(m.theta):
            row[f'theta{i}'] = float(v)
        for name, v in zip(('fx', 'fy', 'fz', 'tx', 'ty', 'tz'), m.wrench):
            row[name] = float(v)
        if m.reactions is not None:
            for name, v in zip(_QUANTITIES, _norms(m.reactions)):
                row[f'measured_{name}'] = v
            row['measured_residual'] = float(m.reactions.residual)
            row['measured_margin'] = float(evaluate_reactions(m.reactions, limits).margin)
        if limb_plan is not None and len(limb_plan['waypoints']):
            d = limb_plan['waypoints'] - m.theta
            row['waypoint'] = int(np.argmin(np.einsum('ij,ij->i', d, d)))
        for model in models:
            rx = solve_reactions(estimator.arm, m.theta, model, limits=limits)
            for name, v in zip(_QUANTITIES, _norms(rx)):
                row[f'{model}_{name}'] = v
            row[f'{model}_well_posed'] = bool(rx.well_posed)
            row[f'{model}_margin'] = float(evaluate_reactions(rx, limits).margin)

    summary = _summarise(bag, rows, statuses, limits, models, n_paired, max_rate, plan_ids)
    files = {}
    files['samples_csv'] = str(_write_csv(out / 'samples.csv', rows, models))
    files['monitor_csv'] = str(_write_status_csv(out / 'monitor.csv', statuses, t0))
    if plots:
        files.update(_plot(out, rows, statuses, limits, models, t0, summary))
    summary['files'] = files
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, default=str) + '\n')
    files['summary_json'] = str(out / 'summary.json')
    return AnalysisResult(summary, rows, files)


def _error_stats(diffs) -> Optional[dict]:
    """rms, 99th percentile of |error|, max |error| and mean of measured - predicted, or None."""
    diffs = np.asarray(_finite(diffs), dtype=float)
    if diffs.size == 0:
        return None
    return {'rms': float(np.sqrt(np.mean(np.square(diffs)))),
            'p99_abs': float(np.percentile(np.abs(diffs), 99.0)),
            'max_abs': float(np.max(np.abs(diffs))), 'mean': float(np.mean(diffs))}


def _summarise(bag, rows, statuses, limits, models, n_paired, max_rate, plan_ids) -> dict:
    analysed = [r for r in rows if 'measured_r1' in r]
    dt_cap = 2.0 / max_rate if max_rate > 0 else 0.01
    lim = {'shoulder_force_max': limits.shoulder_force_max, 'elbow_force_max': limits.elbow_force_max,
           'elbow_torque_max': limits.elbow_torque_max, 'warn_fraction': limits.warn_fraction}
    summary = {
        'bag': {'path': str(bag.path), 'complete': bag.report.complete,
                'messages': len(bag.messages), 'report': bag.report.describe(),
                'bytes_read': bag.report.bytes_read, 'file_size': bag.report.file_size,
                'duration_s': (bag.end_ns - bag.start_ns) / _NS},
        'topics': {name: topic.message_count for name, topic in sorted(bag.topics.items())},
        'samples': {'paired': n_paired, 'analysed': len(analysed), 'max_rate_hz': max_rate,
                    'duration_s': rows[-1]['t'] if rows else 0.0},
        'plans': plan_ids,
        'limits': lim,
    }
    measured = {f'peak_{q}': _peak(analysed, f'measured_{q}') for q in _QUANTITIES}
    measured['min_margin'] = _minimum(analysed, 'measured_margin')
    measured['time_over_limit_s'] = _time_over(analysed, 'measured_margin', dt_cap)
    residuals = _finite([r.get('measured_residual') for r in analysed])
    measured['residual'] = {'max': max(residuals) if residuals else None,
                            'mean': float(np.mean(residuals)) if residuals else None}
    summary['measured'] = measured
    per_model = {}
    for model in models:
        entry = {f'peak_{q}': _peak(analysed, f'{model}_{q}') for q in _QUANTITIES}
        entry['min_margin'] = _minimum(analysed, f'{model}_margin')
        entry['time_over_limit_s'] = _time_over(analysed, f'{model}_margin', dt_cap)
        entry['ill_posed_samples'] = sum(1 for r in analysed if not r.get(f'{model}_well_posed', True))
        per_model[model] = entry
    summary['models'] = per_model
    errors = {q: _error_stats([r[f'measured_{q}'] - r[f"{r['plan_model']}_{q}"] for r in analysed
                               if r.get('plan_model') in models and f"{r['plan_model']}_{q}" in r])
              for q in _QUANTITIES}
    summary['measured_vs_predicted'] = {'model': sorted({r['plan_model'] for r in analysed
                                                         if r.get('plan_model')}),
                                        'error': errors}
    # Which distribution model the measured arm follows (the paper's Fig. 6 question), over the
    # whole run: on the ground and through lift-off too.
    summary['measured_vs_models'] = {
        model: {q: _error_stats([r[f'measured_{q}'] - r[f'{model}_{q}'] for r in analysed
                                 if f'{model}_{q}' in r]) for q in _QUANTITIES}
        for model in models}
    states = {}
    for s in statuses:
        states[SafetyState.name_of(s['state'])] = states.get(
            SafetyState.name_of(s['state']), 0) + 1
    first_latch = next((s for s in statuses if s['latched']), None)
    summary['monitor'] = {'statuses': len(statuses), 'states': states,
                          'first_latched': ({'state': SafetyState.name_of(first_latch['state']),
                                             'reason': first_latch['reason']}
                                            if first_latch else None)}
    last = next((s for s in reversed(statuses) if s['identification_samples'] > 0), None)
    summary['identification'] = None if last is None else dict(
        zip(('upper_mass', 'upper_mass_se', 'fore_mass', 'fore_mass_se', 'residual_rms'),
            last['identified']), samples=last['identification_samples'])
    predictive = next((s for s in statuses if s['latched'] and
                       s['reason'].startswith('predictive stop')), None)
    summary['predictive_stop'] = None if predictive is None else {
        'waypoint': predictive['waypoint'], 'crossing_waypoint': predictive['crossing_waypoint'],
        'lead_time_s': predictive['lead_time'], 'reason': predictive['reason']}
    return summary


def _write_csv(path: Path, rows: List[dict], models) -> Path:
    columns = ['t', 'stamp_ns', 'plan_id', 'waypoint', 'theta0', 'theta1', 'theta2', 'theta3',
               'theta4', 'fx', 'fy', 'fz', 'tx', 'ty', 'tz', 'measured_r1', 'measured_r2',
               'measured_t2', 'measured_residual', 'measured_margin', 'condition',
               'ik_position_error', 'ik_orientation_error', 'plan_model']
    for model in models:
        columns += [f'{model}_r1', f'{model}_r2', f'{model}_t2', f'{model}_margin',
                    f'{model}_well_posed']
    columns.append('note')
    with open(path, 'w', newline='') as stream:
        writer = csv.DictWriter(stream, fieldnames=columns, extrasaction='ignore')
        writer.writeheader()
        for row in rows:
            writer.writerow(row)
    return path


def _write_status_csv(path: Path, statuses: List[dict], t0: int) -> Path:
    with open(path, 'w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(['t', 'sample_stamp_ns', 'state', 'latched', 'margin', 'plan_id', 'reason'])
        for s in statuses:
            t = (s['sample_stamp_ns'] - t0) / _NS if s['sample_stamp_ns'] else ''
            writer.writerow([t, s['sample_stamp_ns'], SafetyState.name_of(s['state']),
                             int(s['latched']), s['margin'], s['plan_id'], s['reason']])
    return path


# --------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------
_LABELS = {'r1': 'shoulder force |r1| [N]', 'r2': 'elbow force |r2| [N]',
           't2': 'elbow torque |t2| [N m]'}
_COLORS = dict(zip(FORCE_MODELS, ('tab:blue', 'tab:orange', 'tab:green', 'tab:purple', 'tab:brown',
                                    'tab:pink', 'tab:olive', 'tab:cyan')))


def _series(rows, key):
    t = np.array([r['t'] for r in rows if key in r])
    v = np.array([r[key] for r in rows if key in r], dtype=float)
    return t, v


def _ceiling(values, limit: float) -> float:
    """y range: the limit with headroom, or the measured peak when it is higher (up to 3x)."""
    finite = [v for v in values if math.isfinite(v)]
    peak = max(finite) if finite else 0.0
    return min(3.0 * limit, max(1.15 * limit, 1.05 * peak))


def _plot(out: Path, rows, statuses, limits, models, t0, summary) -> Dict[str, str]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    analysed = [r for r in rows if 'measured_r1' in r]
    limit_of = {'r1': limits.shoulder_force_max, 'r2': limits.elbow_force_max,
                't2': limits.elbow_torque_max}
    files = {}
    title = Path(summary['bag']['path']).parent.name
    if not summary['bag']['complete']:
        title += ' (salvaged)'

    fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
    for ax, q in zip(axes, _QUANTITIES):
        top = limit_of[q]
        for model in models:
            t, v = _series(analysed, f'{model}_{q}')
            if len(t):
                ax.plot(t, np.clip(v, 0, 3 * top), color=_COLORS.get(model), lw=1.2,
                        label=model.replace('_', ' '))
        t, v = _series(analysed, f'measured_{q}')
        if len(t):
            ax.plot(t, v, color='black', lw=1.4, label='measured')
        ax.axhline(top, color='red', ls='--', lw=1.0, label='limit')
        ax.set_ylabel(_LABELS[q])
        ax.set_ylim(0, _ceiling(v if len(t) else [], top))
        ax.grid(alpha=0.3)
    axes[0].legend(loc='upper right', fontsize=8, ncol=3)
    axes[0].set_title(f'Reaction forces under every model (cf. paper Fig. 4) - {title}')
    axes[-1].set_xlabel('time [s]')
    fig.tight_layout()
    path = out / 'forces_models.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files['forces_models_png'] = str(path)

    fig, axes = plt.subplots(4, 1, figsize=(9, 11), sharex=True)
    for ax, q in zip(axes, _QUANTITIES):
        t, measured = _series(analysed, f'measured_{q}')
        predicted = np.array([r.get(f"{r['plan_model']}_{q}", np.nan) if r.get('plan_model')
                              else np.nan for r in analysed], dtype=float)
        if len(t):
            ax.plot(t, measured, color='black', lw=1.4, label='measured')
            ax.plot(t, predicted, color='tab:green', lw=1.2, ls='-.',
                    label='predicted (plan model)')
            ax.fill_between(t, measured, predicted, color='gray', alpha=0.25,
                            label='difference')
        ax.axhline(limit_of[q], color='red', ls='--', lw=1.0, label='limit')
        ax.set_ylabel(_LABELS[q])
        ax.set_ylim(0, _ceiling(measured, limit_of[q]))
        ax.grid(alpha=0.3)
    axes[0].legend(loc='upper right', fontsize=8, ncol=2)
    axes[0].set_title(f'Measured vs predicted (cf. paper Fig. 6) - {title}')
    ax = axes[3]
    t, margin = _series(analysed, 'measured_margin')
    if len(t):
        ax.plot(t, margin, color='black', lw=1.2, label='measured margin')
    ax.axhline(0.0, color='red', ls='--', lw=1.0)
    ax.axhline(1.0 - limits.warn_fraction, color='orange', ls=':', lw=1.0, label='warn')
    ax.set_ylabel('margin (1 - value/limit)')
    ax.set_ylim(-0.5, 1.05)
    if statuses:
        ts = np.array([(s['sample_stamp_ns'] - t0) / _NS for s in statuses if s['sample_stamp_ns']])
        st = np.array([s['state'] for s in statuses if s['sample_stamp_ns']])
        if len(ts):
            twin = ax.twinx()
            twin.step(ts, st, where='post', color='tab:red', alpha=0.6, label='monitor state')
            twin.set_yticks([int(s) for s in SafetyState], [s.name for s in SafetyState])
            twin.set_ylim(-0.2, 3.5)
    ax.legend(loc='lower left', fontsize=8)
    ax.set_xlabel('time [s]')
    ax.grid(alpha=0.3)
    fig.tight_layout()
    path = out / 'measured_vs_predicted.png'
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files['measured_vs_predicted_png'] = str(path)
    return files


# --------------------------------------------------------------------------------------------
# CLI
# --------------------------------------------------------------------------------------------
def _fmt(value, unit='', digits=1) -> str:
    if value is None:
        return '-'
    if isinstance(value, str):
        return value
    return f'{value:.{digits}f}{unit}'


def format_summary(summary: dict) -> str:
    """The human-readable summary table."""
    lines = [f"bag: {summary['bag']['report']}",
             f"samples: {summary['samples']['analysed']} analysed of {summary['samples']['paired']}"
             f" paired robot samples over {summary['samples']['duration_s']:.1f} s; plans: "
             f"{', '.join(summary['plans']) or 'none'}"]
    lim = summary['limits']
    lines.append(f"limits: shoulder {lim['shoulder_force_max']:g} N, elbow {lim['elbow_force_max']:g} N,"
                 f" elbow torque {lim['elbow_torque_max']:g} N*m")
    header = f"{'':<16}{'peak r1 [N]':>12}{'peak r2 [N]':>12}{'peak t2':>9}{'min margin':>12}{'over [s]':>10}"
    lines.append(header)
    entries = [('measured', summary['measured'])] + list(summary['models'].items())
    for name, e in entries:
        lines.append(f"{name:<16}{_fmt(e['peak_r1']['value']):>12}{_fmt(e['peak_r2']['value']):>12}"
                     f"{_fmt(e['peak_t2']['value'], digits=2):>9}"
                     f"{_fmt(e['min_margin']['value'], digits=3):>12}"
                     f"{_fmt(e['time_over_limit_s'], digits=2):>10}")
    res = summary['measured']['residual']
    lines.append(f"equilibrium residual (measured): max {_fmt(res['max'], digits=3)}, mean "
                 f"{_fmt(res['mean'], digits=3)} [N, N*m]")
    err = summary['measured_vs_predicted']
    parts = []
    for q, e in err['error'].items():
        if e:
            parts.append(f"{q} rms {e['rms']:.2f} / max {e['max_abs']:.2f}")
    lines.append(f"measured vs predicted ({', '.join(err['model']) or '-'}): "
                 f"{'; '.join(parts) or '-'}")
    fits = [(e['r1']['rms'] + e['r2']['rms'], name) for name, e in summary['measured_vs_models'].items()
            if e['r1'] and e['r2']]
    if fits:
        lines.append('measured vs each model, rms r1 + r2 [N]: '
                     + ', '.join(f'{name} {value:.2f}' for value, name in sorted(fits)))
    mon = summary['monitor']
    if mon['statuses']:
        first = mon['first_latched']
        lines.append(f"live monitor: {mon['statuses']} statuses {mon['states']}"
                     + (f"; first latched {first['state']}: {first['reason']}" if first else ''))
    for key, value in summary.get('files', {}).items():
        lines.append(f'{key}: {value}')
    return '\n'.join(lines)


def main(argv: Optional[List[str]] = None) -> None:
    ap = argparse.ArgumentParser(prog='analyze_bag', description=__doc__.split('\n\n')[0])
    ap.add_argument('bag', help='bag directory or .mcap file')
    ap.add_argument('--out', required=True, help='output directory')
    ap.add_argument('--max-rate', type=float, default=200.0,
                    help='analysed samples per second at most (0: all) [default 200]')
    ap.add_argument('--models', default=','.join(FORCE_MODELS), help='comma-separated models')
    ap.add_argument('--no-plots', action='store_true')
    ap.add_argument('--json', action='store_true', help='print the summary as JSON')
    args = ap.parse_args(argv)
    models = [m for m in args.models.split(',') if m]
    unknown = [m for m in models if m not in FORCE_MODELS]
    if unknown:
        ap.error(f'unknown models {unknown}; choose from {", ".join(FORCE_MODELS)}')
    try:
        result = analyze(args.bag, args.out, max_rate=args.max_rate, models=models,
                         plots=not args.no_plots)
    except BagReadError as exc:
        print(f'analyze_bag: {exc}', file=sys.stderr)
        sys.exit(2)
    if args.json:
        print(json.dumps(result.summary, indent=2, default=str))
    else:
        print(format_summary(result.summary))


if __name__ == '__main__':
    main()
