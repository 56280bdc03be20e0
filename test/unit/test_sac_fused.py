"""update_impl='fused' (hand-written backward) against the autograd reference update."""

import copy

import numpy as np
import pytest
import torch

from ued_ros.core.errors import ConfigError
from ued_ros.core.sac import METRIC_KEYS, NonFiniteLossError, SACAgent, SACConfig
from ued_ros.core.sac.fused import FusedUpdate

from test_sac_agent import fill, params  # noqa: I100 (test helpers)


def pair(obs_dim=5, act_dim=3, hidden=(32, 24), **overrides):
    """Two agents in the same state, one per implementation."""
    low, high = -np.linspace(0.5, 2.0, act_dim), np.linspace(1.0, 3.0, act_dim)
    cfg = SACConfig(hidden_sizes=hidden, batch_size=48, buffer_size=2000, learning_starts=0,
                    update_interval=1, updates_per_interval=1, seed=3, **overrides)
    agents = [SACAgent(obs_dim, low, high, cfg.replace(update_impl=impl), num_slots=2)
              for impl in ('autograd', 'fused')]
    for a in agents:
        fill(a, steps=120, seed=1, episode_len=11)
    return agents


def all_params(agent):
    return params(agent.actor) + params(agent.critic) + params(agent.critic_target) + [
        agent.log_alpha.detach().clone()]


def assert_same_weights(ref, fused, atol):
    for i, (a, b) in enumerate(zip(all_params(ref), all_params(fused))):
        assert torch.allclose(a, b, rtol=1e-4, atol=atol), (i, (a - b).abs().max().item())


def test_one_update_gives_the_reference_gradients_and_weights():
    ref, fused = pair()
    m_ref, m_fused = ref.update(1), fused.update(1)
    assert set(m_fused) == set(METRIC_KEYS)
    for k in METRIC_KEYS:
        assert m_fused[k] == pytest.approx(m_ref[k], rel=1e-4, abs=1e-5), k
    # The reference sets its gradients to None before each backward and keeps the last ones.
    for name in ('actor', 'critic'):
        for p, q in zip(getattr(ref, name).parameters(), getattr(fused, name).parameters()):
            assert torch.allclose(p.grad, q.grad, rtol=1e-4, atol=1e-6), name
    assert_same_weights(ref, fused, atol=1e-6)
    assert fused.alpha == pytest.approx(ref.alpha, rel=1e-6)


@pytest.mark.parametrize('overrides', [{}, {'autotune_alpha': False, 'init_alpha': 0.2},
                                       {'fused_adam': False}, {'normalize_obs': False}])
def test_many_updates_track_the_reference(overrides):
    ref, fused = pair(hidden=(16, 16, 16), **overrides)
    for _ in range(4):
        m_ref, m_fused = ref.update(5), fused.update(5)
    for k in METRIC_KEYS:
        assert m_fused[k] == pytest.approx(m_ref[k], rel=1e-3, abs=1e-4), k
    assert_same_weights(ref, fused, atol=1e-5)
    assert fused.num_updates == ref.num_updates == 20


def test_buffers_are_reused_and_rebuilt_for_another_batch_size():
    _, fused = pair()
    fused.update(2)
    f = fused._fused
    assert isinstance(f, FusedUpdate) and f.batch == 48
    grad = fused.critic.q1[0].weight.grad
    fused.update(1)
    assert fused._fused is f and fused.critic.q1[0].weight.grad is grad
    fused.config.batch_size = 16
    fused.update(1)
    assert fused._fused is not f and fused._fused.batch == 16


def test_fused_non_finite_loss_raises_before_the_step():
    _, fused = pair()
    fused.update(1)
    fused.replay.rewards[:] = np.nan
    before = all_params(fused)
    with pytest.raises(NonFiniteLossError, match=r'train/critic_loss = nan at gradient update 2'):
        fused.update(3)
    assert all(torch.equal(a, b) for a, b in zip(before, all_params(fused)))


def test_state_dict_round_trip_across_implementations():
    ref, fused = pair()
    ref.update(3)
    fused.update(3)
    # A deep copy, as a checkpoint file gives (optimiser state dicts alias live tensors).
    fused.load_state_dict(copy.deepcopy(ref.state_dict(include_replay=True)))
    assert fused._fused is None  # optimiser state tensors were replaced: rebuild the buffers
    ref.update(2)
    fused.update(2)
    assert_same_weights(ref, fused, atol=1e-5)


def test_update_impl_is_validated():
    with pytest.raises(ConfigError, match=r"update_impl = 'jit'.*allowed: one of fused, autograd"):
        SACConfig(update_impl='jit').validate()
