"""Run ids: a node drops, counts and logs (once per origin) every message of another run, and
the supervisor turns foreign messages or lost streams into exit code 4 and state "disturbed"."""

import types

import pytest

pytest.importorskip('ued_ros_msgs.msg')


def test_foreign_messages_dropped_counted_logged_once_per_origin(ros_env):
    import rclpy
    from ued_ros_msgs.msg import StateBatch

    from ued_ros.ros.common import RunGuard

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node('policy', namespace='/ued/run_a', context=ctx)
        logged = []
        node.get_logger = lambda: types.SimpleNamespace(error=logged.append)
        guard = RunGuard(node, 'run_a')
        got = []
        callback = guard.checked(got.append, 'state')
        for rid in ('run_a', 'run_b', 'run_b', '', 'run_a'):
            callback(StateBatch(seq=len(got), run_id=rid))
        assert [m.run_id for m in got] == ['run_a', 'run_a']
        assert guard.foreign == 3 and guard.origins == {'run_b': 2, '': 1}
        assert len(logged) == 2 and "foreign message from run 'run_b' on /ued/run_a/state" \
            in logged[0]
        assert guard.stamp(StateBatch()).run_id == 'run_a'
        bare = RunGuard(node, '')  # a bare node accepts only ''
        assert bare.accepts(StateBatch(), 'state') and not bare.accepts(
            StateBatch(run_id='run_a'), 'state')
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def test_disturbed_streams_are_not_a_clean_exit(tmp_path):
    from ued_ros.cli.run_spec import EXIT_DISTURBED
    from ued_ros.cli.stream_health import StreamHealth
    from ued_ros.cli.supervise import _state

    proc = tmp_path / 'proc'
    proc.mkdir()
    (proc / 'protagonist_policy.log').write_text('[ERROR] lost states 1..5 (a run before)\n')
    health = StreamHealth(proc)  # counts only what this supervisor's nodes log from now on
    with open(proc / 'protagonist_policy.log', 'a') as f:
        f.write('[INFO] fine\n[ERROR] lost states 7..9 (slots from 0)\n'
                '[WARN] state seq went back from 50 to 0: simulator restarted\n')
    health.scan()
    sim = types.SimpleNamespace(restarts=1)
    s = health.summary({'protagonist/simulator': sim}, judge_restarts=True)
    assert not s['clean'] and s['lost_states'] == 3 and s['unexplained_restarts'] == 0
    (proc / 'teacher.log').write_text("[ERROR] foreign message from run 'x' on /ued/r/t\n")
    health.scan()
    health.scan()  # read incrementally: nothing counted twice
    s = health.summary({}, judge_restarts=True)
    assert s['foreign_origins'] == 1 and s['lost_states'] == 3 and s['unexplained_restarts'] == 1
    assert _state(EXIT_DISTURBED) == 'disturbed' and _state(0) == 'finished'
    clean = StreamHealth(proc)
    with open(proc / 'protagonist_policy.log', 'a') as f:
        f.write('[INFO] fine\n')
    clean.scan()
    assert clean.summary({}, judge_restarts=True)['clean']
    # A restart seen by its generation alone (the seq did not go back) counts too.
    with open(proc / 'protagonist_policy.log', 'a') as f:
        f.write('[WARN] state generation 17 -> 18 at seq 3: simulator 1 (sim_1) restarted; '
                'interrupted episodes discarded (0 in flight on slots 2..3)\n')
    clean.scan()
    assert clean.restarts_seen == 1
    assert clean.summary({}, judge_restarts=True)['unexplained_restarts'] == 1
