"""PAIRED, REPAIRED and CLUTR teachers driven by synthetic, seeded student returns."""

import dataclasses
import io

import numpy as np
import pytest
import torch

from ued_ros.core.config_io import field_docs
from ued_ros.core.errors import CheckpointError, ConfigError, UedError, UnknownNameError
from ued_ros.core.levels import level_space
from ued_ros.core.teachers import algorithm_names, make_teacher
from ued_ros.core.teachers import level_buffer as lb
from ued_ros.core.teachers.base import ANTAGONIST, PROTAGONIST, EpisodeOutcome, Proposal
from ued_ros.core.teachers.clutr import ClutrConfig, ClutrTeacher
from ued_ros.core.teachers.paired import PairedConfig, PairedTeacher
from ued_ros.core.teachers.repaired import RepairedConfig, RepairedTeacher

SPACE = level_space('Hopper-v5')
ALGOS = ('paired', 'repaired', 'clutr')
TARGET = np.array([0.8, 0.25])
SMALL = {
    'paired': {'rollout_size': 4},
    'repaired': {'rollout_size': 4, 'capacity': 4, 'min_fill_ratio': 0.5, 'replay_prob': 0.5},
    'clutr': {'rollout_size': 4, 'vae_steps': 800, 'vae_batch_size': 128,
              'vae_hidden_sizes': [32, 32]},
}


@pytest.fixture(scope='module')
def vae_cache(tmp_path_factory):
    """One VAE cache for the module: CLUTR pretrains once, later teachers load it."""
    return str(tmp_path_factory.mktemp('vae_cache'))


@pytest.fixture
def make(vae_cache):
    def factory(name: str, seed: int = 3, **changes):
        overrides = {**SMALL[name], **changes}
        if name == 'clutr':
            overrides.setdefault('cache_dir', vae_cache)
        return make_teacher(name, SPACE, seed=seed, config_overrides=overrides)
    return factory


def outcome(p: Proposal, role: str, slot: int, ret: float,
            mean_value: float | None = None) -> EpisodeOutcome:
    """A scored episode; V(s_t) averages 0.3 x the return unless ``mean_value`` is given."""
    mean_value = 0.3 * float(ret) if mean_value is None else mean_value
    return EpisodeOutcome(level_id=p.level_id, level=p.level, role=role, slot=slot,
                          episode_return=float(ret), length=100, terminated=False, learn=p.learn,
                          mean_value=float(mean_value))


def returns(p: Proposal, role: str) -> float:
    """Synthetic students: regret = 1 - ||u - TARGET||^2, highest at TARGET."""
    u = SPACE.to_unit(p.level)
    return 1.0 if role == ANTAGONIST else float(np.sum((u - TARGET) ** 2))


def play_round(teacher, slot: int = 0):
    p = teacher.propose(PROTAGONIST, slot)
    assert teacher.propose(ANTAGONIST, slot) == p
    events = teacher.observe(outcome(p, PROTAGONIST, slot, returns(p, PROTAGONIST)))
    events += teacher.observe(outcome(p, ANTAGONIST, slot, returns(p, ANTAGONIST)))
    return p, events


def play_interleaved(teacher, calls: int, seed: int, slots: int = 3):
    """Roles ask for (and finish) episodes on random slots in random order: one role may run
    several episodes ahead of the other on a slot. Returns the per-(role, slot) proposals and
    a trace of everything the teacher said."""
    rng = np.random.default_rng(seed)
    seen = {(r, s): [] for r in teacher.roles for s in range(slots)}
    trace = []
    for _ in range(calls):
        role, slot = teacher.roles[rng.integers(2)], int(rng.integers(slots))
        p = teacher.propose(role, slot)
        seen[(role, slot)].append(p)
        events = teacher.observe(outcome(p, role, slot, returns(p, role) + rng.normal()))
        trace.append((role, slot, p.level_id, p.level.values, p.learn, p.origin,
                      [(e.kind, e.level_id, round(e.value, 9)) for e in events]))
    return seen, trace


def reload(state: dict) -> dict:
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)


def generator_params(teacher) -> list[torch.Tensor]:
    return [p.detach().clone() for p in teacher.generator.policy.parameters()]


# -- registry, roles, the shared level sequence ---------------------------------------------------

def test_registered_with_two_roles(make):
    assert set(ALGOS) <= set(algorithm_names())
    for name, cls in zip(ALGOS, (PairedTeacher, RepairedTeacher, ClutrTeacher)):
        teacher = make(name)
        assert type(teacher) is cls and teacher.roles == (PROTAGONIST, ANTAGONIST)


@pytest.mark.parametrize('name, changes', [
    ('paired', {}), ('clutr', {}), ('repaired', {'score_function': 'round_regret'})])
def test_both_roles_receive_the_same_level_for_each_slot_and_episode(make, name, changes):
    teacher = make(name, **changes)
    seen, _ = play_interleaved(teacher, calls=80, seed=0)
    for slot in range(3):
        prot, ant = seen[(PROTAGONIST, slot)], seen[(ANTAGONIST, slot)]
        n = min(len(prot), len(ant))
        assert n >= 5 and prot[:n] == ant[:n]
    rounds = {(slot, k): p for (_, slot), ps in seen.items() for k, p in enumerate(ps)}
    new = [p for p in rounds.values() if p.origin != 'replay']
    assert len({p.level_id for p in new}) == len(new)  # a fresh id per (slot, episode)
    assert all(SPACE.in_training_box(p.level) for ps in seen.values() for p in ps)


def test_new_levels_get_fresh_ids_per_slot_and_episode(make):
    teacher = make('paired')
    a = [teacher.propose(PROTAGONIST, s) for s in (0, 1, 0)]
    assert len({p.level_id for p in a}) == 3
    assert [teacher.propose(ANTAGONIST, s) for s in (1, 0, 0)] == [a[1], a[0], a[2]]


# -- regret ---------------------------------------------------------------------------------------

@pytest.mark.parametrize('regret, prot, ant, expected', [
    ('paired', [4.0], [10.0], 6.0),
    ('paired', [8.0], [3.0], 0.0),  # clipped at 0
    ('paired', [2.0, 4.0], [1.0, 9.0], 6.0),  # max antagonist - mean protagonist
    ('flexible', [8.0], [3.0], 5.0),  # the better student plays the antagonist
    ('flexible', [4.0], [10.0], 6.0),
])
def test_regret_sign_and_clipping(make, regret, prot, ant, expected):
    teacher = make('paired', regret=regret)
    assert teacher.regret(prot, ant) == pytest.approx(expected)
    if len(prot) == 1:
        p = teacher.propose(PROTAGONIST, 0)
        assert teacher.observe(outcome(p, ANTAGONIST, 0, ant[0])) == []
        events = teacher.observe(outcome(p, PROTAGONIST, 0, prot[0]))
        assert [(e.kind, e.level_id) for e in events] == [('regret', p.level_id)]
        assert events[0].value == pytest.approx(expected)


def test_unknown_levels_roles_and_repeats_are_ignored(make):
    teacher = make('paired')
    p, _ = play_round(teacher)
    for bad in (outcome(p, PROTAGONIST, 0, 1.0),  # this round already scored
                dataclasses.replace(outcome(p, PROTAGONIST, 0, 1.0), level_id=999),
                outcome(p, 'referee', 0, 1.0)):
        events = teacher.observe(bad)
        assert [e.kind for e in events] == ['ignored'] and events[0].detail
    q = teacher.propose(PROTAGONIST, 0)
    assert teacher.observe(outcome(q, PROTAGONIST, 0, float('nan')))[0].kind == 'ignored'
    with pytest.raises(UnknownNameError):
        teacher.propose('referee', 0)
    with pytest.raises(UedError):
        teacher.propose(PROTAGONIST, -1)


# -- the generator --------------------------------------------------------------------------------

@pytest.mark.parametrize('name', ['paired', 'clutr'])
def test_generator_updates_after_a_full_rollout(make, name):
    teacher = make(name)
    start = generator_params(teacher)
    kinds = []
    for _ in range(4):
        _, events = play_round(teacher)
        kinds.append([e.kind for e in events])
    assert kinds[:3] == [['regret']] * 3 and kinds[3] == ['regret', 'generator_update']
    assert teacher.stats()['generator_updates'] == 1.0
    assert any(not torch.equal(a, b) for a, b in zip(start, generator_params(teacher)))


def test_paired_generator_learns_to_propose_high_regret_levels(make):
    teacher = make('paired', lr=1e-2, noise_dim=0, rollout_size=16)
    unit_mean = lambda: SPACE.to_unit(SPACE.make(  # noqa: E731
        {n: teacher.stats()[f'generator_mean.{n}'] for n in SPACE.varied}))
    start = np.linalg.norm(unit_mean() - TARGET)
    for _ in range(400):
        play_round(teacher)
    stats = teacher.stats()
    assert stats['generator_updates'] == 25.0
    assert np.linalg.norm(unit_mean() - TARGET) < 0.1 < start
    assert stats['regret_mean'] > 0.9


def test_clutr_generator_learns_in_latent_space(make):
    teacher = make('clutr', lr=1e-2, noise_dim=0, rollout_size=16)
    assert teacher.stats()['vae_recon_mae'] < 0.03
    for _ in range(500):
        play_round(teacher)
    recent = np.array([teacher.stats()[f'level_mean_unit.{n}'] for n in SPACE.varied])
    assert np.linalg.norm(recent - TARGET) < 0.12  # mean of the last 100 decoded levels
    assert teacher.stats()['regret_mean'] > 0.9


def test_paired_and_clutr_students_learn_on_every_level(make):
    for name, origin in (('paired', 'generator'), ('clutr', 'latent')):
        teacher = make(name)
        proposals = [play_round(teacher, slot=i % 2)[0] for i in range(10)]
        assert all(p.learn and p.origin == origin for p in proposals)
        assert all(SPACE.in_training_box(p.level) for p in proposals)


# -- REPAIRED -------------------------------------------------------------------------------------

def test_repaired_round_regret_trains_only_on_replayed_levels(make):
    teacher = make('repaired', score_function='round_regret')
    by_origin = {'new': [], 'replay': []}
    for i in range(40):
        stored = {int(x) for x in teacher.buffer.level_ids[teacher.buffer.valid]}
        p, events = play_round(teacher, slot=i % 3)
        by_origin[p.origin].append(p)
        regret = teacher.regret([returns(p, PROTAGONIST)], [returns(p, ANTAGONIST)])
        kinds = [e.kind for e in events]
        if p.origin == 'new':
            assert not p.learn and p.level_id not in stored
            assert kinds[0] == 'regret' and kinds[-1] in ('insert', 'reject', 'evict')
        else:
            assert p.learn and p.level_id in stored and np.isfinite(p.score)
            assert kinds == ['regret', 'replay_scored']
            assert events[1].value == pytest.approx(regret)  # score_alpha 1: regret replaces
        row = lb.find(teacher.buffer, p.level_id)
        if row >= 0:
            assert teacher.buffer.scores[row] == pytest.approx(regret)
            assert np.allclose(SPACE.from_unit(teacher.buffer.levels[row]).vector,
                               p.level.vector)
    assert len(by_origin['new']) >= 10 and len(by_origin['replay']) >= 10
    stats = teacher.stats()
    assert stats['buffer_size'] == 4.0 and 0.0 < stats['replay_fraction'] < 1.0
    assert stats['generator_updates'] == len(by_origin['new']) // 4


def test_repaired_first_levels_are_new_until_the_buffer_is_warm(make):
    teacher = make('repaired', replay_prob=1.0, score_function='round_regret')
    origins = [play_round(teacher)[0].origin for _ in range(5)]
    assert origins == ['new', 'new', 'replay', 'replay', 'replay']


def _episode(teacher, role, ret, mean_value, slot=0):
    p = teacher.propose(role, slot)
    return p, teacher.observe(outcome(p, role, slot, ret, mean_value))


def test_repaired_default_scores_one_buffer_per_student_with_grounded_value_loss(make):
    # dcd: two level samplers (adversarial_runner.py), each updated from its own student with
    # grounded_signed_value_loss = mean_t (G - V(s_t)), G = best return of that student on the
    # level (level_sampler.py _average_grounded_signed_value_loss); here max_mc per role.
    teacher = make('repaired', replay_prob=1.0)
    assert teacher.config.score_function == 'max_mc' and RepairedTeacher.needs_value_scores
    assert set(teacher.buffers) == {PROTAGONIST, ANTAGONIST}
    # round 1 (new level a): protagonist return 2.0, mean V 0.5 -> G - mean V = 2.0 - 0.5 = 1.5
    #                        antagonist return 5.0, mean V 1.0 -> 5.0 - 1.0 = 4.0
    a, ev = _episode(teacher, PROTAGONIST, 2.0, 0.5)
    assert a.origin == 'new' and [(e.kind, e.value) for e in ev] == [('insert', 1.5)]
    assert teacher.propose(ANTAGONIST, 0) == a
    ev = teacher.observe(outcome(a, ANTAGONIST, 0, 5.0, 1.0))
    # the generator's reward stays the PAIRED regret max(5.0 - 2.0, 0) = 3.0 ...
    assert [(e.kind, e.value) for e in ev] == [('insert', 4.0), ('regret', 3.0)]
    # ... but the buffers hold the per-student scores, not 3.0 (the round_regret rule)
    prot, ant = teacher.buffers[PROTAGONIST], teacher.buffers[ANTAGONIST]
    assert prot.scores[lb.find(prot, a.level_id)] == pytest.approx(1.5)
    assert ant.scores[lb.find(ant, a.level_id)] == pytest.approx(4.0)
    # round 2 (new level b): protagonist 1.0 - 0.9 = 0.1, antagonist 3.0 - 2.0 = 1.0
    b, _ = _episode(teacher, PROTAGONIST, 1.0, 0.9)
    _episode(teacher, ANTAGONIST, 3.0, 2.0)
    # round 3: capacity 4 x min_fill_ratio 0.5 = 2 levels stored -> replay; each student draws
    # from its own buffer. G is the best return *this* student had on the level: protagonist
    # a: max(2.0, 0.5) - 1.0 = 1.0, b: max(1.0, 0.5) - 1.0 = 0.0; antagonist a: max(5.0, 0.5)
    # - 1.0 = 4.0, b: max(3.0, 0.5) - 1.0 = 2.0
    expected = {PROTAGONIST: {a.level_id: 1.0, b.level_id: 0.0},
                ANTAGONIST: {a.level_id: 4.0, b.level_id: 2.0}}
    played = {}
    for role in (PROTAGONIST, ANTAGONIST):
        p, ev = _episode(teacher, role, 0.5, 1.0)
        assert p.origin == 'replay' and p.learn
        played[role] = p.level_id
        assert (ev[0].kind, ev[0].detail) == ('replay_scored', role)
        assert ev[0].value == pytest.approx(expected[role][p.level_id])
        buf = teacher.buffers[role]
        assert buf.scores[lb.find(buf, p.level_id)] == pytest.approx(expected[role][p.level_id])
    if played[PROTAGONIST] != played[ANTAGONIST]:
        assert all(e.kind != 'regret' for e in ev)  # no regret across two different levels
    stats = teacher.stats()
    assert stats['buffer_size'] == 2.0 and stats['antagonist_buffer_size'] == 2.0


def test_repaired_per_student_replays_draw_from_each_students_buffer(make):
    teacher = make('repaired', replay_prob=0.7, capacity=6)
    seen, _ = play_interleaved(teacher, calls=200, seed=5)
    different = 0
    for slot in range(3):
        prot, ant = seen[(PROTAGONIST, slot)], seen[(ANTAGONIST, slot)]
        for p, q in zip(prot, ant):
            assert p.origin == q.origin
            if p.origin == 'new':
                assert p == q  # a generated level is evaluated by both students
            else:
                different += p.level_id != q.level_id
    assert different > 0
    stats = teacher.stats()
    assert stats['proposals_replay'] > 0 and stats['antagonist_buffer_size'] > 0


def test_repaired_unscored_episodes_keep_the_regret_but_skip_the_buffer(make):
    teacher = make('repaired')
    p, ev = _episode(teacher, PROTAGONIST, 2.0, float('nan'))
    assert [e.kind for e in ev] == ['unscored']
    ev = teacher.observe(outcome(teacher.propose(ANTAGONIST, 0), ANTAGONIST, 0, 5.0, 1.0))
    assert [e.kind for e in ev] == ['insert', 'regret'] and ev[1].value == pytest.approx(3.0)
    assert lb.size(teacher.buffers[PROTAGONIST]) == 0
    assert lb.size(teacher.buffers[ANTAGONIST]) == 1


def test_repaired_checkpoint_of_the_other_buffer_layout_is_rejected(make):
    state = reload(make('repaired', score_function='round_regret').state_dict())
    with pytest.raises(CheckpointError, match='antagonist'):
        make('repaired').load_state_dict(state)


# -- PAIRED rounds of several episodes --------------------------------------------------------------

@pytest.mark.parametrize('n, levels, regrets', [
    # protagonist returns 2, 4, antagonist 1, 9 on slot 0, in that order
    (1, 2, [0.0, 5.0]),   # two rounds: max(1 - 2, 0) = 0 and 9 - 4 = 5
    (2, 1, [6.0]),        # one round: max(1, 9) - mean(2, 4) = 9 - 3 = 6
])
def test_paired_episodes_per_round(make, n, levels, regrets):
    teacher = make('paired', episodes_per_round=n)
    prot = [teacher.propose(PROTAGONIST, 0) for _ in range(2)]
    ant = [teacher.propose(ANTAGONIST, 0) for _ in range(2)]
    assert prot == ant and len({p.level_id for p in prot}) == levels
    events = []
    for p, r in zip(prot, (2.0, 4.0)):
        events += teacher.observe(outcome(p, PROTAGONIST, 0, r))
    for p, r in zip(ant, (1.0, 9.0)):
        events += teacher.observe(outcome(p, ANTAGONIST, 0, r))
    assert [e.value for e in events if e.kind == 'regret'] == pytest.approx(regrets)
    assert teacher.stats()['levels_scored'] == float(len(regrets))
    assert teacher.propose(PROTAGONIST, 0).level_id not in {p.level_id for p in prot}


def test_paired_default_is_one_episode_per_round():
    assert PairedConfig().episodes_per_round == 1


# -- CLUTR ----------------------------------------------------------------------------------------

def test_clutr_decodes_every_latent_inside_the_training_box(make):
    teacher = make('clutr')
    rng = np.random.default_rng(0)
    latents = np.concatenate([rng.uniform(-3, 3, (200, 2)), [[50.0, -50.0], [-1e6, 1e6]]])
    for z in latents:
        level = teacher._action_to_level(z)
        assert SPACE.in_training_box(level)
    units = np.stack([teacher.decode(z) for z in latents[:200]])
    assert units.min(0).max() < 0.15 and units.max(0).min() > 0.85  # spans the box


def test_clutr_pretrains_once_then_reuses_the_cache(tmp_path, make):
    first = make('clutr', cache_dir=str(tmp_path), vae_steps=50)
    second = make('clutr', cache_dir=str(tmp_path), vae_steps=50)
    assert first.stats()['vae_from_cache'] == 0.0 and second.stats()['vae_from_cache'] == 1.0
    assert len(list(tmp_path.iterdir())) == 1
    assert all(torch.equal(a, b) for a, b in
               zip(first.vae.state_dict().values(), second.vae.state_dict().values()))
    other_seed = make('clutr', seed=4, cache_dir=str(tmp_path), vae_steps=50)
    assert other_seed.stats()['vae_from_cache'] == 0.0 and len(list(tmp_path.iterdir())) == 2


def test_an_unreadable_vae_cache_is_retrained_and_said(tmp_path, make, caplog):
    first = make('clutr', cache_dir=str(tmp_path), vae_steps=50)
    (cached,) = tmp_path.iterdir()
    cached.write_bytes(b'not a torch file')
    with caplog.at_level('WARNING', logger='ued_ros.core.teachers.vae'):
        again = make('clutr', cache_dir=str(tmp_path), vae_steps=50)
    assert again.stats()['vae_from_cache'] == 0.0
    assert [r.levelname for r in caplog.records] == ['WARNING']
    assert str(cached) in caplog.text and 'unreadable' in caplog.text
    assert all(torch.equal(a, b) for a, b in         # same seed: the same VAE, rewritten
               zip(first.vae.state_dict().values(), again.vae.state_dict().values()))
    caplog.clear()
    make('clutr', cache_dir=str(tmp_path), vae_steps=50)
    assert caplog.records == []                         # the rewritten file loads quietly


# -- checkpoints, stats, config -------------------------------------------------------------------

@pytest.mark.parametrize('name', ALGOS)
def test_state_dict_round_trips_through_weights_only_load_and_continues_identically(make, name):
    teacher = make(name)
    play_interleaved(teacher, calls=45, seed=1)  # rounds in flight, a partial rollout
    state = reload(teacher.state_dict())
    clone = make(name, seed=11, **({'vae_steps': 50} if name == 'clutr' else {}))
    clone.load_state_dict(state)  # a CLUTR checkpoint carries its VAE weights
    _, expected = play_interleaved(teacher, calls=60, seed=2)
    _, actual = play_interleaved(clone, calls=60, seed=2)
    assert actual == expected
    stats, clone_stats = teacher.stats(), clone.stats()
    for s in (stats, clone_stats):
        s.pop('vae_from_cache', None)  # how each process got its VAE before the load
    assert stats == pytest.approx(clone_stats, nan_ok=True)


@pytest.mark.parametrize('name', ALGOS)
def test_stats_are_finite_numbers(make, name):
    teacher = make(name)
    play_interleaved(teacher, calls=30, seed=3)
    stats = teacher.stats()
    assert {'generator_updates', 'generator_std', 'regret_mean', 'regret_last'} <= set(stats)
    assert all(isinstance(v, float) and np.isfinite(v) for v in stats.values())
    if name == 'repaired':
        assert {'buffer_size', 'buffer_score_mean', 'replay_fraction'} <= set(stats)


@pytest.mark.parametrize('name, field, value, allowed', [
    ('paired', 'regret', 'minimax', "'paired' or 'flexible'"),
    ('paired', 'clip_coef', 0.0, 'finite number > 0'),
    ('paired', 'stats_window', 0, '>= 1'),
    ('paired', 'episodes_per_round', 0, '>= 1'),
    ('repaired', 'score_function', 'paired_regret', 'max_mc'),
    ('repaired', 'rollout_size', 1, '>= 2'),
    ('repaired', 'replay_prob', 1.5, '[0, 1]'),
    ('repaired', 'capacity', 0, '>= 1'),
    ('clutr', 'latent_bound', 0.0, '(0, 10]'),
    ('clutr', 'vae_steps', 0, '>= 1'),
    ('clutr', 'minibatches', 5, 'rollout_size'),
])
def test_bad_config_values_raise_config_error_naming_field_and_range(make, name, field, value,
                                                                      allowed):
    with pytest.raises(ConfigError) as err:
        make(name, **{field: value})
    assert field in str(err.value) and allowed in str(err.value)


def test_wrong_config_class_is_rejected():
    with pytest.raises(ConfigError, match='RepairedConfig'):
        RepairedTeacher(SPACE, PairedConfig())


@pytest.mark.parametrize('cls', [PairedConfig, RepairedConfig, ClutrConfig])
def test_every_config_field_is_documented(cls):
    docs = field_docs(cls)
    assert set(docs) == {f.name for f in dataclasses.fields(cls)}
    assert all(docs.values())


def test_checkpoint_of_another_algorithm_is_rejected(make):
    state = reload(make('paired').state_dict())
    with pytest.raises(CheckpointError, match="'paired', not 'repaired'"):
        make('repaired').load_state_dict(state)
