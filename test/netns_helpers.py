"""Linux network namespaces as stand-in "hosts" for multi-host tests (needs root).

:class:`NetnsLab` makes namespaces named uniquely per process, joined pairwise to the first by
a veth pair, with addresses only inside them (10.203.0.0/24) and a multicast route on the veth,
so DDS discovery (``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET``, plus ``ROS_STATIC_PEERS``) stays on
that network. Everything it made is removed by :meth:`NetnsLab.cleanup`, called from the
test's ``finally`` and, should the test process die before that, from an ``atexit`` hook.
"""

from __future__ import annotations

import atexit
import os
import subprocess

SUBNET = '10.203.0'
"""The /24 of the test network (addresses ``SUBNET.<k+1>`` for namespace k)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    out = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=30)
    if check and out.returncode != 0:
        raise RuntimeError(f'ip {" ".join(args)} failed ({out.returncode}): {out.stderr.strip()}')
    return out


class NetnsLab:
    """``hosts`` network namespaces; namespace 0 has a veth to each other one."""

    def __init__(self, hosts: int = 2, tag: str = '', subnet: str = SUBNET) -> None:
        """Name the namespaces and links ``ued<pid><tag>h<k>`` / ``uv<pid><tag><k>{a,b}``;
        addresses ``<subnet>.<k+1>`` (a test of its own takes its own /24)."""
        base = f'{os.getpid() % 100000}{tag}'
        self.names = [f'ued{base}h{k}' for k in range(hosts)]
        self.links: list[tuple[str, str]] = []  # (link in namespace 0, peer in namespace k)
        for k in range(1, hosts):
            self.links.append((f'uv{base}{k}a', f'uv{base}{k}b'))
        self.addresses = {name: f'{subnet}.{k + 1}' for k, name in enumerate(self.names)}
        self._made: list[str] = []

    def create(self) -> 'NetnsLab':
        """Make the namespaces, links, addresses and routes (RuntimeError if it cannot)."""
        atexit.register(self.cleanup)
        for name in self.names:
            _ip('netns', 'add', name)
            self._made.append(name)
            _ip('-n', name, 'link', 'set', 'lo', 'up')
        hub = self.names[0]
        for k, (a, b) in enumerate(self.links, start=1):
            peer = self.names[k]
            # Created inside the hub namespace: no interface ever exists in the host's.
            _ip('-n', hub, 'link', 'add', a, 'type', 'veth', 'peer', 'name', b, 'netns', peer)
            for ns, dev, addr in ((hub, a, self.addresses[hub]), (peer, b, self.addresses[peer])):
                if k == 1 or ns != hub:
                    _ip('-n', ns, 'addr', 'add', f'{addr}/24', 'dev', dev)
                _ip('-n', ns, 'link', 'set', dev, 'up')
                self._route(ns, dev)
        return self

    @staticmethod
    def _route(ns: str, dev: str) -> None:
        # DDS discovery multicast (239.255.0.1) goes out on the veth only.
        _ip('-n', ns, 'route', 'replace', '224.0.0.0/4', 'dev', dev)

    def exec_prefix(self, k: int) -> list[str]:
        """Argv prefix that runs a command in namespace ``k``."""
        return ['ip', 'netns', 'exec', self.names[k]]

    def env(self, base: dict, k: int) -> dict:
        """``base`` with discovery confined to the test network and no shared memory."""
        env = dict(base)
        peers = ';'.join(a for n, a in self.addresses.items() if n != self.names[k])
        # Fast DDS shares /dev/shm across namespaces: UDPv4 only, so traffic crosses the veth.
        env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET', ROS_STATIC_PEERS=peers,
                   FASTDDS_BUILTIN_TRANSPORTS='UDPv4')
        return env

    def set_link(self, k: int, up: bool) -> None:
        """Take the hub's end of the link to namespace ``k`` down or up (routes restored)."""
        dev = self.links[k - 1][0]
        _ip('-n', self.names[0], 'link', 'set', dev, 'up' if up else 'down')
        if up:
            self._route(self.names[0], dev)

    def pids(self, k: int) -> list[int]:
        """Ids of every process in namespace ``k`` (what runs there was started there)."""
        out = _ip('netns', 'pids', self.names[k], check=False).stdout
        return [int(x) for x in out.split() if x.isdigit()]

    def cleanup(self) -> list[str]:
        """Delete every namespace this lab made (their links go with them); return leftovers."""
        for name in reversed(self._made):
            _ip('netns', 'del', name, check=False)
        self._made = []
        listed = _ip('netns', 'list', check=False).stdout
        return [n for n in self.names if n in listed.split()]
