"""SACAgent: acting, intake, schedule, update mechanics, NaN guard and checkpoints."""

import copy
import io

import numpy as np
import pytest
import torch

from ued_ros.core.errors import CheckpointError
from ued_ros.core.sac import (METRIC_KEYS, NonFiniteLossError, SACAgent, SACConfig,
                              UpdateSchedule, soft_td_target)
from ued_ros.core.sac import agent as agent_module

OBS_DIM = 3
LOW, HIGH = np.array([-0.4, 0.0]), np.array([0.4, 2.0])


def make_agent(num_slots=1, obs_dim=OBS_DIM, low=LOW, high=HIGH, **overrides):
    cfg = SACConfig(hidden_sizes=(32, 32), batch_size=32, buffer_size=1000, learning_starts=0,
                    update_interval=1, updates_per_interval=1, seed=0)
    return SACAgent(obs_dim, low, high, cfg.replace(**overrides), num_slots=num_slots)


def fill(agent, steps=64, seed=0, episode_len=8):
    """Add a fixed random dataset; the reward depends on obs and action."""
    rng = np.random.default_rng(seed)
    n = agent.num_slots
    obs = rng.normal(size=(n, agent.obs_dim))
    for t in range(steps):
        act = rng.uniform(agent.action_low, agent.action_high, size=(n, agent.act_dim))
        nxt = rng.normal(size=(n, agent.obs_dim))
        rew = obs[:, 0] + act[:, 0]
        end = np.full(n, (t + 1) % episode_len == 0)
        agent.observe(obs, act, rew, nxt, end & (t % 16 == 15), end)
        obs = nxt


def params(module):
    return [p.detach().clone() for p in module.parameters()]


def test_soft_td_target_bootstraps_through_truncation_only():
    r = torch.tensor([1.0, 1.0])
    terminated = torch.tensor([1.0, 0.0])  # row 0 terminated, row 1 truncated / running
    next_q, next_log_prob = torch.tensor([10.0, 10.0]), torch.tensor([-2.0, -2.0])
    y = soft_td_target(r, terminated, next_q, next_log_prob, gamma=0.9, alpha=0.5)
    assert y.tolist() == pytest.approx([1.0, 1.0 + 0.9 * (10.0 + 0.5 * 2.0)])


def test_observe_keeps_terminated_apart_from_truncated():
    agent = make_agent()
    o = np.zeros((1, OBS_DIM))
    agent.observe(o, [[0.0, 1.0]], [1.0], o + 1, [False], [True])   # truncated
    agent.observe(o + 2, [[0.0, 1.0]], [1.0], o + 3, [True], [False])  # terminated
    batch = agent.replay.gather(np.flatnonzero(agent.replay.valid))
    assert batch.terminated.tolist() == [0.0, 1.0]
    assert batch.next_obs[:, 0].tolist() == [1.0, 3.0]


def test_act_shapes_bounds_and_random_warmup():
    agent = make_agent(learning_starts=10)
    assert agent.in_warmup
    obs = np.random.default_rng(0).normal(0, 100, size=(500, OBS_DIM))
    for kwargs in ({}, {'deterministic': True}, {'random': True}):
        a = agent.act(obs, **kwargs)
        assert a.shape == (500, 2) and a.dtype == np.float32
        assert np.all(a >= LOW.astype(np.float32)) and np.all(a <= HIGH.astype(np.float32))
    assert agent.act(obs[0]).shape == (2,)
    r = agent.act(obs, random=True)
    assert r[:, 1].min() < 0.1 and r[:, 1].max() > 1.9  # uniform over the whole range
    with pytest.raises(ValueError, match='observation shape'):
        agent.act(np.zeros(OBS_DIM + 1))
    fill(agent, steps=10)
    assert not agent.in_warmup


def test_observe_learn_mask_and_slots():
    agent = make_agent(num_slots=3)
    rng = np.random.default_rng(0)
    obs, nxt = rng.normal(size=(3, OBS_DIM)), rng.normal(size=(3, OBS_DIM))
    act = np.ones((3, 2), np.float32) * 0.1
    due = agent.observe(obs, act, [1.0, 2.0, 3.0], nxt, [False] * 3, [False] * 3,
                        learn=[True, False, True])
    assert due == 2 and agent.env_steps == 3 and agent.schedule.steps == 2
    assert len(agent.replay) == 2 and agent.obs_norm.rms.count == 2
    np.testing.assert_allclose(agent.obs_norm.rms.mean, obs[[0, 2]].mean(0))
    assert agent.reward_norm.returns.tolist() == [1.0, 0.0, 3.0]
    rows = np.flatnonzero(agent.replay.valid)
    assert (rows // agent.replay.ring_capacity).tolist() == [0, 2]  # each slot its own ring
    # slot order given explicitly
    agent.observe(obs[:1], act[:1], [5.0], nxt[:1], [False], [True], slots=[1])
    assert agent.reward_norm.returns.tolist() == [1.0, 0.0, 3.0] and len(agent.replay) == 3


def test_update_schedule_cleanrl_and_paper():
    every = UpdateSchedule(learning_starts=3, update_interval=1, updates_per_interval=1)
    assert [every.advance() for _ in range(6)] == [0, 0, 1, 1, 1, 1]
    paper = UpdateSchedule(learning_starts=5000, update_interval=16000, updates_per_interval=16000)
    due = [paper.advance() for _ in range(48000)]
    assert sum(due) == 3 * 16000
    assert [i + 1 for i, d in enumerate(due) if d] == [16000, 32000, 48000]
    late = UpdateSchedule(learning_starts=20000, update_interval=16000, updates_per_interval=5)
    assert late.advance(31999) == 0 and late.advance(1) == 5
    batched = UpdateSchedule(learning_starts=0, update_interval=4, updates_per_interval=2)
    assert batched.advance(3) == 0 and batched.advance(6) == 4 and batched.advance(3) == 2
    assert UpdateSchedule(0, 10, 0).advance(100) == 0


def test_update_metrics_weights_change_and_critic_learns_fixed_data():
    agent = make_agent(gamma=0.5, critic_lr=1e-3)
    fill(agent)
    actor_before, critic_before = params(agent.actor), params(agent.critic)
    losses = [agent.update(1)['train/critic_loss'] for _ in range(60)]
    m = agent.update(2)
    assert set(m) == set(METRIC_KEYS) and all(np.isfinite(list(m.values())))
    assert agent.num_updates == 62
    assert all(not torch.equal(a, b) for a, b in zip(actor_before, params(agent.actor)))
    assert all(not torch.equal(a, b) for a, b in zip(critic_before, params(agent.critic)))
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])
    assert m['train/alpha'] < 1.0  # autotuning moved alpha
    # the numpy actor was refreshed after the update
    obs = np.random.default_rng(1).normal(size=(5, OBS_DIM)).astype(np.float32)
    with torch.no_grad():
        ref = agent.actor.to_env(agent.actor.deterministic(
            torch.from_numpy(agent.obs_norm.normalize(obs)))).numpy()
    np.testing.assert_allclose(agent.act(obs, deterministic=True), ref, atol=1e-5)


def test_target_critic_moves_by_tau():
    agent = make_agent(tau=0.1)
    fill(agent)
    target_before = params(agent.critic_target)
    agent.update(1)
    for old, new, online in zip(target_before, params(agent.critic_target),
                                params(agent.critic)):
        torch.testing.assert_close(new, 0.9 * old + 0.1 * online)
        assert not torch.equal(new, old)


def test_fixed_alpha_without_autotune():
    agent = make_agent(autotune_alpha=False, init_alpha=0.2)
    fill(agent)
    m = agent.update(3)
    assert m['train/alpha'] == pytest.approx(0.2) and m['train/alpha_loss'] == 0.0


def test_non_finite_loss_raises_before_the_step():
    agent = make_agent()
    fill(agent)
    agent.update(2)
    agent.replay.rewards[:] = np.nan
    critic_before, actor_before = params(agent.critic), params(agent.actor)
    with pytest.raises(NonFiniteLossError, match=r'train/critic_loss = nan at gradient update 3'):
        agent.update(5)
    assert issubclass(NonFiniteLossError, FloatingPointError)
    assert all(torch.equal(a, b) for a, b in zip(critic_before, params(agent.critic)))
    assert all(torch.equal(a, b) for a, b in zip(actor_before, params(agent.actor)))


def test_value_is_expected_soft_q_in_normalised_scale():
    agent = make_agent(value_samples=3)
    fill(agent)
    agent.update(5)
    obs = np.random.default_rng(2).normal(size=(4, OBS_DIM)).astype(np.float32)
    gen_state = agent.value_gen.get_state()
    v = agent.value(obs)
    assert v.shape == (4,) and v.dtype == np.float64
    gen = torch.Generator().manual_seed(0)
    gen.set_state(gen_state)
    with torch.no_grad():
        o = agent.obs_norm.normalize_torch(torch.from_numpy(obs)).repeat_interleave(3, 0)
        u, logp = agent.actor.sample(o, gen)
        q1, q2 = agent.critic(o, u)
        ref = (torch.min(q1, q2) - agent.alpha * logp).view(4, 3).mean(1).double().numpy()
    np.testing.assert_allclose(v, ref, rtol=1e-6, atol=1e-6)
    assert np.shape(agent.value(obs[0])) == ()
    assert agent.reward_scale() == pytest.approx(np.sqrt(agent.reward_norm.rms.var + 1e-8))
    # value queries use their own random stream: they do not shift the next update
    twin = copy.deepcopy(agent)
    agent.value(obs)
    assert agent.update(1) == twin.update(1)


def roundtrip(state):
    stream = io.BytesIO()
    torch.save(state, stream)
    stream.seek(0)
    return torch.load(stream, weights_only=True)


def test_state_dict_round_trip_reproduces_actions_and_next_update():
    agent = make_agent(num_slots=2)
    fill(agent)
    agent.update(10)
    state = roundtrip(agent.state_dict(include_replay=True))
    other = make_agent(num_slots=2, seed=123)  # different init and RNG streams
    other.load_state_dict(state)
    obs = np.random.default_rng(3).normal(size=(6, OBS_DIM))
    np.testing.assert_array_equal(other.act(obs, deterministic=True),
                                  agent.act(obs, deterministic=True))
    np.testing.assert_array_equal(other.act(obs), agent.act(obs))  # same act RNG
    np.testing.assert_array_equal(other.value(obs), agent.value(obs))
    assert other.update(3) == agent.update(3)
    for a, b in zip(params(agent.critic_target), params(other.critic_target)):
        assert torch.equal(a, b)
    assert (other.num_updates, other.env_steps) == (agent.num_updates, agent.env_steps)
    assert other.alpha == agent.alpha


def test_state_dict_without_replay_and_lr_from_config():
    agent = make_agent()
    fill(agent)
    agent.update(2)
    state = roundtrip(agent.state_dict())
    assert state['replay'] is None
    other = make_agent(actor_lr=1e-5)
    other.load_state_dict(state)
    assert len(other.replay) == 0 and other.num_updates == 2
    assert other.actor_opt.param_groups[0]['lr'] == 1e-5


@pytest.mark.parametrize('kwargs, field', [
    ({'obs_dim': OBS_DIM + 1}, 'obs_dim'),
    ({'low': np.array([-1.0]), 'high': np.array([1.0])}, 'act_dim'),
    ({'hidden_sizes': (32, 16)}, 'hidden_sizes'),
    ({'high': np.array([0.4, 3.0])}, 'action_high'),
])
def test_checkpoint_mismatch_names_what_differs(kwargs, field):
    state = roundtrip(make_agent().state_dict())
    with pytest.raises(CheckpointError, match=field):
        make_agent(**kwargs).load_state_dict(state)
    with pytest.raises(CheckpointError, match='format'):
        make_agent().load_state_dict({'format': 'other'})


def test_torch_threads_and_fused_adam_fallback(monkeypatch):
    make_agent(torch_threads=1)
    assert torch.get_num_threads() == 1
    real_adam = torch.optim.Adam

    def no_fused(params, lr, fused=None, **kw):
        if fused:
            raise RuntimeError('fused not supported here')
        return real_adam(params, lr=lr, **kw)

    monkeypatch.setattr(agent_module.torch.optim, 'Adam', no_fused)
    agent = make_agent(fused_adam=True)
    assert not agent.fused_adam_active
    fill(agent)
    assert np.isfinite(agent.update(1)['train/critic_loss'])


def test_agent_rejects_too_small_buffer():
    with pytest.raises(ValueError, match='buffer_size'):
        make_agent(num_slots=4, buffer_size=6)


@pytest.mark.parametrize('random', [False, True])
def test_act_with_log_prob_same_actions_as_act(random):
    agent = make_agent()
    fill(agent)
    agent.update(3)
    obs = np.random.default_rng(4).normal(size=(16, OBS_DIM)).astype(np.float32)
    twin = copy.deepcopy(agent)
    actions, log_prob = agent.act_with_log_prob(obs, random=random)
    np.testing.assert_array_equal(actions, twin.act(obs, random=random))
    assert log_prob.shape == (16,) and log_prob.dtype == np.float64
    # log pi of the action taken under the current policy (warm-up: of the uniform action)
    normed = agent.obs_norm.normalize(obs)
    np.testing.assert_allclose(log_prob, agent.numpy_actor.log_prob(normed, actions),
                               rtol=1e-4, atol=1e-4)
    a, lp = agent.act_with_log_prob(obs[0], random=random)
    assert a.shape == (2,) and np.shape(lp) == ()
