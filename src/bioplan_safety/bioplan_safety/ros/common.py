"""ROS glue shared by every bioplan node: QoS profiles, message conversions, service calls.

This is the one place for patterns that every node repeats; the science modules never import it
(they stay importable without rclpy). Frames: vectors and poses keep the frame they came in
(``header.frame_id``); ``WORLD_FRAME`` is the casualty frame (z up, ground at z = 0) and
``BASE_FRAME`` the robot base (panda_link0). Poses are 4x4 ``aMb`` matrices on the numpy side.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from typing import Any, Sequence

import numpy as np
import rclpy
from rclpy.exceptions import (InvalidHandle, InvalidParameterTypeException,
                              InvalidParameterValueException)
from rclpy.executors import ExternalShutdownException
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3, Wrench
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from bioplan_safety.robot import cdr
from bioplan_safety.errors import BioplanError
from bioplan_safety.robot.transforms import pose_matrix, quaternion_from_matrix

from bioplan_safety.names import WORLD_FRAME

# Latched state: a late joiner (the recorder, the operator GUI) gets the last value at once.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

# 1 kHz robot state and Jacobian. RELIABLE so the monitor sees every sample on a healthy link
# (a missed overload sample is a missed STOP); depth 100 = 100 ms of slack before the writer
# drops, far longer than a scheduling hiccup, short enough that nothing stale queues up.
ROBOT_STATE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# Operator deadman heartbeats (std_msgs/Header at ~10 Hz): a lost beat is replaced by the next,
# never re-sent, so BEST_EFFORT; a depth of 10 covers the executor's 50 Hz polling many times over.
HEARTBEAT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
# The scene (~20 Hz, for viewers): reliable (matches reliable and best-effort subscribers),
# shallow (a viewer wants the newest scene, not a backlog).
SCENE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

# Commands (trajectories): reliable, not latched (a late driver must not replay an old command).
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


# --- time -------------------------------------------------------------------------------------
def stamp_to_sec(stamp: Time) -> float:
    """builtin_interfaces/Time -> seconds (float)."""
    return stamp.sec + 1e-9 * stamp.nanosec


def stamp_to_ns(stamp: Time) -> int:
    """builtin_interfaces/Time -> integer nanoseconds (exact, for pairing by stamp)."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def ns_to_stamp(nanoseconds: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    return Time(sec=int(nanoseconds // 1_000_000_000), nanosec=int(nanoseconds % 1_000_000_000))


def sec_to_duration(seconds: float) -> Duration:
    """Seconds -> builtin_interfaces/Duration (rounded to the nanosecond)."""
    nanoseconds = int(round(seconds * 1e9))
    return Duration(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def duration_to_sec(duration: Duration) -> float:
    """builtin_interfaces/Duration -> seconds."""
    return duration.sec + 1e-9 * duration.nanosec


# --- geometry -------------------------------------------------------------------------------------
def vector3(values: Sequence[float]) -> Vector3:
    """numpy (3) -> geometry_msgs/Vector3."""
    return Vector3(x=float(values[0]), y=float(values[1]), z=float(values[2]))


def from_vector3(msg: Vector3 | Point) -> np.ndarray:
    """geometry_msgs/Vector3 or Point -> numpy (3)."""
    return np.array([msg.x, msg.y, msg.z])


def wrench_msg(wrench: Sequence[float]) -> Wrench:
    """numpy (6: force then torque) -> geometry_msgs/Wrench."""
    return Wrench(force=vector3(wrench[:3]), torque=vector3(wrench[3:6]))


def from_wrench(msg: Wrench) -> np.ndarray:
    """geometry_msgs/Wrench -> numpy (6: force then torque)."""
    return np.concatenate([from_vector3(msg.force), from_vector3(msg.torque)])


def pose_msg(matrix: np.ndarray) -> Pose:
    """4x4 transform aMb -> geometry_msgs/Pose of b in a."""
    q = quaternion_from_matrix(matrix[:3, :3])
    return Pose(position=Point(x=float(matrix[0, 3]), y=float(matrix[1, 3]), z=float(matrix[2, 3])),
                orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


def from_pose(msg: Pose) -> np.ndarray:
    """geometry_msgs/Pose -> 4x4 transform."""
    o = msg.orientation
    return pose_matrix((msg.position.x, msg.position.y, msg.position.z), (o.x, o.y, o.z, o.w))


# --- trajectories -----------------------------------------------------------------------------------
def joint_trajectory_msg(joint_names: Sequence[str], times: Sequence[float],
                         positions: np.ndarray, velocities: np.ndarray | None = None,
                         frame_id: str = '') -> JointTrajectory:
    """Arrays (N times, N x n positions/velocities) -> trajectory_msgs/JointTrajectory.

    The header stamp stays zero: joint_trajectory_controller then starts the trajectory on receipt.
    """
    msg = JointTrajectory()
    msg.header.frame_id = frame_id
    msg.joint_names = list(joint_names)
    for i, t in enumerate(times):
        point = JointTrajectoryPoint()
        point.positions = [float(v) for v in positions[i]]
        if velocities is not None:
            point.velocities = [float(v) for v in velocities[i]]
        point.time_from_start = sec_to_duration(float(t))
        msg.points.append(point)
    return msg


def from_joint_trajectory(msg: JointTrajectory) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """trajectory_msgs/JointTrajectory -> (names, times (N), positions (N x n), velocities (N x n)).

    Velocities missing in the message come back as zeros.
    """
    n = len(msg.joint_names)
    times = np.array([duration_to_sec(p.time_from_start) for p in msg.points])
    positions = np.array([list(p.positions) for p in msg.points], dtype=float).reshape(-1, n)
    velocities = np.array([list(p.velocities) if len(p.velocities) == n else [0.0] * n
                           for p in msg.points], dtype=float).reshape(-1, n)
    return list(msg.joint_names), times, positions, velocities


# --- reaction forces ------------------------------------------------------------------------------------
def safety_limits_msg(limits: Any):
    """A core SafetyLimits (bioplan_safety.biomech) -> bioplan_msgs/SafetyLimits."""
    from bioplan_msgs.msg import SafetyLimits as SafetyLimitsMsg
    return SafetyLimitsMsg(shoulder_force_max=float(limits.shoulder_force_max),
                           elbow_force_max=float(limits.elbow_force_max),
                           elbow_torque_max=float(limits.elbow_torque_max),
                           warn_fraction=float(limits.warn_fraction))


def reaction_forces_msg(result: Any, model: str, stamp: Time | None = None,
                        frame_id: str = WORLD_FRAME, axis: Sequence[float] | None = None):
    """A core reaction result (bioplan_safety.biomech) -> bioplan_msgs/ReactionForces.

    Reads the attributes the core's results carry (``shoulder_force``, ``elbow_force``,
    ``elbow_torque``, ``wrench``, ``well_posed``, ``condition``, and where present
    ``ground_supported``, ``residual``, ``axial_band``); ``axis`` is the elbow torque axis.
    """
    from bioplan_msgs.msg import ReactionForces
    msg = ReactionForces()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.model = model
    msg.shoulder_force = vector3(result.shoulder_force)
    msg.elbow_force = vector3(result.elbow_force)
    msg.elbow_torque = float(result.elbow_torque)
    if axis is not None:
        msg.elbow_torque_axis = vector3(axis)
    msg.wrench = wrench_msg(result.wrench)
    msg.well_posed = bool(result.well_posed)
    msg.condition = float(result.condition) if math.isfinite(result.condition) else float('inf')
    msg.ground_supported = bool(getattr(result, 'ground_supported', False))
    msg.residual = float(getattr(result, 'residual', 0.0))
    band = getattr(result, 'axial_band', None)
    if band is not None:
        msg.axial_push_min, msg.axial_push_max = float(band[0]), float(band[1])
    return msg


# --- error codes ----------------------------------------------------------------------------------------
def _error_codes() -> dict[str, int]:
    from bioplan_msgs.msg import ErrorCodes
    return {name: value for name, value in vars(ErrorCodes).items()
            if name.isupper() and isinstance(value, int)}


def code_value(name: str) -> int:
    """bioplan_msgs/ErrorCodes value of a code name (INTERNAL_ERROR for an unknown name)."""
    codes = _error_codes()
    return codes.get(name, codes['INTERNAL_ERROR'])


def code_name(value: int) -> str:
    """bioplan_msgs/ErrorCodes name of a value ('CODE_<n>' for an unknown value)."""
    for name, code in _error_codes().items():
        if code == int(value):
            return name
    return f'CODE_{value}'


def error_code_value(exc: BaseException) -> int:
    """The ErrorCodes value of a core error (bioplan_safety.errors.BioplanError); INTERNAL_ERROR
    for anything else, which is then a bug."""
    return code_value(getattr(exc, 'code', 'INTERNAL_ERROR'))


# --- service calls ------------------------------------------------------------------------------------------
class ServiceCallError(RuntimeError):
    """A service was not available or did not answer in time."""


def call_service(node, srv_type, name: str, request, timeout: float = 10.0,
                 client_cache: dict | None = None, retries: int = 0):
    """Call a service from a node that is spun by an executor in another thread; return the response.

    Blocks the calling thread (never the executor's): waits for the service, sends the request and
    waits on the future. Pass a dict as ``client_cache`` to reuse clients across calls.

    ``retries`` > 0 splits ``timeout`` into that many more attempts and sends the request again
    when an attempt gets no answer. Use it only for idempotent requests (parameter services,
    queries). Why: a server running rmw_fastrtps waits only 100 ms to match a new client's
    response reader before it drops the response (ros2/rmw_fastrtps#390, #467). A client created
    just before its first call can therefore lose that answer on a loaded machine, even after
    wait_for_service succeeded. A retried request finds the reader matched.

    Raises
    ------
    ServiceCallError
        If the service does not appear, or no response arrives, within ``timeout`` seconds.
    """
    client = None
    if client_cache is not None:
        client = client_cache.get(name)
    if client is None:
        client = node.create_client(srv_type, name)
        if client_cache is not None:
            client_cache[name] = client
    deadline = time.monotonic() + timeout
    if not client.wait_for_service(timeout_sec=max(0.0, deadline - time.monotonic())):
        raise ServiceCallError(f'service {name} not available after {timeout:.1f} s')
    attempts = 1 + max(0, int(retries))
    for attempt in range(attempts):
        future = client.call_async(request)
        done = threading.Event()
        future.add_done_callback(lambda _: done.set())
        remaining = max(0.0, deadline - time.monotonic())
        if done.wait(remaining / (attempts - attempt)):
            break
        client.remove_pending_request(future)
    else:
        raise ServiceCallError(f'service {name} did not answer within {timeout:.1f} s'
                               + (f' ({attempts} attempts)' if attempts > 1 else ''))
    if future.exception() is not None:
        raise ServiceCallError(f'service {name} failed: {future.exception()}')
    return future.result()


# --- node process lifecycle ------------------------------------------------------------------
def init_node_process(args: Sequence[str] | None = None) -> threading.Event:
    """``rclpy.init`` for a node process that stops on a flag, not on rclpy's signal handlers.

    SIGINT and SIGTERM only set the returned event; the main thread polls it between bounded
    ``spin_once`` calls (:func:`spin_until_stopped`) and then shuts its node down with the context
    still alive. Two reasons: rclpy 7.1 ends ``spin`` on SIGTERM only through a guard condition,
    whose wake-up can be lost under load (the process then never exits; docs/decisions.md); and
    a node that must publish a hold or close a bag on shutdown needs a live context, which
    rclpy's handler shuts down first.

    Returns
    -------
    threading.Event
        Set by the first SIGINT or SIGTERM.
    """
    rclpy.init(args=args, signal_handler_options=rclpy.SignalHandlerOptions.NO)
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    return stop


#: Consecutive InvalidHandle errors of spin_once after which spin_until_stopped gives up.
_INVALID_HANDLE_LIMIT = 100


def spin_until_stopped(executor, stop: threading.Event, period: float = 0.1) -> None:
    """Spin ``executor`` until ``stop`` is set or its context shuts down.

    ``period`` bounds every wait, so the stop flag is seen within that many seconds whatever the
    executor is waiting for.

    An entity destroyed by another thread while ``spin_once`` builds its wait set does not end
    the spinning. rclpy 7.1 (Jazzy) copies the node's QoS event handlers first and adds them to
    the wait set after; a subscription destroyed in between makes ``add_to_wait_set`` raise
    InvalidHandle out of ``spin_once``, which killed a test client's spin thread (its futures then
    never completed). The next ``spin_once`` rebuilds the wait set from the live entities; an
    error that persists is raised after ``_INVALID_HANDLE_LIMIT`` tries in a row.
    """
    failures = 0
    while not stop.is_set() and executor.context.ok():
        try:
            executor.spin_once(timeout_sec=period)
            failures = 0
        except InvalidHandle:
            failures += 1
            if failures >= _INVALID_HANDLE_LIMIT:
                raise


def run_node(name: str, make_node, make_executor, config_errors: tuple = (BioplanError,),
             args: Sequence[str] | None = None, period: float = 0.1) -> int:
    """The body of a node's ``main()``: init, build, spin until SIGINT/SIGTERM, shut down.

    ``make_node()`` builds the node (a parameter outside its descriptor's range or type, or one
    of ``config_errors`` from the node's own validation -- by default any core's typed error --
    is printed as ``<name>: invalid configuration: ...`` with exit code 1, not a traceback);
    ``make_executor()`` the executor that spins it, ``period`` bounding each wait. The node's
    ``shutdown()`` (if it has one) runs first on the way out, with the context still alive, then
    the executor's, then ``destroy_node()``. Returns the process exit code.
    """
    stop = init_node_process(args)
    node = executor = None
    code = 0
    try:
        node = make_node()
        executor = make_executor()
        executor.add_node(node)
        spin_until_stopped(executor, stop, period)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (InvalidParameterTypeException, InvalidParameterValueException, *config_errors) as exc:
        print(f'{name}: invalid configuration: {exc}', file=sys.stderr)
        code = 1
    finally:
        if node is not None and hasattr(node, 'shutdown'):
            node.shutdown()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


class BackgroundSpinner:
    """Spin an executor in a daemon thread until :meth:`stop`; for clients that block on futures.

    ``stop`` sets the flag, waits for the thread to leave ``spin_once`` and only then shuts the
    executor down: shutting it down under a running callback destroys guard conditions the
    callback still triggers (rclpy raises InvalidHandle in the spin thread).
    """

    def __init__(self, executor, period: float = 0.1):
        self.executor = executor
        self._stop = threading.Event()
        self._thread = threading.Thread(target=spin_until_stopped, args=(executor, self._stop, period),
                                        name='ros_spin', daemon=True)
        self._thread.start()

    @property
    def alive(self) -> bool:
        """The spin thread is running."""
        return self._thread.is_alive()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop spinning (within ``timeout`` seconds) and shut the executor down."""
        self._stop.set()
        self._thread.join(timeout=timeout)
        self.executor.shutdown(timeout_sec=timeout)


class RawReader:
    """A thread that takes the serialized messages of an executor-less node's subscriptions.

    For streams a client only stores (the operator's 50 Hz safety status, the 25 Hz scene):
    an executor's wake-up builds a wait set of every entity of its node in Python (the operator
    client's action and service clients too), while this thread waits on its own few
    subscriptions (:class:`~bioplan_safety.ros.rclpy_private.RawWaitSet`) and calls
    ``handler(data, info)`` for each message, in arrival order per subscription. Give it a node
    that no executor spins (an executor would take the same messages).

    Parameters
    ----------
    node : rclpy Node
        Owns the subscriptions; never added to an executor.
    name : str
        The thread's name.
    """

    def __init__(self, node, name: str = 'raw_reader'):
        self.node = node
        self.errors = 0                  # messages whose handler raised (dropped, counted)
        self._handlers: tuple = ()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def subscribe(self, msg_type, topic: str, handler, qos) -> Any:
        """A raw subscription whose messages go to ``handler(data: bytes, info: dict)``.

        May be called while the thread runs: it waits on the new subscription from its next
        wake-up (within 50 ms).
        """
        subscription = self.node.create_subscription(msg_type, topic, lambda *_: None, qos, raw=True)
        self._handlers = (*self._handlers, (subscription, handler))
        return subscription

    def start(self) -> 'RawReader':
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=timeout)

    def _run(self) -> None:
        from bioplan_safety.ros.rclpy_private import RawWaitSet, take_all
        context = self.node.context
        waiter = RawWaitSet(context)
        while not self._stop.is_set() and context.ok():
            handlers = dict(self._handlers)
            if not handlers:
                self._stop.wait(0.05)
                continue
            with waiter.wait(tuple(handlers), 50_000_000) as ready:  # 50 ms: notice stop()
                for subscription in ready:
                    for data, info in take_all(subscription):
                        try:
                            handlers[subscription](data, info)
                        except Exception as exc:  # noqa: BLE001 - one bad message, not the thread
                            self.errors += 1
                            if self.errors == 1:
                                print(f'{self._thread.name}: a message on {subscription.topic_name} '
                                      f'was dropped: {exc!r} (further ones are counted)',
                                      file=sys.stderr, flush=True)


# --- publishing canonical CDR ---------------------------------------------------------------------
class CanonicalPublisher:
    """A publisher whose every message leaves as canonical CDR (:mod:`bioplan_safety.robot.cdr`).

    rclpy's typed ``publish`` lets rmw_fastrtps serialise the message, which leaves alignment
    padding unwritten (stray memory on the wire and in the bag) and pads the payload to a
    multiple of 4; so messages are serialised here and published raw. Bytes (a
    :class:`~bioplan_safety.robot.cdr.CdrTemplate`'s buffer, already checked) are sent as they are.
    """

    def __init__(self, node, msg_type, topic: str, qos) -> None:
        self.msg_type = msg_type
        self.publisher = node.create_publisher(msg_type, topic, qos)

    @property
    def topic_name(self) -> str:
        return self.publisher.topic_name

    def publish(self, msg) -> None:
        """Publish a message of ``msg_type`` (serialised canonically) or canonical CDR bytes."""
        if isinstance(msg, (bytes, bytearray, memoryview)):
            self.publisher.publish(bytes(msg))
        elif isinstance(msg, self.msg_type):
            self.publisher.publish(cdr.serialize(msg))
        else:
            raise TypeError(f'{self.topic_name}: expected {self.msg_type.__name__} or bytes, '
                            f'got {type(msg).__name__}')

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()

    def wait_for_all_acked(self, timeout) -> bool:
        return self.publisher.wait_for_all_acked(timeout)

    def destroy(self) -> None:
        self.publisher.destroy()


def create_publisher(node, msg_type, topic: str, qos) -> CanonicalPublisher:
    """``node.create_publisher`` for everything bioplan sends: canonical CDR on the wire."""
    return CanonicalPublisher(node, msg_type, topic, qos)


# --- generic message -> plain data (JSON output of the operator, bag analysis) -----------------------
def message_to_dict(msg: Any) -> Any:
    """A ROS message (recursively) as dicts, lists and numbers, ready for json.dumps.

    rosidl_runtime_py.message_to_ordereddict does the same on a full ROS install; the wheels lack it.
    """
    if hasattr(msg, 'get_fields_and_field_types'):
        return {name: message_to_dict(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if hasattr(msg, 'tolist'):  # numpy arrays (fixed-size fields) and array.array (sequences)
        return [message_to_dict(v) for v in msg.tolist()]
    if isinstance(msg, (list, tuple)):
        return [message_to_dict(v) for v in msg]
    if isinstance(msg, bytes):
        return list(msg)
    if isinstance(msg, float) and not math.isfinite(msg):
        return None if math.isnan(msg) else (1e308 if msg > 0 else -1e308)
    return msg
