"""PolicyStreams: the policy's lockstep streams, seq checks, restarts and transitions (pure)."""

import numpy as np
import pytest

from ued_ros.core.lockstep import PolicyStreams


def _obs(n, v):
    return np.full((n, 3), float(v), np.float32)


def _answer(ps, st, seq, n, learn=True):
    obs = _obs(n, seq)
    ps.answered(st, seq, f'action {seq}', obs, np.full((n, 1), seq, np.float32), [learn] * n)


def test_first_next_repeat_and_gap():
    ps = PolicyStreams(2)
    a = ps.arrive(0, 0, 0)
    assert a.kind == 'first' and a.prev_seq == -1 and a.restarted is None and a.lost is None
    ps.begin(a.stream, _obs(2, 0), [True, False])
    assert [e.partial for e in ps.book.episodes] == [False, True]
    _answer(ps, a.stream, 0, 2)
    r = ps.arrive(0, 0, 0)  # a resend of seq 0: the same action again
    assert r.kind == 'repeat' and r.stream.last_action == 'action 0'
    assert ps.arrive(0, 0, 1).kind == 'next'
    _answer(ps, a.stream, 1, 2)
    g = ps.arrive(0, 0, 5)  # seqs 2..4 lost
    assert g.kind == 'first' and g.lost == (2, 4) and g.stream.prev_obs is None
    assert ps.counters == {'lost': 3, 'repeats': 1, 'restarts': 0}


def test_transitions_use_the_answered_batch_and_end_chains_on_faults():
    ps = PolicyStreams(2)
    st = ps.arrive(0, 0, 0).stream
    ps.begin(st, _obs(2, 0), [True, True])
    _answer(ps, st, 0, 2)
    assert ps.arrive(0, 0, 1).kind == 'next'
    final = _obs(2, 9)
    tr = ps.transitions(st, [1.0, 2.0], [False, True], [False, False], [True, False], final)
    assert np.array_equal(tr.obs, _obs(2, 0)) and np.array_equal(tr.next_obs, final)
    assert tr.act[:, 0].tolist() == [0.0, 0.0] and tr.reward.tolist() == [1.0, 2.0]
    assert tr.terminated.tolist() == [False, True]
    assert tr.done.tolist() == [True, False]  # the fault step ends the chain (no terminal)
    assert tr.learn.tolist() == [False, True]  # and is no learning target
    assert tr.slots.tolist() == [0, 1]
    ended = ps.step_episodes(st, 1, tr.reward, _obs(2, 1), [False, True], final,
                             tr.terminated, [True, False])
    assert [(e.slot, e.key, e.terminated, e.fault, e.episode.rewards) for e in ended] == \
        [(1, (1, 0, 1), True, False, [2.0])]
    assert ps.book.episodes[0].rewards == [1.0]  # slot 0 goes on


def test_restart_of_one_of_two_simulators_keeps_the_other():
    ps = PolicyStreams(4, simulators=2)  # simulator 0: slots 0-1, simulator 1: slots 2-3
    assert ps.fits(1, 2, 2) and not ps.fits(1, 0, 2) and not ps.fits(2, 4, 1)
    streams = {}
    for sim, first in ((0, 0), (1, 2)):
        st = streams[sim] = ps.arrive(sim, first, 0).stream
        ps.begin(st, _obs(2, 0), [True, True])
        for seq in range(3):
            if seq:
                assert ps.arrive(sim, first, seq).kind == 'next'
            _answer(ps, st, seq, 2)
    ps.book.add_result((2, 0, 7), 'stale result of the dead simulator 1')
    ps.book.add_result((0, 0, 7), 'result of simulator 0')
    r = ps.arrive(1, 2, 0)  # simulator 1's seq went back: it restarted
    assert r.kind == 'first' and r.restarted == range(2, 4) and r.dropped == 2
    assert r.prev_seq == 2 and ps.counters['restarts'] == 1
    assert ps.book.episodes[2] is None and ps.book.episodes[0] is not None
    assert ps.book.waiting == (0, 1)  # only simulator 0's half is kept
    assert ps.arrive(0, 0, 3).kind == 'next'  # simulator 0 goes on
    _answer(ps, streams[1], 0, 2)
    assert ps.arrive(1, 2, 1).kind == 'next'  # the new simulator 1 continues normally


def test_a_restart_resets_every_group_of_that_simulator():
    ps = PolicyStreams(4)  # one simulator, two pipeline groups (first slots 0 and 2)
    for first in (0, 2):
        st = ps.arrive(0, first, 0).stream
        _answer(ps, st, 0, 2)
        assert ps.arrive(0, first, 1).kind == 'next'
        _answer(ps, st, 1, 2)
    assert ps.arrive(0, 0, 0).restarted == range(0, 4)
    second = ps.arrive(0, 2, 0)  # the other group's first state: not another restart
    assert second.kind == 'first' and second.restarted is None
    assert ps.counters['restarts'] == 1


def test_a_new_generation_is_a_restart_even_if_the_seq_goes_on():
    ps = PolicyStreams(2)
    st = ps.arrive(0, 0, 0, generation=100).stream
    ps.begin(st, _obs(2, 0), [True, True])
    for seq in range(4):
        if seq:
            assert ps.arrive(0, 0, seq, generation=100).kind == 'next'
        _answer(ps, st, seq, 2)
    ps.book.add_result((0, 100, 9), 'half of generation 100')
    # generation 200 (a restarted process) whose first batch seen here is seq 4
    r = ps.arrive(0, 0, 4, generation=200)
    assert r.kind == 'first' and r.restarted == range(0, 2) and r.dropped == 2
    assert (r.prev_generation, r.stream.generation) == (100, 200)
    assert ps.book.waiting == (0, 0)
    ps.begin(r.stream, _obs(2, 4), [True, True])
    _answer(ps, r.stream, 4, 2)
    assert ps.arrive(0, 0, 5, generation=200).kind == 'next'
    tr = ps.transitions(r.stream, [1.0, 1.0], [True, False], [False, False], [False, False],
                        _obs(2, 5))
    ended = ps.step_episodes(r.stream, 5, tr.reward, _obs(2, 5), [True, False], _obs(2, 5),
                             tr.terminated, [False, False])
    assert [e.key for e in ended] == [(0, 200, 5)]  # the EpisodeResult's slot, generation, seq
    assert ps.counters['restarts'] == 1


def test_bad_sizes_rejected():
    with pytest.raises(ValueError, match='num_slots = 3'):
        PolicyStreams(3, simulators=2)
