"""`ros2 run bioplan_executor operator SUBCOMMAND`: the operator's command line.

It does exactly what an operator GUI on another machine does (see operator/client.py), with
human-readable output or ``--json``. Exit code 0 when the graph answered success, 1 when it
answered with an error code, 2 when the graph could not be reached.

Examples::

    operator scenarios
    operator plan --start rest_beside_body --goal raised_vertical --seed 1
    operator plan --scenario rest_to_raised_vertical --body-mass 82 --height 1.78 --sex male \
        --mass-uncertainty 0.2 --length-uncertainty 0.05
    operator plan --scenario rest_to_raised_vertical --casualty-json casualty.json
    operator robot-plan PLAN_ID --seed 1
    operator execute PLAN_ID --speed 1.0 [--deadman]
    operator status | stop | reset
    operator resume | retreat | release [--deadman]   # after a stop, with the arm still held
    operator recover --to rest | --joints 0,0,0,0,0
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys

from bioplan_safety.ros.convert import from_vector3, message_to_dict
from bioplan_safety.ros.services import code_name

from bioplan_executor.operator.client import OperatorClient, OperatorError
from bioplan_safety.names import SafetyState


def _joints(text: str | None) -> list[float]:
    if not text:
        return []
    try:
        return [float(v) for v in text.replace(',', ' ').split()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f'joint values must be numbers: {text!r}') from exc


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='operator', description=__doc__.split('\n\n')[0])
    parser.add_argument('--json', action='store_true', help='print the full response as JSON')
    parser.add_argument('--timeout', type=float, default=120.0, help='seconds to wait for answers')
    sub = parser.add_subparsers(dest='command', required=True)
    sub.add_parser('scenarios', help='list named poses, scenarios, force models and planners')
    plan = sub.add_parser('plan', help='plan a limb trajectory')
    plan.add_argument('--start', default='', help='named start pose')
    plan.add_argument('--goal', default='', help='named goal pose')
    plan.add_argument('--scenario', default='', help='a scenario name (sets --start and --goal)')
    plan.add_argument('--start-joints', type=_joints, default=[], help='start joints [rad], "a,b,c,d,e"')
    plan.add_argument('--goal-joints', type=_joints, default=[], help='goal joints [rad]')
    plan.add_argument('--side', default='')
    plan.add_argument('--model', default='', help='force model')
    plan.add_argument('--planner', default='')
    plan.add_argument('--mp-budget', type=float, default=0.0)
    plan.add_argument('--to-budget', type=float, default=0.0)
    plan.add_argument('--seed', type=int, default=-1)
    who = plan.add_argument_group('casualty (default: the planner\'s Table I arm)')
    who.add_argument('--body-mass', type=float, default=None, metavar='KG',
                     help='body mass [kg]: segments from de Leva\'s fractions (with --height)')
    who.add_argument('--height', type=float, default=None, metavar='M', help='stature [m]')
    who.add_argument('--sex', default=None, choices=('male', 'female'),
                     help='for de Leva\'s fractions (default male)')
    who.add_argument('--mass-uncertainty', type=float, default=None, metavar='F',
                     help='relative, e.g. 0.2 = +-20 %%: plan safe for the whole mass range')
    who.add_argument('--length-uncertainty', type=float, default=None, metavar='F',
                     help='relative uncertainty of the segment lengths')
    who.add_argument('--casualty-json', default=None, metavar='FILE',
                     help='JSON object of CasualtyModel fields, e.g. {"explicit": true, '
                          '"upper_mass": 7.5, "fore_mass": 4.0}; the flags above override it')
    robot = sub.add_parser('robot-plan', help='base pose + robot joint trajectory for a plan')
    robot.add_argument('plan_id')
    robot.add_argument('--seed', type=int, default=-1)
    robot.add_argument('--max-samples', type=int, default=0)
    robot.add_argument('--time-budget', type=float, default=0.0)
    execute = sub.add_parser('execute', help='execute a plan on the robot (records a bag)')
    execute.add_argument('plan_id')
    execute.add_argument('--speed', type=float, default=1.0, help='speed scale in (0, 1]')
    execute.add_argument('--dry-run', action='store_true')
    execute.add_argument('--no-record', action='store_true')
    _deadman_arguments(execute)
    for name, text in (('resume', 'continue the interrupted plan (reset the monitor first)'),
                       ('retreat', 'go back along the executed path to the plan start'),
                       ('release', 'the arm rests on the ground: open the gripper, back away')):
        motion = sub.add_parser(name, help=text)
        if name != 'release':
            motion.add_argument('plan_id', nargs='?', default='',
                                help='the plan (default: the last executed one)')
        motion.add_argument('--speed', type=float, default=1.0, help='speed scale in (0, 1]')
        motion.add_argument('--no-record', action='store_true')
        _deadman_arguments(motion)
    recover = sub.add_parser('recover', help='new limb path from where the arm is, base fixed')
    target = recover.add_mutually_exclusive_group(required=True)
    target.add_argument('--to', default='', help='a named pose (see `operator scenarios`)')
    target.add_argument('--joints', type=_joints, default=[], help='limb joints [rad], "a,b,c,d,e"')
    recover.add_argument('--speed', type=float, default=1.0, help='speed scale in (0, 1]')
    recover.add_argument('--no-record', action='store_true')
    _deadman_arguments(recover)
    sub.add_parser('status', help='the latest safety status')
    sub.add_parser('stop', help='operator stop (latched until reset)')
    sub.add_parser('reset', help='clear a latched STOP/FAULT')
    return parser


def _deadman_arguments(parser) -> None:
    """--deadman and --deadman-timeout of the commands that move the robot."""
    parser.add_argument('--deadman', action='store_true',
                        help='operator presence: the robot holds (OPERATOR_LOST) when this '
                             'command stops beating (killed, frozen, link lost)')
    parser.add_argument('--deadman-timeout', type=float, default=0.0,
                        help='seconds without a heartbeat before the hold (0: the executor\'s, 1 s)')


def _deadman_id(args) -> str:
    return f'cli-{socket.gethostname()}-{os.getpid()}' if args.deadman else ''


def casualty_from_args(args):
    """The CasualtySpec of the plan flags (None: none given, the planner's default arm).

    Raises
    ------
    ValueError
        An unreadable or malformed --casualty-json (the planner checks the values' ranges).
    """
    from bioplan_safety.biomech.casualty import CasualtySpec
    values = {}
    if args.casualty_json:
        try:
            with open(args.casualty_json, encoding='utf-8') as f:
                values = json.load(f)
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f'--casualty-json {args.casualty_json}: {exc}') from exc
        if not isinstance(values, dict):
            raise ValueError(f'--casualty-json {args.casualty_json}: expected a JSON object')
    flags = {'body_mass': args.body_mass, 'height': args.height, 'sex': args.sex,
             'mass_uncertainty': args.mass_uncertainty,
             'length_uncertainty': args.length_uncertainty}
    values.update({k: v for k, v in flags.items() if v is not None})
    if (args.body_mass is not None or args.height is not None) and 'sex' not in values:
        values['sex'] = 'male'
    return CasualtySpec.from_dict(values) if values else None


def _print_response(args, response, summary: str) -> int:
    ok = bool(getattr(response, 'success', True))
    if args.json:
        data = message_to_dict(response)
        if hasattr(response, 'error_code'):
            data['error_name'] = code_name(response.error_code)
        print(json.dumps(data, indent=1))
    else:
        if hasattr(response, 'error_code') and not ok:
            print(f'error {code_name(response.error_code)} ({response.error_code}): {response.message}')
        else:
            print(summary)
    return 0 if ok else 1


def _identified(s) -> str:
    """The monitor's identified segment masses, one line."""
    n = s.identification_samples
    if n <= 0:
        return 'no samples off the ground yet'
    parts = []
    for name, ok, m, se in (('upper arm', s.upper_mass_observable, s.identified_upper_mass,
                             s.identified_upper_mass_se),
                            ('forearm+hand', s.fore_mass_observable, s.identified_fore_mass,
                             s.identified_fore_mass_se)):
        parts.append(f'{name} {m:.2f} +- {se:.2f} kg' if ok else f'{name} not observable yet')
    text = f'{", ".join(parts)} ({n} samples, residual {s.identification_residual:.3f} N*m)'
    if s.predicted_crossing_waypoint >= 0:
        text += (f'; predicted limit crossing at waypoint {s.predicted_crossing_waypoint} in '
                 f'{s.predicted_lead_time:.1f} s')
    return text


def _run(args, client: OperatorClient) -> int:
    if args.command == 'scenarios':
        r = client.list_scenarios(timeout=args.timeout)
        lines = ['poses:'] + [f'  {p.name:<24} {p.description}' for p in r.poses]
        lines += ['scenarios:'] + [f'  {s.name:<24} {s.start_pose} -> {s.goal_pose}'
                                   + ('  (default)' if s.name == r.default_scenario else '')
                                   for s in r.scenarios]
        lines += [f'force models: {", ".join(r.force_models)}', f'planners: {", ".join(r.planners)}']
        return _print_response(args, r, '\n'.join(lines))
    if args.command == 'plan':
        start, goal = args.start, args.goal
        if args.scenario:
            scenarios = {s.name: s for s in client.list_scenarios(timeout=args.timeout).scenarios}
            if args.scenario not in scenarios:
                print(f'error UNKNOWN_POSE: no scenario {args.scenario!r} '
                      f'(known: {", ".join(sorted(scenarios))})')
                return 1
            start, goal = scenarios[args.scenario].start_pose, scenarios[args.scenario].goal_pose
        try:
            casualty = casualty_from_args(args)
        except ValueError as exc:
            print(f'error INVALID_ARGUMENT: {exc}')
            return 1
        r = client.plan(start, goal, start_joints=args.start_joints, goal_joints=args.goal_joints,
                        side=args.side, force_model=args.model, planner=args.planner,
                        mp_time_budget=args.mp_budget, to_time_budget=args.to_budget,
                        seed=args.seed, casualty=casualty, timeout=args.timeout)
        t = r.trajectory
        c = t.casualty
        summary = (f'plan {r.plan_id}: {len(t.trajectory.points)} waypoints, model {t.force_model}, '
                   f'planner {t.planner}\n'
                   f'  MP {t.mp_position_length:.3f} m {t.mp_orientation_length:.3f} rad in {t.mp_time:.2f} s\n'
                   f'  TO {t.to_position_length:.3f} m {t.to_orientation_length:.3f} rad in {t.to_time:.2f} s'
                   f' ({t.to_message})\n  min force margin {t.min_force_margin:.3f}'
                   f' (nominal {t.nominal_min_force_margin:.3f}, worst over the casualty box '
                   f'{t.robust_min_force_margin:.3f})\n'
                   f'  casualty ({c.source}): upper arm {c.upper_mass:.2f} kg {c.upper_length:.3f} m, '
                   f'forearm+hand {c.fore_mass:.2f} kg {c.fore_length:.3f} m, uncertainty mass '
                   f'+-{100 * c.mass_uncertainty:g} % length +-{100 * c.length_uncertainty:g} %')
        return _print_response(args, r, summary)
    if args.command == 'robot-plan':
        r = client.plan_robot(args.plan_id, seed=args.seed, max_samples=args.max_samples,
                              time_budget=args.time_budget, timeout=args.timeout)
        p = r.robot_plan
        pos = p.base_pose.pose.position
        summary = (f'robot plan for {p.plan_id}: base at ({pos.x:.3f}, {pos.y:.3f}, {pos.z:.3f}) m, '
                   f'{len(p.joint_trajectory.points)} points, {p.samples_tried} samples tried, '
                   f'{p.planning_time:.2f} s')
        return _print_response(args, r, summary)
    if args.command == 'execute':
        last = [None]

        def on_feedback(fb):
            if not args.json and (last[0] is None or fb.waypoint != last[0]):
                last[0] = fb.waypoint
                print(f'  {100 * fb.progress:5.1f} %  waypoint {fb.waypoint}/{fb.waypoint_count}  '
                      f'{SafetyState.name_of(fb.safety_state)}  margin {fb.margin:.3f}',
                      flush=True)

        outcome = client.execute(args.plan_id, speed_scale=args.speed, dry_run=args.dry_run,
                                 record=not args.no_record, on_feedback=on_feedback,
                                 timeout=max(args.timeout, 600.0), deadman_id=_deadman_id(args),
                                 deadman_timeout=args.deadman_timeout)
        if not outcome.accepted:
            print('error: goal rejected by the executor')
            return 1
        r = outcome.result
        summary = (f'{"done" if r.success else "failed"}: {r.message}\n  run {r.run_id} bag {r.bag_path}\n'
                   f'  duration {r.duration:.1f} s, min margin {r.min_margin:.3f}, '
                   f'final safety {SafetyState.name_of(r.final_safety_state)}')
        return _print_response(args, r, summary)
    if args.command in ('resume', 'retreat', 'recover', 'release'):
        last = [None]

        def on_motion_feedback(fb):
            if not args.json and (last[0] is None or fb.waypoint != last[0]):
                last[0] = fb.waypoint
                print(f'  {100 * fb.progress:5.1f} %  waypoint {fb.waypoint}/{fb.waypoint_count}  '
                      f'{SafetyState.name_of(fb.safety_state)}  margin {fb.margin:.3f}',
                      flush=True)
        common = dict(speed_scale=args.speed, record=not args.no_record,
                      on_feedback=on_motion_feedback, timeout=max(args.timeout, 600.0),
                      deadman_id=_deadman_id(args), deadman_timeout=args.deadman_timeout)
        if args.command == 'recover':
            outcome = client.recover(to=args.to, joints=args.joints, **common)
        elif args.command == 'release':
            outcome = client.release(**common)
        else:
            outcome = getattr(client, args.command)(args.plan_id, **common)
        if not outcome.accepted:
            print('error: goal rejected by the executor')
            return 1
        r = outcome.result
        summary = (f'{"done" if r.success else "failed"}: {r.message}\n  plan {r.plan_id or "-"}, '
                   f'{r.waypoint_count} waypoints planned in {r.planning_time:.3f} s\n'
                   f'  run {r.run_id} bag {r.bag_path}\n'
                   f'  duration {r.duration:.1f} s, min margin {r.min_margin:.3f}, '
                   f'final safety {SafetyState.name_of(r.final_safety_state)}')
        return _print_response(args, r, summary)
    if args.command == 'status':
        s = client.status(timeout=min(args.timeout, 5.0))
        if s is None:
            print('error NOT_READY: no safety status received (is the safety monitor running?)')
            return 2
        if args.json:
            print(json.dumps(message_to_dict(s), indent=1))
            return 0
        f = s.measured
        print(f'{SafetyState.name_of(s.state)}{" (latched)" if s.latched else ""} {s.reason}\n'
              f'  plan {s.plan_id or "-"} waypoint {s.waypoint} margin {s.margin:.3f}\n'
              f'  shoulder {math.hypot(*from_vector3(f.shoulder_force)):.1f} N, '
              f'elbow {math.hypot(*from_vector3(f.elbow_force)):.1f} N, '
              f'elbow torque {abs(f.elbow_torque):.2f} N*m\n'
              f'  identified casualty: {_identified(s)}')
        return 0
    if args.command in ('stop', 'reset'):
        r = (client.stop if args.command == 'stop' else client.reset)(timeout=min(args.timeout, 10.0))
        return _print_response(args, r, f'{args.command}: {r.message}')
    raise AssertionError(args.command)


def main(argv=None) -> int:
    from rclpy.utilities import remove_ros_args
    argv = remove_ros_args(sys.argv if argv is None else ['operator', *argv])[1:]
    args = build_parser().parse_args(argv)
    try:
        with OperatorClient() as client:
            return _run(args, client)
    except OperatorError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
