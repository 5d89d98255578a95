"""The main job (`make demo`): plan, execute on the mock robot, record, analyse, report.

Starts the whole graph with the launcher, then does what an operator does for the default
scenario (the paper's Fig. 4: the arm resting beside the body is raised vertically): plan the
limb trajectory, plan the robot motion, execute it on the mock Franka with the monitor watching
and the recorder writing the bag, then shuts the graph down, analyses the bag and prints a summary.
Exit code 0 only for a complete, safe run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from bioplan_executor.launcher import Graph, describe_exit


def _step(text: str) -> None:
    print(f'[{time.strftime("%H:%M:%S")}] {text}', flush=True)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='main_job', description=__doc__.split('\n\n')[0])
    parser.add_argument('--scenario', default='', help='scenario name (default: the planner default)')
    parser.add_argument('--seed', type=int, default=1, help='seed for planning and base sampling')
    parser.add_argument('--speed', type=float, default=1.0, help='execution speed scale (0, 1]')
    parser.add_argument('--params', default=None, help='graph parameter file')
    return parser


def run(args) -> int:
    from bioplan_safety.ros.processes import find_executable

    from bioplan_executor.operator.client import OperatorClient
    from bioplan_safety.names import SafetyState
    from bioplan_safety.ros.services import code_name

    graph = Graph(args.params)
    _step(f'starting the graph ({", ".join(graph.processes)}); logs in {graph.log_dir}')
    graph.start()
    report: dict = {}
    ok = False
    try:
        missing = graph.wait_ready(timeout=120.0)
        if missing:
            _step(f'graph not ready: missing {", ".join(missing)}')
            for death in graph.dead_nodes():
                _step(f'node {death.name} died ({death.description}):\n{death.log_tail}')
            return 1
        _step('graph ready')
        with OperatorClient('bioplan_main_job') as client:
            scenarios = client.list_scenarios()
            if not scenarios.success:
                _step(f'list_scenarios failed: {scenarios.message}')
                return 1
            name = args.scenario or scenarios.default_scenario
            by_name = {s.name: s for s in scenarios.scenarios}
            if name not in by_name:
                _step(f'unknown scenario {name!r}; known: {", ".join(by_name)}')
                return 1
            scenario = by_name[name]
            _step(f'planning {name}: {scenario.start_pose} -> {scenario.goal_pose}')
            plan = client.plan(scenario.start_pose, scenario.goal_pose, seed=args.seed)
            if not plan.success:
                _step(f'planning failed: {code_name(plan.error_code)}: {plan.message}')
                return 1
            traj = plan.trajectory
            report['plan'] = {
                'plan_id': plan.plan_id, 'waypoints': len(traj.trajectory.points),
                'force_model': traj.force_model, 'planner': traj.planner,
                'mp': {'pos_len_m': traj.mp_position_length, 'ori_len_rad': traj.mp_orientation_length,
                       'time_s': traj.mp_time},
                'to': {'pos_len_m': traj.to_position_length, 'ori_len_rad': traj.to_orientation_length,
                       'time_s': traj.to_time},
                'min_force_margin': traj.min_force_margin}
            _step(f'plan {plan.plan_id}: {len(traj.trajectory.points)} waypoints; robot motion planning')
            robot = client.plan_robot(plan.plan_id, seed=args.seed)
            if not robot.success:
                _step(f'robot planning failed: {code_name(robot.error_code)}: {robot.message}')
                return 1
            rp = robot.robot_plan
            p = rp.base_pose.pose.position
            report['robot'] = {'base_xyz_m': [p.x, p.y, p.z], 'samples_tried': rp.samples_tried,
                               'points': len(rp.joint_trajectory.points),
                               'planning_time_s': rp.planning_time,
                               'max_ik_position_error_m': rp.max_ik_position_error}
            _step(f'base pose ({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) after {rp.samples_tried} samples; executing')

            last = {'pct': -10.0}

            def on_feedback(fb):
                pct = 100.0 * fb.progress
                if pct - last['pct'] >= 10.0 or fb.safety_state >= SafetyState.STOP:
                    last['pct'] = pct
                    _step(f'  {pct:5.1f} %  waypoint {fb.waypoint}/{fb.waypoint_count}  safety '
                          f'{SafetyState.name_of(fb.safety_state)}  margin {fb.margin:.3f}')

            outcome = client.execute(plan.plan_id, speed_scale=args.speed, record=True,
                                     on_feedback=on_feedback)
            if not outcome.accepted:
                _step('execution goal rejected')
                return 1
            result = outcome.result
            report['execution'] = {'success': result.success, 'code': code_name(result.error_code),
                                   'message': result.message, 'run_id': result.run_id,
                                   'bag_path': result.bag_path, 'duration_s': result.duration,
                                   'min_margin': result.min_margin,
                                   'final_safety': SafetyState.name_of(result.final_safety_state)}
            _step(f'execution {"succeeded" if result.success else "FAILED"}: {result.message}')
            ok = bool(result.success) and result.final_safety_state in (0, 1)
    finally:
        outcome = graph.stop()
        _step('graph stopped: ' + ', '.join(f'{k} {v}' for k, v in outcome.items()))

    bag = report.get('execution', {}).get('bag_path', '')
    if bag and Path(bag).exists():
        out_dir = Path(bag).parent / 'analysis'
        summary_file = out_dir / 'summary.json'
        _step(f'analysing {bag}')
        done = subprocess.run([find_executable('bioplan_safety', 'analyze_bag'), bag, '--out', str(out_dir)],
                              capture_output=True, text=True)
        if done.returncode == 0 and summary_file.exists():
            report['analysis'] = json.loads(summary_file.read_text())
            report['analysis_dir'] = str(out_dir)
        else:
            _step(f'analysis failed ({describe_exit(done.returncode)}): {done.stderr[-2000:]}')
            ok = False
    else:
        _step('no bag was recorded')
        ok = False
    print_summary(report)
    if bag:
        Path(bag).parent.joinpath('main_job_report.json').write_text(json.dumps(report, indent=1))
    _step('complete and safe' if ok else 'NOT a complete, safe run')
    return 0 if ok else 1


def print_summary(report: dict) -> None:
    """The run's table: planning, robot, execution, forces vs limits, files."""
    rows = []
    plan = report.get('plan')
    if plan:
        rows += [('plan id', plan['plan_id']), ('force model / planner', f"{plan['force_model']} / {plan['planner']}"),
                 ('MP length', f"{plan['mp']['pos_len_m']:.3f} m, {plan['mp']['ori_len_rad']:.3f} rad, "
                               f"{plan['mp']['time_s']:.2f} s"),
                 ('TO length', f"{plan['to']['pos_len_m']:.3f} m, {plan['to']['ori_len_rad']:.3f} rad, "
                               f"{plan['to']['time_s']:.2f} s"),
                 ('planned min force margin', f"{plan['min_force_margin']:.3f}")]
    robot = report.get('robot')
    if robot:
        rows += [('base pose (x, y, z)', '(' + ', '.join(f'{v:.3f}' for v in robot['base_xyz_m']) + ') m'),
                 ('base samples tried', str(robot['samples_tried'])),
                 ('robot planning time', f"{robot['planning_time_s']:.2f} s")]
    execution = report.get('execution')
    if execution:
        rows += [('execution', f"{'ok' if execution['success'] else 'FAILED'} ({execution['code']}) "
                               f"{execution['duration_s']:.1f} s, final {execution['final_safety']}"),
                 ('measured min margin', f"{execution['min_margin']:.3f}"), ('bag', execution['bag_path'])]
    analysis = report.get('analysis')
    if analysis:
        limits = analysis.get('limits', {})
        measured = analysis.get('measured', {})
        for key, label, limit in (('peak_r1', 'peak shoulder force', 'shoulder_force_max'),
                                  ('peak_r2', 'peak elbow force', 'elbow_force_max'),
                                  ('peak_t2', 'peak elbow torque', 'elbow_torque_max')):
            peak = measured.get(key, {}).get('value')
            if peak is not None:
                per_model = ', '.join(f"{m} {v.get(key, {}).get('value', float('nan')):.1f}"
                                      for m, v in analysis.get('models', {}).items())
                rows.append((label, f"measured {peak:.1f} / limit {limits.get(limit, float('nan')):.0f}"
                                    f"  (predicted: {per_model})"))
        if 'min_margin' in measured:
            rows.append(('measured min margin (bag)', f"{measured['min_margin']['value']:.3f}"))
        if 'residual' in measured:
            rows.append(('equilibrium residual', f"max {measured['residual']['max']:.1f}, "
                                                 f"mean {measured['residual']['mean']:.1f} [N, N*m]"))
        for name, path in analysis.get('files', {}).items():
            rows.append((name.replace('_', ' '), str(path)))
    width = max((len(k) for k, _ in rows), default=10)
    print('\n' + '=' * 78)
    for key, value in rows:
        print(f'{key:<{width}}  {value}')
    print('=' * 78, flush=True)


def main(argv=None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    os.environ.setdefault('BIOPLAN_ROOT', str(Path.cwd()))
    return run(args)


if __name__ == '__main__':
    sys.exit(main())
