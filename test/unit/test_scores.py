"""Score functions: hand-computed GAE and the level scores by name."""

import math

import numpy as np
import pytest

from ued_ros.core import scores
from ued_ros.core.errors import UnknownNameError
from ued_ros.core.levels import level_space
from ued_ros.core.teachers.base import EpisodeOutcome


def _reference_gae(r, v, last, terminated, gamma, lam):
    """Textbook definition: A_t = sum_k (gamma lam)^k delta_{t+k}."""
    v_next = list(v[1:]) + [0.0 if terminated else last]
    delta = [r[t] + gamma * v_next[t] - v[t] for t in range(len(r))]
    return [sum((gamma * lam) ** k * delta[t + k] for k in range(len(r) - t))
            for t in range(len(r))]


def test_gae_hand_computed_terminated():
    # T = 2, gamma = 0.5, lam = 0.5, terminated: V(s_2) = 0 whatever last_value says.
    # delta_1 = 2 + 0 - 1 = 1; delta_0 = 1 + 0.5 * 1 - 0 = 1.5
    # A_1 = 1; A_0 = 1.5 + 0.25 * 1 = 1.75
    adv = scores.gae([1.0, 2.0], [0.0, 1.0], last_value=100.0, terminated=True,
                     gamma=0.5, lam=0.5)
    np.testing.assert_allclose(adv, [1.75, 1.0])


def test_gae_truncated_bootstraps_last_value():
    # Same episode, truncated with V(s_2) = 4: delta_1 = 2 + 0.5 * 4 - 1 = 3;
    # delta_0 = 1.5; A_1 = 3; A_0 = 1.5 + 0.25 * 3 = 2.25
    adv = scores.gae([1.0, 2.0], [0.0, 1.0], last_value=4.0, terminated=False,
                     gamma=0.5, lam=0.5)
    np.testing.assert_allclose(adv, [2.25, 3.0])


@pytest.mark.parametrize('terminated', [True, False])
@pytest.mark.parametrize('lam', [0.0, 0.95, 1.0])
def test_gae_matches_reference(terminated, lam):
    rng = np.random.default_rng(3)
    r, v = rng.normal(size=7), rng.normal(size=7)
    adv = scores.gae(r, v, 0.7, terminated, gamma=0.9, lam=lam)
    np.testing.assert_allclose(adv, _reference_gae(r, v, 0.7, terminated, 0.9, lam))


def test_gae_lambda_limits():
    r, v = np.array([1.0, 2.0, 3.0]), np.array([0.5, 0.2, 0.1])
    td = scores.gae(r, v, 0.0, True, gamma=0.9, lam=0.0)
    np.testing.assert_allclose(td, r + 0.9 * np.array([0.2, 0.1, 0.0]) - v)
    mc = scores.gae(r, v, 0.0, True, gamma=0.9, lam=1.0)
    returns = [1 + 0.9 * 2 + 0.81 * 3, 2 + 0.9 * 3, 3]
    np.testing.assert_allclose(mc, np.array(returns) - v)


@pytest.mark.parametrize('kwargs, match', [
    ({'rewards': [1.0, 2.0], 'values': [0.0]}, 'one entry per step'),
    ({'rewards': [], 'values': []}, 'at least one step'),
    ({'rewards': [1.0], 'values': [0.0], 'gamma': 1.5}, 'gamma'),
    ({'rewards': [1.0], 'values': [0.0], 'lam': -0.1}, 'lam'),
])
def test_gae_rejects_bad_input(kwargs, match):
    args = {'last_value': 0.0, 'terminated': True, **kwargs}
    with pytest.raises(ValueError, match=match):
        scores.gae(**args)


def test_value_losses():
    adv = [1.0, -3.0, 2.0, 0.0]
    assert scores.l1_value_loss(adv) == pytest.approx(6.0 / 4)
    assert scores.positive_value_loss(adv) == pytest.approx(3.0 / 4)


def test_max_mc():
    assert scores.max_mc(10.0, [2.0, 4.0, 6.0]) == pytest.approx(6.0)
    assert scores.max_mc(10.0, 4.0) == pytest.approx(6.0)


def test_paired_regret_is_clipped_at_zero():
    assert scores.paired_regret([1.0, 5.0], [2.0, 4.0]) == pytest.approx(2.0)
    assert scores.paired_regret([1.0], [2.0, 4.0]) == 0.0
    with pytest.raises(ValueError, match='at least one return'):
        scores.paired_regret([], [1.0])


def test_flexible_regret_uses_the_better_student_as_antagonist():
    # b has the best return (9): regret = 9 - mean(a) = 9 - 2 = 7
    assert scores.flexible_regret([1.0, 3.0], [9.0, 0.0]) == pytest.approx(7.0)
    # a has the best return (8): regret = 8 - mean(b) = 8 - 3 = 5
    assert scores.flexible_regret([8.0, 0.0], [2.0, 4.0]) == pytest.approx(5.0)
    # symmetric in the two students
    assert scores.flexible_regret([2.0, 4.0], [8.0, 0.0]) == pytest.approx(5.0)
    # never negative
    assert scores.flexible_regret([1.0], [1.0]) == 0.0


def test_episode_scores_keys_and_values():
    out = scores.episode_scores([1.0, 2.0], [0.0, 1.0], 100.0, True, gamma=0.5, lam=0.5)
    assert set(out) == {'l1_value_loss', 'positive_value_loss', 'mean_value', 'return',
                        'length'}
    assert out['l1_value_loss'] == pytest.approx((1.75 + 1.0) / 2)
    assert out['positive_value_loss'] == pytest.approx((1.75 + 1.0) / 2)
    assert out['mean_value'] == pytest.approx(0.5)
    assert out['return'] == pytest.approx(3.0)
    assert out['length'] == 2.0


def _outcome(**kw):
    space = level_space('Hopper-v5')
    base = dict(level_id=1, level=space.default_level(), role='protagonist', slot=0,
                episode_return=5.0, length=10, terminated=False)
    return EpisodeOutcome(**{**base, **kw})


def test_score_functions_by_name():
    o = _outcome(l1_value_loss=0.7, positive_value_loss=0.2, mean_value=3.0)
    ctx = scores.ScoreContext(max_return=8.0)
    assert scores.score_function('l1_value_loss')(o, ctx) == pytest.approx(0.7)
    assert scores.score_function('positive_value_loss')(o, ctx) == pytest.approx(0.2)
    assert scores.score_function('max_mc')(o, ctx) == pytest.approx(8.0 - 3.0)
    # no history: the episode's own return is the best one
    assert scores.score_function('max_mc')(o, scores.ScoreContext()) == pytest.approx(2.0)
    # a better episode raises R_max
    assert scores.score_function('max_mc')(_outcome(episode_return=20.0, mean_value=3.0),
                                           ctx) == pytest.approx(17.0)
    pctx = scores.ScoreContext(protagonist_returns=(1.0, 3.0), antagonist_returns=(6.0,))
    assert scores.score_function('paired_regret')(o, pctx) == pytest.approx(4.0)
    assert scores.score_function('flexible_regret')(o, pctx) == pytest.approx(4.0)


def test_unscored_outcome_gives_nan():
    assert math.isnan(scores.score_function('l1_value_loss')(_outcome(), scores.ScoreContext()))


def test_unknown_score_lists_allowed_names():
    with pytest.raises(UnknownNameError, match='max_mc'):
        scores.score_function('regret9000')
    assert set(scores.SINGLE_STUDENT_SCORES) <= set(scores.score_names())


def test_soft_gae_adds_the_entropy_bonus_of_the_action_taken():
    # r = [1, 2], log pi = [0.5, -1], alpha = 2: soft rewards r - alpha log pi = [0, 4].
    # Terminated, gamma = lam = 0.5, V = [0, 1]:
    # delta_1 = 4 + 0 - 1 = 3; delta_0 = 0 + 0.5 * 1 - 0 = 0.5; A_1 = 3; A_0 = 0.5 + 0.25 * 3.
    adv = scores.gae([1.0, 2.0], [0.0, 1.0], 100.0, True, gamma=0.5, lam=0.5,
                     log_probs=[0.5, -1.0], alpha=2.0)
    np.testing.assert_allclose(adv, [1.25, 3.0])
    # Truncated with V(s_2) = 4: delta_1 = 4 + 2 - 1 = 5; A_0 = 0.5 + 0.25 * 5 = 1.75.
    adv = scores.gae([1.0, 2.0], [0.0, 1.0], 4.0, False, gamma=0.5, lam=0.5,
                     log_probs=[0.5, -1.0], alpha=2.0)
    np.testing.assert_allclose(adv, [1.75, 5.0])
    out = scores.episode_scores([1.0, 2.0], [0.0, 1.0], 100.0, True, gamma=0.5, lam=0.5,
                                log_probs=[0.5, -1.0], alpha=2.0)
    assert out['positive_value_loss'] == pytest.approx((1.25 + 3.0) / 2)
    assert out['return'] == pytest.approx(3.0)  # env rewards only, no entropy bonus


def test_soft_rewards_rejects_bad_log_probs():
    np.testing.assert_allclose(scores.soft_rewards([1.0, 2.0], None, 3.0), [1.0, 2.0])
    with pytest.raises(ValueError, match='one entry per step; got 1 log_probs and 2'):
        scores.soft_rewards([1.0, 2.0], [0.1], 0.2)
    with pytest.raises(ValueError, match='finite'):
        scores.soft_rewards([1.0, 2.0], [0.1, float('nan')], 0.2)
