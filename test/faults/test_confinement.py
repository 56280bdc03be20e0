"""DDS discovery stays on this host unless the user asks otherwise, and our nodes open no
sockets beyond those Fast DDS opens for any rclpy node.

Fast DDS ports for domain d (RTPS well-known ports): discovery multicast 7400 + 250 d (bound
only with multicast discovery, i.e. NOT with LOCALHOST), per participant p unicast metatraffic
7410 + 250 d + 2 p and user traffic 7411 + 250 d + 2 p, plus a few ephemeral send sockets
(observed: one on 0.0.0.0 in the 7000s, one on 0.0.0.0 and one on the host address). The
checks read ``ss -uanp`` / ``ss -tanp`` (iproute2) and never start a multicasting process.
"""

import os
import re
import shutil
import subprocess
import sys

import pytest
from fault_helpers import wait_for

pytestmark = pytest.mark.graph


def test_configure_ros_environment_defaults_to_localhost():
    from ued_ros.ros.common import configure_ros_environment

    env = {'HOME': '/tmp'}
    configure_ros_environment(env)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    env = {'HOME': '/tmp', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    configure_ros_environment(env)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'  # the documented multi-host switch
    env = {}
    configure_ros_environment(env)
    assert os.path.isdir(env['ROS_LOG_DIR'])


def test_train_supervisor_gives_its_nodes_localhost(monkeypatch, tmp_path):
    from ued_ros.cli.processes import _ros_env

    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE', raising=False)
    assert _ros_env(tmp_path)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    assert _ros_env(tmp_path)['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'


def _sockets(pid: int, proto: str) -> list[tuple[str, int]]:
    out = subprocess.run(['ss', f'-{proto}anpH'], capture_output=True, text=True,
                         timeout=10).stdout
    found = []
    for line in out.splitlines():
        if f'pid={pid},' in line:
            local = line.split()[3]
            addr, _, port = local.rpartition(':')
            found.append((addr, int(port)))
    return sorted(found)


def _classify(sockets, domain):
    base = 7400 + 250 * domain
    kinds = []
    for addr, port in sockets:
        if port == base:
            kind = 'discovery-multicast'
        elif base + 10 <= port < base + 250 and (port - base - 10) % 2 == 0:
            kind = 'metatraffic-unicast'
        elif base + 11 <= port < base + 250:
            kind = 'user-unicast'
        else:
            kind = 'ephemeral'
        kinds.append((addr if addr in ('0.0.0.0', '127.0.0.1') else 'host-address', kind))
    return sorted(kinds)


@pytest.mark.skipif(shutil.which('ss') is None, reason='needs ss (iproute2)')
def test_node_without_discovery_setting_gets_localhost_and_only_dds_sockets(ros_env, procs):
    domain = int(ros_env['ROS_DOMAIN_ID'])
    bare_env = dict(ros_env)
    ours_env = {k: v for k, v in ros_env.items() if k != 'ROS_AUTOMATIC_DISCOVERY_RANGE'}
    ours = procs.spawn([sys.executable, '-m', 'ued_ros.ros.curriculum_node'], ours_env,
                       'curriculum')
    bare = procs.spawn([sys.executable, '-c', (
        'import time, rclpy\nrclpy.init()\nn = rclpy.create_node("bare")\n'
        'while True: rclpy.spin_once(n, timeout_sec=0.1)')], bare_env, 'bare')
    for p in (ours, bare):
        wait_for(lambda: len(_sockets(p.pid, 'u')) >= 4 or p.poll() is not None, 60,
                 what='the DDS participant sockets')
        assert p.poll() is None, p.log.read_text()[-2000:]
    mine, reference = _sockets(ours.pid, 'u'), _sockets(bare.pid, 'u')
    assert _sockets(ours.pid, 't') == [] and _sockets(bare.pid, 't') == []  # no TCP at all
    assert 7400 + 250 * domain not in [port for _, port in mine], \
        f'multicast discovery port bound: LOCALHOST did not apply ({mine})'
    assert _classify(mine, domain) == _classify(reference, domain), (mine, reference)
    assert any(k == 'metatraffic-unicast' for _, k in _classify(mine, domain))
    assert all(re.fullmatch(r'[0-9.]+', addr) for addr, _ in mine)  # IPv4 only
    print(f'\ndomain {domain}: our node {mine}, bare rclpy node {reference}')
