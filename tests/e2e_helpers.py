"""Helpers of the end-to-end tests (bag reading, waiting, driver parameters)."""

from __future__ import annotations

import time
import weakref

import numpy as np


def read_bag(path):
    """Every message of an MCAP bag as (topic, log_time_ns, decoded message), read with mcap_ros2."""
    from mcap_ros2.reader import read_ros2_messages
    return [(m.channel.topic, m.log_time_ns, m.ros_msg) for m in read_ros2_messages(str(path))]


def plan_default(operator, seed: int = 1):
    """Plan the default scenario and its robot motion; returns (plan response, robot response)."""
    scenarios = operator.list_scenarios()
    assert scenarios.success, scenarios.message
    scenario = {s.name: s for s in scenarios.scenarios}[scenarios.default_scenario]
    plan = operator.plan(scenario.start_pose, scenario.goal_pose, seed=seed)
    assert plan.success, plan.message
    robot = operator.plan_robot(plan.plan_id, seed=seed)
    assert robot.success, robot.message
    return plan, robot


def set_parameters(node, target_node: str, values: dict, timeout: float = 10.0):
    """Set parameters of another node through its ~/set_parameters service; return the results."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from bioplan_safety.ros.services import call_service

    def value(v):
        if isinstance(v, bool):
            return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=v)
        if isinstance(v, int):
            return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=v)
        if isinstance(v, float):
            return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)
        return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=str(v))

    request = SetParameters.Request(parameters=[Parameter(name=k, value=value(v)) for k, v in values.items()])
    # Setting the same values twice is harmless: retry a lost answer (bioplan_safety.ros.services.call_service).
    return call_service(node, SetParameters, f'/{target_node}/set_parameters', request, timeout,
                        client_cache=_clients_of(node), retries=2).results


_CLIENTS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # node -> {service: client}


def _clients_of(node) -> dict:
    """One client per service and node across calls (a client per call would leak them)."""
    return _CLIENTS.setdefault(node, {})


def wait_for(predicate, timeout: float, period: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(period)
    return predicate()


def joint_speeds(states) -> np.ndarray:
    """Max |dq| of each FrankaRobotState."""
    return np.array([np.max(np.abs(s.measured_joint_state.velocity)) if len(s.measured_joint_state.velocity)
                     else 0.0 for s in states])


def wait_for_launcher(launcher, timeout: float) -> list[str]:
    """Read a `launch_graph` process's output until it says whether the graph is ready.

    Returns the lines read; fails the test (with them) unless the launcher said 'graph ready'.
    """
    lines = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = launcher.stdout.readline()
        if not line:
            break
        lines.append(line)
        if 'graph ready' in line or 'not ready' in line:
            break
    assert any('graph ready' in line for line in lines), ''.join(lines)
    return lines


def _plain(value):
    """A rosbags-decoded message (dataclasses, numpy arrays) as convert.message_to_dict makes an rclpy one."""
    import dataclasses
    import math
    if dataclasses.is_dataclass(value):
        # ROS 2 field names start lower case; rosbags adds __msgtype__ and the constants
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.name[0].islower()}
    if hasattr(value, 'tolist'):
        plain = value.tolist()
        return [_plain(v) for v in plain] if isinstance(plain, list) else _plain(plain)
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else (1e308 if value > 0 else -1e308)
    return value


def message_class(type_name: str):
    """'pkg/msg/Type' -> the rclpy message class."""
    import importlib
    package, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def check_bag_with_rosbags(bag_path) -> dict:
    """The independent reader's view of a bag: every message of every topic decodes with rosbags,
    equals rclpy's decode, and rosbags' serialize_cdr gives back exactly the recorded bytes.

    Returns {topic: message count}; fails on the first bad message of a topic, naming it.
    """
    from pathlib import Path

    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from bioplan_safety.ros.convert import message_to_dict

    path = Path(bag_path)
    counts = {}
    with AnyReader([path.parent if path.is_file() else path],
                   default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, _, raw in reader.messages(connections=reader.connections):
            topic, msgtype = connection.topic, connection.msgtype
            n = counts.get(topic, 0)
            where = f'{topic} message {n} ({msgtype}, {len(raw)} bytes)'
            decoded = reader.deserialize(raw, msgtype)        # raises on slack
            reference = deserialize_message(bytes(raw), message_class(msgtype))
            assert _plain(decoded) == message_to_dict(reference), f'{where}: rosbags != rclpy'
            again = bytes(reader.typestore.serialize_cdr(decoded, msgtype))
            assert again == bytes(raw), (f'{where}: not canonical CDR (re-serialised '
                                         f'{len(again)} bytes differ from the recorded ones)')
            counts[topic] = n + 1
    return counts
