"""Two network namespaces joined by a veth pair: "two machines" on one host, for tests.

The test creates and removes everything itself; the addresses exist only inside the namespaces.
Fast DDS is restricted to UDPv4 in both, so the shared-memory transport (which would work across
namespaces on one host, /dev/shm being shared) cannot hide a broken network path.
"""

from __future__ import annotations

import os
import subprocess
from contextlib import contextmanager


def _ip(*args: str, ns: str | None = None) -> None:
    cmd = ['ip', *args] if ns is None else ['ip', 'netns', 'exec', ns, 'ip', *args]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f'`{" ".join(cmd)}` failed ({done.returncode}): {done.stderr.strip()}')


@contextmanager
def two_hosts(tag: str | None = None):
    """Yield (ns_a, ns_b, addr_a, addr_b): two namespaces with a /24 link between them."""
    tag = tag or str(os.getpid() % 100000)
    ns_a, ns_b = f'bp_robot_{tag}', f'bp_op_{tag}'
    veth_a, veth_b = f'bpa{tag}'[:15], f'bpb{tag}'[:15]
    subnet = 10 + (int(tag) % 200)
    addr_a, addr_b = f'10.254.{subnet}.1', f'10.254.{subnet}.2'
    created = []
    try:
        for ns in (ns_a, ns_b):
            _ip('netns', 'add', ns)
            created.append(ns)
            _ip('link', 'set', 'lo', 'up', ns=ns)
        _ip('link', 'add', veth_a, 'type', 'veth', 'peer', 'name', veth_b)
        _ip('link', 'set', veth_a, 'netns', ns_a)
        _ip('link', 'set', veth_b, 'netns', ns_b)
        for ns, dev, addr in ((ns_a, veth_a, addr_a), (ns_b, veth_b, addr_b)):
            _ip('addr', 'add', f'{addr}/24', 'dev', dev, ns=ns)
            _ip('link', 'set', dev, 'up', 'multicast', 'on', ns=ns)
            # DDS discovery is multicast; without a default route the kernel has nowhere to send it.
            _ip('route', 'add', '224.0.0.0/4', 'dev', dev, ns=ns)
        yield ns_a, ns_b, addr_a, addr_b
    finally:
        for ns in created:
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)


def netns_env(domain_id: int | str) -> dict:
    """Environment for ROS processes inside a namespace: network discovery, UDP only."""
    return {'ROS_DOMAIN_ID': str(domain_id), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
            'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4', 'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}


def in_namespace(ns: str, command: list[str]) -> list[str]:
    """The command run inside ``ns`` (environment inherited from the caller)."""
    return ['ip', 'netns', 'exec', ns, *command]
