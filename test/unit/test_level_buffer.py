"""The functional PLR level buffer: probabilities, insertion, gating, checkpoints."""

import dataclasses
from fractions import Fraction

import numpy as np
import pytest

from ued_ros.core.config_io import field_docs
from ued_ros.core.errors import CheckpointError, ConfigError
from ued_ros.core.teachers import level_buffer as lb
from ued_ros.core.teachers.level_buffer import LevelBufferConfig


def _filled(config, scores, ids=None, n_params=2, seed=0):
    """Buffer holding len(scores) levels with the given scores (ids 1..n by default)."""
    rng = np.random.default_rng(seed)
    state = lb.init(config, n_params)
    ids = ids if ids is not None else range(1, len(scores) + 1)
    for level_id, score in zip(ids, scores):
        state, ev = lb.insert(state, config, rng.random(n_params), level_id, score)
        assert ev.kind == 'insert'
    return state


# -- config ------------------------------------------------------------------------------------

def test_every_config_field_has_a_docstring():
    docs = field_docs(LevelBufferConfig)
    assert set(docs) == {f.name for f in dataclasses.fields(LevelBufferConfig)}
    assert all(docs.values())


def test_defaults_validate():
    cfg = LevelBufferConfig().validate()
    assert cfg.capacity == 10_000 and cfg.score_transform == 'rank'


@pytest.mark.parametrize('field, value, allowed', [
    ('replay_prob', 1.5, '[0, 1]'),
    ('temperature', 0.0, '> 0'),
    ('temperature', -1.0, '> 0'),
    ('capacity', 0, '>= 1'),
    ('staleness_coef', 1.2, '[0, 1]'),
    ('min_fill_ratio', -0.1, '[0, 1]'),
    ('score_transform', 'linear', 'rank'),
    ('staleness_transform', 'fresh', 'power'),
    ('eviction', 'oldest', 'weight, score'),
    ('replay_schedule', 'linear', 'fixed, proportionate'),
    ('duplicate_tolerance', 1.0, '[0, 1)'),
    ('score_alpha', 0.0, '(0, 1]'),
])
def test_bad_config_names_field_value_and_range(field, value, allowed):
    cfg = dataclasses.replace(LevelBufferConfig(), **{field: value})
    with pytest.raises(ConfigError) as info:
        cfg.validate()
    msg = str(info.value)
    assert field in msg and repr(value) in msg and allowed in msg


# -- probabilities -----------------------------------------------------------------------------

def test_empty_buffer():
    cfg = LevelBufferConfig(capacity=4)
    state = lb.init(cfg, 3)
    assert lb.size(state) == 0 and state.capacity == 4 and state.n_params == 3
    assert not lb.sample_probs(state, cfg).any()
    with pytest.raises(ValueError, match='empty'):
        lb.sample_replay(state, cfg, np.random.default_rng(0))
    assert np.isnan(lb.buffer_stats(state)['score_mean'])


@pytest.mark.parametrize('transform', lb.SCORE_TRANSFORMS)
@pytest.mark.parametrize('staleness_coef', [0.0, 0.3, 1.0])
def test_probabilities_sum_to_one_and_vanish_on_empty_rows(transform, staleness_coef):
    rng = np.random.default_rng(1)
    cfg = LevelBufferConfig(capacity=20, score_transform=transform, temperature=0.5,
                            staleness_coef=staleness_coef)
    for trial in range(5):
        n = int(rng.integers(1, 21))
        state = _filled(cfg, rng.normal(size=n), seed=trial)
        for _ in range(int(rng.integers(0, 5))):
            state, _ = lb.sample_replay(state, cfg, rng)
        p = lb.sample_probs(state, cfg)
        assert p.shape == (20,)
        assert p.sum() == pytest.approx(1.0)
        assert np.all(p >= 0.0) and not p[~state.valid].any()


def test_hand_computed_three_level_mixture():
    # scores 1, 3, 2 -> ranks 3, 1, 2; beta = 1: h = 1/3, 1, 1/2, sum 11/6
    # P_S = 2/11, 6/11, 3/11
    cfg = LevelBufferConfig(capacity=3, temperature=1.0, staleness_coef=0.3)
    state = _filled(cfg, [1.0, 3.0, 2.0])
    # as if c = 6 with the levels last played at episodes 1, 4 and 6
    state = dataclasses.replace(state, last_sampled=np.array([1, 4, 6]), episode_count=6)
    # staleness c - C = 5, 2, 0 -> P_C = 5/7, 2/7, 0
    p_s = [Fraction(2, 11), Fraction(6, 11), Fraction(3, 11)]
    p_c = [Fraction(5, 7), Fraction(2, 7), Fraction(0)]
    rho = Fraction(3, 10)
    expected = [float((1 - rho) * s + rho * c) for s, c in zip(p_s, p_c)]
    np.testing.assert_allclose(lb.score_weights(state, cfg), [float(x) for x in p_s])
    np.testing.assert_allclose(lb.staleness_weights(state, cfg), [float(x) for x in p_c])
    np.testing.assert_allclose(lb.sample_probs(state, cfg), expected)
    # 0.7 * 2/11 + 0.3 * 5/7 = 0.3415..., 0.7 * 6/11 + 0.3 * 2/7 = 0.4675..., 0.7 * 3/11
    np.testing.assert_allclose(expected, [0.341558, 0.467532, 0.190909], atol=1e-6)


def test_hand_computed_temperature_applies_to_h_not_to_scores():
    # beta = 0.5: h^(1/beta) = h^2 = 1/9, 1, 1/4 -> sum 49/36 -> 4/49, 36/49, 9/49
    cfg = LevelBufferConfig(capacity=3, temperature=0.5, staleness_coef=0.0)
    state = _filled(cfg, [1.0, 3.0, 2.0])
    np.testing.assert_allclose(lb.sample_probs(state, cfg), [4 / 49, 36 / 49, 9 / 49])


def test_rank_ties_break_by_lower_level_id():
    cfg = LevelBufferConfig(capacity=3, temperature=1.0, staleness_coef=0.0)
    # rows: id 5 (score 2), id 3 (score 2), id 9 (score 1) -> ranks 2, 1, 3
    state = _filled(cfg, [2.0, 2.0, 1.0], ids=[5, 3, 9])
    h = np.array([1 / 2, 1.0, 1 / 3])
    np.testing.assert_allclose(lb.score_weights(state, cfg), h / h.sum())
    # the same again when rows are permuted: ranks follow ids, not row order
    state2 = _filled(cfg, [1.0, 2.0, 2.0], ids=[9, 3, 5])
    h2 = np.array([1 / 3, 1.0, 1 / 2])
    np.testing.assert_allclose(lb.score_weights(state2, cfg), h2 / h2.sum())


@pytest.mark.parametrize('transform', ['rank', 'power', 'softmax'])
def test_temperature_limits(transform):
    scores = [0.5, 3.0, 1.0, 2.0]
    cold = LevelBufferConfig(capacity=4, score_transform=transform, temperature=1e-4,
                             staleness_coef=0.0)
    p = lb.sample_probs(_filled(cold, scores), cold)
    np.testing.assert_allclose(p, [0.0, 1.0, 0.0, 0.0], atol=1e-12)
    hot = dataclasses.replace(cold, temperature=1e7)
    np.testing.assert_allclose(lb.sample_probs(_filled(hot, scores), hot), 0.25, atol=1e-5)


def test_power_and_proportional_transforms():
    cfg = LevelBufferConfig(capacity=3, score_transform='proportional', temperature=0.1,
                            staleness_coef=0.0)
    state = _filled(cfg, [1.0, 3.0, -2.0])      # negative scores get no score weight
    np.testing.assert_allclose(lb.sample_probs(state, cfg), [0.25, 0.75, 0.0])
    cfg = dataclasses.replace(cfg, score_transform='power', temperature=0.5)
    np.testing.assert_allclose(lb.sample_probs(state, cfg), [0.1, 0.9, 0.0])


def test_all_zero_weights_fall_back_to_uniform():
    cfg = LevelBufferConfig(capacity=4, score_transform='power', staleness_coef=0.5)
    state = _filled(cfg, [0.0, 0.0])
    state = dataclasses.replace(state, last_sampled=np.array([2, 2, 0, 0]), episode_count=2)
    np.testing.assert_allclose(lb.sample_probs(state, cfg), [0.5, 0.5, 0.0, 0.0])


def test_staleness_grows_for_unsampled_levels():
    cfg = LevelBufferConfig(capacity=5, staleness_coef=0.5)
    state = _filled(cfg, [1.0, 2.0, 3.0, 4.0, 5.0])
    rng = np.random.default_rng(0)
    for _ in range(30):
        before = state.episode_count - state.last_sampled
        state, row = lb.sample_replay(state, cfg, rng)
        after = state.episode_count - state.last_sampled
        assert after[row] == 0
        others = np.arange(5) != row
        np.testing.assert_array_equal(after[others], before[others] + 1)
        assert lb.staleness_weights(state, cfg)[row] == 0.0


def test_staleness_rescues_a_low_score_level():
    cfg = LevelBufferConfig(capacity=3, temperature=0.01, staleness_coef=0.3)
    state = _filled(cfg, [0.0, 10.0, 5.0])
    state = dataclasses.replace(state, last_sampled=np.array([0, 100, 100]),
                                episode_count=100)
    p = lb.sample_probs(state, cfg)
    assert p[0] == pytest.approx(0.3)            # all the staleness mass, no score mass


# -- insertion ---------------------------------------------------------------------------------

def test_insert_fills_free_rows_then_replaces_only_with_a_higher_score():
    cfg = LevelBufferConfig(capacity=3, eviction='score')
    state = _filled(cfg, [1.0, 0.5, 2.0])
    assert lb.size(state) == 3 and state.episode_count == 3
    low, ev = lb.insert(state, cfg, [0.1, 0.1], 10, 0.2)
    assert ev.kind == 'reject' and ev.index == -1
    assert lb.size(low) == 3 and lb.find(low, 10) == -1 and low.episode_count == 4
    equal, ev = lb.insert(state, cfg, [0.1, 0.1], 10, 0.5)
    assert ev.kind == 'reject'
    high, ev = lb.insert(state, cfg, [0.1, 0.1], 10, 0.7)
    assert ev.kind == 'replace' and ev.evicted_level_id == 2 and ev.evicted_score == 0.5
    assert ev.index == 1 and lb.find(high, 10) == 1 and lb.find(high, 2) == -1
    np.testing.assert_allclose(high.levels[1], [0.1, 0.1])
    assert high.last_sampled[1] == high.episode_count


def test_insert_events_translate_each_outcome_once_for_every_teacher():
    """The one translation PLR, ACCEL and REPAIRED share: reject, duplicate, insert + evict."""
    import collections

    cfg = LevelBufferConfig(capacity=2, eviction='score', duplicate_tolerance=0.05)
    counts = collections.Counter()
    state = _filled(cfg, [1.0, 0.5])                      # ids 1, 2
    low, ev = lb.insert(state, cfg, [0.9, 0.9], 10, 0.2)
    events = lb.insert_events(ev, low, cfg, 10, 0.2, 'origin=new', counts)
    assert [(e.kind, e.level_id, e.value, e.detail) for e in events] == \
        [('reject', 10, 0.2, 'origin=new')]
    high, ev = lb.insert(state, cfg, [0.9, 0.9], 11, 0.7)  # evicts level 2 (score 0.5)
    events = lb.insert_events(ev, high, cfg, 11, 0.7, 'origin=edit', counts)
    assert [(e.kind, e.level_id, e.value) for e in events] == [('insert', 11, 0.7),
                                                               ('evict', 2, 0.5)]
    assert events[1].detail == 'replaced by level 11 (origin=edit)'
    dup, ev = lb.insert(high, cfg, [0.91, 0.88], 12, 3.0)  # within 0.05 of level 11
    events = lb.insert_events(ev, dup, cfg, 12, 3.0, 'origin=new', counts)
    assert [(e.kind, e.level_id, e.value) for e in events] == [('duplicate', 11, 3.0)]
    assert events[0].detail == 'level 12 (origin=new) is within 0.05 of level 11'
    assert counts == {'reject': 1, 'insert': 1, 'evict': 1, 'duplicate': 1}


def test_default_eviction_is_the_lowest_replay_weight():
    # jaxued LevelSampler._get_next_idx: level_weights(sampler).argmin(); dcd
    # LevelSampler._next_buffer_index with seed_buffer_priority='replay_support' (its default).
    assert LevelBufferConfig().eviction == 'weight'
    cfg = LevelBufferConfig(capacity=3, temperature=1.0, staleness_coef=0.5)
    state = _filled(cfg, [1.0, 2.0, 3.0])          # ids 1, 2, 3 in rows 0, 1, 2
    state = dataclasses.replace(state, last_sampled=np.array([9, 10, 2]), episode_count=10)
    # ranks (highest score first): row 2 -> 1, row 1 -> 2, row 0 -> 3
    # P_S = (1/3, 1/2, 1) / (11/6) = (2/11, 3/11, 6/11)
    # staleness c - C_i = (1, 0, 8): P_C = (1/9, 0, 8/9)
    # P = P_S / 2 + P_C / 2 = (29/198, 27/198, 142/198) -> argmin row 1 (level 2)
    np.testing.assert_allclose(lb.sample_probs(state, cfg),
                               [29 / 198, 27 / 198, 142 / 198], rtol=1e-12)
    _, ev = lb.insert(state, cfg, [0.0, 0.0], 9, 2.5)
    assert ev.kind == 'replace' and ev.index == 1 and ev.evicted_level_id == 2
    # the newcomer must beat the evicted row's score (jaxued _insert_new: scores[idx] < score):
    # 1.5 would beat the lowest score (1.0) but not level 2's 2.0
    _, ev = lb.insert(state, cfg, [0.0, 0.0], 9, 1.5)
    assert ev.kind == 'reject'
    # the 'score' rule (dcd's other seed_buffer_priority: seed_scores.argmin()) evicts level 1
    by_score = dataclasses.replace(cfg, eviction='score')
    _, ev = lb.insert(state, by_score, [0.0, 0.0], 9, 1.5)
    assert ev.kind == 'replace' and ev.index == 0 and ev.evicted_level_id == 1


def test_weight_eviction_tie_goes_to_the_lowest_row():
    cfg = LevelBufferConfig(capacity=3, staleness_coef=1.0)
    state = _filled(cfg, [1.0, 1.0, 1.0], ids=[3, 4, 9])
    state = dataclasses.replace(state, last_sampled=np.array([5, 2, 5]), episode_count=6)
    # P = P_C: staleness (1, 4, 1) / 6 = (1/6, 4/6, 1/6); rows 0 and 2 tie, argmin -> row 0
    np.testing.assert_allclose(lb.sample_probs(state, cfg), [1 / 6, 4 / 6, 1 / 6], rtol=1e-12)
    _, ev = lb.insert(state, cfg, [0.0, 0.0], 10, 1.5)
    assert ev.index == 0 and ev.evicted_level_id == 3


def test_score_eviction_tie_goes_to_the_lowest_row():
    cfg = LevelBufferConfig(capacity=3, eviction='score')
    state = _filled(cfg, [1.0, 1.0, 2.0], ids=[4, 7, 5])
    # scores (1.0, 1.0, 2.0): np.argmin -> row 0, the first of the two lowest (level 4)
    _, ev = lb.insert(state, cfg, [0.0, 0.0], 8, 1.5)
    assert ev.index == 0 and ev.evicted_level_id == 4


def test_eviction_by_weight_removes_the_least_likely_level():
    cfg = LevelBufferConfig(capacity=3, eviction='weight', staleness_coef=0.5)
    state = _filled(cfg, [1.0, 2.0, 3.0])
    # the lowest score is very stale, the middle one was just played -> lowest weight
    state = dataclasses.replace(state, last_sampled=np.array([0, 50, 40]), episode_count=50)
    weights = lb.sample_probs(state, cfg)
    assert int(np.argmin(weights)) == 1
    _, ev = lb.insert(state, cfg, [0.0, 0.0], 9, 2.5)
    assert ev.kind == 'replace' and ev.evicted_level_id == 2


def test_duplicate_tolerance_updates_the_nearest_entry():
    cfg = LevelBufferConfig(capacity=4, duplicate_tolerance=0.05)
    state = lb.init(cfg, 2)
    state, _ = lb.insert(state, cfg, [0.5, 0.5], 1, 1.0, max_return=3.0)
    state, _ = lb.insert(state, cfg, [0.56, 0.5], 2, 1.0)    # L-inf 0.06 > tol: new entry
    assert lb.size(state) == 2
    dup, ev = lb.insert(state, cfg, [0.52, 0.47], 3, 4.0, max_return=7.0)
    assert ev.kind == 'duplicate' and ev.index == 0
    assert lb.size(dup) == 2 and lb.find(dup, 3) == -1
    assert dup.scores[0] == 4.0 and dup.max_returns[0] == 7.0
    assert dup.last_sampled[0] == dup.episode_count == 3
    off = dataclasses.replace(cfg, duplicate_tolerance=0.0)
    same, ev = lb.insert(state, off, [0.5, 0.5], 3, 4.0)     # exact copy, check disabled
    assert ev.kind == 'insert' and lb.size(same) == 3


def test_update_score_ema_and_max_return():
    cfg = LevelBufferConfig(capacity=2, score_alpha=0.25)
    state = lb.init(cfg, 1)
    state, _ = lb.insert(state, cfg, [0.3], 1, 4.0, max_return=10.0)
    upd = lb.update_score(state, cfg, 0, 8.0, max_return=5.0)
    assert upd.scores[0] == pytest.approx(0.75 * 4.0 + 0.25 * 8.0)
    assert upd.max_returns[0] == 10.0
    assert lb.update_score(upd, cfg, 0, 8.0, max_return=12.0).max_returns[0] == 12.0
    assert lb.update_score(upd, cfg, 0, 8.0).max_returns[0] == 10.0
    assert upd.episode_count == state.episode_count
    with pytest.raises(ValueError, match='holds no level'):
        lb.update_score(state, cfg, 1, 1.0)


@pytest.mark.parametrize('vector, level_id, score, match', [
    ([0.1], 99, 1.0, 'entries'),
    ([0.1, 0.2], 1, 1.0, 'already stored'),
    ([0.1, 0.2], 0, 1.0, '>= 1'),
    ([0.1, 0.2], 99, float('nan'), 'finite'),
    ([0.1, 0.2], 99, float('inf'), 'finite'),
])
def test_insert_rejects_bad_input(vector, level_id, score, match):
    cfg = LevelBufferConfig(capacity=3)
    state = _filled(cfg, [1.0])
    with pytest.raises(ValueError, match=match):
        lb.insert(state, cfg, vector, level_id, score)


def test_functions_never_modify_their_input():
    cfg = LevelBufferConfig(capacity=3)
    state = _filled(cfg, [1.0, 2.0])
    snapshot = lb.state_to_dict(state)
    rng = np.random.default_rng(0)
    lb.sample_replay(state, cfg, rng)
    lb.insert(state, cfg, [0.0, 0.0], 9, 5.0)
    lb.update_score(state, cfg, 0, 7.0)
    for key, value in lb.state_to_dict(state).items():
        np.testing.assert_array_equal(value, snapshot[key])
    with pytest.raises(ValueError):
        state.scores[0] = 3.0                    # read-only arrays


# -- replay gating -----------------------------------------------------------------------------

def test_fill_ratio_gates_replay():
    cfg = LevelBufferConfig(capacity=10, min_fill_ratio=0.5, replay_prob=1.0)
    assert lb.min_fill_count(cfg) == 5
    rng = np.random.default_rng(0)
    state = lb.init(cfg, 2)
    for i in range(1, 5):
        state, _ = lb.insert(state, cfg, [0.0, 0.0], i, 1.0)
        assert not lb.should_replay(state, cfg, rng)
    state, _ = lb.insert(state, cfg, [0.0, 0.0], 5, 1.0)
    assert lb.should_replay(state, cfg, rng)
    never = dataclasses.replace(cfg, replay_prob=0.0)
    assert not any(lb.should_replay(state, never, rng) for _ in range(50))


def test_cold_buffer_consumes_no_randomness():
    cfg = LevelBufferConfig(capacity=10)
    rng, ref = np.random.default_rng(4), np.random.default_rng(4)
    assert not lb.should_replay(lb.init(cfg, 2), cfg, rng)
    assert rng.random() == ref.random()


def test_replay_rate_after_warmup():
    cfg = LevelBufferConfig(capacity=4, min_fill_ratio=0.5, replay_prob=0.3)
    state = _filled(cfg, [1.0, 2.0])
    rng = np.random.default_rng(0)
    rate = np.mean([lb.should_replay(state, cfg, rng) for _ in range(4000)])
    assert rate == pytest.approx(0.3, abs=0.03)


@pytest.mark.parametrize('schedule, expected', [
    # capacity 10, min_fill_ratio 0.2 (2 levels), replay_prob 0.5; sizes 1, 2, 4, 6, 10
    ('fixed', [0.0, 0.5, 0.5, 0.5, 0.5]),                  # jaxued: replay_prob once warm
    ('proportionate', [0.0, 0.2, 0.4, 0.5, 0.5]),          # dcd: min(n / 10, 0.5) once warm
])
def test_replay_probability_schedules(schedule, expected):
    cfg = LevelBufferConfig(capacity=10, min_fill_ratio=0.2, replay_prob=0.5,
                            replay_schedule=schedule)
    got = [lb.replay_probability(_filled(cfg, [1.0] * n), cfg) for n in (1, 2, 4, 6, 10)]
    assert got == pytest.approx(expected, abs=1e-12)


def test_proportionate_schedule_with_replay_prob_one_is_the_fill_ratio():
    # dcd's finite-seed branch: replay iff rand < proportion_seen (no replay_prob cap)
    cfg = LevelBufferConfig(capacity=8, min_fill_ratio=0.25, replay_prob=1.0,
                            replay_schedule='proportionate')
    assert lb.replay_probability(_filled(cfg, [1.0] * 3), cfg) == pytest.approx(3 / 8)


def test_proportionate_decision_draws_one_uniform_against_the_fill():
    cfg = LevelBufferConfig(capacity=10, min_fill_ratio=0.2, replay_prob=0.9,
                            replay_schedule='proportionate')
    state = _filled(cfg, [1.0, 2.0, 3.0])                  # p = min(3 / 10, 0.9) = 0.3
    rng, ref = np.random.default_rng(11), np.random.default_rng(11)
    for _ in range(200):
        assert lb.should_replay(state, cfg, rng) == (ref.random() < 0.3)
    rate = np.mean([lb.should_replay(state, cfg, rng) for _ in range(4000)])
    assert rate == pytest.approx(0.3, abs=0.03)


@pytest.mark.parametrize('ratio, capacity, count', [
    (0.0, 10, 1), (1.0, 10, 10), (0.3, 10, 3), (0.5, 10_000, 5000), (0.05, 7, 1)])
def test_min_fill_count(ratio, capacity, count):
    assert lb.min_fill_count(LevelBufferConfig(capacity=capacity,
                                               min_fill_ratio=ratio)) == count


def test_sampling_follows_the_distribution():
    cfg = LevelBufferConfig(capacity=3, temperature=1.0, staleness_coef=0.0)
    state = _filled(cfg, [1.0, 3.0, 2.0])
    rng = np.random.default_rng(0)
    rows = []
    for _ in range(3000):
        _, row = lb.sample_replay(state, cfg, rng)    # state not advanced: fixed distribution
        rows.append(row)
    freq = np.bincount(rows, minlength=3) / len(rows)
    np.testing.assert_allclose(freq, [2 / 11, 6 / 11, 3 / 11], atol=0.03)


# -- determinism and checkpoints ---------------------------------------------------------------

def _run(seed):
    cfg = LevelBufferConfig(capacity=8, min_fill_ratio=0.25, replay_prob=0.6)
    rng = np.random.default_rng(seed)
    state, trace, next_id = lb.init(cfg, 2), [], 1
    for _ in range(60):
        if lb.should_replay(state, cfg, rng):
            state, row = lb.sample_replay(state, cfg, rng)
            state = lb.update_score(state, cfg, row, float(rng.random()))
            trace.append(('replay', int(state.level_ids[row])))
        else:
            state, ev = lb.insert(state, cfg, rng.random(2), next_id, float(rng.random()))
            trace.append((ev.kind, next_id))
            next_id += 1
    return state, trace, rng


def test_same_seed_same_sequence():
    assert _run(3)[1] == _run(3)[1]
    assert _run(3)[1] != _run(4)[1]


def test_state_dict_round_trip_continues_identically():
    cfg = LevelBufferConfig(capacity=8)
    state, _, rng = _run(5)
    data = lb.state_to_dict(state)
    assert all(isinstance(v, np.ndarray) for k, v in data.items() if k != 'episode_count')
    assert isinstance(data['episode_count'], int)
    restored = lb.state_from_dict(data)
    for key, value in lb.state_to_dict(restored).items():
        np.testing.assert_array_equal(value, data[key])
    rng2 = np.random.default_rng()
    rng2.bit_generator.state = rng.bit_generator.state
    a, b = state, restored
    for _ in range(20):
        a, ra = lb.sample_replay(a, cfg, rng)
        b, rb = lb.sample_replay(b, cfg, rng2)
        assert ra == rb
    assert a.episode_count == b.episode_count


def test_state_from_dict_rejects_bad_checkpoints():
    data = lb.state_to_dict(_run(1)[0])
    with pytest.raises(CheckpointError, match='scores'):
        lb.state_from_dict({k: v for k, v in data.items() if k != 'scores'})
    with pytest.raises(CheckpointError, match='inconsistent shapes'):
        lb.state_from_dict({**data, 'scores': data['scores'][:3]})


def test_buffer_stats():
    cfg = LevelBufferConfig(capacity=4)
    state = _filled(cfg, [1.0, 3.0, 2.0])       # C = 1, 2, 3; c = 3 -> staleness 2, 1, 0
    stats = lb.buffer_stats(state)
    assert stats['size'] == 3.0 and stats['fill_ratio'] == 0.75
    assert stats['score_mean'] == pytest.approx(2.0)
    assert stats['score_max'] == 3.0 and stats['score_min'] == 1.0
    assert stats['staleness_mean'] == pytest.approx(1.0)
    assert stats['episode_count'] == 3.0
