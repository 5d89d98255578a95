"""Error codes and service calls: a core error to its bioplan_msgs/ErrorCodes value, and a
blocking service call from a node that another thread spins.
"""

from __future__ import annotations

import threading
import time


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


