"""``study report DIR``: the study's summary table and plots (ROS-free, matplotlib Agg).

Writes into ``DIR/report/``:

- ``summary.csv`` / ``summary.md`` (also printed): one line per limits variant, sex, scenario and
  force model: tasks, successes, success rate, minimum and median force margin (over successful
  tasks), median planning time and path lengths, failures per tightest constraint;
- ``cells.csv``: one line per heat-map cell (the same groups split by body mass and height);
- ``heatmap_<limits>_<sex>.png``: per scenario (rows) and force model (columns side by side), the
  success rate and the minimum margin over body mass x height; a failing cell names its tightest
  constraint (S shoulder, E elbow, T torque, I ill-posed, C collision, R range of motion);
- ``failures.png``: failed tasks per tightest constraint, per scenario and force model;
- ``report.json``: the groups, the cells and the file list (the numbers of the tables).

The minimum margin of a cell is the minimum over its successful tasks (blank when none).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
from collections import Counter, defaultdict

import numpy as np

from bioplan_executor.study.store import ResultStore

__all__ = ['build_report', 'main', 'ABBREV']

ABBREV = {'shoulder_force': 'S', 'elbow_force': 'E', 'elbow_torque': 'T', 'ill_posed': 'I',
          'collision': 'C', 'rom': 'R', 'none': '?', None: '?'}
_FAIL_ORDER = ('shoulder_force', 'elbow_force', 'elbow_torque', 'ill_posed', 'collision', 'rom',
               'other')


def _rows(directory: str) -> list:
    store = ResultStore(directory)
    if not store.exists():
        raise FileNotFoundError(f'no study in {directory} (no study.json)')
    return store.read().to_pylist(), store.meta()


def _med(vals):
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    return float(np.median(vals)) if vals else None


def _fail_kind(r: dict) -> str:
    t = r.get('tightest')
    return t if (not r['success'] and t in _FAIL_ORDER) else 'other'


def _group(rows, keys):
    out = defaultdict(list)
    for r in rows:
        out[tuple(r[k] for k in keys)].append(r)
    return out


def _stats(rs: list) -> dict:
    ok = [r for r in rs if r['success']]
    fails = Counter(_fail_kind(r) for r in rs if not r['success'])
    margins = [r['min_force_margin'] for r in ok if r['min_force_margin'] is not None]
    d = {'tasks': len(rs), 'successes': len(ok), 'success_rate': len(ok) / len(rs),
         'min_margin': min(margins) if margins else None, 'median_margin': _med(margins),
         'median_plan_time_s': _med([r['plan_time_s'] for r in rs]),
         'median_to_pos_len_m': _med([r['to_pos_len_m'] for r in ok]),
         'median_to_ori_len_rad': _med([r['to_ori_len_rad'] for r in ok]),
         'tightest_failure': fails.most_common(1)[0][0] if fails else None,
         'tightest_success': (Counter(r['tightest'] for r in ok).most_common(1)[0][0]
                              if ok else None)}
    for k in _FAIL_ORDER:
        d[f'fail_{k}'] = fails.get(k, 0)
    if any(r['robot_enabled'] for r in rs):
        d['robot_successes'] = sum(1 for r in rs if r['robot_success'])
    return d


def _fmt(v, nd=3):
    if v is None:
        return '-'
    if isinstance(v, float):
        return f'{v:.{nd}f}'
    return str(v)


def _write_csv(path, records):
    keys = list(records[0]) if records else []
    for r in records:
        for k in r:
            if k not in keys:
                keys.append(k)
    with open(path, 'w', newline='', encoding='utf-8') as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in records:
            w.writerow({k: ('' if r.get(k) is None else r.get(k)) for k in keys})


def _axis_label(values, percentiles, unit, fmt):
    out = []
    for v, p in zip(values, percentiles):
        out.append(f'P{p:g}\n{fmt % v} {unit}' if p is not None else f'{fmt % v} {unit}')
    return out


def _heatmap(path, rows, limits, sex, scenarios, models):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib import colors

    rs = [r for r in rows if r['limits'] == limits and r['sex'] == sex]
    masses = sorted({r['body_mass_kg'] for r in rs})
    heights = sorted({r['height_m'] for r in rs})
    mp = {r['body_mass_kg']: r['mass_percentile'] for r in rs}
    hp = {r['height_m']: r['height_percentile'] for r in rs}
    cells = _group(rs, ('scenario', 'force_model', 'body_mass_kg', 'height_m'))
    n_r, n_c = len(scenarios), 2 * len(models)
    fig, axes = plt.subplots(n_r, n_c, figsize=(3.1 * n_c + 1.0, 2.6 * n_r + 1.2), squeeze=False)
    margin_norm = colors.Normalize(vmin=0.0, vmax=1.0)
    lim0 = rs[0] if rs else {}
    fig.suptitle(f'{sex}, limits "{limits}" ({_fmt(lim0.get("shoulder_force_max"), 0)} N / '
                 f'{_fmt(lim0.get("elbow_force_max"), 0)} N / '
                 f'{_fmt(lim0.get("elbow_torque_max"), 1)} N*m): success rate and minimum force '
                 f'margin over body mass x height\nfailing cells: tightest constraint (S shoulder, '
                 f'E elbow, T torque, I ill-posed, C collision, R ROM)', fontsize=10)
    ims = [None, None]
    for i, scen in enumerate(scenarios):
        for j, model in enumerate(models):
            succ = np.full((len(heights), len(masses)), np.nan)
            marg = np.full_like(succ, np.nan)
            tight = [['' for _ in masses] for _ in heights]
            for a, m in enumerate(masses):
                for b, h in enumerate(heights):
                    c = cells.get((scen, model, m, h))
                    if not c:
                        continue
                    st = _stats(c)
                    succ[b, a] = st['success_rate']
                    marg[b, a] = np.nan if st['min_margin'] is None else st['min_margin']
                    if st['successes'] < st['tasks']:
                        tight[b][a] = ABBREV.get(st['tightest_failure'], '?')
            for k, (data, cmap, norm, title) in enumerate((
                    (succ, 'RdYlGn', colors.Normalize(0.0, 1.0), 'success rate'),
                    (marg, 'viridis', margin_norm, 'min margin'))):
                ax = axes[i, 2 * j + k]
                im = ax.imshow(data, origin='lower', cmap=cmap, norm=norm, aspect='auto')
                ims[k] = im
                for a in range(len(masses)):
                    for b in range(len(heights)):
                        v = data[b, a]
                        if np.isnan(v):
                            txt = tight[b][a] or '-'
                        elif k == 0:
                            txt = f'{100 * v:.0f}%' + (f'\n{tight[b][a]}' if tight[b][a] else '')
                        else:
                            txt = f'{v:.2f}'
                        ax.text(a, b, txt, ha='center', va='center', fontsize=8,
                                color='black' if k == 0 or np.isnan(v) or v > 0.5 else 'white')
                ax.set_xticks(range(len(masses)))
                ax.set_xticklabels(_axis_label(masses, [mp[m] for m in masses], 'kg', '%.0f'),
                                   fontsize=7)
                ax.set_yticks(range(len(heights)))
                ax.set_yticklabels(_axis_label(heights, [hp[h] for h in heights], 'm', '%.2f'),
                                   fontsize=7)
                if i == 0:
                    ax.set_title(f'{model}: {title}', fontsize=9)
                if 2 * j + k == 0:
                    ax.set_ylabel(f'{scen}\nheight', fontsize=8)
                if i == n_r - 1:
                    ax.set_xlabel('body mass', fontsize=8)
    fig.tight_layout(rect=(0, 0, 0.93, 0.93))
    for k, (im, label) in enumerate(zip(ims, ('success rate', 'min force margin'))):
        if im is not None:
            cax = fig.add_axes((0.945, 0.12 + 0.42 * (1 - k), 0.012, 0.35))
            fig.colorbar(im, cax=cax).set_label(label, fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _failures_plot(path, rows, scenarios, models, limits):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    labels, stacks = [], {k: [] for k in _FAIL_ORDER}
    for lim in limits:
        for scen in scenarios:
            for model in models:
                rs = [r for r in rows if r['limits'] == lim and r['scenario'] == scen
                      and r['force_model'] == model and not r['success']]
                c = Counter(_fail_kind(r) for r in rs)
                labels.append(f'{lim} | {scen} | {model}')
                for k in _FAIL_ORDER:
                    stacks[k].append(c.get(k, 0))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.45 * len(labels) + 2), 6.0))
    bottom = np.zeros(len(labels))
    for k in _FAIL_ORDER:
        v = np.array(stacks[k], float)
        if v.any():
            ax.bar(range(len(labels)), v, bottom=bottom, label=k)
            bottom += v
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels, fontsize=7, rotation=40, ha='right')
    ax.set_ylabel('failed tasks')
    ax.set_title('tightest constraint of the failed tasks')
    if bottom.any():
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, 'no failed task', transform=ax.transAxes, ha='center')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_report(directory: str, out=None) -> dict:
    """Write the report files into ``DIR/report`` (see the module docstring); return report.json."""
    rows, meta = _rows(directory)
    if not rows:
        raise ValueError(f'{directory} has no result rows yet')
    rdir = os.path.join(os.path.abspath(directory), 'report')
    os.makedirs(rdir, exist_ok=True)
    scen_order = [s for s in meta.get('scenarios', []) if any(r['scenario'] == s for r in rows)]
    model_order = [m for m in meta.get('force_models', []) if any(r['force_model'] == m for r in rows)]
    limit_order = [m for m in meta.get('limits', {}) if any(r['limits'] == m for r in rows)]
    sexes = [s for s in ('male', 'female') if any(r['sex'] == s for r in rows)]

    gkeys = ('limits', 'sex', 'scenario', 'force_model')
    groups = []
    for key, rs in sorted(_group(rows, gkeys).items(),
                          key=lambda kv: (limit_order.index(kv[0][0]), sexes.index(kv[0][1]),
                                          scen_order.index(kv[0][2]), model_order.index(kv[0][3]))):
        groups.append({**dict(zip(gkeys, key)), **_stats(rs)})
    ckeys = gkeys + ('body_mass_kg', 'height_m')
    cells = [{**dict(zip(ckeys, key)), **_stats(rs)}
             for key, rs in sorted(_group(rows, ckeys).items())]
    _write_csv(os.path.join(rdir, 'summary.csv'), groups)
    _write_csv(os.path.join(rdir, 'cells.csv'), cells)

    cols = [('limits', 'limits'), ('sex', 'sex'), ('scenario', 'scenario'),
            ('force_model', 'model'), ('tasks', 'tasks'), ('success_rate', 'success'),
            ('min_margin', 'min margin'), ('median_margin', 'median margin'),
            ('median_plan_time_s', 'plan time (s)'), ('median_to_pos_len_m', 'path (m)'),
            ('median_to_ori_len_rad', 'path (rad)'), ('tightest_failure', 'tightest failing')]
    lines = ['| ' + ' | '.join(c[1] for c in cols) + ' |',
             '|' + '---|' * len(cols)]
    for g in groups:
        cells_txt = []
        for k, _ in cols:
            v = g[k]
            cells_txt.append(f'{100 * v:.0f} %' if k == 'success_rate' else _fmt(v, 2 if 'len' in k or 'time' in k else 3))
        lines.append('| ' + ' | '.join(cells_txt) + ' |')
    n_ok = sum(1 for r in rows if r['success'])
    head = (f'study {meta.get("name")}: {len(rows)}/{meta.get("n_tasks")} tasks with a row, '
            f'{n_ok} successful ({100 * n_ok / len(rows):.1f} %)')
    text = head + '\n\n' + '\n'.join(lines) + '\n'
    with open(os.path.join(rdir, 'summary.md'), 'w', encoding='utf-8') as fh:
        fh.write(text)

    files = ['summary.csv', 'summary.md', 'cells.csv']
    for lim in limit_order:
        for sex in sexes:
            name = f'heatmap_{lim}_{sex}.png'
            _heatmap(os.path.join(rdir, name), rows, lim, sex, scen_order, model_order)
            files.append(name)
    _failures_plot(os.path.join(rdir, 'failures.png'), rows, scen_order, model_order, limit_order)
    files.append('failures.png')
    report = {'name': meta.get('name'), 'n_rows': len(rows), 'n_tasks': meta.get('n_tasks'),
              'successes': n_ok, 'groups': groups, 'cells': cells,
              'files': files + ['report.json']}
    with open(os.path.join(rdir, 'report.json'), 'w', encoding='utf-8') as fh:
        json.dump(report, fh, indent=1)
    print(text, file=out or sys.stdout)
    print(f'wrote {", ".join(files)} and report.json to {rdir}', file=out or sys.stdout)
    return report


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='study report', description=__doc__.split('\n')[0])
    p.add_argument('dir', help='a study output directory')
    args = p.parse_args(argv)
    try:
        build_report(args.dir)
    except (FileNotFoundError, ValueError) as exc:
        print(f'study report: {exc}', file=sys.stderr)
        return 2
    return 0
