"""Multi-process graph: simulator, policy, curriculum and teacher as separate processes.

An observer node in the test process records every state, action and episode result and
checks lockstep (each state answered by exactly one action, no lost or duplicated steps), that
the level set through ROS parameters is the one the MuJoCo model ran under, and that an
out-of-range level set is rejected with its reason.
"""

import signal
import time

import pytest

from ued_ros.core.procs import stop_groups

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('ued_ros_msgs.msg')

pytestmark = pytest.mark.graph

from ued_test_helpers import spawn_module  # noqa: E402

STEPS = 400




@pytest.fixture(params=[1, 2], ids=['one_batch', 'pipelined'])
def graph(ros_env, tmp_path, request):
    """The graph with both slots in one lockstep batch, or in two pipelined groups."""
    log = open(tmp_path / 'nodes.log', 'w')
    common = ['env:=Hopper-v5', 'num_envs:=2']
    procs = [
        spawn_module('simulator_node', '/ued/protagonist', ros_env, log, *common, 'seed:=3',
               f'pipeline_groups:={request.param}'),
        spawn_module('policy_node', '/ued/protagonist', ros_env, log, *common,
               'sac.learning_starts:=100', 'sac.update_interval:=20',
               'sac.updates_per_interval:=2', 'sac.batch_size:=32', 'eval_interval:=0',
               f'total_steps:={STEPS * 2}'),
        spawn_module('curriculum_node', '/ued', ros_env, log),
        spawn_module('teacher_node', '/ued', ros_env, log, 'algo:=dr', 'env:=Hopper-v5',
                     'seed:=5'),
    ]
    yield procs, tmp_path / 'nodes.log', request.param
    stop_groups(procs, signal.SIGTERM, timeout_s=10.0)
    log.close()


def test_lockstep_levels_and_rejection(graph):
    procs, log_path, groups = graph
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from ued_ros.ros.common import EVENT_QOS

    rclpy.init()
    node = rclpy.create_node('observer', namespace='/ued')
    states, actions, episodes, assignments = [], [], [], {}
    sim_stats, policy_stats = {}, {}
    node.create_subscription(
        msgs.StateBatch, 'protagonist/state',
        lambda m: states.append((m.first_slot, m.num_envs, m.seq, list(m.level_id))), EVENT_QOS)
    node.create_subscription(msgs.ActionBatch, 'protagonist/action',
                             lambda m: actions.append((m.first_slot, m.seq)), EVENT_QOS)
    node.create_subscription(msgs.Metrics, 'protagonist/sim_stats',
                             lambda m: sim_stats.update(zip(m.names, m.values)), EVENT_QOS)
    node.create_subscription(msgs.Metrics, 'protagonist/policy_stats',
                             lambda m: policy_stats.update(zip(m.names, m.values)), EVENT_QOS)
    node.create_subscription(msgs.EpisodeResult, 'protagonist/sim_episode',
                             episodes.append, EVENT_QOS)
    node.create_subscription(
        msgs.LevelAssignment, 'level_assignment',
        lambda m: assignments.__setitem__(m.level.level_id, dict(zip(m.level.names,
                                                                     m.level.values))),
        EVENT_QOS)
    client = AsyncParameterClient(node, 'protagonist/simulator')
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (not states or states[-1][2] < STEPS):
            rclpy.spin_once(node, timeout_sec=0.1)
            assert all(p.poll() is None for p in procs), log_path.read_text()[-3000:]
        assert states and states[-1][2] >= STEPS, log_path.read_text()[-3000:]

        # Counters that cover the steps above (sim_stats comes every 2 s).
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and sim_stats.get('seq', 0) < STEPS:
            rclpy.spin_once(node, timeout_sec=0.1)

        # An out-of-range level is rejected by the simulator with the allowed range.
        fut = client.set_parameters([Parameter('env_0.gravity', value=100.0)])
        while not fut.done():
            rclpy.spin_once(node, timeout_sec=0.1)
        result = fut.result().results[0]
        assert not result.successful
        assert '100' in result.reason and '14.7' in result.reason, result.reason
        for _ in range(10):
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown()

    # Lockstep, seen from outside: states come in order and no step is published twice (a state
    # the simulator republished while waiting for a late policy is the same step). The observer
    # is not in the lockstep loop, so under load it may miss messages; losses inside the loop
    # are what the nodes' own counters below detect.
    # Groups: slot ranges that tile 0..1, each with its own seq stream.
    layout = sorted({(first, n) for first, n, _, _ in states})
    assert layout == ([(0, 2)] if groups == 1 else [(0, 1), (1, 1)]), layout
    for first, _ in layout:
        mine = [s for f, _, s, _ in states if f == first]
        seqs = [s for i, s in enumerate(mine) if i == 0 or s != mine[i - 1]]
        assert seqs == sorted(set(seqs)), f'a step of group {first} was published twice'
        # (It may match the action publisher only after a few hundred steps: a count.)
        assert len(seqs) >= 50 and sum(f == first for f, _ in actions) >= 50
    assert len(actions) == len(set(actions)), 'an action was sent twice'
    assert all(len(ids) == n for _, n, _, ids in states)
    # The nodes' own counters over the whole run: the simulator never got an action for a step
    # it was not at (stale or future seq), and the policy never saw a gap in the state seqs.
    assert sim_stats['seq'] >= STEPS and sim_stats['steps'] >= STEPS
    assert sim_stats['stale_actions'] == 0 and sim_stats['future_actions'] == 0
    assert sim_stats['bad_actions'] == 0
    assert policy_stats['lost'] == 0

    # Levels: every finished episode (after the first) ran a DR level set by the teacher, and
    # the values read back from the MuJoCo model equal the assignment.
    ran = [e for e in episodes if e.level.level_id > 0]
    assert len(ran) >= 3
    checked = 0
    for e in ran:
        if e.level.level_id in assignments:
            want = assignments[e.level.level_id]
            got = dict(zip(e.level.names, e.level.values))
            assert got == pytest.approx(want, rel=1e-9)
            assert 6.867 - 1e-9 <= got['gravity'] <= 12.753 + 1e-9
            checked += 1
    assert checked >= 3
    # A level runs on one slot only, and again only as the simulator's counted repeat: the same
    # slot's next episode, when its next level had not arrived in time (docs/CURRICULA.md).
    uses = {}
    for e in ran:
        uses.setdefault(e.level.level_id, []).append((e.slot, e.episode_index, e.end_seq))
    repeats = 0
    for level_id, runs in uses.items():
        assert len({slot for slot, _, _ in runs}) == 1, f'level {level_id} ran on two slots'
        idx = sorted(i for _, i, _ in runs)
        assert idx == list(range(idx[0], idx[0] + len(idx))), f'level {level_id} came back'
        repeats += sum(end <= sim_stats['seq'] for _, _, end in runs[1:])
    assert repeats <= sim_stats['level_repeats'], 'a level ran twice without being a repeat'
