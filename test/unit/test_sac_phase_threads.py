"""sac.update_threads -1 (auto): the threads of an update phase chosen by timing (pure)."""

import copy
import math

import numpy as np
import pytest
import torch

from ued_ros.core.sac import SACAgent, SACConfig
from ued_ros.core.sac.phase_threads import AutoThreads


class FakeMachine:
    """Updates that take ``ms(threads, updates done so far)`` each, on a fake clock."""

    def __init__(self, ms):
        self.ms, self.t, self.done, self.calls = ms, 0.0, 0, []

    def clock(self):
        return self.t

    def updates(self, n, threads):
        self.calls.append((n, threads))
        for _ in range(n):
            self.t += self.ms(threads, self.done) / 1e3
            self.done += 1

    def runs(self):
        """The calls as (updates, threads) runs: consecutive calls at one thread count merged."""
        out = []
        for n, k in self.calls:
            if out and out[-1][1] == k:
                out[-1] = (out[-1][0] + n, k)
            else:
                out.append((n, k))
        return out


def auto(machine, **kw):
    return AutoThreads(1, 2, probe=10, guard=25, clock=machine.clock, **kw)


def test_free_cores_run_the_phase_at_more_threads_after_two_probes():
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else 6.3)
    a = auto(m)
    a.run(100, m.updates)
    assert m.runs() == [(10, 1), (90, 2)]
    assert a.last['base_ms'] == pytest.approx(9.0) and a.last['more_ms'] == pytest.approx(6.3)
    assert a.last['threads'] == pytest.approx((10 * 1 + 90 * 2) / 100)
    assert (a.skip, a.backoff) == (0, 1)


def test_a_probe_on_shared_cores_stops_once_it_cannot_win():
    # 45 ms at 2 threads (another run's threads on the cores): the probe's budget is
    # 0.9 x 9 ms x 10 = 81 ms, so it stops after 2 updates (90 ms).
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else 45.0)
    a = auto(m)
    a.run(100, m.updates)
    assert m.runs() == [(10, 1), (2, 2), (88, 1)]
    assert a.last['more_ms'] == pytest.approx(45.0)
    # One update far slower than the whole budget: the probe ends after it.
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else 500.0)
    auto(m).run(100, m.updates)
    assert m.runs() == [(10, 1), (1, 2), (89, 1)]


def test_shared_cores_keep_one_thread_and_probe_ever_more_rarely():
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else 45.0)
    a = auto(m)
    probed = []
    for phase in range(12):
        m.calls.clear()
        a.run(100, m.updates)
        probed.append(not math.isnan(a.last['more_ms']))
        assert sum(n for n, _ in m.calls) == 100
        assert sum(n for n, k in m.calls if k == 2) == (2 if probed[-1] else 0)
    # probes at phases 0, 2 (skipped 1), 5 (skipped 2), 10 (skipped 4)
    assert [i for i, p in enumerate(probed) if p] == [0, 2, 5, 10]
    a2 = auto(m, max_backoff=2)
    seen = []
    for phase in range(10):
        a2.run(100, m.updates)
        seen.append(not math.isnan(a2.last['more_ms']))
    assert [i for i, p in enumerate(seen) if p] == [0, 2, 5, 8]  # backoff capped at 2


def test_a_gain_below_the_threshold_is_not_taken():
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else 8.5)  # 0.94 > gain 0.9: over budget at 10
    a = auto(m)
    a.run(100, m.updates)
    assert m.runs() == [(10, 1), (10, 2), (80, 1)]
    assert a.last['threads'] == pytest.approx(1.1)
    assert (a.skip, a.backoff) == (0, 1)  # not slower at 2 threads: probed again next phase


def test_a_run_that_starts_beside_falls_back_to_one_thread():
    # Fast at 2 threads until update 60, then slower (the cores became shared): update 60
    # takes 40 ms > 4 x 9 ms, and the rest of the phase runs at 1 thread.
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else (6.0 if i < 60 else 40.0))
    a = auto(m)
    a.run(200, m.updates)
    assert m.runs() == [(10, 1), (51, 2), (139, 1)]
    assert (a.skip, a.backoff) == (1, 2)  # the next phase does not probe
    m.calls.clear()
    a.run(200, m.updates)
    assert m.runs() == [(200, 1)] and math.isnan(a.last['more_ms'])
    # A slow-down of less than 2x per update is caught by the block of 25 it falls in:
    # updates 20-44 at 6 ms; 45-69 average (15 x 6 + 10 x 12) / 25 = 8.4 ms < 9: kept;
    # 70-94 at 12 ms > 9: back to 1 thread after update 94.
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else (6.0 if i < 60 else 12.0))
    a = auto(m)
    a.run(200, m.updates)
    assert m.runs() == [(10, 1), (85, 2), (105, 1)]
    assert (a.skip, a.backoff) == (0, 1)  # no gain in that block: probed again next phase


def test_a_screen_slower_at_more_threads_spares_the_probe_of_whole_updates():
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else 6.0)
    screens = []

    def screen(threads):
        screens.append(threads)
        return {1: 0.4e-3, 2: 12e-3}[threads] if len(screens) <= 2 else {1: 0.4e-3,
                                                                         2: 0.25e-3}[threads]
    # (a screen faster at 2 threads by less than the gain still lets the probe decide: below)

    a = auto(m, screen=screen)
    a.run(100, m.updates)
    assert m.runs() == [(100, 1)] and a.last['screen'] == pytest.approx(30.0)
    assert math.isnan(a.last['more_ms']) and (a.skip, a.backoff) == (1, 2)
    m.calls.clear()
    a.run(100, m.updates)  # skipped: no screen
    a.run(100, m.updates)  # the screen is faster at 2 now: the updates are probed, and win
    assert screens == [2, 1, 2, 1] and a.last['screen'] == pytest.approx(0.625)
    assert m.runs() == [(100 + 10, 1), (90, 2)]


def test_a_screen_as_fast_at_more_threads_lets_the_probe_decide():
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else 6.0)
    a = auto(m, screen=lambda threads: {1: 0.40e-3, 2: 0.38e-3}[threads])
    a.run(100, m.updates)
    assert m.runs() == [(10, 1), (90, 2)] and a.last['screen'] == pytest.approx(0.95)


def test_busy_cores_beside_the_reference_spare_the_probe():
    # 0.2 idle cores while the reference ran (another run on the second core): 2 threads
    # would gain here (6 ms) but take that core from the other run: not probed, backed off.
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else 6.0)
    idle = {'cores': 0.2}
    a = auto(m, idle=lambda: m.t * idle['cores'])
    a.run(100, m.updates)
    assert m.runs() == [(100, 1)] and a.last['idle'] == pytest.approx(0.2)
    assert math.isnan(a.last['more_ms']) and (a.skip, a.backoff) == (1, 2)
    a.run(100, m.updates)  # skipped
    idle['cores'] = 0.9  # the other run ended
    m.calls.clear()
    a.run(100, m.updates)
    assert m.runs() == [(10, 1), (90, 2)] and a.last['idle'] == pytest.approx(0.9)
    # Unknown (no /proc/stat): the probe decides, as without the check.
    m = FakeMachine(lambda k, i: 9.0 if k == 1 else 6.0)
    a = auto(m, idle=lambda: None)
    a.run(100, m.updates)
    assert m.runs() == [(10, 1), (90, 2)] and math.isnan(a.last['idle'])
    # In a window of calls the idle time is read around its reference calls too.
    m = FakeRounds(lambda k, i: 9.0 if k == 1 else 6.0, lambda k, i: 1.0)
    a = auto(m, window=100, idle=lambda: m.t * 0.3)
    m.rounds(a, 101)
    assert m.runs() == [(101, 1)] and a.last['idle'] == pytest.approx(0.3)


def test_idle_seconds_reads_this_machine():
    from ued_ros.core.sac.phase_threads import idle_seconds
    first = idle_seconds()
    if first is None:
        pytest.skip('no /proc/stat here')
    assert first > 0.0 and idle_seconds() >= first


def test_short_phases_and_one_core_run_at_the_base_threads():
    m = FakeMachine(lambda k, i: 1.0)
    auto(m).run(29, m.updates)
    AutoThreads(1, 1, clock=m.clock).run(500, m.updates)
    assert m.calls == [(29, 1), (500, 1)]
    with pytest.raises(ValueError, match='gain=1.5'):
        AutoThreads(1, 2, gain=1.5)
    with pytest.raises(ValueError, match='min_idle=-1'):
        AutoThreads(1, 2, min_idle=-1)


class FakeRounds(FakeMachine):
    """Lockstep rounds of one update call each: the update takes ``ms(threads, calls so
    far)``, the rest of the round (the simulator's step, acting) ``rest(threads, calls)``."""

    def __init__(self, ms, rest):
        super().__init__(ms)
        self.rest = rest

    def rounds(self, auto_threads, n):
        for _ in range(n):
            i, k = self.done, None
            auto_threads.cycle(1, self.updates)
            k = self.calls[-1][1]
            self.t += self.rest(k, i) / 1e3


def test_one_update_calls_are_planned_in_windows_and_timed_by_the_whole_round():
    # 9 ms + 1 ms of round at 1 thread, 6 ms + 1 ms at 2: the window of 100 calls probes
    # 10 at 1 thread, 10 at 2, and runs the 80 others at 2.
    m = FakeRounds(lambda k, i: 9.0 if k == 1 else 6.0, lambda k, i: 1.0)
    a = auto(m, window=100)
    m.rounds(a, 100)
    assert m.runs() == [(10, 1), (90, 2)]
    m.rounds(a, 1)  # the first call of the next window ends the last one
    assert a.last_unit == 'call'
    assert a.last['base_ms'] == pytest.approx(10.0) and a.last['more_ms'] == pytest.approx(7.0)
    assert a.last['threads'] == pytest.approx(1.9)
    assert m.runs() == [(10, 1), (90, 2), (1, 1)]  # a new window: its reference first
    # An update faster at 2 threads in a round that the second thread slows (the simulator
    # shares its core): 6 + 5 ms > 10 ms per round at 1 thread. The probe's median, 11 ms,
    # loses, and the next window does not probe.
    m = FakeRounds(lambda k, i: 9.0 if k == 1 else 6.0, lambda k, i: 1.0 if k == 1 else 5.0)
    a = auto(m, window=100)
    m.rounds(a, 101)
    assert m.runs() == [(10, 1), (10, 2), (81, 1)]
    assert a.last['more_ms'] == pytest.approx(11.0) and (a.skip, a.backoff) == (1, 2)


def test_a_long_pause_between_two_calls_does_not_set_the_reference():
    # One round of the reference takes 500 ms (an evaluation between two updates): the
    # reference is the median, 10 ms, and 2 threads at 10.5 ms per round are not taken
    # (> 0.9 x 10 ms; a mean reference of 59 ms would have taken them).
    m = FakeRounds(lambda k, i: 9.0 if k == 1 else 9.5,
                   lambda k, i: 491.0 if i == 3 else 1.0)
    a = auto(m, window=100)
    m.rounds(a, 101)
    assert a.last['base_ms'] == pytest.approx(10.0)
    assert m.runs() == [(10, 1), (10, 2), (81, 1)]


def test_one_slow_call_in_a_window_is_a_pause_two_in_a_row_are_shared_cores():
    # Calls at 2 threads take 7 ms, but call 30 takes 600 ms (a checkpoint after it): its
    # block's median is 7 ms, and the window stays at 2 threads.
    m = FakeRounds(lambda k, i: 9.0 if k == 1 else 6.0,
                   lambda k, i: 594.0 if i == 30 else 1.0)
    a = auto(m, window=100)
    m.rounds(a, 101)
    assert m.runs() == [(10, 1), (90, 2), (1, 1)] and (a.skip, a.backoff) == (0, 1)
    # A pause in the probe: its median is 7 ms, and it still wins.
    m = FakeRounds(lambda k, i: 9.0 if k == 1 else 6.0,
                   lambda k, i: 594.0 if i == 12 else 1.0)
    a = auto(m, window=100)
    m.rounds(a, 100)
    assert m.runs() == [(10, 1), (90, 2)]
    # Calls 40 and 41 past 4 x 10 ms (another run started beside this one): back to 1 thread
    # after the second, and the next window does not probe.
    m = FakeRounds(lambda k, i: 9.0 if k == 1 else (6.0 if i < 40 else 60.0),
                   lambda k, i: 1.0)
    a = auto(m, window=100)
    m.rounds(a, 101)
    assert m.runs() == [(10, 1), (32, 2), (59, 1)] and (a.skip, a.backoff) == (1, 2)
    # Calls from 45 on at 12 ms, slower than the reference but not 4 times: the block of calls
    # 45-69 has a median of 12 ms > 10 ms, and the rest of the window runs at 1 thread
    # (probed again in the next window).
    m = FakeRounds(lambda k, i: 9.0 if k == 1 else (6.0 if i < 45 else 11.0),
                   lambda k, i: 1.0)
    a = auto(m, window=100)
    m.rounds(a, 101)
    assert m.runs() == [(10, 1), (60, 2), (31, 1)] and (a.skip, a.backoff) == (0, 1)


def test_a_phase_between_short_calls_starts_a_new_window():
    m = FakeRounds(lambda k, i: 9.0 if k == 1 else 6.0, lambda k, i: 1.0)
    a = auto(m, window=100)
    m.rounds(a, 15)  # 15 of the window's 10 reference + 10 probe calls
    twin = copy.deepcopy(a)  # (an agent's copy) the window under way is not copied
    assert twin._window is None and a._window is not None and twin.skip == a.skip
    a.run(100, m.updates)  # a phase: its own plan, in updates
    assert a.last_unit == 'update'
    m.calls.clear()
    m.rounds(a, 20)  # the window starts over: its reference first
    assert m.runs() == [(10, 1), (10, 2)]
    with pytest.raises(ValueError, match='window=50'):
        AutoThreads(1, 2, probe=20, window=50)


def _agent(**overrides):
    cfg = SACConfig(hidden_sizes=(64, 64), batch_size=64, buffer_size=4000, learning_starts=0,
                    update_interval=1, updates_per_interval=1, seed=5, **overrides)
    agent = SACAgent(11, -np.ones(3), np.ones(3), cfg)
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((1, 11))
    for t in range(600):
        nxt = rng.standard_normal((1, 11))
        agent.observe(obs, rng.uniform(-1, 1, (1, 3)), rng.standard_normal(1), nxt, [False],
                      [(t + 1) % 200 == 0])
        obs = nxt
    return agent


def _weights(agent):
    return torch.cat([p.detach().flatten() for p in
                      list(agent.actor.parameters()) + list(agent.critic.parameters())])


def test_auto_threads_give_the_updates_of_one_thread_and_say_which_ran():
    torch.set_num_threads(1)
    assert SACConfig().update_threads == -1  # the default
    one, two, chosen = _agent(update_threads=0), _agent(update_threads=2), _agent()
    # 100 updates: the first runs alone (it builds the buffers), 99 >= 3 probes: auto probes
    m1, m2, m_auto = one.update(100), two.update(100), chosen.update(100)
    assert torch.get_num_threads() == 1  # restored after every phase
    assert m1['train/update_threads'] == 1.0 and m2['train/update_threads'] == 2.0
    more = chosen.auto_threads.more
    assert 1.0 <= m_auto['train/update_threads'] <= more
    # the first update at 1 thread (it builds the buffers), the 99 others as auto chose
    assert m_auto['train/update_threads'] == pytest.approx(
        (1 + 99 * chosen.auto_threads.last['threads']) / 100)
    # The threads change the wall time only: the same weights, bit for bit (this torch's
    # kernels split no reduction of these shapes across threads).
    assert torch.equal(_weights(one), _weights(two))
    assert torch.equal(_weights(one), _weights(chosen))
    assert chosen.update(1)['train/update_threads'] == 1.0  # a window's reference: 1 thread
    assert chosen.fallbacks == []
    # One update per call (the default schedule): windows of calls, the same bits.
    one, stepped = _agent(update_threads=0), _agent()
    stepped.auto_threads = AutoThreads(1, stepped.auto_threads.more, probe=5, window=30,
                                       screen=stepped._screen_matmul)
    threads = [(one.update(1), stepped.update(1)['train/update_threads'])[1]
               for _ in range(100)]
    assert torch.get_num_threads() == 1
    assert set(threads) <= {1.0, float(stepped.auto_threads.more)}
    assert stepped.auto_threads.last_unit == 'call'
    assert torch.equal(_weights(one), _weights(stepped))
    assert stepped.fallbacks == []


@pytest.mark.parametrize('obs_dim, act_dim', [(17, 6), (4, 1)])
def test_narrow_layers_keep_the_bits_of_one_thread_at_two(obs_dim, act_dim):
    # Table 2's networks and batch (256): with act_dim 6 (HalfCheetah's) the heads' weight
    # gradient has 6 rows, a product this torch's MKL summed differently on 2 threads (the
    # update at 2 threads differed from 1 in its last bits before such products ran at one).
    torch.set_num_threads(1)

    def trained(threads):
        cfg = SACConfig(learning_starts=0, buffer_size=1000, update_threads=threads, seed=3)
        agent = SACAgent(obs_dim, -np.ones(act_dim), np.ones(act_dim), cfg)
        rng = np.random.default_rng(1)
        obs = rng.standard_normal((1, obs_dim))
        for t in range(300):
            nxt = rng.standard_normal((1, obs_dim))
            agent.observe(obs, rng.uniform(-1, 1, (1, act_dim)), rng.standard_normal(1), nxt,
                          [t % 50 == 49], [False])
            obs = nxt
        agent.update(4)
        return _weights(agent), agent

    one, agent = trained(0)
    two, _ = trained(2)
    assert torch.get_num_threads() == 1
    assert torch.equal(one, two)
    # auto's own check compares the same (on a probe agent) and leaves the threads as found
    assert torch.equal(agent._update_bits(1), agent._update_bits(2))
    assert torch.get_num_threads() == 1


def test_auto_turns_itself_off_where_whole_updates_change_the_bits():
    torch.set_num_threads(1)
    agent = _agent()
    more = agent.auto_threads.more
    if more == 1:
        pytest.skip('one usable core: auto has nothing to choose')
    asked = []

    def bits(threads):  # as if a product of these shapes summed in another order at more
        asked.append(threads)
        return torch.tensor([float(threads)])

    agent._update_bits = bits
    agent._screen_matmul(more)  # auto screens more threads first: then whole updates, once
    torch.set_num_threads(1)
    assert asked == [1, more] and agent.auto_threads.more == 1
    assert f'updates at {more} threads differ from 1' in agent.fallbacks[0]
    assert len(agent.fallbacks) == 1
    assert agent.update(100)['train/update_threads'] == 1.0
    assert asked == [1, more]  # checked once per agent


def test_auto_turns_itself_off_where_the_threads_change_the_bits():
    torch.set_num_threads(1)
    agent = _agent()
    if agent.auto_threads.more == 1:
        pytest.skip('one usable core: auto has nothing to choose')
    agent._screen_matmul(1)
    agent._screen_out[1].add_(1e-3)  # as if 1 thread had summed in another order
    agent._screen_matmul(agent.auto_threads.more)
    torch.set_num_threads(1)  # (in an update the screen's caller sets the threads back)
    assert agent.auto_threads.more == agent.auto_threads.base == 1
    assert len(agent.fallbacks) == 1 and 'updates stay at 1 thread(s)' in agent.fallbacks[0]
    assert agent.update(100)['train/update_threads'] == 1.0
    # The screen runs more threads first: the check comes at the first base screen after it.
    other = _agent()
    more = other.auto_threads.more
    other._screen_matmul(more)
    other._screen_out[more].add_(1e-3)
    other._screen_matmul(1)
    assert other.auto_threads.more == 1 and f'matmul at {more} threads differs from 1' in \
        other.fallbacks[0]
