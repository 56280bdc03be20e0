"""Actor bounds and log-probabilities, twin critic shapes, NumpyActor parity."""

import math

import numpy as np
import pytest
import torch

from ued_ros.core.sac import Actor, NumpyActor, TwinQ
from ued_ros.core.sac.networks import LOG_STD_MAX, LOG_STD_MIN

BOUNDS = [
    (np.full(17, -0.4), np.full(17, 0.4)),            # Humanoid
    (np.array([-1.0, 0.0, 2.0]), np.array([3.0, 0.5, 2.1])),  # asymmetric
    (np.array([-3.0]), np.array([3.0])),               # InvertedPendulum
]


def make_actor(low, high, obs_dim=6, seed=0):
    torch.manual_seed(seed)
    actor = Actor(obs_dim, len(low), (32, 32), low, high)
    with torch.no_grad():  # large weights so actions reach the bounds
        actor.mean_head.weight.mul_(50.0)
    return actor


@pytest.mark.parametrize('low, high', BOUNDS)
def test_actions_respect_bounds(low, high):
    actor = make_actor(low, high)
    obs = torch.from_numpy(np.random.default_rng(0).normal(0, 30, (2000, 6)).astype(np.float32))
    lo, hi = torch.tensor(low, dtype=torch.float32), torch.tensor(high, dtype=torch.float32)
    with torch.no_grad():
        u, log_prob = actor.sample(obs)
        for a in (actor.to_env(u), actor.to_env(actor.deterministic(obs))):
            assert torch.all(a >= lo) and torch.all(a <= hi)
    assert torch.isfinite(log_prob).all()
    npa = NumpyActor(actor)
    rng = np.random.default_rng(1)
    for det in (True, False):
        a = npa.act(obs.numpy(), deterministic=det, rng=rng)
        assert a.dtype == np.float32 and a.shape == (2000, len(low))
        assert np.all(a >= low.astype(np.float32)) and np.all(a <= high.astype(np.float32))
    # The extremes are actually reached (so the scaling is to [low, high], not [-1, 1]).
    a = npa.act(obs.numpy())
    np.testing.assert_allclose(a.min(0), low, atol=1e-3)
    np.testing.assert_allclose(a.max(0), high, atol=1e-3)


@pytest.mark.parametrize('low, high', BOUNDS)
def test_numpy_actor_matches_torch_deterministic(low, high):
    torch.manual_seed(3)
    actor = Actor(9, len(low), (64, 48), low, high)
    obs = np.random.default_rng(2).normal(size=(50, 9)).astype(np.float32)
    with torch.no_grad():
        ref = actor.to_env(actor.deterministic(torch.from_numpy(obs))).numpy()
    npa = NumpyActor(actor)
    np.testing.assert_allclose(npa.act(obs), ref, atol=1e-5, rtol=0)
    np.testing.assert_allclose(npa.act(obs[0]), ref[0], atol=1e-5, rtol=0)
    with torch.no_grad():  # sync picks up new weights
        for p in actor.parameters():
            p.add_(0.1)
        ref2 = actor.to_env(actor.deterministic(torch.from_numpy(obs))).numpy()
    assert not np.allclose(npa.act(obs), ref2, atol=1e-5)
    npa.sync(actor)
    np.testing.assert_allclose(npa.act(obs), ref2, atol=1e-5, rtol=0)


def test_numpy_stochastic_actions_follow_the_policy_distribution():
    actor = Actor(4, 1, (16,), np.array([-1.0]), np.array([1.0]))
    obs = np.zeros((1, 4), np.float32)
    with torch.no_grad():
        mean, log_std = actor(torch.from_numpy(obs))
    npa = NumpyActor(actor)
    rng = np.random.default_rng(0)
    u = npa.act(np.repeat(obs, 20000, 0), deterministic=False, rng=rng)[:, 0]
    x = np.arctanh(np.clip(u, -1 + 1e-6, 1 - 1e-6))
    assert abs(x.mean() - mean.item()) < 0.05
    assert abs(x.std() - math.exp(log_std.item())) < 0.05
    with pytest.raises(ValueError, match='rng'):
        npa.act(obs, deterministic=False)


def test_log_prob_is_the_tanh_gaussian_density_of_the_unit_action():
    torch.manual_seed(0)
    actor = Actor(3, 2, (16,), np.array([-0.4, -2.0]), np.array([0.4, 6.0]))
    obs = torch.randn(100, 3)
    gen = torch.Generator().manual_seed(5)
    u, log_prob = actor.sample(obs, gen)
    mean, log_std = actor(obs)
    x = mean + log_std.exp() * torch.randn(mean.shape, generator=torch.Generator().manual_seed(5))
    ref = torch.distributions.Normal(mean, log_std.exp()).log_prob(x) - torch.log1p(
        -torch.tanh(x).pow(2))
    torch.testing.assert_close(u, torch.tanh(x))
    torch.testing.assert_close(log_prob, ref.sum(-1), atol=1e-4, rtol=1e-4)
    assert torch.all(log_std >= LOG_STD_MIN) and torch.all(log_std <= LOG_STD_MAX)
    log_prob.sum().backward()  # reparameterised: gradients reach the actor
    assert actor.mean_head.weight.grad is not None


def test_twin_q_shapes_and_independent_heads():
    q = TwinQ(5, 2, (8, 8))
    q1, q2 = q(torch.randn(7, 5), torch.rand(7, 2))
    assert q1.shape == q2.shape == (7,)
    assert not torch.allclose(q1, q2)


def test_bad_bounds_are_rejected():
    with pytest.raises(ValueError, match='high > low'):
        Actor(3, 1, (8,), np.array([1.0]), np.array([1.0]))
    with pytest.raises(ValueError, match='finite'):
        Actor(3, 1, (8,), np.array([-np.inf]), np.array([1.0]))


def _constant_actor(mean, raw_log_std, low, high):
    """A 1-obs actor whose heads ignore the observation: fixed mean and raw log-std output."""
    actor = Actor(1, len(mean), (4,), np.asarray(low), np.asarray(high))
    with torch.no_grad():
        for head, bias in ((actor.mean_head, mean), (actor.log_std_head, raw_log_std)):
            head.weight.zero_()
            head.bias.copy_(torch.tensor(bias, dtype=torch.float32))
    return actor


def test_numpy_log_prob_hand_computed():
    # Raw head atanh(3/7): log_std = -5 + 3.5 (3/7 + 1) = 0, sigma 1; mean 0.
    # Bounds [-2, 2]: scale 2, bias 0. Action a = 2 tanh(0.5): u = tanh(0.5), x = 0.5.
    # log N(0.5; 0, 1) = -0.125 - 0.5 log(2 pi) = -1.0439385
    # log(1 - tanh(0.5)^2) = -2 log cosh(0.5) = -0.2402290
    # log pi(u) = -1.0439385 + 0.2402290 = -0.8037095 (density of the unit action).
    actor = _constant_actor([0.0], [math.atanh(3.0 / 7.0)], [-2.0], [2.0])
    npa = NumpyActor(actor)
    lp = npa.log_prob(np.zeros((1, 1), np.float32), np.array([[2.0 * math.tanh(0.5)]]))
    assert lp.shape == (1,) and lp.dtype == np.float64
    assert lp[0] == pytest.approx(-0.8037095, abs=1e-6)
    # Two dimensions add; the second, mean 1 and sigma 1 on bounds [0, 1] (scale 0.5, bias 0.5)
    # at x = 1: log N = -0.9189385, log(1 - tanh(1)^2) = -2 log cosh(1) = -0.8675616,
    # log pi = -0.9189385 + 0.8675616 = -0.0513769; total -0.8550864.
    actor = _constant_actor([0.0, 1.0], [math.atanh(3.0 / 7.0)] * 2, [-2.0, 0.0], [2.0, 1.0])
    a = np.array([[2.0 * math.tanh(0.5), 0.5 + 0.5 * math.tanh(1.0)]])
    assert NumpyActor(actor).log_prob(np.zeros((1, 1)), a)[0] == pytest.approx(-0.8550864,
                                                                              abs=1e-6)


@pytest.mark.parametrize('low, high', BOUNDS[1:])
def test_numpy_sample_and_log_prob_match_actor_sample(low, high):
    torch.manual_seed(3)
    actor = Actor(6, len(low), (32, 32), low, high)
    npa = NumpyActor(actor)
    obs = np.random.default_rng(0).normal(size=(64, 6)).astype(np.float32)
    with torch.no_grad():
        u, ref = actor.sample(torch.from_numpy(obs), torch.Generator().manual_seed(0))
        a = actor.to_env(u).numpy()
    # log_prob of the torch actor's own samples: its log_prob, from the stored action alone
    np.testing.assert_allclose(npa.log_prob(obs, a), ref.numpy(), rtol=1e-4, atol=1e-4)
    # sample(): the same draws as act(deterministic=False), and the log density of them
    acts, lp = npa.sample(obs, np.random.default_rng(5))
    np.testing.assert_array_equal(acts, npa.act(obs, False, np.random.default_rng(5)))
    np.testing.assert_allclose(lp, npa.log_prob(obs, acts), rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match='rng=None'):
        npa.sample(obs, None)
