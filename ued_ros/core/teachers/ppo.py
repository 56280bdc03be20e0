"""A small PPO level generator: PAIRED's environment adversary as a contextual bandit.

The level is generated in ONE step. The generator observes a noise vector ``z`` (or nothing),
samples a continuous action from a diagonal Gaussian, squashes it into a box (the unit cube of
the level space for PAIRED, the VAE latent box for CLUTR) and later receives one reward for it
(the level's regret). With one-step episodes GAE reduces to ``A = r - V(z)`` and the return
target is ``r`` itself, so the update is PPO's clipped surrogate (Schulman et al. 2017) with a
value baseline and an entropy bonus over minibatches of collected (action, reward) pairs.

The PPO ratio is computed on the pre-squash Gaussian sample, so the Jacobian of the squash
cancels and log-probabilities stay exact. Rewards may arrive after a later update; the stored
behaviour log-probability makes the clipped ratio a trust region around the policy that
actually produced the level.

Pure Python (numpy + torch); the caller owns ``torch.set_num_threads``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn
from torch.distributions import Normal

from ued_ros.core.errors import CheckpointError, ConfigError
from ued_ros.core.sac.normalize import RunningMeanStd
from ued_ros.core.validation import (BOOL, FINITE_NON_NEGATIVE, FINITE_POSITIVE, SIZES,
                                      check_fields, config_error, int_at_least, is_int, is_number)

__all__ = ['PPOConfig', 'GeneratorSample', 'PPOGenerator', 'config_error', 'SQUASHES']

SQUASHES = ('tanh', 'clip')
LOG_STD_MIN = -5.0
"""Floor of the generator's log standard deviation (keeps log-probabilities finite)."""
PROBE_SAMPLES = 256
"""Fixed (z, epsilon) probes that estimate the generator's mean action (no RNG consumed)."""
PROBE_SEED = 20200901
"""Seed of the probes: the same for every generator, so statistics survive a reload."""


@dataclass
class PPOConfig:
    """Hyperparameters of the PPO level generator.

    Sources: the PAIRED adversary settings of facebookresearch/dcd
    (``train_scripts/grid_configs/bipedal/bipedal_paired.json``, ``car_racing/cr_paired.json``:
    ``adv_ppo_epoch`` 8, ``adv_entropy_coef`` 0.01, ``adv_max_grad_norm`` 0.5,
    ``adv_normalize_returns`` true, ``lr`` 3e-4, ``clip_param`` 0.2, ``value_loss_coef`` 0.5),
    its BipedalWalker adversary network (``models/walker_models.py``: 2 x 64 tanh MLP, log-std
    initialised to 0, tanh-squashed action; ``envs/bipedalwalker/adversarial.py``:
    ``random_z_dim`` 10, uniform in [0, 1]), the paper's Table 2 (learning rate 3e-4,
    16 processes) and PPO (Schulman et al. 2017; Adam eps 1e-5 as in dcd and CleanRL).
    """

    lr: float = 3e-4
    """Adam learning rate of the generator (dcd PAIRED configs; the paper's Table 2)."""
    adam_eps: float = 1e-5
    """Adam epsilon (dcd --eps, CleanRL ppo_continuous_action)."""
    clip_coef: float = 0.2
    """PPO ratio clipping range epsilon (Schulman et al. 2017; dcd clip_param)."""
    epochs: int = 8
    """Passes over each full rollout per update (dcd adv_ppo_epoch in its PAIRED configs)."""
    minibatches: int = 1
    """Minibatches per epoch (dcd's default adv_num_mini_batch; 16 levels make one batch)."""
    rollout_size: int = 16
    """(level, regret) pairs collected per update (one level per process of 16, Table 2 / dcd)."""
    entropy_coef: float = 0.01
    """Entropy bonus coefficient (dcd adv_entropy_coef in its PAIRED configs)."""
    value_coef: float = 0.5
    """Value loss coefficient (dcd value_loss_coef; PPO paper c1)."""
    max_grad_norm: float = 0.5
    """Global gradient norm clip (dcd adv_max_grad_norm)."""
    normalize_rewards: bool = True
    """Divide rewards by their running std before the update (dcd adv_normalize_returns)."""
    normalize_advantages: bool = True
    """Standardise advantages over each rollout (dcd / CleanRL PPO)."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """Tanh MLP widths of the actor and of the critic (dcd MLPBase hidden_size 64, 2 layers)."""
    noise_dim: int = 10
    """Size of the uniform noise input z (dcd random_z_dim); 0 = state-independent mean."""
    init_log_std: float = 0.0
    """Initial log std of the pre-squash Gaussian (dcd DiagGaussian: zeros, i.e. std 1)."""
    squash: str = 'tanh'
    """Map of the Gaussian sample into the box: 'tanh' (dcd adversary) or 'clip' (CleanRL)."""

    def __post_init__(self) -> None:
        """Accept a list for hidden_sizes (YAML) and store it as a tuple."""
        if isinstance(self.hidden_sizes, list):
            self.hidden_sizes = tuple(self.hidden_sizes)

    def validate(self) -> 'PPOConfig':
        """Raise :class:`ConfigError` naming the field, the bad value and what is allowed."""
        check_fields(self, [(('lr', 'adam_eps', 'clip_coef', 'max_grad_norm'), FINITE_POSITIVE),
                            (('entropy_coef', 'value_coef'), FINITE_NON_NEGATIVE),
                            (('epochs', 'minibatches'), int_at_least(1)),
                            (('rollout_size',), int_at_least(2))])
        if self.minibatches > self.rollout_size:
            raise config_error(self, 'minibatches', f'an integer in [1, rollout_size = '
                                                    f'{self.rollout_size}]')
        check_fields(self, [(('normalize_rewards', 'normalize_advantages'), BOOL),
                            (('hidden_sizes',), SIZES)])
        if not is_int(self.noise_dim) or self.noise_dim < 0:
            raise config_error(self, 'noise_dim', 'an integer >= 0 (0 = no input)')
        if not is_number(self.init_log_std) or not LOG_STD_MIN <= self.init_log_std <= 2.0:
            raise config_error(self, 'init_log_std', f'a number in [{LOG_STD_MIN:g}, 2]')
        if self.squash not in SQUASHES:
            raise config_error(self, 'squash', ' or '.join(repr(s) for s in SQUASHES))
        return self

    def replace(self, **changes: Any) -> 'PPOConfig':
        """Return a validated copy with ``changes`` applied."""
        return dataclasses.replace(self, **changes).validate()


class GeneratorSample(NamedTuple):
    """One generated action and what PPO needs to learn from its reward later."""

    obs: torch.Tensor
    """Noise input z, shape (noise_dim,)."""
    raw: torch.Tensor
    """Pre-squash Gaussian sample, shape (action_dim,)."""
    log_prob: float
    """Log-probability of ``raw`` under the policy that sampled it."""
    value: float
    """Critic estimate V(z) at sampling time (normalised reward units)."""
    action: np.ndarray
    """The squashed action inside the box, float64."""

    def to_dict(self) -> dict[str, Any]:
        """Checkpointable form (tensors and floats only)."""
        return {'obs': self.obs, 'raw': self.raw, 'log_prob': self.log_prob,
                'value': self.value, 'action': torch.from_numpy(self.action.copy())}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> 'GeneratorSample':
        """Inverse of :meth:`to_dict`."""
        return cls(d['obs'], d['raw'], float(d['log_prob']), float(d['value']),
                   d['action'].numpy().astype(np.float64))


class _Bias(nn.Module):
    """A learnable vector that ignores its (empty) input: the state-independent head."""

    def __init__(self, out_dim: int):
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(out_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.bias.expand(x.shape[0], -1)


def _mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int, out_gain: float) -> nn.Module:
    """Tanh MLP with orthogonal init (CleanRL / dcd); a bias only when there is no input."""
    if in_dim == 0:
        return _Bias(out_dim)
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [_orthogonal(nn.Linear(in_dim, width), math.sqrt(2.0)), nn.Tanh()]
        in_dim = width
    layers.append(_orthogonal(nn.Linear(in_dim, out_dim), out_gain))
    return nn.Sequential(*layers)


def _orthogonal(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class _Policy(nn.Module):
    """Gaussian actor with state-independent log std, and a critic, over noise inputs."""

    def __init__(self, noise_dim: int, action_dim: int, config: PPOConfig):
        super().__init__()
        self.actor = _mlp(noise_dim, config.hidden_sizes, action_dim, 0.01)
        self.critic = _mlp(noise_dim, config.hidden_sizes, 1, 1.0)
        self.log_std = nn.Parameter(torch.full((action_dim,), float(config.init_log_std)))

    def forward(self, obs: torch.Tensor) -> tuple[Normal, torch.Tensor]:
        mean = self.actor(obs)
        std = self.log_std.clamp(min=LOG_STD_MIN).exp().expand_as(mean)
        return Normal(mean, std), self.critic(obs).squeeze(-1)


class PPOGenerator:
    """One-step PPO generator of actions in the box ``[low, high]^action_dim``."""

    def __init__(self, action_dim: int, config: PPOConfig | None = None, seed: int = 0,
                 low: float = 0.0, high: float = 1.0):
        """Build the policy and optimiser; all torch sampling uses a generator seeded ``seed``."""
        self.config = (config or PPOConfig()).validate()
        if not is_int(action_dim) or action_dim < 1:
            raise ConfigError(f'PPOGenerator action_dim = {action_dim!r}; allowed: an int >= 1')
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ConfigError(f'PPOGenerator box [{low!r}, {high!r}]; allowed: finite low < high')
        self.action_dim = action_dim
        self.low, self.high = float(low), float(high)
        self.torch_rng = torch.Generator().manual_seed(int(seed))
        with torch.random.fork_rng(devices=[]):  # seeded init, global RNG left untouched
            torch.manual_seed(int(seed))
            self.policy = _Policy(self.config.noise_dim, action_dim, self.config)
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=self.config.lr,
                                          eps=self.config.adam_eps)
        self.reward_stats = RunningMeanStd((), prior_count=1e-4)  # as SB3 / dcd
        self.updates = 0
        self._rollout: list[tuple[GeneratorSample, float]] = []
        probe_rng = torch.Generator().manual_seed(PROBE_SEED)
        self._probe_obs = torch.rand((PROBE_SAMPLES, self.config.noise_dim), generator=probe_rng)
        self._probe_eps = torch.randn((PROBE_SAMPLES, action_dim), generator=probe_rng)

    # -- acting ---------------------------------------------------------------------------
    def _noise(self, n: int) -> torch.Tensor:
        return torch.rand((n, self.config.noise_dim), generator=self.torch_rng)

    def squash(self, raw: torch.Tensor) -> torch.Tensor:
        """Map pre-squash values to the box: centre + half-width * tanh(raw) or clip(raw)."""
        unit = torch.tanh(raw) if self.config.squash == 'tanh' else raw.clamp(-1.0, 1.0)
        centre, half = (self.high + self.low) / 2.0, (self.high - self.low) / 2.0
        return centre + half * unit

    @torch.no_grad()
    def act(self) -> GeneratorSample:
        """Sample one action (a level in unit-cube or latent coordinates)."""
        obs = self._noise(1)
        dist, value = self.policy(obs)
        noise = torch.randn(dist.mean.shape, generator=self.torch_rng)
        raw = dist.mean + dist.stddev * noise
        log_prob = float(dist.log_prob(raw).sum(-1)[0])
        action = self.squash(raw)[0].double().numpy()
        return GeneratorSample(obs[0], raw[0], log_prob, float(value[0]),
                               np.clip(action, self.low, self.high))

    @torch.no_grad()
    def mean_action(self) -> np.ndarray:
        """Mean of the generated actions, estimated on fixed probes (for statistics, tests)."""
        dist, _ = self.policy(self._probe_obs)
        return self.squash(dist.mean + dist.stddev * self._probe_eps).mean(0).double().numpy()

    @torch.no_grad()
    def std(self) -> np.ndarray:
        """Standard deviation of the pre-squash Gaussian, per action dimension."""
        return self.policy.log_std.clamp(min=LOG_STD_MIN).exp().double().numpy()

    # -- learning -------------------------------------------------------------------------
    @property
    def pending(self) -> int:
        """(sample, reward) pairs collected towards the next update."""
        return len(self._rollout)

    def record(self, sample: GeneratorSample, reward: float) -> dict[str, float] | None:
        """Store a reward for ``sample`` (non-finite ones are dropped); update when full."""
        if not math.isfinite(reward):
            return None
        self._rollout.append((sample, float(reward)))
        if len(self._rollout) < self.config.rollout_size:
            return None
        return self.update()

    def update(self) -> dict[str, float]:
        """PPO update on the collected rollout (cleared afterwards); returns loss metrics."""
        cfg = self.config
        batch = self._rollout
        self._rollout = []
        obs = torch.stack([s.obs for s, _ in batch])
        raw = torch.stack([s.raw for s, _ in batch])
        old_log_prob = torch.tensor([s.log_prob for s, _ in batch])
        old_value = torch.tensor([s.value for s, _ in batch])
        rewards = torch.tensor([r for _, r in batch])
        targets = rewards
        if cfg.normalize_rewards:
            self.reward_stats.update(rewards.numpy())
            targets = rewards / float(self.reward_stats.std(1e-8))
        advantages = targets - old_value  # GAE of a one-step episode
        if cfg.normalize_advantages:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        sums: dict[str, float] = {}
        n = len(batch)
        for _ in range(cfg.epochs):
            order = torch.randperm(n, generator=self.torch_rng)
            for idx in torch.tensor_split(order, cfg.minibatches):
                metrics = self._minibatch_step(obs[idx], raw[idx], old_log_prob[idx],
                                               advantages[idx], targets[idx])
                for key, value in metrics.items():
                    sums[key] = sums.get(key, 0.0) + value
        self.updates += 1
        steps = cfg.epochs * cfg.minibatches
        out = {key: value / steps for key, value in sums.items()}
        out['reward_mean'] = float(rewards.mean())
        return out

    def _minibatch_step(self, obs: torch.Tensor, raw: torch.Tensor, old_log_prob: torch.Tensor,
                        advantages: torch.Tensor, targets: torch.Tensor) -> dict[str, float]:
        cfg = self.config
        dist, value = self.policy(obs)
        log_prob = dist.log_prob(raw).sum(-1)
        log_ratio = log_prob - old_log_prob
        ratio = log_ratio.exp()
        surrogate = torch.max(-advantages * ratio,
                              -advantages * ratio.clamp(1.0 - cfg.clip_coef, 1.0 + cfg.clip_coef))
        policy_loss = surrogate.mean()
        value_loss = 0.5 * (value - targets).pow(2).mean()
        entropy = dist.entropy().sum(-1).mean()
        loss = policy_loss + cfg.value_coef * value_loss - cfg.entropy_coef * entropy
        self.optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(self.policy.parameters(), cfg.max_grad_norm)
        self.optimizer.step()
        with torch.no_grad():
            approx_kl = ((ratio - 1.0) - log_ratio).mean()  # Schulman's k3 estimator
            clipped = ((ratio - 1.0).abs() > cfg.clip_coef).float().mean()
        return {'loss': loss.item(), 'policy_loss': policy_loss.item(),
                'value_loss': value_loss.item(), 'entropy': entropy.item(),
                'approx_kl': approx_kl.item(), 'clip_fraction': clipped.item()}

    # -- checkpoints ----------------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        """Tensors and python scalars only (``torch.load(weights_only=True)`` reads it)."""
        return {
            'action_dim': self.action_dim,
            'policy': dict(self.policy.state_dict()),
            'optimizer': self.optimizer.state_dict(),
            'torch_rng': self.torch_rng.get_state(),
            'reward_stats': [float(self.reward_stats.mean), float(self.reward_stats.var),
                             float(self.reward_stats.count)],
            'updates': self.updates,
            'rollout': [dict(s.to_dict(), reward=r) for s, r in self._rollout],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output."""
        if int(state['action_dim']) != self.action_dim:
            raise CheckpointError(f'generator checkpoint has action_dim {state["action_dim"]}, '
                                  f'this generator has {self.action_dim}')
        try:
            self.policy.load_state_dict(state['policy'])
        except RuntimeError as exc:
            raise CheckpointError(f'generator checkpoint does not match the network: {exc}'
                                  ) from None
        self.optimizer.load_state_dict(state['optimizer'])
        self.torch_rng.set_state(state['torch_rng'])
        mean, var, count = state['reward_stats']
        self.reward_stats.mean = np.asarray(float(mean), np.float64)
        self.reward_stats.var = np.asarray(float(var), np.float64)
        self.reward_stats.count = float(count)
        self.updates = int(state['updates'])
        self._rollout = [(GeneratorSample.from_dict(d), float(d['reward']))
                         for d in state['rollout']]
