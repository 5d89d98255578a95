"""Benchmark of the robot side (``ros2 run bioplan_executor robot_bench --json FILE``).

Part 1 (this module, ROS-free): stage 3 per default scenario (the planner's scenario file plus
two robot-side extras) - base-pose sampling + Panda IK along a 50-waypoint grasp path, then the
time parameterisation. The limb path of a scenario is the
straight line in limb joint space from its start to its goal pose (the real plans come from the
planner; this isolates stage 3). Per run: wall time of sampling + IK, total planning time,
samples tried, rejections per cause, success, IK errors, trajectory duration.

Part 2 (``--driver``, :func:`driver_rate_benchmark`): the mock Franka driver's achieved publish
rate and period jitter, measured by :mod:`.driver`; without ROS 2 or a built workspace,
``--driver`` reports it as not available.

Part 3 (``--recovery``, :func:`bench_recovery`): for every successful stage-3 plan, stops at
10 %, 40 % and 80 % of its waypoints, and the time to build each recovery motion from there with
the base fixed (:mod:`bioplan_executor.execution.recovery_core`): retreat and resume (the executed path re-timed), recover
to the scenario's start pose (fixed-base Panda IK along a straight limb path, collision-checked,
warm-started at the current joints, then timed); success rate per mode.

The aim of issue 5: median <= 1 s for sampling + IK of a 50-waypoint path; of issue 15: 100 %
retreat and resume, median recovery planning <= 0.5 s. Prints tables and writes JSON; no
pass/fail (benchmarks are not tests).
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from bioplan_safety.biomech import DEFAULT_FORCE_MODEL
from bioplan_safety.robot.panda import PandaModel, RobotCoreError

from bioplan_executor.errors import UnreachableError

from bioplan_executor.robot.planner import RobotPlanner, RobotPlannerParams, interpolate_joint_path

__all__ = ['default_scenarios', 'bench_robot_planning', 'bench_recovery', 'summarise_recovery',
           'driver_rate_benchmark', 'main']


#: Robot-side scenarios added to the planner's (grasp reachable from above along the whole path).
EXTRA_SCENARIOS = [('extra:rest_to_elbow_bent_90_raised', 'rest', 'elbow_bent_90_raised')]


def default_scenarios() -> List[Tuple[str, str, str]]:
    """(name, start, goal) of the planner's scenario file (if installed) plus EXTRA_SCENARIOS."""
    try:
        from bioplan_planner.scenarios import load_scenarios

        sc = load_scenarios()
        base = [(s.name, s.start, s.goal) for s in sc.scenarios.values()]
    except Exception:  # the planner package is optional for this benchmark
        base = [('rest_to_raised_vertical', 'rest', 'raised_vertical')]
    return base + EXTRA_SCENARIOS


def _pose_table(side: str) -> Dict[str, np.ndarray]:
    try:
        from bioplan_planner.scenarios import load_scenarios

        return {n: p.theta for n, p in load_scenarios().poses.items()}
    except Exception:
        from bioplan_safety.biomech.model import reference_poses

        return reference_poses(side)


def bench_robot_planning(scenarios: Sequence[Tuple[str, str, str]], sides: Sequence[str],
                         seeds: Sequence[int], waypoints: int = 50,
                         max_samples: Optional[int] = None, time_budget: Optional[float] = None,
                         params: Optional[RobotPlannerParams] = None) -> List[Dict]:
    """Run stage 3 for every scenario, side and seed; one dict per run."""
    from bioplan_safety.biomech.model import ArmModel

    planner = RobotPlanner(PandaModel.load(), params)
    runs = []
    for side in sides:
        arm = ArmModel.default(side)
        poses = _pose_table(side)
        for name, start, goal in scenarios:
            th = interpolate_joint_path(poses[start], poses[goal], waypoints)
            for seed in seeds:
                t0 = time.perf_counter()
                row = {'scenario': name, 'side': side, 'seed': int(seed), 'waypoints': waypoints}
                try:
                    r = planner.plan_limb(arm, th, seed=int(seed), max_samples=max_samples,
                                          time_budget=time_budget)
                    row.update(success=True, sampling_ik_time=r.sampling_time,
                               planning_time=r.planning_time, samples_tried=r.samples_tried,
                               rejections=r.rejections, robot_waypoints=len(r.q),
                               max_ik_position_error=r.max_ik_position_error,
                               max_ik_orientation_error=r.max_ik_orientation_error,
                               min_clearance=r.min_clearance,
                               trajectory_duration=r.trajectory.duration,
                               max_joint_step=float(np.max(np.abs(np.diff(r.q, axis=0))))
                               if len(r.q) > 1 else 0.0,
                               base_pose=[float(v) for v in r.base_pose])
                except UnreachableError as e:
                    res = getattr(e, 'result', None)
                    row.update(success=False, error_code=e.code, message=str(e),
                               sampling_ik_time=time.perf_counter() - t0,
                               planning_time=time.perf_counter() - t0,
                               samples_tried=res.samples_tried if res else 0,
                               rejections=res.rejections if res else {})
                except RobotCoreError as e:
                    row.update(success=False, error_code=e.code, message=str(e),
                               sampling_ik_time=time.perf_counter() - t0,
                               planning_time=time.perf_counter() - t0, samples_tried=0,
                               rejections={})
                runs.append(row)
    return runs


def bench_recovery(scenarios: Sequence[Tuple[str, str, str]], side: str, seeds: Sequence[int],
                   waypoints: int = 50, fractions: Sequence[float] = (0.1, 0.4, 0.8),
                   params: Optional[RobotPlannerParams] = None) -> List[Dict]:
    """Recovery planning from stops along each scenario's robot plan; one dict per attempt."""
    from bioplan_safety.biomech.model import ArmModel

    from bioplan_executor.execution.recovery_core import (HeldContext, RecoveryPlanner,
                                                          nearest_on_path)

    panda = PandaModel.load()
    planner = RobotPlanner(panda, params)
    rp = planner.params
    recovery = RecoveryPlanner(panda, timing=rp.timing, ik=rp.ik, collision=rp.collision,
                               check_collisions=rp.check_collisions, max_limb_step=rp.max_limb_step)
    arm = ArmModel.default(side)
    poses = _pose_table(side)
    rows = []
    for name, start, goal in scenarios:
        th = interpolate_joint_path(poses[start], poses[goal], waypoints)
        for seed in seeds:
            try:
                r = planner.plan_limb(arm, th, seed=int(seed))
            except RobotCoreError:
                continue   # no robot plan: nothing held, nothing to recover (part 1 counts it)
            ctx = HeldContext(name, side, r.wMb, r.eMg, r.trajectory.positions, r.limb_thetas,
                              tuple(r.trajectory.joint_names))
            for f in fractions:
                k = int(round(f * (len(r.q) - 1)))
                q_now, theta_now = r.q[k], r.limb_thetas[k]
                s, _ = nearest_on_path(ctx.robot_path, q_now)
                for mode in ('retreat', 'resume', 'recover'):
                    row = {'scenario': name, 'seed': int(seed), 'stop': f, 'mode': mode}
                    t0 = time.perf_counter()
                    try:
                        if mode == 'recover':
                            limb = interpolate_joint_path(theta_now, poses[start], 20)
                            m = recovery.recover(ctx, q_now, arm, limb)
                        else:
                            m = recovery.along_plan(mode, ctx, q_now, s)
                        row.update(success=True, planning_time=time.perf_counter() - t0,
                                   duration=m.trajectory.duration,
                                   waypoints=len(m.trajectory.positions))
                    except RobotCoreError as e:
                        row.update(success=False, planning_time=time.perf_counter() - t0,
                                   error_code=e.code, message=str(e))
                    rows.append(row)
    return rows


def bench_monitor_lift(weights: Sequence[float] = (0.0, 0.01), seed: int = 1,
                       hold_s: float = 10.0) -> List[Dict]:
    """The monitor core on the Fig. 4 lift as the driver core simulates it (1 kHz, noise, the
    true arm), side by side for each ``ik_reference_weight``: per-sample time and the
    reconstruction's error against the simulated arm, during the lift and ``hold_s`` after."""
    import dataclasses as dc

    from bioplan_safety.biomech.model import ArmModel
    from bioplan_safety.monitor.core import MonitorCore, MonitorParams

    from bioplan_executor.driver import DriverParams, DriverSim, TrajectoryCommand

    panda = PandaModel.load()
    arm = ArmModel.default('right')
    poses = _pose_table('right')
    th = interpolate_joint_path(poses['rest'], poses['raised_vertical'], 50)
    plan = RobotPlanner(panda).plan_limb(arm, th, seed=seed)
    traj = plan.trajectory
    out = []
    for w in weights:
        sim = DriverSim(panda, DriverParams(seed=seed), traj.positions[0])
        sim.set_limb_plan('right', th[0])
        sim.set_robot_plan(plan.wMb, plan.eMg, traj.positions[0])
        core = MonitorCore(MonitorParams(ik_reference_weight=float(w)), panda)
        core.set_robot_plan('lift', plan.wMb, plan.eMg)
        core.set_limb_plan('lift', 'right', DEFAULT_FORCE_MODEL, th)
        t_ns = 1_000_000_000
        sim.step(t_ns)
        sim.update_load()
        sim.command(TrajectoryCommand(tuple(traj.joint_names), traj.times, traj.positions,
                                      traj.velocities, None), t_ns)
        n = int((traj.duration + hold_s) * 1000)
        cost, err_lift, err_hold = [], [], []
        for i in range(n):
            t_ns += 1_000_000
            smp = sim.step(t_ns)
            if i % 10 == 0:
                sim.update_load()
            q, tau, bMe, J = smp.q.copy(), smp.tau_J.copy(), smp.bMe.copy(), smp.J.copy()
            c0 = time.perf_counter()
            core.on_robot_state(t_ns, q, tau, bMe, t_ns)
            core.on_jacobian(t_ns, q, J, t_ns)
            cost.append(time.perf_counter() - c0)
            m = core.measurement
            if m is not None and m.theta is not None and sim.load_state.attached:
                e = float(np.max(np.abs(m.theta - sim.load_state.theta)))
                (err_lift if i < traj.duration * 1000 else err_hold).append(e)
        cost_us = np.array(cost) * 1e6
        out.append({'ik_reference_weight': float(w), 'samples': n,
                    'us_per_sample_mean': float(cost_us.mean()),
                    'us_per_sample_p50': float(np.percentile(cost_us, 50)),
                    'us_per_sample_p99': float(np.percentile(cost_us, 99)),
                    'lift_error_max_deg': float(np.degrees(max(err_lift))) if err_lift else None,
                    'hold_error_max_deg': float(np.degrees(max(err_hold))) if err_hold else None,
                    'state': core.state, 'reason': core.reason})
    return out


def summarise_recovery(rows: List[Dict]) -> List[Dict]:
    """Per mode (and over all stops): attempts, success rate, median / p90 / max planning time."""
    out = []
    for mode in ('retreat', 'resume', 'recover'):
        rs = [r for r in rows if r['mode'] == mode]
        if not rs:
            continue
        t = sorted(r['planning_time'] for r in rs)
        ok = sum(r['success'] for r in rs)
        out.append({'mode': mode, 'attempts': len(rs), 'successes': ok,
                    'success_rate': ok / len(rs), 'median_planning_time': statistics.median(t),
                    'p90_planning_time': t[min(len(t) - 1, int(0.9 * len(t)))],
                    'max_planning_time': t[-1],
                    'failures': sorted({r.get('error_code', '') for r in rs if not r['success']})})
    return out


def summarise(runs: List[Dict]) -> List[Dict]:
    """Per (scenario, side): success rate and medians."""
    out = []
    keys = []
    for r in runs:
        k = (r['scenario'], r['side'])
        if k not in keys:
            keys.append(k)
    for k in keys:
        rs = [r for r in runs if (r['scenario'], r['side']) == k]
        ok = [r for r in rs if r['success']]
        rej: Dict[str, int] = {}
        for r in rs:
            for c, n in r.get('rejections', {}).items():
                rej[c] = rej.get(c, 0) + n
        out.append({
            'scenario': k[0], 'side': k[1], 'runs': len(rs), 'successes': len(ok),
            'median_sampling_ik_time': statistics.median(r['sampling_ik_time'] for r in rs),
            'median_sampling_ik_time_success': statistics.median(r['sampling_ik_time'] for r in ok)
            if ok else None,
            'max_sampling_ik_time': max(r['sampling_ik_time'] for r in rs),
            'median_samples_tried': statistics.median(r['samples_tried'] for r in rs),
            'rejections': rej,
            'max_ik_position_error': max((r['max_ik_position_error'] for r in ok), default=None),
            'max_ik_orientation_error': max((r['max_ik_orientation_error'] for r in ok),
                                            default=None),
            'median_trajectory_duration': statistics.median(r['trajectory_duration'] for r in ok)
            if ok else None,
        })
    return out


# ============================================================================================
# Part 2 - driver rate / jitter: the mock driver (real process) measured by bench/driver.py.
# main() stores the dict it returns under "driver" in the JSON.
# ============================================================================================
def driver_rate_benchmark(duration: float = 5.0) -> Optional[Dict]:
    """Achieved publish rate and period jitter of the mock Franka driver (:mod:`.driver`).

    The driver runs in its own process at 1 kHz with SCHED_FIFO 40 where permitted; prints its
    table and returns :func:`.driver.run_driver_benchmark`'s dict.

    Returns
    -------
    dict or None
        None: not available (no ROS 2 / workspace not built); the reason is printed.
    """
    try:
        from bioplan_executor.bench.driver import format_table, run_driver_benchmark
        result = run_driver_benchmark(duration_s=duration, rate_hz=1000.0, realtime_priority=40)
    except (ImportError, FileNotFoundError, RuntimeError) as exc:
        print(f'driver benchmark not available: {exc}')
        return None
    print(format_table(result))
    return result


# ============================================================================================
def _fmt(v, spec='.3f'):
    return '-' if v is None else format(v, spec)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(prog='robot_bench', description=__doc__.split('\n')[0])
    ap.add_argument('--json', metavar='FILE', help='write the results as JSON to FILE')
    ap.add_argument('--sides', nargs='+', default=['right'], choices=['right', 'left'])
    ap.add_argument('--seeds', type=int, default=5, help='runs per scenario (seeds 0..n-1)')
    ap.add_argument('--waypoints', type=int, default=50)
    ap.add_argument('--scenarios', nargs='*', help='scenario names (default: all defaults)')
    ap.add_argument('--max-samples', type=int, default=None)
    ap.add_argument('--time-budget', type=float, default=None, help='[s] per planning run')
    ap.add_argument('--driver', action='store_true', help='also run the driver rate benchmark')
    ap.add_argument('--driver-duration', type=float, default=5.0)
    ap.add_argument('--monitor-lift', action='store_true',
                    help='the monitor core on the simulated Fig. 4 lift, with and without the '
                         'null-space reference (per-sample time, reconstruction error)')
    ap.add_argument('--recovery', action='store_true',
                    help='also time the recovery motions from stops at 10/40/80 %% (issue 15)')
    args = ap.parse_args(argv)

    scen = default_scenarios()
    if args.scenarios:
        known = {s[0]: s for s in scen}
        missing = [n for n in args.scenarios if n not in known]
        if missing:
            ap.error(f'unknown scenario(s) {missing}; known: {sorted(known)}')
        scen = [known[n] for n in args.scenarios]
    t0 = time.perf_counter()
    runs = bench_robot_planning(scen, args.sides, range(args.seeds), args.waypoints,
                                args.max_samples, args.time_budget)
    summary = summarise(runs)
    all_t = [r['sampling_ik_time'] for r in runs]
    ok_t = [r['sampling_ik_time'] for r in runs if r['success']]

    hdr = (f"{'scenario':32s} {'side':5s} {'ok':>5s} {'med t[s]':>9s} {'max t[s]':>9s} "
           f"{'med smp':>8s} {'ik':>4s} {'lim':>4s} {'col':>4s} {'dis':>4s} {'err mm':>7s} "
           f"{'err rad':>8s} {'T[s]':>6s}")
    print(hdr)
    print('-' * len(hdr))
    for s in summary:
        rj = s['rejections']
        ep = s['max_ik_position_error']
        print(f"{s['scenario']:32s} {s['side']:5s} {s['successes']:>2d}/{s['runs']:<2d} "
              f"{s['median_sampling_ik_time']:9.3f} {s['max_sampling_ik_time']:9.3f} "
              f"{s['median_samples_tried']:8.1f} {rj.get('ik', 0):4d} {rj.get('joint_limits', 0):4d} "
              f"{rj.get('collision', 0):4d} {rj.get('discontinuity', 0):4d} "
              f"{_fmt(ep * 1e3 if ep is not None else None, '7.3f'):>7s} "
              f"{_fmt(s['max_ik_orientation_error'], '8.5f'):>8s} "
              f"{_fmt(s['median_trajectory_duration'], '6.1f'):>6s}")
    med_all = statistics.median(all_t) if all_t else None
    med_ok = statistics.median(ok_t) if ok_t else None
    print(f'\nmedian sampling+IK time: all runs {_fmt(med_all)} s, successful runs {_fmt(med_ok)} s '
          f'({len(ok_t)}/{len(runs)} successful; aim: median <= 1 s)')

    recovery = None
    if args.recovery:
        rows = bench_recovery(scen, args.sides[0], range(args.seeds), args.waypoints)
        recovery = {'summary': summarise_recovery(rows), 'runs_detail': rows}
        print(f"\nrecovery from stops at 10/40/80 % ({args.sides[0]} arm, base fixed):")
        print(f"{'mode':8s} {'ok':>7s} {'med t[s]':>9s} {'p90 t[s]':>9s} {'max t[s]':>9s}  failures")
        for r in recovery['summary']:
            print(f"{r['mode']:8s} {r['successes']:>3d}/{r['attempts']:<3d} "
                  f"{r['median_planning_time']:9.3f} {r['p90_planning_time']:9.3f} "
                  f"{r['max_planning_time']:9.3f}  {', '.join(r['failures']) or '-'}")
        print('aim: 100 % retreat and resume, median planning <= 0.5 s')

    monitor_lift = None
    if args.monitor_lift:
        monitor_lift = bench_monitor_lift()
        print(f"\nmonitor core on the simulated Fig. 4 lift (+10 s held):")
        print(f"{'ref weight':>10s} {'mean us':>8s} {'p50 us':>7s} {'p99 us':>7s} "
              f"{'lift err deg':>12s} {'hold err deg':>12s}")
        for r in monitor_lift:
            print(f"{r['ik_reference_weight']:10.3f} {r['us_per_sample_mean']:8.1f} "
                  f"{r['us_per_sample_p50']:7.1f} {r['us_per_sample_p99']:7.1f} "
                  f"{_fmt(r['lift_error_max_deg'], '12.3f')} {_fmt(r['hold_error_max_deg'], '12.3f')}")

    driver = None
    if args.driver:
        driver = driver_rate_benchmark(args.driver_duration)
        print('driver benchmark:', driver if driver is not None else 'not available (hook)')

    if args.json:
        doc = {
            'benchmark': 'robot_bench', 'created': time.strftime('%Y-%m-%dT%H:%M:%S'),
            'host': {'python': sys.version.split()[0], 'machine': platform.machine(),
                     'processor': platform.processor()},
            'config': {'sides': args.sides, 'seeds': args.seeds, 'waypoints': args.waypoints,
                       'max_samples': args.max_samples, 'time_budget': args.time_budget},
            'median_sampling_ik_time_all': med_all, 'median_sampling_ik_time_success': med_ok,
            'successes': len(ok_t), 'runs': len(runs), 'wall_time': time.perf_counter() - t0,
            'summary': summary, 'runs_detail': runs, 'driver': driver, 'recovery': recovery,
            'monitor_lift': monitor_lift,
        }
        with open(args.json, 'w') as f:
            json.dump(doc, f, indent=2, default=float)
        print(f'wrote {args.json}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
