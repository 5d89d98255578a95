"""Every bioplan_msgs interface imports, round-trips through CDR, and works between processes."""

from __future__ import annotations

import importlib
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_share_directory
from rclpy.serialization import deserialize_message, serialize_message

SHARE = Path(get_package_share_directory('bioplan_msgs'))


def _interface_names(kind: str) -> list[str]:
    return sorted(p.stem for p in (SHARE / kind).glob(f'*.{kind}'))


def _message_types():
    """(label, class) for every message, service request/response and action part."""
    types = []
    for name in _interface_names('msg'):
        types.append((f'msg/{name}', getattr(importlib.import_module('bioplan_msgs.msg'), name)))
    for name in _interface_names('srv'):
        srv = getattr(importlib.import_module('bioplan_msgs.srv'), name)
        types += [(f'srv/{name}.Request', srv.Request), (f'srv/{name}.Response', srv.Response)]
    for name in _interface_names('action'):
        action = getattr(importlib.import_module('bioplan_msgs.action'), name)
        types += [(f'action/{name}.{part}', getattr(action, part))
                  for part in ('Goal', 'Result', 'Feedback')]
        types += [(f'action/{name}.SendGoal.Request', action.Impl.SendGoalService.Request),
                  (f'action/{name}.FeedbackMessage', action.Impl.FeedbackMessage)]
    return types


def _fill(msg, depth: int = 0, seed: int = 1):
    """Set every field of ``msg`` to a non-default value (recursively), so a lossy round trip shows."""
    from rosidl_parser.definition import (AbstractNestedType, BasicType, NamespacedType,
                                          AbstractString, Array)
    for i, (name, slot_type) in enumerate(zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES)):
        value_seed = seed + i
        element = slot_type.value_type if isinstance(slot_type, AbstractNestedType) else slot_type
        count = slot_type.size if isinstance(slot_type, Array) else (
            2 if isinstance(slot_type, AbstractNestedType) else None)

        def make(k):
            if isinstance(element, BasicType):
                t = element.typename
                if t == 'boolean':
                    return bool((value_seed + k) % 2)
                if t in ('float', 'double'):
                    return 0.5 + value_seed + k
                if t in ('char', 'octet'):
                    return bytes([65 + (value_seed + k) % 26]) if t == 'octet' else 'A'
                return (value_seed + k) % 100 + 1
            if isinstance(element, AbstractString):
                return f'v{value_seed}_{k}'
            assert isinstance(element, NamespacedType)
            if count is None:
                sub = type(getattr(msg, name))()  # action parts live in private modules
            else:
                sub = getattr(importlib.import_module('.'.join(element.namespaces)), element.name)()
            if depth < 4:
                _fill(sub, depth + 1, value_seed + k)
            return sub

        if count is None:
            setattr(msg, name, make(0))
        else:
            setattr(msg, name, [make(k) for k in range(count)])
    return msg


@pytest.mark.parametrize('label,msg_type', _message_types(), ids=lambda v: v if isinstance(v, str) else '')
def test_round_trip_through_cdr(label, msg_type):
    original = _fill(msg_type())
    data = serialize_message(original)
    restored = deserialize_message(data, msg_type)
    assert restored == original, label
    assert restored != msg_type() or original == msg_type(), f'{label}: fill left the default'


@pytest.mark.parametrize('seed', [1, 9, 95, 996])  # strings of 4-6 characters: every alignment
def test_fast_cdr_readers_agree_with_rclpy(seed):
    """The monitor, the analysis and the executor read a few fields straight from the CDR bytes
    (bag_reader); on messages with every field set they must read what rclpy deserialises."""
    from bioplan_msgs.msg import FrankaRobotState, ZeroJacobian
    from bioplan_safety.robot.franka_cdr import (measured_joints_fields, robot_state_fields,
                                                 zero_jacobian_fields)
    state = _fill(FrankaRobotState(), seed=seed)
    data = serialize_message(state)
    ns = state.header.stamp.sec * 1_000_000_000 + state.header.stamp.nanosec
    stamp, q, tau, pose = robot_state_fields(data)
    js, p = state.measured_joint_state, state.o_t_ee.pose
    assert stamp == ns and list(q) == list(js.position) and list(tau) == list(js.effort)
    assert list(pose) == [p.position.x, p.position.y, p.position.z, p.orientation.x,
                          p.orientation.y, p.orientation.z, p.orientation.w]
    stamp, names, position, velocity = measured_joints_fields(data)
    assert stamp == ns and names == tuple(js.name)
    assert list(position) == list(js.position) and list(velocity) == list(js.velocity)
    jacobian = _fill(ZeroJacobian(), seed=seed)
    stamp, q, values = zero_jacobian_fields(serialize_message(jacobian))
    assert stamp == jacobian.header.stamp.sec * 1_000_000_000 + jacobian.header.stamp.nanosec
    assert list(q) == list(jacobian.q) and list(values) == list(jacobian.zero_jacobian)


def test_every_interface_is_listed():
    # The round trip above enumerates the installed share/ folder; make sure it found the graph's types.
    names = set(_interface_names('msg')) | set(_interface_names('srv')) | set(_interface_names('action'))
    for required in ('ReactionForces', 'SafetyLimits', 'SafetyStatus', 'LimbTrajectory',
                     'FrankaRobotState', 'ZeroJacobian', 'RobotPlan', 'ErrorCodes',
                     'PlanLimbTrajectory', 'GetPlan', 'PlanRobotMotion', 'ListScenarios',
                     'StartRecording', 'StopRecording', 'ExecutePlan'):
        assert required in names


def test_error_codes_are_unique():
    from bioplan_msgs.msg import ErrorCodes
    codes = {k: v for k, v in vars(ErrorCodes).items() if k.isupper() and isinstance(v, int)}
    assert codes['SUCCESS'] == 0
    assert len(set(codes.values())) == len(codes), 'two error names share a value'


def test_franka_constants_match_libfranka():
    from bioplan_msgs.msg import FrankaRobotState
    # franka::RobotMode order: kOther, kIdle, kMove, kGuiding, kReflex, kUserStopped, kAutomaticErrorRecovery
    assert [FrankaRobotState.ROBOT_MODE_OTHER, FrankaRobotState.ROBOT_MODE_IDLE,
            FrankaRobotState.ROBOT_MODE_MOVE, FrankaRobotState.ROBOT_MODE_GUIDING,
            FrankaRobotState.ROBOT_MODE_REFLEX, FrankaRobotState.ROBOT_MODE_USER_STOPPED,
            FrankaRobotState.ROBOT_MODE_AUTOMATIC_ERROR_RECOVERY] == list(range(7))


class _SlowSend:
    """An action client handle whose goal request returns 0.2 s after it was sent: the window in
    which the answer can arrive before the client has registered the request."""

    def __init__(self, handle):
        self._handle = handle

    def __getattr__(self, name):
        return getattr(self._handle, name)

    def __enter__(self):
        return self._handle.__enter__()

    def __exit__(self, *exc):
        return self._handle.__exit__(*exc)

    def send_goal_request(self, request):
        sequence_number = self._handle.send_goal_request(request)
        time.sleep(0.2)
        return sequence_number


def _check_goal_responses_are_never_lost(ros_node):
    """ros2/rclpy#1123 (rclpy_private.LockedActionClient), against a server in another process
    that rejects every goal at once. The fixture's node spins in a background thread."""
    import threading
    from rclpy.action import ActionClient
    from bioplan_msgs.action import ExecutePlan
    from bioplan_safety.ros.rclpy_private import LockedActionClient

    def answered(client_type) -> int:
        client = client_type(ros_node, ExecutePlan, '/test/reject_all')
        client._client_handle = _SlowSend(client._client_handle)
        try:
            assert client.wait_for_server(timeout_sec=20.0)
            count = 0
            for i in range(2):
                future = client.send_goal_async(ExecutePlan.Goal(plan_id=f'goal-{i}'))
                done = threading.Event()
                future.add_done_callback(lambda _: done.set())
                if done.wait(2.0):
                    assert not future.result().accepted
                    count += 1
            return count
        finally:
            client.destroy()

    assert answered(LockedActionClient) == 2
    assert answered(ActionClient) == 0, \
        "rclpy's ActionClient no longer loses early goal responses: LockedActionClient can go"


def test_service_and_topic_between_processes(ros_node):
    """A second process serves GetPlan (and a slow variant), an action that rejects every goal, and
    echoes SafetyStatus; this process is the client."""
    from bioplan_msgs.msg import ErrorCodes, SafetyStatus
    from bioplan_msgs.srv import GetPlan
    from bioplan_safety.ros.qos import LATCHED_QOS
    from bioplan_safety.ros.services import ServiceCallError, call_service

    helper = subprocess.Popen([sys.executable, str(Path(__file__).parent / 'helpers' / 'echo_node.py')],
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        received = []
        ros_node.create_subscription(SafetyStatus, '/test/status_echo', received.append, LATCHED_QOS)
        publisher = ros_node.create_publisher(SafetyStatus, '/test/status', LATCHED_QOS)
        response = call_service(ros_node, GetPlan, '/test/get_plan',
                                GetPlan.Request(plan_id='plan-42'), timeout=20.0)
        assert response.success is False
        assert response.error_code == ErrorCodes.UNKNOWN_PLAN
        assert 'plan-42' in response.message
        assert response.trajectory.plan_id == 'plan-42'
        # An unanswered attempt is sent again (idempotent requests): the first request for a plan
        # id is answered only after 3 s, a repeated one at once.
        assert ros_node.create_client(GetPlan, '/test/get_plan_slow_first').wait_for_service(20.0)
        with pytest.raises(ServiceCallError, match='did not answer within 1.0 s'):
            call_service(ros_node, GetPlan, '/test/get_plan_slow_first',
                         GetPlan.Request(plan_id='late'), timeout=1.0)
        retried = call_service(ros_node, GetPlan, '/test/get_plan_slow_first',
                               GetPlan.Request(plan_id='again'), timeout=4.0, retries=1)
        assert retried.message == 'request 3' and retried.trajectory.plan_id == 'again'

        _check_goal_responses_are_never_lost(ros_node)

        status = SafetyStatus(state=SafetyStatus.WARN, reason='near limit', waypoint=7, margin=0.15)
        publisher.publish(status)
        deadline = time.monotonic() + 10.0
        while not received and time.monotonic() < deadline:
            time.sleep(0.02)
        assert received, 'no echo from the other process'
        echo = received[-1]
        assert (echo.state, echo.reason, echo.waypoint) == (SafetyStatus.WARN, 'echo: near limit', 8)
        assert echo.margin == pytest.approx(0.15)
    finally:
        helper.terminate()
        try:
            output = helper.communicate(timeout=10)[0].decode(errors='replace')
        except subprocess.TimeoutExpired:
            helper.kill()
            output = helper.communicate()[0].decode(errors='replace')
            print(output)
            pytest.fail('the echo node did not exit within 10 s of SIGTERM')
        print(output)
    # init_node_process: SIGTERM is a clean shutdown, not a kill
    assert helper.returncode == 0, output
