"""DR, PLR, PLR-perp and ACCEL teachers driven by synthetic, seeded episode outcomes."""

import dataclasses

import numpy as np
import pytest

from ued_ros.core.config_io import field_docs
from ued_ros.core.errors import CheckpointError, ConfigError, UnknownNameError
from ued_ros.core.levels import level_space
from ued_ros.core.teachers import (
    ACCEL,
    ACCELConfig,
    PLR,
    PLRConfig,
    RobustPLRConfig,
    algorithm_names,
    level_buffer as lb,
    make_teacher,
)
from ued_ros.core.teachers.base import EpisodeOutcome, Proposal

SPACE = level_space('Hopper-v5')
REPLAY_ALGOS = ('plr', 'plr_robust', 'accel')


def outcome_for(p: Proposal, slot: int = 0, role: str = 'protagonist', **kw) -> EpisodeOutcome:
    """A deterministic synthetic outcome: scores depend on the level's values."""
    u = SPACE.to_unit(p.level)
    score = float(u.sum())
    fields = dict(level_id=p.level_id, level=p.level, role=role, slot=slot,
                  episode_return=100.0 * u[0], length=50, terminated=False, learn=p.learn,
                  l1_value_loss=score, positive_value_loss=0.5 * score, mean_value=10.0 * u[1])
    fields.update(kw)
    return EpisodeOutcome(**fields)


def play(teacher, episodes: int, slots: int = 1):
    """Propose and observe round-robin over slots; return (proposals, events) traces."""
    proposals, events = [], []
    for k in range(episodes):
        slot = k % slots
        p = teacher.propose('protagonist', slot)
        proposals.append(p)
        events.append(teacher.observe(outcome_for(p, slot)))
    return proposals, events


def small(name: str, **changes):
    return make_teacher(name, SPACE, seed=7,
                        config_overrides={'capacity': 6, 'min_fill_ratio': 0.5, **changes})


def _plain(value) -> bool:
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain(v) for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return all(_plain(v) for v in value)
    return value is None or isinstance(value, (bool, int, float, str, np.ndarray))


# -- registry and configs ----------------------------------------------------------------------

def test_registry_has_the_replay_family():
    assert {'dr', 'plr', 'plr_robust', 'accel'} <= set(algorithm_names())


def test_unknown_algorithm_lists_the_allowed_names():
    with pytest.raises(UnknownNameError) as info:
        make_teacher('plr_perp', SPACE)
    for name in ('dr', 'plr', 'plr_robust', 'accel'):
        assert name in str(info.value)


@pytest.mark.parametrize('name', REPLAY_ALGOS)
def test_bad_config_names_the_field(name):
    with pytest.raises(ConfigError) as info:
        make_teacher(name, SPACE, config_overrides={'replay_prob': 1.5})
    assert 'replay_prob' in str(info.value) and '1.5' in str(info.value)
    with pytest.raises(ConfigError, match='unknown key'):
        make_teacher(name, SPACE, config_overrides={'rho': 0.5})
    with pytest.raises(ConfigError, match='score_function'):
        make_teacher(name, SPACE, config_overrides={'score_function': 'paired_regret'})


def test_config_objects_are_validated_and_typed():
    with pytest.raises(ConfigError, match='replay_prob'):
        PLR(SPACE, PLRConfig(replay_prob=1.5))
    with pytest.raises(ConfigError, match='ACCELConfig'):
        ACCEL(SPACE, RobustPLRConfig())
    with pytest.raises(ConfigError, match='num_edits'):
        ACCEL(SPACE, ACCELConfig(num_edits=0))
    with pytest.raises(ConfigError, match='has no hyperparameters'):
        make_teacher('dr', SPACE, config=PLRConfig())
    with pytest.raises(ConfigError, match='replay_prob'):
        make_teacher('dr', SPACE, config_overrides={'replay_prob': 0.5})


@pytest.mark.parametrize('cls', [PLRConfig, RobustPLRConfig, ACCELConfig])
def test_every_config_field_has_a_docstring(cls):
    docs = field_docs(cls)
    assert set(docs) == {f.name for f in dataclasses.fields(cls)}
    assert all(docs.values())


def test_default_scores():
    assert PLRConfig().score_function == 'l1_value_loss'
    assert RobustPLRConfig().score_function == 'positive_value_loss'
    assert ACCELConfig().score_function == 'positive_value_loss'
    assert PLRConfig().capacity == 10_000


# -- domain randomisation ----------------------------------------------------------------------

def test_dr_samples_the_training_box_and_learns():
    teacher = make_teacher('dr', SPACE, seed=1)
    proposals, events = play(teacher, 50, slots=3)
    assert all(p.origin == 'dr' and p.learn for p in proposals)
    assert all(SPACE.in_training_box(p.level) for p in proposals)
    assert [p.level_id for p in proposals] == list(range(1, 51))
    assert events == [[]] * 50
    units = np.array([SPACE.to_unit(p.level) for p in proposals])
    assert units.min() < 0.2 and units.max() > 0.8
    again, _ = play(make_teacher('dr', SPACE, seed=1), 50, slots=3)
    assert [p.level for p in again] == [p.level for p in proposals]
    assert teacher.stats()['proposals_dr'] == 50.0


def test_skip_level_ids_moves_the_next_id_only_forward():
    teacher = make_teacher('dr', SPACE, seed=1)
    assert teacher.new_level_id() == 1
    assert teacher.skip_level_ids(9)
    assert teacher.new_level_id() == 10
    assert not teacher.skip_level_ids(4)  # already past 4: ids are never reused
    assert teacher.new_level_id() == 11
    teacher.load_state_dict(teacher.state_dict())
    assert teacher.new_level_id() == 12


# -- learning flags and replay -----------------------------------------------------------------

def test_plr_learns_on_new_and_replayed_levels():
    proposals, _ = play(small('plr'), 60)
    origins = {p.origin for p in proposals}
    assert origins == {'new', 'replay'}
    assert all(p.learn for p in proposals)


@pytest.mark.parametrize('name', ['plr_robust', 'accel'])
def test_robust_variants_take_no_gradient_updates_on_new_levels(name):
    proposals, _ = play(small(name), 80)
    assert {p.origin for p in proposals} >= {'new', 'replay'}
    for p in proposals:
        assert p.learn == (p.origin == 'replay'), p


@pytest.mark.parametrize('name', REPLAY_ALGOS)
def test_replay_starts_once_the_fill_ratio_is_reached(name):
    teacher = small(name, replay_prob=1.0)
    proposals, _ = play(teacher, 20)
    # capacity 6, min_fill_ratio 0.5: three new levels, then only replays (plus ACCEL edits)
    assert [p.origin for p in proposals[:3]] == ['new'] * 3
    assert proposals[3].origin == 'replay'
    assert {p.origin for p in proposals[3:]} <= {'replay', 'edit'}
    stats = teacher.stats()
    assert stats['buffer_size'] >= 3 and stats['replay_fraction'] > 0.4


def test_replayed_levels_are_stored_levels_with_their_score():
    teacher = small('plr_robust', replay_prob=1.0)
    first, _ = play(teacher, 3)
    p = teacher.propose('protagonist', 0)
    assert p.origin == 'replay' and p.level_id in {q.level_id for q in first}
    original = next(q for q in first if q.level_id == p.level_id)
    assert p.level == original.level
    expected = 0.5 * float(SPACE.to_unit(original.level).sum())
    assert p.score == pytest.approx(expected)
    events = teacher.observe(outcome_for(p))
    assert [e.kind for e in events] == ['replay_scored']


def test_new_level_proposals_are_unscored():
    p = small('plr').propose('protagonist', 0)
    assert p.origin == 'new' and np.isnan(p.score)


# -- ACCEL -------------------------------------------------------------------------------------

@pytest.mark.parametrize('num_edits', [1, 2])
def test_accel_edits_stay_in_the_box_and_change_few_params(num_edits):
    space = level_space('Swimmer-v5').with_varied(['viscosity', 'density', 'gear_scale'])
    teacher = make_teacher('accel', space, seed=3, config_overrides={
        'capacity': 8, 'min_fill_ratio': 0.25, 'num_edits': num_edits, 'edit_step': 0.2})
    levels, parents, edits, max_changed = {}, {}, 0, 0
    for k in range(200):
        p = teacher.propose('protagonist', k % 2)
        levels[p.level_id] = p.level
        if p.origin == 'edit':
            edits += 1
            assert not p.learn and np.isnan(p.score)
            assert space.in_training_box(p.level)
            parent = levels[parents[p.level_id]]
            changed = np.flatnonzero(~np.isclose(p.level.vector, parent.vector, rtol=1e-12))
            assert len(changed) <= num_edits
            assert set(changed) <= set(space.varied_index)
            max_changed = max(max_changed, len(changed))
        events = teacher.observe(EpisodeOutcome(
            p.level_id, p.level, 'protagonist', k % 2, float(k), 10, False, p.learn,
            positive_value_loss=float(space.to_unit(p.level).sum())))
        for e in events:
            if e.kind == 'edit':
                assert p.origin == 'replay' and e.detail == f'parent={p.level_id}'
                parents[e.level_id] = p.level_id
    assert edits > 20 and max_changed == num_edits


def test_accel_serves_queued_edits_first_on_any_slot():
    teacher = small('accel', replay_prob=1.0)
    play(teacher, 3)
    replay = teacher.propose('protagonist', 0)
    assert replay.origin == 'replay'
    events = teacher.observe(outcome_for(replay, 0))
    assert [e.kind for e in events] == ['replay_scored', 'edit']
    child = teacher.propose('protagonist', 5)
    assert child.origin == 'edit' and child.level_id == events[1].level_id
    assert not child.learn
    events = teacher.observe(outcome_for(child, 5))
    assert events[0].kind in {'insert', 'reject', 'duplicate'}
    assert f'parent={replay.level_id}' in events[0].detail
    assert teacher.propose('protagonist', 0).origin == 'replay'


def test_accel_edit_prob_zero_never_edits():
    teacher = small('accel', replay_prob=1.0, edit_prob=0.0)
    proposals, _ = play(teacher, 30)
    assert 'edit' not in {p.origin for p in proposals}


# -- scores ------------------------------------------------------------------------------------

def test_each_algorithm_uses_its_configured_score():
    p = small('plr').propose('protagonist', 0)
    o = outcome_for(p, l1_value_loss=0.9, positive_value_loss=0.1, mean_value=4.0,
                    episode_return=10.0)
    expected = {'plr': 0.9, 'plr_robust': 0.1, 'accel': 0.1}
    for name, score in expected.items():
        teacher = small(name)
        q = teacher.propose('protagonist', 0)
        assert q.level_id == p.level_id         # same seed, same first level
        assert teacher.observe(o)[0].value == pytest.approx(score)
    teacher = small('plr_robust', score_function='max_mc')
    teacher.propose('protagonist', 0)
    assert teacher.observe(o)[0].value == pytest.approx(10.0 - 4.0)


def test_max_mc_tracks_the_best_return_per_level():
    teacher = small('plr_robust', score_function='max_mc', replay_prob=1.0, capacity=2,
                    min_fill_ratio=0.5)
    p = teacher.propose('protagonist', 0)
    teacher.observe(outcome_for(p, episode_return=20.0, mean_value=5.0))     # 15
    r = teacher.propose('protagonist', 0)
    assert r.origin == 'replay' and r.level_id == p.level_id
    ev = teacher.observe(outcome_for(r, episode_return=8.0, mean_value=5.0))
    assert ev[0].value == pytest.approx(20.0 - 5.0)                          # R_max kept
    r = teacher.propose('protagonist', 0)
    ev = teacher.observe(outcome_for(r, episode_return=30.0, mean_value=5.0))
    assert ev[0].value == pytest.approx(25.0)


# -- outcome matching --------------------------------------------------------------------------

def test_unknown_and_foreign_outcomes_are_ignored():
    teacher = small('plr')
    p = teacher.propose('protagonist', 0)
    default = Proposal(level_id=0, level=SPACE.default_level(), learn=True, origin='fixed')
    assert [e.kind for e in teacher.observe(outcome_for(default))] == ['ignored']
    stranger = dataclasses.replace(p, level_id=999)
    assert [e.kind for e in teacher.observe(outcome_for(stranger))] == ['ignored']
    other_role = teacher.observe(outcome_for(p, role='antagonist'))
    assert [e.kind for e in other_role] == ['ignored']
    unscored = teacher.observe(outcome_for(p, l1_value_loss=float('nan')))
    assert [e.kind for e in unscored] == ['ignored'] and 'unscored' in unscored[0].detail
    assert teacher.stats()['events_ignored'] == 4.0
    assert teacher.stats()['buffer_size'] == 0.0


def test_unscored_new_levels_lowest_stores_them_at_the_lowest_score():
    """``unscored_new_levels: lowest`` (PLR⊥ with the warm-up unscored): an unscored new level
    enters a buffer with a free row at the lowest stored score (0 when empty), is replayed, and
    its replay's score replaces that placeholder; a full buffer or a replayed level ignores an
    unscored outcome as before."""
    nan = float('nan')
    teacher = small('plr_robust', capacity=3, min_fill_ratio=1.0, replay_prob=1.0,
                    unscored_new_levels='lowest')
    first = teacher.propose('protagonist', 0)
    events = teacher.observe(outcome_for(first, positive_value_loss=nan))
    assert [(e.kind, e.value) for e in events] == [('insert', 0.0)], events
    assert 'unscored' in events[0].detail
    second = teacher.propose('protagonist', 0)
    assert teacher.observe(outcome_for(second, positive_value_loss=2.0))[0].kind == 'insert'
    third = teacher.propose('protagonist', 0)
    events = teacher.observe(outcome_for(third, positive_value_loss=nan))
    # The lowest stored score is now 0.0 (the first level's placeholder), not 2.0.
    assert [(e.kind, e.value) for e in events] == [('insert', 0.0)]
    assert teacher.stats()['buffer_size'] == 3.0 and teacher.counts['stored_unscored'] == 2
    # Full (fill ratio 1 reached): replays only. A replay's score replaces the placeholder by
    # score_alpha = 1 (the default: the newest score), an unscored replay keeps it.
    assert teacher.config.score_alpha == 1.0
    replay = teacher.propose('protagonist', 0)
    assert replay.origin == 'replay'
    row = lb.find(teacher.buffer, replay.level_id)
    before = float(teacher.buffer.scores[row])
    events = teacher.observe(outcome_for(replay, positive_value_loss=nan))
    assert [e.kind for e in events] == ['ignored'] and teacher.buffer.scores[row] == before
    replay = teacher.propose('protagonist', 0)
    teacher.observe(outcome_for(replay, positive_value_loss=5.0))
    assert teacher.buffer.scores[lb.find(teacher.buffer, replay.level_id)] == 5.0
    # Full buffer: a new unscored level is ignored ('lowest' never evicts).
    new = small('plr_robust', capacity=1, min_fill_ratio=1.0, replay_prob=0.0,
                unscored_new_levels='lowest')
    new.observe(outcome_for(new.propose('protagonist', 0), positive_value_loss=1.0))
    events = new.observe(outcome_for(new.propose('protagonist', 0), positive_value_loss=nan))
    assert [e.kind for e in events] == ['ignored'] and new.counts['stored_unscored'] == 0
    # The default ignores them (test_unknown_and_foreign_outcomes_are_ignored).
    with pytest.raises(ConfigError, match="unscored_new_levels = 'keep'.*allowed: ignore, lowest"):
        small('plr_robust', unscored_new_levels='keep')


def test_pending_proposals_are_matched_per_slot_in_any_order():
    teacher = small('plr_robust', capacity=20, min_fill_ratio=0.1, replay_prob=0.5)
    play(teacher, 4)
    batch = [(slot, teacher.propose('protagonist', slot)) for slot in range(6)]
    assert teacher.stats()['pending'] == 6.0
    for slot, p in reversed(batch):
        events = teacher.observe(outcome_for(p, slot))
        expected = 'replay_scored' if p.origin == 'replay' else None
        if expected:
            assert events[0].kind == expected
        else:
            assert events[0].kind in {'insert', 'reject'}
            assert 'origin=new' in events[0].detail
    assert teacher.stats()['pending'] == 0.0


def test_an_outcome_reported_on_another_slot_still_matches():
    teacher = small('plr')
    p = teacher.propose('protagonist', 2)
    assert teacher.observe(outcome_for(p, slot=0))[0].kind == 'insert'


def test_a_stored_level_played_again_is_rescored():
    teacher = small('plr')
    p = teacher.propose('protagonist', 0)
    teacher.observe(outcome_for(p))
    events = teacher.observe(outcome_for(p, l1_value_loss=5.0))
    assert [e.kind for e in events] == ['rescored'] and events[0].value == 5.0


def test_pending_per_slot_is_bounded():
    teacher = small('plr')
    for _ in range(20):
        teacher.propose('protagonist', 0)
    assert teacher.stats()['pending'] == teacher.max_pending_per_slot
    assert teacher.stats()['events_dropped'] == 20 - teacher.max_pending_per_slot


def test_unknown_role_is_refused():
    with pytest.raises(UnknownNameError, match='protagonist'):
        small('plr').propose('antagonist', 0)


def test_full_buffer_rejects_low_scores_and_evicts_for_high_ones():
    teacher = small('plr', capacity=2, min_fill_ratio=1.0, replay_prob=0.0)
    for score in (1.0, 2.0):
        teacher.observe(outcome_for(teacher.propose('protagonist', 0), l1_value_loss=score))
    p = teacher.propose('protagonist', 0)
    assert [e.kind for e in teacher.observe(outcome_for(p, l1_value_loss=0.5))] == ['reject']
    p = teacher.propose('protagonist', 0)
    events = teacher.observe(outcome_for(p, l1_value_loss=3.0))
    assert [(e.kind, e.level_id) for e in events] == [('insert', p.level_id), ('evict', 1)]
    stats = teacher.stats()
    assert stats['score_max'] == 3.0 and stats['score_min'] == 2.0
    assert stats['events_evict'] == 1.0 and stats['events_reject'] == 1.0


def test_replay_of_a_level_evicted_meanwhile_is_offered_again():
    teacher = small('plr', capacity=2, min_fill_ratio=1.0, replay_prob=1.0)
    for score in (1.0, 2.0):
        teacher.observe(outcome_for(teacher.propose('protagonist', 0), l1_value_loss=score))
    replay = teacher.propose('protagonist', 1)
    assert replay.origin == 'replay'
    # evict it by hand-crafting two high-scoring new levels through the buffer API
    for new_id in (90, 91):
        teacher.buffer, _ = lb.insert(teacher.buffer, teacher.config, [0.5, 0.5], new_id, 9.0)
    events = teacher.observe(outcome_for(replay, 1, l1_value_loss=10.0))
    assert events[0].kind == 'insert' and 'evicted while being replayed' in events[0].detail


# -- determinism and checkpoints ---------------------------------------------------------------

def _trace(teacher, n=60, slots=3):
    proposals, events = play(teacher, n, slots)
    return ([(p.level_id, p.origin, p.learn, p.level.values) for p in proposals],
            [[(e.kind, e.level_id, e.detail) for e in ev] for ev in events])


@pytest.mark.parametrize('name', ('dr',) + REPLAY_ALGOS)
def test_same_seed_same_level_sequence(name):
    def build(seed):
        overrides = None if name == 'dr' else {'capacity': 6, 'min_fill_ratio': 0.5}
        return make_teacher(name, SPACE, seed=seed, config_overrides=overrides)
    assert _trace(build(11)) == _trace(build(11))
    assert _trace(build(11))[0] != _trace(build(12))[0]


@pytest.mark.parametrize('name', ('dr',) + REPLAY_ALGOS)
def test_state_dict_round_trip_continues_identically(name):
    def build():
        overrides = None if name == 'dr' else {'capacity': 6, 'min_fill_ratio': 0.5}
        return make_teacher(name, SPACE, seed=5, config_overrides=overrides)
    a = build()
    play(a, 25, slots=2)
    outstanding = [a.propose('protagonist', s) for s in range(3)]    # pending at save time
    state = a.state_dict()
    assert _plain(state)
    b = build()
    b.load_state_dict(state)
    assert b.stats() == a.stats()
    for s, p in enumerate(outstanding):
        ea = a.observe(outcome_for(p, s))
        eb = b.observe(outcome_for(p, s))
        assert [(e.kind, e.level_id) for e in ea] == [(e.kind, e.level_id) for e in eb]
    assert _trace(a, 40) == _trace(b, 40)


def test_load_state_dict_checks_algorithm_and_shape():
    state = small('plr').state_dict()
    with pytest.raises(CheckpointError, match='plr'):
        small('plr_robust').load_state_dict(state)
    with pytest.raises(CheckpointError, match='rows'):
        small('plr', capacity=7).load_state_dict(state)
    broken = {**state, 'pending': [{'slot': 0}]}
    with pytest.raises(CheckpointError, match='malformed'):
        small('plr').load_state_dict(broken)


def test_stats_keys():
    teacher = small('accel')
    play(teacher, 30)
    stats = teacher.stats()
    for key in ('buffer_size', 'score_mean', 'score_max', 'proposals_new', 'proposals_replay',
                'proposals_edit', 'replay_fraction', 'episodes_observed'):
        assert key in stats and isinstance(stats[key], float)
    total = stats['proposals_new'] + stats['proposals_replay'] + stats['proposals_edit']
    assert total == 30.0
    assert stats['replay_fraction'] == pytest.approx(stats['proposals_replay'] / 30.0)
