"""The seven curricula over the sim-to-real level space (``varied: [sim2real]``).

Every teacher sizes itself from the varied parameters: PLR buffers hold 5 unit coordinates,
the PAIRED generator acts in 5 dimensions, the CLUTR VAE has a 5-dimensional latent; every
proposal is a valid level inside the training box with a whole ``action_delay``.
"""

import numpy as np
import pytest

from ued_ros.core.levels import level_space
from ued_ros.core.teachers import algorithm_names, make_teacher
from ued_ros.core.teachers.base import ANTAGONIST, PROTAGONIST, EpisodeOutcome

SPACE = level_space('Hopper-v5', ['sim2real'])
SMALL = {
    'dr': None,
    'plr': {'capacity': 6, 'min_fill_ratio': 0.5},
    'plr_robust': {'capacity': 6, 'min_fill_ratio': 0.5},
    'accel': {'capacity': 6, 'min_fill_ratio': 0.5, 'edit_prob': 1.0},
    'paired': {'rollout_size': 4},
    'repaired': {'rollout_size': 4, 'capacity': 4, 'min_fill_ratio': 0.5, 'replay_prob': 0.5},
    'clutr': {'rollout_size': 4, 'vae_steps': 800, 'vae_batch_size': 128},
    'sfl': {'rebuild_every': 100, 'num_levels': 4, 'buffer_size': 2},
}


def _outcome(p, role, slot, k):
    u = SPACE.to_unit(p.level)
    ret = float(100 * u.sum()) + (5.0 if role == ANTAGONIST else 0.0) + k % 3
    return EpisodeOutcome(level_id=p.level_id, level=p.level, role=role, slot=slot,
                          episode_return=ret, length=50, terminated=False, learn=p.learn,
                          l1_value_loss=float(u[0] + k % 5), positive_value_loss=float(u[1]),
                          mean_value=0.3 * ret)


def test_the_space_is_five_dimensional():
    assert SPACE.varied == ('gear_scale', 'friction_scale', 'mass_scale', 'action_delay',
                            'obs_noise_std')
    assert SPACE.dim == 5
    assert set(SMALL) == set(algorithm_names())


@pytest.mark.parametrize('algo', sorted(SMALL))
def test_every_curriculum_proposes_valid_levels_in_the_sim2real_space(algo):
    teacher = make_teacher(algo, SPACE, seed=2, config_overrides=SMALL[algo])
    origins, delays = set(), set()
    for k in range(60):
        slot = k % 2
        for role in teacher.roles:
            p = teacher.propose(role, slot)
            level = p.level
            assert level.names == SPACE.names
            assert SPACE.in_training_box(level), (algo, p.origin, level)
            assert float(level['action_delay']).is_integer()
            # the paper's gravity and the unvaried damping / action noise stay at default
            assert level['gravity'] == pytest.approx(9.81)
            assert level['damping_scale'] == 1.0 and level['action_noise_std'] == 0.0
            origins.add(p.origin)
            delays.add(level['action_delay'])
            teacher.observe(_outcome(p, role, slot, k))
    assert delays <= {0.0, 1.0, 2.0} and len(delays) >= 2, delays
    expected = {'dr': {'dr'}, 'plr': {'new', 'replay'}, 'plr_robust': {'new', 'replay'},
                'accel': {'new', 'replay', 'edit'}, 'paired': {'generator'},
                'repaired': {'new', 'replay'}, 'clutr': {'latent'},
                'sfl': {'new', 'replay', 'scoring'}}[algo]
    assert expected <= origins, origins
    if algo in ('paired', 'repaired'):
        assert teacher.generator.action_dim == 5
    if algo == 'clutr':
        assert teacher.latent_dim == 5 and teacher.generator.action_dim == 5
    if algo in ('plr', 'plr_robust', 'accel'):
        assert teacher.buffer.levels.shape[1] == 5
    assert np.isfinite(list(teacher.stats().values())).all()


def test_accel_edits_of_the_delay_stay_on_the_integer_grid():
    space = level_space('Hopper-v5', ['action_delay'])
    teacher = make_teacher('accel', space, seed=0, config_overrides=SMALL['accel'])
    edits = []
    for k in range(80):
        p = teacher.propose(PROTAGONIST, 0)
        if p.origin == 'edit':
            edits.append(p.level['action_delay'])
        teacher.observe(EpisodeOutcome(
            level_id=p.level_id, level=p.level, role=PROTAGONIST, slot=0,
            episode_return=1.0, length=10, terminated=False, learn=p.learn,
            l1_value_loss=1.0 + p.level['action_delay'], positive_value_loss=0.1 * (k % 7),
            mean_value=0.5))
    assert edits and set(edits) <= {0.0, 1.0, 2.0}
