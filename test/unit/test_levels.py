"""The level schema: ranges, validation messages, unit-cube maps, mutation, real defaults."""

import numpy as np
import pytest

from ued_ros.core.errors import LevelError, UnknownNameError
from ued_ros.core.levels import (
    KNOWN_ENVS,
    TRANSFER_LEVELS,
    Level,
    ParamSpec,
    level_space,
    transfer_level,
)

ABSOLUTE = ('action_delay', 'obs_noise_std', 'action_noise_std')
"""Sim-to-real parameters with absolute ranges (default 0); every other one is relative."""

SIX = ('HalfCheetah-v5', 'Ant-v5', 'Swimmer-v5', 'Hopper-v5', 'Walker2d-v5', 'Humanoid-v5')


def test_the_six_paper_environments_are_known():
    assert set(SIX) == set(KNOWN_ENVS)


@pytest.mark.parametrize('env_id', SIX)
def test_training_range_is_plus_minus_30_percent(env_id):
    space = level_space(env_id)
    rel = np.array([n not in ABSOLUTE for n in space.names])
    assert rel.sum() == len(space.names) - 3
    np.testing.assert_allclose(space.train_low[rel], 0.7 * space.defaults[rel])
    np.testing.assert_allclose(space.train_high[rel], 1.3 * space.defaults[rel])
    np.testing.assert_allclose(space.allowed_low[rel], 0.5 * space.defaults[rel])
    np.testing.assert_allclose(space.allowed_high[rel], 1.5 * space.defaults[rel])
    assert np.all(space.allowed_low[rel] < space.train_low[rel])
    assert np.all(space.train_high[rel] < space.allowed_high[rel])


def test_paper_parameters_are_varied_by_default():
    for env_id in SIX:
        varied = level_space(env_id).varied
        if env_id == 'Swimmer-v5':
            assert varied == ('viscosity', 'gear_scale')
        else:
            assert varied == ('gravity', 'gear_scale')


@pytest.mark.parametrize('env_id', SIX)
@pytest.mark.parametrize('k', sorted(TRANSFER_LEVELS))
def test_allowed_range_covers_the_transfer_levels_of_table_3(env_id, k):
    space = level_space(env_id)
    level = transfer_level(space, k)
    first, gear = TRANSFER_LEVELS[k]
    target = 'viscosity' if env_id == 'Swimmer-v5' else 'gravity'
    assert level[target] == pytest.approx(space.spec(target).default * (1 + first))
    assert level['gear_scale'] == pytest.approx(1 + gear)
    if k >= 2:                       # -45 % gear lies outside the +-30 % training box
        assert not space.in_training_box(level)


def test_table_3_values():
    assert TRANSFER_LEVELS == {1: (0.0, -0.22), 2: (0.11, -0.45), 3: (0.33, -0.45)}
    level = transfer_level(level_space('Hopper-v5'), 3)
    assert level['gravity'] == pytest.approx(9.81 * 1.33)
    assert level['gear_scale'] == pytest.approx(0.55)
    swim = transfer_level(level_space('Swimmer-v5'), 3, swimmer_fluid='density')
    assert swim['density'] == pytest.approx(4000 * 1.33)
    with pytest.raises(LevelError, match='1, 2, 3'):
        transfer_level(level_space('Hopper-v5'), 4)


# -- validation messages -----------------------------------------------------------------------

def test_out_of_range_value_names_value_and_range():
    space = level_space('Hopper-v5')
    with pytest.raises(LevelError) as info:
        space.make({'gravity': 100.0})
    msg = str(info.value)
    assert 'gravity' in msg and '100' in msg and '[4.905, 14.715]' in msg
    assert 'training range [6.867, 12.753]' in msg


@pytest.mark.parametrize('value', ['abc', None, float('nan'), float('inf')])
def test_non_numbers_are_refused(value):
    with pytest.raises(LevelError, match='gear_scale'):
        level_space('Ant-v5').make({'gear_scale': value})


def test_unknown_names_list_the_allowed_ones():
    space = level_space('Swimmer-v5')
    with pytest.raises(UnknownNameError) as info:
        space.make({'gravity_z': 1.0})
    for name in ('viscosity', 'density', 'gear_scale'):
        assert name in str(info.value)
    with pytest.raises(UnknownNameError, match='gear_scale'):
        space.default_level()['friction']
    with pytest.raises(UnknownNameError):
        space.with_varied(['friction'])
    with pytest.raises(LevelError, match='at least one'):
        space.with_varied([])


def test_wrong_vector_length():
    with pytest.raises(LevelError, match='has 8 values'):
        level_space('Hopper-v5').make([9.81])


def test_non_positive_default_is_refused():
    with pytest.raises(LevelError, match='positive default'):
        ParamSpec.around('gravity', 'm/s^2', 'g', 0.0)


def test_make_fills_defaults_and_level_accessors():
    space = level_space('Hopper-v5')
    level = space.make({'gear_scale': 1.2})
    assert isinstance(level, Level)
    assert level.as_dict() == {'gravity': pytest.approx(9.81), 'gear_scale': 1.2,
                               'friction_scale': 1.0, 'mass_scale': 1.0, 'damping_scale': 1.0,
                               'action_delay': 0.0, 'obs_noise_std': 0.0,
                               'action_noise_std': 0.0}
    np.testing.assert_array_equal(level.vector, [level['gravity'], 1.2, 1, 1, 1, 0, 0, 0])
    assert space.make(level.vector) == level
    assert space.in_training_box(level)
    assert not space.in_training_box(space.make({'gear_scale': 1.4}))


# -- unit cube ---------------------------------------------------------------------------------

@pytest.mark.parametrize('env_id', SIX)
def test_from_unit_to_unit_round_trip(env_id):
    space = level_space(env_id)
    rng = np.random.default_rng(0)
    for _ in range(50):
        u = rng.random(space.dim)
        level = space.from_unit(u)
        np.testing.assert_allclose(space.to_unit(level), u, atol=1e-12)
        assert space.in_training_box(level)
        assert space.from_unit(space.to_unit(level)).vector == pytest.approx(level.vector)


def test_unit_corners_and_untouched_parameters():
    space = level_space('Swimmer-v5')           # varied: viscosity, gear_scale; density fixed
    low, high = space.from_unit([0.0, 0.0]), space.from_unit([1.0, 1.0])
    assert low['viscosity'] == pytest.approx(0.07) and low['gear_scale'] == pytest.approx(0.7)
    assert high['viscosity'] == pytest.approx(0.13) and high['gear_scale'] == pytest.approx(1.3)
    assert low['density'] == high['density'] == 4000.0
    assert space.from_unit([-1.0, 2.0]) == space.from_unit([0.0, 1.0])   # clipped
    with pytest.raises(LevelError, match='2 entries'):
        space.from_unit([0.5])
    outside = space.make({'viscosity': 0.15})
    assert space.to_unit(outside)[0] > 1.0


def test_sample_is_uniform_over_the_box_and_seeded():
    space = level_space('Walker2d-v5')
    levels = [space.sample(np.random.default_rng(3)) for _ in range(2)]
    assert levels[0] == levels[1]
    rng = np.random.default_rng(0)
    u = np.array([space.to_unit(space.sample(rng)) for _ in range(2000)])
    assert u.min() >= 0.0 and u.max() <= 1.0
    np.testing.assert_allclose(u.mean(axis=0), 0.5, atol=0.03)


# -- perturbation ------------------------------------------------------------------------------

@pytest.mark.parametrize('num_edits', [1, 2, 3, 5])
def test_perturb_stays_in_the_box_and_edits_at_most_k_params(num_edits):
    space = level_space('Swimmer-v5').with_varied(['viscosity', 'density', 'gear_scale'])
    rng = np.random.default_rng(num_edits)
    level, most = space.sample(rng), 0
    for _ in range(300):
        child = space.perturb(level, rng, num_edits=num_edits, step=0.3)
        assert space.in_training_box(child)
        diff = np.abs(space.to_unit(child) - space.to_unit(level))
        changed = int(np.count_nonzero(diff > 1e-12))
        assert changed <= min(num_edits, space.dim)
        assert np.all(diff <= 0.3 + 1e-12)
        most = max(most, changed)
        level = child
    assert most == min(num_edits, space.dim)


def test_perturb_keeps_unvaried_parameters_and_needs_an_edit():
    space = level_space('Swimmer-v5')           # density not varied
    rng = np.random.default_rng(0)
    level = space.sample(rng)
    for _ in range(50):
        assert space.perturb(level, rng)['density'] == level['density']
    with pytest.raises(LevelError, match='num_edits'):
        space.perturb(level, rng, num_edits=0)


# -- defaults of the real models ---------------------------------------------------------------

@pytest.mark.parametrize('env_id', SIX)
def test_defaults_match_the_gymnasium_models(env_id):
    gym = pytest.importorskip('gymnasium')
    pytest.importorskip('mujoco')
    env = gym.make(env_id)
    try:
        model = env.unwrapped.model
        space = level_space(env_id)
        assert space.spec('gear_scale').default == 1.0
        assert model.actuator_gear.shape[0] > 0 and np.all(model.actuator_gear[:, 0] > 0)
        if env_id == 'Swimmer-v5':
            # planar swimmer: gravity has no effect, the medium's parameters are the level
            assert 'gravity' not in space.names
            assert space.spec('viscosity').default == pytest.approx(model.opt.viscosity)
            assert space.spec('density').default == pytest.approx(model.opt.density)
        else:
            g = float(np.linalg.norm(model.opt.gravity))
            assert space.spec('gravity').default == pytest.approx(g)
            assert model.opt.viscosity == 0.0 and 'viscosity' not in space.names
    finally:
        env.close()


def test_other_mujoco_envs_read_their_defaults():
    pytest.importorskip('mujoco')
    space = level_space('InvertedPendulum-v5')
    # no contacts (every geom has contype 0): no friction; its two joints are damped
    assert space.names == ('gravity', 'gear_scale', 'mass_scale', 'damping_scale',
                           'action_delay', 'obs_noise_std', 'action_noise_std')
    assert space.spec('gravity').default == pytest.approx(9.81)
    with pytest.raises(UnknownNameError, match='HalfCheetah-v5'):
        level_space('HalfCheetah-v99')


# -- sim-to-real parameters: absolute ranges, the integer grid, presets ------------------------

def test_sim_to_real_parameters_of_every_env():
    from ued_ros.core.levels import SIM2REAL_PARAMS

    assert SIM2REAL_PARAMS == ('friction_scale', 'mass_scale', 'damping_scale', 'action_delay',
                               'obs_noise_std', 'action_noise_std')
    for env_id in SIX:
        space = level_space(env_id)
        have = [n for n in space.names if n in SIM2REAL_PARAMS]
        # appended after the paper's parameters (old level vectors are a prefix)
        assert space.names[-len(have):] == tuple(have)
        missing = {'friction_scale', 'damping_scale'} if env_id == 'Swimmer-v5' else set()
        assert set(SIM2REAL_PARAMS) - set(have) == missing
        assert space.default_level().as_dict()['action_delay'] == 0.0


def test_absolute_ranges_allow_a_zero_default():
    space = level_space('Hopper-v5')
    delay, noise = space.spec('action_delay'), space.spec('obs_noise_std')
    assert (delay.default, delay.train_low, delay.train_high, delay.allowed_low,
            delay.allowed_high, delay.integer) == (0, 0, 2, 0, 4, True)
    assert (noise.default, noise.train_low, noise.train_high, noise.allowed_high,
            noise.integer) == (0.0, 0.0, 0.05, 0.2, False)
    assert space.spec('action_noise_std').train_high == 0.1
    for name in ('friction_scale', 'mass_scale', 'damping_scale'):
        spec = space.spec(name)
        assert (spec.train_low, spec.train_high, spec.allowed_low, spec.allowed_high) == \
            pytest.approx((0.7, 1.3, 0.5, 1.5))
    with pytest.raises(LevelError, match=r'train low <= default'):
        ParamSpec.absolute('x', 'u', 'd', 3.0, train=(0, 2), allowed=(0, 4))
    with pytest.raises(LevelError, match='whole bounds'):
        ParamSpec.absolute('x', 'u', 'd', 0, train=(0, 1.5), allowed=(0, 4), integer=True)


def test_integer_parameter_accepts_whole_values_only():
    space = level_space('Hopper-v5')
    assert space.make({'action_delay': 2})['action_delay'] == 2.0
    assert space.make({'action_delay': 3.0})['action_delay'] == 3.0    # allowed, not trained
    with pytest.raises(LevelError, match=r"'action_delay' = 1.5 is not whole; allowed: an "
                                         r'integer in \[0, 4\] control periods'):
        space.make({'action_delay': 1.5})
    with pytest.raises(LevelError, match=r"'action_delay' = 5 is outside the allowed range "
                                         r'\[0, 4\]'):
        space.make({'action_delay': 5})
    with pytest.raises(LevelError, match=r"'obs_noise_std' = -0.01 is outside"):
        space.make({'obs_noise_std': -0.01})


def test_integer_unit_cube_bins_by_hand():
    space = level_space('Hopper-v5', ['action_delay'])
    # three values 0, 1, 2 in the training range: bins [0, 1/3), [1/3, 2/3), [2/3, 1]
    for u, value in ((0.0, 0), (0.33, 0), (0.34, 1), (0.66, 1), (0.67, 2), (1.0, 2), (7, 2)):
        assert space.from_unit([u])['action_delay'] == value
    for value, centre in ((0, 1 / 6), (1, 0.5), (2, 5 / 6), (4, 4.5 / 3)):
        assert space.to_unit(space.make({'action_delay': value}))[0] == pytest.approx(centre)
        if value <= 2:
            assert space.from_unit(space.to_unit(space.make({'action_delay': value}))
                                   )['action_delay'] == value
    rng = np.random.default_rng(0)
    draws = np.array([space.sample(rng)['action_delay'] for _ in range(3000)])
    counts = np.bincount(draws.astype(int), minlength=3)
    assert counts.sum() == 3000 and np.all(np.abs(counts / 3000 - 1 / 3) < 0.03)


def test_perturb_moves_an_integer_parameter_by_one_on_its_grid():
    space = level_space('Hopper-v5', ['action_delay'])
    rng = np.random.default_rng(1)
    seen = set()
    for start in (0, 1, 2):
        level = space.make({'action_delay': start})
        for _ in range(40):
            child = space.perturb(level, rng, step=0.1)
            moved = child['action_delay'] - start
            assert moved in (-1.0, 1.0), 'an edit moves the delay by exactly one period'
            assert 0 <= child['action_delay'] <= 2
            seen.add((start, child['action_delay']))
    # from the ends only inwards, from the middle both ways
    assert seen == {(0, 1.0), (1, 0.0), (1, 2.0), (2, 1.0)}
    # an out-of-range parent (delay 4, allowed) is clipped to the box first: 2 -> 1
    assert space.perturb(space.make({'action_delay': 4}), rng)['action_delay'] in (1.0,)


def test_perturb_of_continuous_parameters_is_unchanged_beside_an_integer_one():
    mixed = level_space('Hopper-v5', ['gear_scale', 'action_delay'])
    level = mixed.make({'gear_scale': 1.0, 'action_delay': 1})
    child = mixed.perturb(level, np.random.default_rng(5), num_edits=2, step=0.2)
    # The same draws by hand: which params, then one uniform step each.
    rng = np.random.default_rng(5)
    which = rng.choice(2, size=2, replace=False)
    steps = dict(zip(which.tolist(), rng.uniform(-0.2, 0.2, size=2)))
    gear_unit = 0.5 + steps[0]                      # gear 1.0 is the box centre
    assert child['gear_scale'] == pytest.approx(0.7 + 0.6 * gear_unit)
    assert child['action_delay'] == (0.0 if steps[1] < 0 else 2.0)


def test_vary_presets_expand_per_env():
    from ued_ros.core.levels import VARY_PRESETS

    hop = level_space('Hopper-v5', ['sim2real'])
    assert hop.varied == VARY_PRESETS['sim2real'] == (
        'gear_scale', 'friction_scale', 'mass_scale', 'action_delay', 'obs_noise_std')
    assert level_space('Swimmer-v5', ['sim2real']).varied == (
        'gear_scale', 'mass_scale', 'action_delay', 'obs_noise_std')        # no friction
    assert level_space('Hopper-v5', ['paper']).varied == ('gravity', 'gear_scale')
    assert level_space('Hopper-v5', ['paper', 'sim2real', 'gravity']).varied == (
        'gravity', 'gear_scale', 'friction_scale', 'mass_scale', 'action_delay', 'obs_noise_std')
    assert level_space('Hopper-v5', ['friction_scale', 'action_delay']).dim == 2
    with pytest.raises(UnknownNameError, match=r"'sim2rea'; allowed: .*paper, .*sim2real"):
        level_space('Hopper-v5', ['sim2rea'])


def test_vectors_stored_before_the_sim_to_real_parameters_take_their_defaults():
    space = level_space('Hopper-v5')
    old = space.make([12.0, 0.8])          # a checkpoint's level vector from before
    assert old.as_dict() == space.make({'gravity': 12.0, 'gear_scale': 0.8}).as_dict()


def test_sim2real_test_levels():
    from ued_ros.core.levels import SIM2REAL_LEVELS, sim2real_level

    hop = level_space('Hopper-v5', ['sim2real'])
    one, two, three = (sim2real_level(hop, k) for k in (1, 2, 3))
    assert {k: one[k] for k in ('action_delay', 'obs_noise_std', 'friction_scale')} == \
        {'action_delay': 1, 'obs_noise_std': 0.01, 'friction_scale': 0.7}
    assert one['gravity'] == pytest.approx(9.81) and one['mass_scale'] == 1.0
    assert two['action_delay'] == 2 and two['mass_scale'] == 1.2
    assert three['action_delay'] == 3 and three['gear_scale'] == 0.78
    assert hop.in_training_box(one) and hop.in_training_box(two)
    assert not hop.in_training_box(three)           # delay 3 > 2 periods
    swim = sim2real_level(level_space('Swimmer-v5'), 2)
    assert 'friction_scale' not in swim.names and swim['action_delay'] == 2
    assert sorted(SIM2REAL_LEVELS) == [1, 2, 3]
    with pytest.raises(LevelError, match=r'one of \[1, 2, 3\]; got 4'):
        sim2real_level(hop, 4)


def test_typed_value_gives_integers_for_integer_parameters():
    from ued_ros.core.levels import INTEGER_PARAMS, typed_value

    assert INTEGER_PARAMS == {'action_delay'}
    assert typed_value('action_delay', 2.0) == 2 and type(typed_value('action_delay', 2.0)) is int
    assert type(typed_value('gravity', 9)) is float
    assert level_space('Hopper-v5').float_names == (
        'gravity', 'gear_scale', 'friction_scale', 'mass_scale', 'damping_scale',
        'obs_noise_std', 'action_noise_std')
