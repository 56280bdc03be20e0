"""SFL (Sampling For Learnability): learnability, the top-K buffer, the cadence and the rho mix.

Expected values are computed by hand from SFL's rules (learnability p (1 - p), hard top K,
buffer draw with probability rho), never from this code's output.
"""

import math

import numpy as np
import pytest

from ued_ros.core.envs import EnvSlots, SlotLevel
from ued_ros.core.errors import CheckpointError, ConfigError
from ued_ros.core.levels import TEACHER_ORIGINS, level_space
from ued_ros.core.teachers import make_teacher
from ued_ros.core.teachers.base import PROTAGONIST, EpisodeOutcome
from ued_ros.core.teachers.sfl import (SCORING_ORIGIN, SFLConfig, ScoringEpisode, auto_outcome,
                                       learnability, level_learnability, normalised_variances,
                                       relative_threshold, success_rate, top_k)

HOPPER = level_space('Hopper-v5')
CHEETAH = level_space('HalfCheetah-v5')


def ep(ret=0.0, terminated=False, length=10):
    return ScoringEpisode(float(ret), bool(terminated), int(length))


def outcome(p, slot=0, ret=0.0, terminated=False, length=10):
    return EpisodeOutcome(level_id=p.level_id, level=p.level, role=PROTAGONIST, slot=slot,
                          episode_return=float(ret), length=int(length),
                          terminated=bool(terminated), learn=p.learn)


def make(space=HOPPER, seed=0, **kw):
    return make_teacher('sfl', space, seed=seed, config_overrides=kw)


# -- learnability by hand ------------------------------------------------------------------
def test_learnability_is_p_times_one_minus_p():
    assert learnability(0.5) == 0.25
    assert learnability(0.0) == 0.0 and learnability(1.0) == 0.0
    assert learnability(0.75) == pytest.approx(0.1875)
    assert math.isnan(learnability(float('nan')))
    with pytest.raises(ValueError, match='1.5'):
        learnability(1.5)
    assert math.isnan(success_rate([]))


def test_survival_success_is_not_terminating():
    # 3 of 4 episodes survive (reach the time limit / scoring length): p = 3/4, 3/16.
    eps = [[ep(terminated=True), ep(), ep(), ep()], [ep(), ep()], [ep(terminated=True)], []]
    score, p = level_learnability(eps, 'survival')
    assert p[:3].tolist() == [0.75, 1.0, 0.0]
    assert score[:3].tolist() == [0.1875, 0.0, 0.0]
    assert math.isnan(score[3]) and math.isnan(p[3])    # no finished episode: no score


def test_threshold_success_and_the_relative_threshold():
    # returns 10, 20, 30 against 15: 2 of 3 succeed, 2/3 * 1/3 = 2/9; 15 itself succeeds (>=).
    score, p = level_learnability([[ep(10), ep(20), ep(30)], [ep(15), ep(14)]], 'threshold', 15)
    assert p.tolist() == pytest.approx([2 / 3, 0.5])
    assert score.tolist() == pytest.approx([2 / 9, 0.25])
    assert relative_threshold(100.0, 0.5) == 50.0           # f R for R > 0
    assert relative_threshold(-100.0, 0.5) == -150.0         # R - (1 - f)|R| below R < 0
    assert relative_threshold(80.0, 1.0) == 80.0


def test_normalised_variance_by_hand():
    # pooled returns 0..10: level A {0, 10} -> {0, 1}, variance 0.25 (= p(1-p) at p = 1/2);
    # B {5, 5} -> 0; C {0, 0, 10, 10} -> 0.25; D none -> NaN; E {2.5} one episode -> 0.
    v = normalised_variances([[0, 10], [5, 5], [0, 0, 10, 10], [], [2.5]])
    assert v[:3].tolist() == pytest.approx([0.25, 0.0, 0.25])
    assert math.isnan(v[3]) and v[4] == 0.0
    # {0, 2.5, 10}: normalised {0, .25, 1}, mean 5/12, variance (25 + 4 + 49) / 432.
    assert normalised_variances([[0, 2.5, 10]])[0] == pytest.approx(78 / 432)
    assert normalised_variances([[3, 3], [3]]).tolist() == [0.0, 0.0]   # no spread at all
    score, p = level_learnability([[ep(0), ep(10)], []], 'variance')
    assert score[0] == pytest.approx(0.25) and math.isnan(score[1]) and np.isnan(p).all()


def test_top_k_is_hard_and_never_takes_nan():
    s = [float('nan'), 0.1, 0.25, float('nan'), 0.2]
    assert top_k(s, 2).tolist() == [2, 4]
    assert top_k(s, 10).tolist() == [2, 4, 1]                 # NaN never enters, even with room
    assert top_k([float('nan')] * 3, 2).size == 0
    assert top_k([float('inf'), 0.1], 1).tolist() == [1]       # +inf is no score either
    # ties at 0: the 0.25 first, then two of the three zeros, chosen by the seeded rng
    rng = np.random.default_rng(0)
    picks = {tuple(top_k([0, 0, 0, 0.25], 3, rng).tolist()) for _ in range(50)}
    assert all(p[0] == 3 for p in picks) and len(picks) > 1


def test_auto_outcome_by_env():
    assert [auto_outcome(e) for e in ('Hopper-v5', 'Walker2d-v5', 'Ant-v5', 'Humanoid-v5',
                                       'InvertedPendulum-v5')] == ['survival'] * 5
    assert auto_outcome('HalfCheetah-v5') == auto_outcome('Swimmer-v5') == 'threshold'
    assert make(HOPPER).outcome == 'survival' and make(CHEETAH).outcome == 'threshold'


def test_survival_on_an_env_that_never_terminates_is_refused():
    with pytest.raises(ConfigError, match="outcome = 'survival' is not allowed on HalfCheetah-v5"):
        make(CHEETAH, outcome='survival')
    assert make(HOPPER, outcome='survival').outcome == 'survival'
    assert make(CHEETAH, outcome='variance').outcome == 'variance'


@pytest.mark.parametrize('field,value', [('num_levels', 0), ('buffer_size', 1.5),
                                         ('buffer_prob', 1.2), ('outcome', 'regret'),
                                         ('threshold_kind', 'median'), ('threshold', 2.0),
                                         ('rebuild_every', -1)])
def test_bad_config_names_the_value(field, value):
    with pytest.raises(ConfigError, match=field):
        SFLConfig(**{field: value}).validate()


# -- the cadence ---------------------------------------------------------------------------
def _play_round(t, survive=lambda lv: True, slot=0):
    """Hand out and return every scoring episode of the open round; return the proposals."""
    out = []
    while True:
        p = t.propose(PROTAGONIST, slot)
        if p.origin != SCORING_ORIGIN:
            return out, p
        out.append(p)
        t.observe(outcome(p, slot, terminated=not survive(p.level), length=7))


def test_rebuild_every_T_training_steps_not_scoring_steps():
    t = make(rebuild_every=100, num_levels=3, episodes_per_level=2, buffer_size=2)
    origins = []
    for k in range(3):                            # 3 x 30 = 90 training steps: no round yet
        p = t.propose(PROTAGONIST, 0)
        origins.append(p.origin)
        t.observe(outcome(p, length=30))
    assert set(origins) == {'new'} and t.rounds == 0
    p = t.propose(PROTAGONIST, 0)
    t.observe(outcome(p, length=30))              # 120 >= 100: the next proposal opens a round
    scoring, after = _play_round(t)
    assert len(scoring) == 6 and all(not s.learn for s in scoring)
    assert [s.level_id for s in scoring][::2] == [s.level_id for s in scoring][1::2]
    assert len({s.level_id for s in scoring}) == 3 and t.rounds == 1
    assert t.buffer_ids.size == 2 and set(t.buffer_ids) <= {s.level_id for s in scoring}
    assert t.stats()['scoring_steps'] == 6 * 7 and t.learn_steps == 120
    # The scoring steps do not count: the next round comes after 100 more training steps.
    t.observe(outcome(after, length=60))
    assert t.propose(PROTAGONIST, 0).origin != SCORING_ORIGIN   # 60 < 100
    t.observe(outcome(t.propose(PROTAGONIST, 0), length=40))    # 100
    assert t.propose(PROTAGONIST, 0).origin == SCORING_ORIGIN and t.rounds == 2


def test_buffer_holds_the_top_k_learnability_levels():
    # Survival decided by gravity: levels with unit gravity < 0.5 always fall, others survive,
    # except one level that survives one of its two episodes: p = 1/2, the only learnable one.
    t = make(rebuild_every=1, num_levels=6, episodes_per_level=2, buffer_size=1)
    t.observe(outcome(t.propose(PROTAGONIST, 0), length=1))
    seen = {}
    chosen = None
    while True:
        p = t.propose(PROTAGONIST, 0)
        if p.origin != SCORING_ORIGIN:
            break
        k = seen.setdefault(p.level_id, 0)
        seen[p.level_id] += 1
        if chosen is None:
            chosen = p.level_id
        falls = (p.level_id == chosen and k == 0) or (
            p.level_id != chosen and HOPPER.to_unit(p.level)[0] < 0.5)
        t.observe(outcome(p, terminated=falls, length=5))
    assert t.buffer_ids.tolist() == [chosen]
    assert t.buffer_scores.tolist() == [0.25] and t.buffer_success.tolist() == [0.5]


def test_rho_mix_over_many_draws():
    rho, n = 0.3, 4000
    t = make(seed=3, rebuild_every=1, num_levels=4, buffer_size=3, buffer_prob=rho)
    t.observe(outcome(t.propose(PROTAGONIST, 0), length=1))
    _, first = _play_round(t)
    assert t.buffer_ids.size == 3
    draws = [first] + [t.propose(PROTAGONIST, k % 4) for k in range(n - 1)]
    replays = [d for d in draws if d.origin == 'replay']
    # Binomial(n, rho): 4 standard deviations is a 6e-5 two-sided chance of a false failure.
    sd = math.sqrt(n * rho * (1 - rho))
    assert abs(len(replays) - n * rho) < 4 * sd, len(replays)
    assert all(d.learn for d in draws)
    assert {d.origin for d in draws} == {'replay', 'new'}
    # uniform with replacement over the K buffer levels: each about n rho / 3
    counts = [sum(d.level_id == i for d in replays) for i in t.buffer_ids]
    e, sd_k = len(replays) / 3, math.sqrt(len(replays) * (1 / 3) * (2 / 3))
    assert all(abs(c - e) < 4 * sd_k for c in counts), counts
    # fresh levels are new ids, uniform over the training box
    fresh = [d for d in draws if d.origin == 'new']
    assert len({d.level_id for d in fresh}) == len(fresh)
    assert all(HOPPER.in_training_box(d.level) for d in fresh)


def test_rho_zero_and_one():
    for rho, origin in ((0.0, 'new'), (1.0, 'replay')):
        t = make(rebuild_every=1, num_levels=2, buffer_size=2, buffer_prob=rho)
        t.observe(outcome(t.propose(PROTAGONIST, 0), length=1))
        _, first = _play_round(t)
        assert {first.origin} | {t.propose(PROTAGONIST, 0).origin for _ in range(50)} == {origin}


def test_before_the_first_rebuild_every_level_is_fresh():
    t = make(rebuild_every=10 ** 6)
    assert {t.propose(PROTAGONIST, k % 3).origin for k in range(100)} == {'new'}


# -- lost episodes, a silent slot, the reference level ---------------------------------------
def test_a_scoring_episode_overtaken_on_its_slot_is_lost():
    t = make(rebuild_every=10, num_levels=1, episodes_per_level=2, buffer_size=1)
    t.observe(outcome(t.propose(PROTAGONIST, 0), length=10))
    a = t.propose(PROTAGONIST, 0)          # scoring, slot 0: never comes back
    b = t.propose(PROTAGONIST, 1)          # scoring, slot 1
    c = t.propose(PROTAGONIST, 0)          # training, slot 0: its result comes back first
    assert (a.origin, b.origin, c.origin) == (SCORING_ORIGIN, SCORING_ORIGIN, 'new')
    events = t.observe(outcome(c, 0, length=3))
    assert [e.kind for e in events] == ['scoring_lost'] and t.stats()['scoring_lost'] == 1
    events = t.observe(outcome(b, 1, terminated=True))     # the last outstanding one: closes
    assert 'rebuild' in [e.kind for e in events]
    assert t.buffer_ids.tolist() == [a.level_id] and t.buffer_success.tolist() == [0.0]


def test_a_round_waits_at_most_T_more_training_steps():
    t = make(rebuild_every=50, num_levels=1, episodes_per_level=1, buffer_size=1)
    t.observe(outcome(t.propose(PROTAGONIST, 0), length=50))
    s = t.propose(PROTAGONIST, 0)          # handed to slot 0, whose simulator then dies
    assert s.origin == SCORING_ORIGIN
    for _ in range(4):
        t.observe(outcome(t.propose(PROTAGONIST, 1), 1, length=10))
    assert t.round is not None             # 40 < 50 training steps since it was handed out
    events = t.observe(outcome(t.propose(PROTAGONIST, 1), 1, length=10))
    assert t.round is None and any(e.kind == 'unscored' for e in events)
    assert t.buffer_ids.size == 0          # its only level has no finished episode: no score
    late = t.observe(outcome(s, 0))        # it comes back after all: counted, not scored
    assert t.stats()['scoring_late'] == 1 and not [e for e in late if e.kind == 'insert']


def test_relative_threshold_uses_the_default_level_of_the_same_round():
    t = make(CHEETAH, rebuild_every=1, num_levels=3, episodes_per_level=2, buffer_size=3)
    t.observe(outcome(t.propose(PROTAGONIST, 0), length=1))
    first = t.propose(PROTAGONIST, 0)
    assert first.origin == SCORING_ORIGIN and first.level == CHEETAH.default_level()
    rets = iter([100.0, 300.0])            # default level: mean 200 -> threshold 100
    t.observe(outcome(first, ret=next(rets)))
    returns = {}
    while True:
        p = t.propose(PROTAGONIST, 0)
        if p.origin != SCORING_ORIGIN:
            break
        if p.level == CHEETAH.default_level() and p.level_id == first.level_id:
            t.observe(outcome(p, ret=next(rets)))
            continue
        # per level: returns 50 and 150 (p = 1/2), or 150 and 150 (p = 1), or 0 and 0 (p = 0)
        k = sorted(set(returns) | {p.level_id}).index(p.level_id)
        pair = [(50, 150), (150, 150), (0, 0)][k]
        ret = pair[len(returns.setdefault(p.level_id, []))]
        returns[p.level_id].append(ret)
        t.observe(outcome(p, ret=ret))
    assert t.last_round['threshold'] == 100.0
    assert sorted(t.buffer_scores.tolist(), reverse=True) == [0.25, 0.0, 0.0]
    assert t.buffer_ids[0] == sorted(returns)[0]


def test_no_default_level_return_means_no_threshold_and_no_rebuild():
    # The reference episodes come back without a finite return: no threshold, so no level of
    # the round is scored (none enters the buffer) and the buffer stays as it was (empty).
    t = make(CHEETAH, rebuild_every=1, num_levels=2, episodes_per_level=2, buffer_size=2)
    t.observe(outcome(t.propose(PROTAGONIST, 0), length=1))
    events = []
    ref_id = None
    while True:
        p = t.propose(PROTAGONIST, 0)
        if p.origin != SCORING_ORIGIN:
            break
        ref_id = ref_id or p.level_id                 # the first two are the default level
        ret = float('nan') if p.level_id == ref_id else 5.0
        events += t.observe(outcome(p, ret=ret))
    [rebuild] = [e for e in events if e.kind == 'rebuild']
    assert 'no default-level episode came back' in rebuild.detail
    assert t.buffer_ids.size == 0 and t.stats()['unscored_levels'] == 2
    assert p.origin == 'new' and t.round is None


def test_variance_outcome_in_the_teacher():
    t = make(CHEETAH, rebuild_every=1, num_levels=2, episodes_per_level=2, buffer_size=1,
             outcome='variance')
    t.observe(outcome(t.propose(PROTAGONIST, 0), length=1))
    rets = {}
    while True:
        p = t.propose(PROTAGONIST, 0)
        if p.origin != SCORING_ORIGIN:
            break
        assert p.level != CHEETAH.default_level() or len(rets) > 0   # no reference level
        k = sorted(set(rets) | {p.level_id}).index(p.level_id)
        r = [(0.0, 10.0), (5.0, 5.0)][k][len(rets.setdefault(p.level_id, []))]
        rets[p.level_id].append(r)
        t.observe(outcome(p, ret=r))
    assert t.buffer_ids.tolist() == [sorted(rets)[0]] and t.buffer_scores[0] == 0.25


def test_checkpoint_round_trip_and_mismatch():
    t = make(rebuild_every=1, num_levels=3, buffer_size=2)
    t.observe(outcome(t.propose(PROTAGONIST, 0), length=1))
    _play_round(t)
    state = t.state_dict()
    u = make(rebuild_every=1, num_levels=3, buffer_size=2)
    u.load_state_dict(state)
    assert u.buffer_ids.tolist() == t.buffer_ids.tolist()
    assert np.array_equal(u.buffer_units, t.buffer_units) and u.learn_steps == t.learn_steps
    assert [u.propose(PROTAGONIST, 0).level_id for _ in range(20)] == \
        [t.propose(PROTAGONIST, 0).level_id for _ in range(20)]
    with pytest.raises(CheckpointError, match='survival'):
        make(CHEETAH, rebuild_every=1).load_state_dict({**state, 'buffer_units': [[0.5] * 2] * 2})


def test_scoring_is_a_teacher_origin():
    assert SCORING_ORIGIN in TEACHER_ORIGINS


# -- the simulator's scoring rollout length --------------------------------------------------
def test_env_slots_cut_scoring_episodes_at_their_length():
    slots = EnvSlots('Hopper-v5', 2, seed=0)
    slots.origin_max_steps = {SCORING_ORIGIN: 5}
    level = HOPPER.default_level()
    slots.set_pending(0, SlotLevel(1, level, learn=False, origin=SCORING_ORIGIN))
    slots.set_pending(1, SlotLevel(2, level, learn=True, origin='new'))
    slots.reset_all()
    ended = []
    for _ in range(5):
        r = slots.step(np.zeros((2, slots.act_dim)))
        ended += r.ended
    [end] = ended                          # zero actions: Hopper falls only after ~140 steps
    assert end.slot == 0 and end.length == 5 and end.truncated and not end.terminated
    assert r.truncated.tolist() == [True, False]
    slots.close()
