"""Run-time parameter sets against the real node processes (issue 11, items 13 and 14).

Simulator, policy, curriculum and a PLR teacher run as separate processes; an in-test node sets
parameters through their parameter services, as ``ros2 param set`` does:

- ``env_0.gravity`` set from outside the curriculum: successful, and the next episode runs
  under that gravity labelled ``manual`` with a manual level id; the teacher does not score it
  (``manual_ignored``), and no teacher level ever carries those physics;
- ``env_0.origin: bogus`` is refused naming the allowed origins;
- ``sac.batch_size: -5`` (policy) and ``algo_config.replay_prob: 5.0`` (teacher) are refused:
  read at start-up only, so read-only.
"""

import subprocess
import time

import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('ued_ros_msgs.msg')

pytestmark = pytest.mark.graph

from ued_test_helpers import spawn_module  # noqa: E402

MANUAL_GRAVITY = 12.5




@pytest.fixture
def graph(ros_env, tmp_path):
    """One simulator slot, its policy, the curriculum and a PLR teacher."""
    log = open(tmp_path / 'nodes.log', 'w')
    procs = [
        spawn_module('simulator_node', '/ued/protagonist', ros_env, log, 'env:=Hopper-v5',
               'num_envs:=1', 'seed:=3'),
        spawn_module('policy_node', '/ued/protagonist', ros_env, log, 'env:=Hopper-v5',
                     'num_envs:=1', 'sac.learning_starts:=100', 'sac.update_interval:=20',
               'sac.updates_per_interval:=1', 'sac.batch_size:=32', 'eval_interval:=0'),
        spawn_module('curriculum_node', '/ued', ros_env, log),
        spawn_module('teacher_node', '/ued', ros_env, log, 'algo:=plr', 'env:=Hopper-v5',
                     'seed:=5'),
    ]
    yield procs, tmp_path / 'nodes.log'
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
    log.close()


def _wait(node, fut, procs, log_path, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not fut.done() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        assert all(p.poll() is None for p in procs), log_path.read_text()[-3000:]
    assert fut.done(), f'no answer in {timeout} s\n' + log_path.read_text()[-3000:]
    return fut.result().results[0]


def _spin_until(node, cond, procs, log_path, timeout):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        assert all(p.poll() is None for p in procs), log_path.read_text()[-3000:]
    return cond()


def test_outside_sets_are_labelled_or_refused(graph):
    procs, log_path = graph
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from ued_ros.core.levels import MANUAL_LEVEL_ID_BASE, ORIGINS, TEACHER_ORIGINS
    from ued_ros.ros.common import EVENT_QOS

    rclpy.init()
    node = rclpy.create_node('observer', namespace='/ued')
    sim_eps, scored, events = [], [], []
    node.create_subscription(msgs.EpisodeResult, 'protagonist/sim_episode', sim_eps.append,
                             EVENT_QOS)
    node.create_subscription(msgs.EpisodeResult, 'protagonist/episode', scored.append,
                             EVENT_QOS)
    node.create_subscription(msgs.TeacherEvent, 'teacher_events', events.append, EVENT_QOS)
    clients = {name: AsyncParameterClient(node, name)
               for name in ('protagonist/simulator', 'protagonist/policy', 'teacher')}
    cases = []  # (node, parameter, value, successful, reason)

    def set_one(target, name, value):
        res = _wait(node, clients[target].set_parameters([Parameter(name, value=value)]),
                    procs, log_path)
        cases.append((target, name, value, res.successful, res.reason))
        return res

    def manual_eps():
        return [e for e in sim_eps if e.level.origin == 'manual']

    try:
        assert _spin_until(node, lambda: sum(e.level.origin in TEACHER_ORIGINS
                                             and e.level.level_id > 0 for e in sim_eps) >= 2,
                           procs, log_path, 120), log_path.read_text()[-3000:]
        for c in clients.values():
            assert c.wait_for_services(timeout_sec=10.0)
        # The outside set of a level value: the slot's next episode runs it, even when the
        # curriculum's level for that episode arrives after it.
        res = set_one('protagonist/simulator', 'env_0.gravity', MANUAL_GRAVITY)
        assert res.successful, res.reason
        assert _spin_until(node, lambda: manual_eps(), procs, log_path, 30), \
            log_path.read_text()[-3000:]
        assert len(manual_eps()) == 1, 'a manual level runs once (then the teacher\'s again)'
        manual_ids = {e.level.level_id for e in manual_eps()}
        # The teacher's answer to it, and teacher levels again after it.
        first = manual_eps()[0]

        def seen():  # what arrived, for a failure's message (the first ones matter most)
            ran = [(e.episode_index, e.level.origin, e.level.level_id) for e in sim_eps]
            return (f'sim episodes (index, origin, level id): {ran[:40]}\n'
                    f'scored: {[(e.episode_index, e.level.origin) for e in scored][:40]}\n'
                    f'teacher events: {[(e.kind, e.level_id) for e in events][:60]}\n'
                    + log_path.read_text()[-3000:])

        assert _spin_until(
            node, lambda: any(e.kind == 'manual_ignored' and e.level_id in manual_ids
                              for e in events)
            and any(e.level.origin in TEACHER_ORIGINS and e.episode_index > first.episode_index
                    for e in sim_eps), procs, log_path, 60), seen()

        res = set_one('protagonist/simulator', 'env_0.origin', 'bogus')
        assert not res.successful
        assert 'bogus' in res.reason and all(o in res.reason for o in ORIGINS), res.reason
        for target, name, value in [('protagonist/policy', 'sac.batch_size', -5),
                                    ('teacher', 'algo_config.replay_prob', 5.0)]:
            res = set_one(target, name, value)
            assert not res.successful and 'read-only' in res.reason and name in res.reason, \
                res.reason
        for _ in range(10):
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    for case in cases:
        print('set', *case)

    # The manual episodes: manual ids, the set physics read back from the MuJoCo model.
    for e in manual_eps():
        got = dict(zip(e.level.names, e.level.values))
        assert e.level.level_id >= MANUAL_LEVEL_ID_BASE
        assert got['gravity'] == pytest.approx(MANUAL_GRAVITY, rel=1e-9)
        assert e.level.learn
    # No teacher level ran under the manual physics, nor with a manual id.
    for e in sim_eps:
        gravity = dict(zip(e.level.names, e.level.values))['gravity']
        if e.level.origin != 'manual':
            assert e.level.level_id < MANUAL_LEVEL_ID_BASE
            assert gravity != pytest.approx(MANUAL_GRAVITY, rel=1e-9), e
    # The scored copy the teacher consumes carries the same label.
    assert {e.level.level_id for e in scored if e.level.origin == 'manual'} <= manual_ids
    assert any(e.level.origin == 'manual' for e in scored)
    # The teacher never scored a manual level: its only event for those ids is the refusal,
    # and it kept scoring its own levels.
    kinds = {e.kind for e in events if e.level_id in manual_ids}
    assert kinds == {'manual_ignored'}, kinds
    assert any(e.kind in ('insert', 'reject', 'duplicate') for e in events)
