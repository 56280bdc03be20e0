"""A run's records never disagree: unique episode keys across restarts, the level that ran.

Issue 19. Real ``ued-ros train`` runs (InvertedPendulum, PLR, smoke scale, bag recorded):

* the simulator SIGKILLed mid-run (one simulator; and one of K = 2 with the teacher killed too
  and a manual level set): the restarted process numbers its slots' episodes from 0 again, in
  a new restart generation, so no episode key (slot, generation, episode_index) repeats in
  episodes.csv, in teacher_levels.csv (per status) or in the bag;
* a level set from outside the curriculum through a parameter client (as ``ros2 param set``
  does): episodes.csv, teacher_levels.csv and teacher_events.csv say the same about that
  episode (the manual level ran, the teacher's assignment for it was dropped with the reason,
  the teacher ignored it), and the bag says the same;
* ``ued-ros check`` over those runs finds the records agreeing (gaps that the teacher's restart
  explains are notes), and over a copy whose records were tampered with names what disagrees.

The key counts are computed from whatever key columns the logs have (before issue 19:
``(slot, episode_index)``), so the same test run on older code shows the repeats it had.
"""

import collections
import csv
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from fault_helpers import node_pids, read_csv, train_argv, wait_for

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

MANUAL_GRAVITY = 11.0


def _max_step(run):
    rows = read_csv(run / 'logs/protagonist/episodes.csv')
    return max((int(r['step']) for r in rows), default=0)


def _csv_key(row: dict) -> tuple:
    """An episode's key as the row has it: (slot, generation, episode_index), or older."""
    return tuple(row[c] for c in ('slot', 'generation', 'episode_index') if c in row)


def _repeats(keys) -> tuple[int, int]:
    """(keys that occur more than once, rows that repeat an earlier key)."""
    counts = collections.Counter(keys)
    return (sum(n > 1 for n in counts.values()), sum(n - 1 for n in counts.values() if n > 1))


def _bag_episodes(run, role='protagonist'):
    from ued_test_helpers import run_ns

    from ued_ros.bag import bag_dirs, read_bag

    return [m.msg for m in read_bag(bag_dirs(run), [f'{run_ns(run)}/{role}/episode'])]


def _bag_events(run):
    from ued_test_helpers import run_ns

    from ued_ros.bag import bag_dirs, read_bag

    return [m.msg for m in read_bag(bag_dirs(run), [f'{run_ns(run)}/teacher_events'])]


def _key_counts(run) -> dict:
    """Rows and repeated keys of episodes.csv, teacher_levels.csv (per status) and the bag."""
    eps = read_csv(run / 'logs/protagonist/episodes.csv')
    levels = read_csv(run / 'logs/teacher_levels.csv')
    out = {'episodes.csv': (len(eps),) + _repeats(_csv_key(r) for r in eps)}
    by_status = collections.defaultdict(list)
    for r in levels:
        by_status[r.get('status', 'proposed')].append(r)
    for status, rows in sorted(by_status.items()):
        out[f'teacher_levels.csv {status}'] = (len(rows),) + _repeats(
            (r['role'],) + _csv_key(r) for r in rows)
    msgs = _bag_episodes(run)
    out['bag protagonist/episode'] = (len(msgs),) + _repeats(
        (m.slot, getattr(m, 'generation', None), m.episode_index) for m in msgs)
    return out


def _report_keys(run, what: str) -> dict:
    counts = _key_counts(run)
    print(f'{what}: (rows, keys repeated, rows repeating a key) per record')
    for name, c in counts.items():
        print(f'  {name}: {c}')
    return counts


def _set_manual_level(run, simulator_ns='protagonist', timeout=60.0, when=None):
    """``env_0.gravity`` set on the simulator from outside, as ``ros2 param set`` does.

    The client discovers the simulator's parameter services first and only then waits for
    ``when()`` (if given) to send the set: discovery of a new participant takes seconds on a
    loaded machine (3.8 s seen with 4 busy processes on 2 cores, while a smoke InvertedPendulum
    run trains about 150 steps/s), the set itself a round trip. Returns ``_max_step(run)`` just
    after the simulator accepted the set.
    """
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    from ued_test_helpers import run_ns

    wait_for(lambda: (run / 'run.json').exists(), timeout, what=f'{run}/run.json')
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node('outsider', context=context)
        client = AsyncParameterClient(node, f'{run_ns(run)}/{simulator_ns}/simulator')
        assert client.wait_for_services(timeout_sec=timeout), 'no simulator parameter services'
        if when is not None:
            wait_for(when, 300, what='the moment to set the level')
        fut = client.set_parameters([Parameter('env_0.gravity', value=MANUAL_GRAVITY)])
        deadline = time.monotonic() + timeout
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        while not fut.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert fut.done(), 'the simulator did not answer the parameter set'
        res = fut.result().results[0]
        assert res.successful, res.reason
        executor.remove_node(node)
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    return _max_step(run)


def _kill_and_wait(train, run, key):
    pids = wait_for(lambda: node_pids(train.pid).get(key) and node_pids(train.pid), 30,
                    what=f'{key} running')
    at = _max_step(run)
    os.kill(pids[key], signal.SIGKILL)
    wait_for(lambda: node_pids(train.pid).get(key) not in (None, pids[key]), 60,
             what=f'{key} restarted by the supervisor')
    wait_for(lambda: _max_step(run) > at + 50, 240, what=f'training to go on after {key}')
    return at


def _check(*runs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'ued_ros.cli.main', 'check', *map(str, runs)],
                          capture_output=True, text=True, timeout=300)


def _assert_no_repeats(counts: dict) -> None:
    for name, (rows, keys, _) in counts.items():
        assert rows > 0 or name.startswith('teacher_levels.csv dropped'), (name, counts)
        assert keys == 0, f'{name}: {keys} episode keys repeat ({counts})'


def test_simulator_restart_keeps_episode_keys_unique(ros_env, tmp_path, procs, fault_rng):
    run = tmp_path / 'run'
    args = ['--env', 'InvertedPendulum-v5', '--algo', 'plr', '--steps', '2000', '--scale',
            'smoke', '--num-envs', '2', '--run-dir', str(run),
            '--set', 'recorder.flush_every_s=0.5', '--set', 'policy.state_timeout_s=2.0',
            '--set', 'curriculum.heartbeat_timeout_s=3.0']
    train = procs.spawn(train_argv(*args), ros_env, 'train')
    kill_at = int(fault_rng.uniform(400, 700))
    wait_for(lambda: train.poll() is None and _max_step(run) >= kill_at, 300,
             what=lambda: f'step {kill_at} (at {_max_step(run)}; {train.poll()})')
    at = _kill_and_wait(train, run, 'protagonist/simulator_node')
    assert train.wait(400) == 0, train.log.read_text()[-3000:]
    print(f'simulator SIGKILLed at step {at}')
    counts = _report_keys(run, 'one simulator, killed once')
    # The restarted simulator's episodes are there (it numbered from 0 again), as are the dead
    # one's: the run has both generations' episodes.
    rows = read_csv(run / 'logs/protagonist/episodes.csv')
    assert 'generation' in rows[0], 'episodes.csv has no generation column'
    assert len({r['generation'] for r in rows}) == 2, {r['generation'] for r in rows}
    assert sum(r['episode_index'] == '0' for r in rows) >= 4  # 2 slots x 2 generations
    _assert_no_repeats(counts)
    out = _check(run)
    print(out.stdout)
    assert out.returncode == 0, out.stdout + out.stderr


def test_faulted_run_of_two_simulators_checks_clean(ros_env, tmp_path, procs, fault_rng):
    """One of K = 2 simulators and the teacher SIGKILLed, a manual level set: check agrees."""
    run = tmp_path / 'faulted'
    # 6000 steps: on an unloaded machine a 2400-step run ended before the restarted simulator 1
    # finished an episode of its new generation.
    args = ['--env', 'InvertedPendulum-v5', '--algo', 'plr', '--steps', '6000', '--scale',
            'smoke', '--simulators', '2', '--num-envs', '2', '--run-dir', str(run),
            '--set', 'recorder.flush_every_s=0.5', '--set', 'policy.state_timeout_s=2.0',
            '--set', 'curriculum.heartbeat_timeout_s=3.0',
            '--set', 'teacher.checkpoint_every_episodes=10']
    train = procs.spawn(train_argv(*args), ros_env, 'train')
    kills = fault_rng.permutation(['sim_1/simulator_node', 'teacher_node'])
    at = sorted(int(s) for s in fault_rng.uniform(400, 900, size=2))
    done = []
    for key, step in zip(kills, at):
        wait_for(lambda: train.poll() is None and _max_step(run) >= step, 300,
                 what=lambda: f'step {step} (at {_max_step(run)}; {train.poll()})')
        done.append((key, _kill_and_wait(train, run, key)))
    _set_manual_level(run)
    assert train.wait(500) == 0, train.log.read_text()[-3000:]
    print('killed (node, step):', done)
    counts = _report_keys(run, 'two simulators, simulator 1 and the teacher killed, a manual '
                               'level')
    rows = read_csv(run / 'logs/protagonist/episodes.csv')
    gens = collections.defaultdict(set)
    for r in rows:
        gens[r['simulator']].add(r['generation'])
    assert len(gens['0']) == 1 and len(gens['1']) == 2, gens  # simulator 1 restarted once
    assert any(r['origin'] == 'manual' for r in rows), 'the manual level never ran'
    _assert_no_repeats(counts)
    out = _check(run)
    print(out.stdout)
    assert out.returncode == 0, out.stdout + out.stderr
    assert 'explained: the teacher was restarted' in out.stdout, out.stdout

    # Faults injected into a copy's records are named.
    bad = tmp_path / 'tampered'
    shutil.copytree(run, bad)
    path = bad / 'logs/protagonist/episodes.csv'
    with open(path, newline='') as f:
        table = list(csv.reader(f))
    header = table[0]
    dup = table[len(table) // 2]
    table.append(dup)  # an episode reported twice
    i = header.index('level_id')
    victim = next(r for r in table[1:] if r[header.index('origin')] == 'new')
    victim[i] = str(int(victim[i]) + 100000)  # a level the teacher never recorded as ran
    with open(path, 'w', newline='') as f:
        csv.writer(f).writerows(table)
    out = _check(bad)
    print(out.stdout)
    assert out.returncode == 1, out.stdout + out.stderr
    assert 'episode keys (slot, generation, episode_index) repeat' in out.stdout
    assert 'whose level disagrees with teacher_levels.csv' in out.stdout
    assert 'level or return differs between the bag and episodes.csv' in out.stdout


def test_manual_level_three_records_and_bag_agree(ros_env, tmp_path, procs):
    run = tmp_path / 'manual'
    args = ['--env', 'InvertedPendulum-v5', '--algo', 'plr', '--steps', '1500', '--scale',
            'smoke', '--run-dir', str(run), '--set', 'recorder.flush_every_s=0.5']
    train = procs.spawn(train_argv(*args), ros_env, 'train')
    # The client is connected before the run reaches step 200, so the set lands within a round
    # trip of it; the 1,300 steps after it leave room for the slot's episode in progress and the
    # manual one (each at most max_episode_steps = 200) even on a loaded machine. A client that
    # began discovery at step 200 had its set accepted at step 841 of 900 here under load (4
    # busy processes), and after the last episode in CI: no manual episode ran.
    at = _set_manual_level(run, when=lambda: train.poll() is None and _max_step(run) >= 200)
    assert train.wait(400) == 0, train.log.read_text()[-3000:]

    eps = read_csv(run / 'logs/protagonist/episodes.csv')
    manual = [r for r in eps if r['origin'] == 'manual']
    # One set, one manual level: it runs at the slot's next reset, and again at each reset the
    # curriculum's next level has not reached yet ("run the current one again": InvertedPendulum
    # episodes of an untrained policy last a few steps, so under CI load 3 in a row were seen).
    assert manual, (f'set accepted by step {at}', [
        (r['episode_index'], r['step'], r['origin']) for r in eps])
    mid = manual[0]['level_id']
    assert {m['level_id'] for m in manual} == {mid}
    assert len({(m['slot'], m['generation']) for m in manual}) == 1
    first = int(manual[0]['episode_index'])
    assert [int(m['episode_index']) for m in manual] == list(range(first, first + len(manual)))
    assert int(mid) >= 2**61
    levels_csv = read_csv(run / 'logs/teacher_levels.csv')
    events = read_csv(run / 'logs/teacher_events.csv')
    bag_eps = _bag_episodes(run)
    for m in manual:
        key = (m['slot'], m['generation'], m['episode_index'])
        assert float(m['level.gravity']) == pytest.approx(MANUAL_GRAVITY)
        levels = [r for r in levels_csv
                  if (r['slot'], r['generation'], r['episode_index']) == key]
        print('episodes.csv:', {k: m[k] for k in ('slot', 'generation', 'episode_index',
                                                  'level_id', 'origin', 'level.gravity',
                                                  'return')})
        for r in levels:
            print('teacher_levels.csv:', {k: r[k] for k in ('status', 'level_id', 'origin',
                                                             'gravity', 'return', 'reason')})
        # teacher_levels.csv: the teacher's level for the episode was assigned, dropped for the
        # manual one (the reason below), which ran with the physics episodes.csv has.
        status = {r['status']: r for r in levels}
        assert sorted(status) == ['assigned', 'dropped', 'ran'], levels
        assert len(levels) == 3
        teacher_id = status['assigned']['level_id']
        assert int(teacher_id) < 2**61 and status['dropped']['level_id'] == teacher_id
        # The first manual episode displaced the teacher's level; in a repeat of it the
        # teacher's next level had come after the reset.
        assert status['dropped']['reason'] == (
            f'displaced by manual level {mid} (set from outside the curriculum)' if m is manual[0]
            else f'not applied: the episode ran level {mid} (manual) (the assignment came too '
            'late or was not set; the slot repeated its level)')
        ran = status['ran']
        assert (ran['level_id'], ran['origin']) == (mid, 'manual')
        assert float(ran['gravity']) == pytest.approx(float(m['level.gravity']))
        assert float(ran['return']) == pytest.approx(float(m['return']))
        assert float(status['assigned']['gravity']) != pytest.approx(MANUAL_GRAVITY)
        # teacher_events.csv: the teacher's assignment for this episode dropped, once.
        name = f'protagonist slot {key[0]} generation {key[1]} episode {key[2]}'
        assert [e['kind'] for e in events if e['kind'] == 'dropped'
                and e['level_id'] == teacher_id and e['detail'].startswith(f'{name}:')] == [
                    'dropped']
        # No episode ran the teacher's displaced level for that key; the bag says all of it too.
        bag = [e for e in bag_eps if (str(e.slot), str(e.generation),
                                      str(e.episode_index)) == key]
        assert len(bag) == 1 and bag[0].level.origin == 'manual'
        assert str(bag[0].level.level_id) == mid
        assert bag[0].episode_return == pytest.approx(float(m['return']))
    # teacher_events.csv: each manual episode ignored, once, nothing of it scored.
    names = [f'protagonist slot {m["slot"]} generation {m["generation"]} episode '
             f'{m["episode_index"]}' for m in manual]
    assert [e['detail'] for e in events if e['level_id'] == mid] == [
        f'{n}: manual level (set from outside the curriculum), not scored' for n in names]
    kinds = collections.Counter(e['kind'] for e in events if e['level_id'] == mid)
    assert kinds == {'manual_ignored': len(manual)}, kinds
    bag_events = collections.Counter((e.kind, str(e.level_id), e.detail) for e in _bag_events(run))
    csv_events = collections.Counter((e['kind'], e['level_id'], e['detail']) for e in events)
    assert bag_events == csv_events, (bag_events - csv_events, csv_events - bag_events)
    out = _check(run)
    print(out.stdout)
    assert out.returncode == 0, out.stdout + out.stderr
