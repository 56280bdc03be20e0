"""update_impl='fused' (hand-written backward) against the autograd reference update."""

import copy
import threading

import numpy as np
import pytest
import torch
from torch import nn

from ued_ros.core.errors import ConfigError
from ued_ros.core.sac import METRIC_KEYS, NonFiniteLossError, SACAgent, SACConfig
from ued_ros.core.sac import fused as fused_module
from ued_ros.core.sac import soft_td_target
from ued_ros.core.sac.fused import FusedUpdate
from ued_ros.core.sac.networks import Actor

from test_sac_agent import params  # noqa: I100 (test helpers)


def fill(agent, steps=120, seed=1):
    """Random transitions whose episodes end both ways: terminated and truncated.

    Episode lengths vary (3..13); each end is terminated or truncated at random (about half
    each). Returns the raw observations of the terminated and of the truncated last steps.
    """
    rng = np.random.default_rng(seed)
    n = agent.num_slots
    obs = rng.normal(size=(n, agent.obs_dim)).astype(np.float32)
    left = rng.integers(3, 14, size=n)
    ends = {'terminated': [], 'truncated': []}
    for _ in range(steps):
        act = rng.uniform(agent.action_low, agent.action_high, size=(n, agent.act_dim))
        nxt = rng.normal(size=(n, agent.obs_dim)).astype(np.float32)
        left -= 1
        end = left == 0
        terminated = end & (rng.random(n) < 0.5)
        truncated = end & ~terminated
        for i in np.flatnonzero(end):
            ends['terminated' if terminated[i] else 'truncated'].append(obs[i].copy())
        agent.observe(obs, act, obs[:, 0] + act[:, 0], nxt, terminated, truncated)
        left[end] = rng.integers(3, 14, size=int(end.sum()))
        obs = nxt  # a truncated / terminated slot starts its next episode from ``nxt``
    return ends


def pair(obs_dim=5, act_dim=3, hidden=(32, 24), **overrides):
    """Two agents in the same state, one per implementation."""
    low, high = -np.linspace(0.5, 2.0, act_dim), np.linspace(1.0, 3.0, act_dim)
    cfg = SACConfig(hidden_sizes=hidden, batch_size=48, buffer_size=2000, learning_starts=0,
                    update_interval=1, updates_per_interval=1, seed=3, **overrides)
    agents = [SACAgent(obs_dim, low, high, cfg.replace(update_impl=impl), num_slots=2)
              for impl in ('autograd', 'fused')]
    for a in agents:
        fill(a)
    return agents


def record_batches(agent):
    """Keep every batch the agent samples (raw, before normalisation) in the returned list."""
    seen = []
    sample = agent.replay.sample

    def recording(*args, **kwargs):
        batch = sample(*args, **kwargs)
        seen.append(batch)
        return batch

    agent.replay.sample = recording
    return seen


def test_the_data_has_terminated_and_truncated_rows_and_batches_contain_both():
    low, high = -np.ones(3), np.ones(3)
    cfg = SACConfig(hidden_sizes=(8, 8), batch_size=48, buffer_size=2000, learning_starts=0,
                    update_interval=1, updates_per_interval=1, seed=3)
    agent = SACAgent(5, low, high, cfg, num_slots=2)
    ends = fill(agent)
    assert len(ends['terminated']) >= 5 and len(ends['truncated']) >= 5
    seen = record_batches(agent)
    agent.update(4)
    term = torch.cat([b.terminated for b in seen])
    assert 0 < int(term.sum()) < term.numel()
    # Rows of truncated last steps: stored with terminated = 0 (bootstrapped) and sampled.
    obs = torch.cat([b.obs for b in seen])
    truncated = torch.as_tensor(np.stack(ends['truncated']))
    hits = (obs[:, None, :] == truncated[None]).all(-1).any(-1)
    assert hits.any() and not torch.cat([b.terminated for b in seen])[hits].any()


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
    seen = record_batches(fused)
    for _ in range(4):
        m_ref, m_fused = ref.update(5), fused.update(5)
    for k in METRIC_KEYS:
        assert m_fused[k] == pytest.approx(m_ref[k], rel=1e-3, abs=1e-4), k
    assert_same_weights(ref, fused, atol=1e-5)
    assert fused.num_updates == ref.num_updates == 20
    term = torch.cat([b.terminated for b in seen])
    assert 0 < int(term.sum()) < term.numel()  # both kinds of rows took part


def test_fused_soft_target_does_not_bootstrap_terminated_rows():
    _, agent = pair()
    agent.update(1)
    f = agent._fused
    b = agent._prepare(agent.replay.sample(48, np.random.default_rng(5), agent.device))
    assert 0 < int(b.terminated.sum()) < 48
    state = agent.update_gen.get_state()
    f.critic_loss(b.obs, b.actions, b.rewards, b.next_obs, b.terminated)
    agent.update_gen.set_state(state)
    with torch.no_grad():
        u, logp = agent.actor.sample(b.next_obs, agent.update_gen)
        q1, q2 = agent.critic_target(b.next_obs, u)
        expected = soft_td_target(b.rewards, b.terminated, torch.min(q1, q2), logp,
                                  agent.config.gamma, agent.alpha)
    assert torch.allclose(f.target, expected, rtol=1e-5, atol=1e-5)
    done = b.terminated.bool()
    assert torch.equal(f.target[done], b.rewards[done])           # y = r, no bootstrap
    assert not torch.allclose(f.target[~done], b.rewards[~done])  # truncated / running: r + ...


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


# ------------------------------------------------------------------- networks fused accepts
def _agent(**overrides):
    cfg = SACConfig(hidden_sizes=(8, 8), batch_size=16, buffer_size=200, learning_starts=0,
                    update_interval=1, updates_per_interval=1, seed=0, **overrides)
    return SACAgent(4, -np.ones(2), np.ones(2), cfg)


def test_fused_accepts_the_agent_networks():
    FusedUpdate(_agent(), 16)


class _WiderActor(Actor):
    """A subclass: it may change forward(), which fused would not see."""


@pytest.mark.parametrize('change, where', [
    (lambda a: a.actor.trunk.__setitem__(1, nn.Tanh()),
     r'actor\.trunk\[1\] is Tanh\(\), not nn\.ReLU'),
    (lambda a: a.critic.q2.append(nn.ReLU()), r'critic\.q2 is \[Linear, ReLU, Linear, ReLU, '
     r'Linear, ReLU\], not alternating nn\.Linear, nn\.ReLU ending with nn\.Linear'),
    (lambda a: a.critic.q1.insert(1, nn.LayerNorm(8)), r'critic\.q1'),
    (lambda a: setattr(a.actor, 'mean_head', nn.Linear(8, 2, bias=False)),
     r'actor\.mean_head is Linear\(.*bias=False\) without bias'),
    (lambda a: setattr(a.critic_target, 'q1', nn.Sequential(nn.Linear(6, 1))),
     r'critic_target\.q1 is shaped unlike critic\.q1'),
    (lambda a: setattr(a.actor, 'log_std_head', nn.Linear(8, 3)),
     r'actor\.log_std_head is Linear\(in_features=8, out_features=3.*expected in_features=8, '
     r'out_features=2'),
    (lambda a: setattr(a.actor, '__class__', _WiderActor),
     r'agent\.actor is a _WiderActor, not an Actor'),
    (lambda a: a.critic.q1.double(), r'critic\.q1\[0\] is .* of dtype torch\.float64'),
])
def test_fused_refuses_networks_it_does_not_differentiate(change, where):
    agent = _agent()
    change(agent)
    with pytest.raises(ConfigError, match=where + r".*allowed: exactly the networks of .*"
                                              r"use update_impl 'autograd'"):
        FusedUpdate(agent, 16)


def test_fused_update_refuses_before_any_step_but_autograd_runs():
    agent = _agent()
    agent.critic.q1[1] = nn.GELU()
    fill(agent, steps=30)
    before = params(agent.critic)
    with pytest.raises(ConfigError, match=r'critic\.q1\[1\] is GELU'):
        agent.update(1)
    assert all(torch.equal(a, b) for a, b in zip(before, params(agent.critic)))
    agent.config.update_impl = 'autograd'
    agent.update(1)


# ------------------------------------------------------------------- public fallbacks
def test_relu_backward_fallback_matches_threshold_backward():
    out = torch.tensor([[0.0, 1.5, 0.0, 2.0], [3.0, 0.0, float('nan'), 1e-30]])
    grad = torch.arange(8, dtype=torch.float32).view(2, 4) + 1.0
    private, public = grad.clone(), grad.clone()
    fused_module.relu_backward_fn()(private, out)
    fused_module._relu_backward_public(public, out)
    assert torch.equal(private, public)
    assert private.tolist() == [[0.0, 2.0, 0.0, 4.0], [5.0, 0.0, 7.0, 8.0]]


def test_lerp_fallback_matches_foreach_lerp(monkeypatch):
    gen = torch.Generator().manual_seed(0)
    targets = [torch.randn(3, 4, generator=gen), torch.randn(5, generator=gen)]
    sources = [torch.randn(3, 4, generator=gen), torch.randn(5, generator=gen)]
    private = [t.clone() for t in targets]
    fused_module.lerp_all_(private, sources, 0.005)
    monkeypatch.delattr(torch, '_foreach_lerp_')
    assert not fused_module.has_foreach_lerp()
    public = [t.clone() for t in targets]
    fused_module.lerp_all_(public, sources, 0.005)
    assert all(torch.equal(a, b) for a, b in zip(private, public))
    assert not torch.equal(private[0], targets[0])


def test_updates_without_the_private_torch_calls_match_the_private_path(monkeypatch):
    _, private = pair()
    assert private.fused_adam_active
    private.update(4)  # first step through Adam.step(), then _fused_adam_ directly
    assert private._fused.critic_adam.direct
    monkeypatch.delattr(torch, '_fused_adam_')
    monkeypatch.delattr(torch, '_foreach_lerp_')
    monkeypatch.setattr(torch.ops.aten, 'threshold_backward', None)
    _, public = pair()
    assert not public.fused_adam_active  # fused_adam requested: a plain Adam instead
    public.update(4)
    f = public._fused
    assert not f.critic_adam.direct and not f.actor_adam.direct
    assert f.trunk.relu_backward is fused_module._relu_backward_public
    assert_same_weights(private, public, atol=1e-5)
    assert public.alpha == pytest.approx(private.alpha, rel=1e-5)


def test_a_missing_fused_adam_is_said_not_silent(monkeypatch, caplog):
    monkeypatch.delattr(torch, '_fused_adam_')
    with caplog.at_level('WARNING', logger='ued_ros.core.sac.fused'):
        agent = _agent(fused_adam=True)
    assert not agent.fused_adam_active
    assert len(agent.fallbacks) == 1  # one line for the three optimisers
    assert 'fused Adam requested (sac.fused_adam: true) but not used' in agent.fallbacks[0]
    assert 'no torch._fused_adam_ kernel' in agent.fallbacks[0]
    assert agent.fallbacks[0] in caplog.text
    assert _agent(fused_adam=False).fallbacks == []  # not asked for: nothing to say


def test_numpy_blas_threads_follow_torch_threads(monkeypatch):
    threadpoolctl = pytest.importorskip('threadpoolctl')
    agent = _agent(torch_threads=1)
    blas = [p for p in threadpoolctl.threadpool_info() if p['user_api'] == 'blas']
    assert blas and all(p['num_threads'] == 1 for p in blas)
    assert agent.fallbacks == []
    monkeypatch.setitem(__import__('sys').modules, 'threadpoolctl', None)  # not installed
    agent = _agent()
    assert any('threadpoolctl is not installed' in n for n in agent.fallbacks)


def test_update_threads_apply_to_an_update_phase_only():
    ref, more = pair(), pair(update_threads=2)
    torch.set_num_threads(1)
    ref[1].update(4)
    more[1].update(4)
    assert torch.get_num_threads() == 1  # restored after the phase
    assert_same_weights(ref[1], more[1], atol=1e-5)
    with pytest.raises(ConfigError, match=r'update_threads = -2 is not allowed.*-1 \(auto'):
        SACConfig(update_threads=-2).validate()


def test_twin_critics_on_two_threads_give_bit_identical_updates():
    # The two twins' passes are independent (own buffers, own gradients); run side by side
    # they must give exactly the one-thread result, not just within rounding.
    one, two = pair()[1], pair(critic_threads=2)[1]
    seen = record_batches(two)
    for _ in range(12):
        assert one.update(1) == two.update(1)
    one.update(8)
    two.update(8)
    for a, b in zip(all_params(one), all_params(two)):
        assert torch.equal(a, b)
    assert one.alpha == two.alpha
    assert two._fused.twins._thread is not None and two._fused.twins._thread.is_alive()
    assert one._fused.twins._thread is None  # critic_threads 1 starts no thread
    term = torch.cat([b.terminated for b in seen])
    assert 0 < int(term.sum()) < term.numel()


def test_twin_runner_runs_the_second_job_on_a_helper_and_reraises_its_error():
    runner = fused_module.TwinRunner(2)
    where = {}
    runner.run(lambda: where.setdefault('mine', threading.get_ident()),
               lambda: where.update(theirs=threading.get_ident(),
                                    grad=torch.is_grad_enabled()))
    assert where['mine'] == threading.get_ident() != where['theirs']
    assert where['grad'] is False and torch.is_grad_enabled()  # grad mode is per thread

    def fail():
        raise ValueError('twin 1 failed')

    ran = []
    with pytest.raises(ValueError, match='twin 1 failed'):
        runner.run(lambda: ran.append('mine'), fail)
    assert ran == ['mine']  # the caller's job finished before the helper's error was raised
    runner.run(lambda: ran.append('again'), lambda: ran.append('helper'))  # still usable
    assert sorted(ran) == ['again', 'helper', 'mine']
    thread = runner._thread
    runner.close()
    thread.join(5)
    assert not thread.is_alive()
    runner.run(lambda: ran.append('after'), lambda: ran.append('close'))  # both on the caller
    assert ran[-2:] == ['after', 'close']


def test_critic_threads_is_validated_and_said_where_it_has_no_effect():
    for bad in (0, 3, 1.5, True):
        with pytest.raises(ConfigError, match=rf'critic_threads = {bad!r} is not allowed.*'
                                              r'allowed: 1 or 2'):
            SACConfig(critic_threads=bad).validate()
    ref = _agent(update_impl='autograd', critic_threads=2)
    assert any('critic_threads 2 has no effect' in n for n in ref.fallbacks), ref.fallbacks
    assert not any('critic_threads' in n for n in _agent(critic_threads=2).fallbacks)
