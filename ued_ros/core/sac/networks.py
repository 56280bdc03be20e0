"""SAC networks: tanh-squashed Gaussian actor, twin Q critic, and a numpy actor for inference.

Conventions. The actor's Gaussian lives in pre-tanh space; ``u = tanh(x)`` is the *unit action*
in [-1, 1]^act_dim and ``a = action_bias + action_scale * u`` the env action in [low, high].
Log-probabilities are densities of the unit action (as in SB3 / softlearning, where the env is
action-normalised), so the entropy target ``-act_dim`` does not depend on the action range.
The critics also take unit actions, which keeps their inputs O(1) for any action range.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

__all__ = ['LOG_STD_MIN', 'LOG_STD_MAX', 'Actor', 'TwinQ', 'NumpyActor', 'mlp']

LOG_STD_MIN = -5.0
"""Lower bound of the actor's log standard deviation (CleanRL)."""
LOG_STD_MAX = 2.0
"""Upper bound of the actor's log standard deviation (CleanRL)."""
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def mlp(in_dim: int, hidden_sizes: tuple[int, ...], out_dim: int | None = None) -> nn.Sequential:
    """Return Linear-ReLU layers of ``hidden_sizes``, plus a final Linear to ``out_dim``."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden_sizes:
        layers += [nn.Linear(last, width), nn.ReLU()]
        last = width
    if out_dim is not None:
        layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


class Actor(nn.Module):
    """Tanh-squashed diagonal Gaussian policy with actions scaled to the env's [low, high]."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: tuple[int, ...],
                 action_low: np.ndarray, action_high: np.ndarray):
        super().__init__()
        low = np.asarray(action_low, np.float32).reshape(act_dim)
        high = np.asarray(action_high, np.float32).reshape(act_dim)
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
            raise ValueError(
                f'action bounds low={low.tolist()} high={high.tolist()}; allowed: finite '
                f'bounds with high > low in every dimension')
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.trunk = mlp(obs_dim, hidden_sizes)
        self.mean_head = nn.Linear(hidden_sizes[-1], act_dim)
        self.log_std_head = nn.Linear(hidden_sizes[-1], act_dim)
        self.register_buffer('action_scale', torch.from_numpy((high - low) / 2.0))
        self.register_buffer('action_bias', torch.from_numpy((high + low) / 2.0))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return the pre-tanh Gaussian mean and log std (bounded to [LOG_STD_MIN, MAX])."""
        h = self.trunk(obs)
        log_std = torch.tanh(self.log_std_head(h))
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (log_std + 1.0)
        return self.mean_head(h), log_std

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Draw reparameterised unit actions and their log densities ``log pi(u|s)``."""
        mean, log_std = self(obs)
        noise = torch.randn(mean.shape, generator=generator, device=mean.device,
                            dtype=mean.dtype)
        x = mean + log_std.exp() * noise
        # log N(x) - log|du/dx|, with log(1 - tanh(x)^2) = 2 (log 2 - x - softplus(-2x)).
        log_prob = (-0.5 * noise.pow(2) - log_std - _HALF_LOG_2PI
                    - 2.0 * (math.log(2.0) - x - F.softplus(-2.0 * x)))
        return torch.tanh(x), log_prob.sum(-1)

    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """Return the unit action ``tanh(mean)``."""
        return torch.tanh(self(obs)[0])

    def to_env(self, unit_action: torch.Tensor) -> torch.Tensor:
        """Map unit actions in [-1, 1] to env actions in [low, high]."""
        return self.action_bias + self.action_scale * unit_action

    def to_unit(self, env_action: torch.Tensor) -> torch.Tensor:
        """Map env actions in [low, high] to unit actions in [-1, 1]."""
        return (env_action - self.action_bias) / self.action_scale


class TwinQ(nn.Module):
    """Two independent Q(s, u) networks (clipped double Q learning)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: tuple[int, ...]):
        super().__init__()
        self.q1 = mlp(obs_dim + act_dim, hidden_sizes, 1)
        self.q2 = mlp(obs_dim + act_dim, hidden_sizes, 1)

    def forward(self, obs: torch.Tensor, unit_action: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(Q1, Q2)``, each of shape ``(batch,)``."""
        x = torch.cat([obs, unit_action], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)


class NumpyActor:
    """Numpy float32 copy of an :class:`Actor` for cheap no-grad inference at small batches.

    Call :meth:`sync` after the torch actor changed. Inputs are (already normalised)
    observations of shape ``(obs_dim,)`` or ``(n, obs_dim)``; outputs are env actions.
    """

    def __init__(self, actor: Actor | None = None):
        self.weights: list[np.ndarray] = []
        self.biases: list[np.ndarray] = []
        self.act_dim = 0
        if actor is not None:
            self.sync(actor)

    def sync(self, actor: Actor) -> None:
        """Copy the current weights of ``actor`` (transposed, float32, C-contiguous)."""
        with torch.no_grad():
            linears = [m for m in actor.trunk if isinstance(m, nn.Linear)]
            head_w = torch.cat([actor.mean_head.weight, actor.log_std_head.weight])
            head_b = torch.cat([actor.mean_head.bias, actor.log_std_head.bias])
            self.weights = [np.ascontiguousarray(m.weight.detach().cpu().numpy().T)
                            for m in linears] + [np.ascontiguousarray(head_w.cpu().numpy().T)]
            self.biases = [m.bias.detach().cpu().numpy().copy() for m in linears] + [
                head_b.cpu().numpy().copy()]
            self.scale = actor.action_scale.cpu().numpy().copy()
            self.bias = actor.action_bias.cpu().numpy().copy()
            self.low = (self.bias - self.scale).astype(np.float32)
            self.high = (self.bias + self.scale).astype(np.float32)
        self.act_dim = actor.act_dim

    def _heads(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the pre-tanh mean and the *raw* (unbounded) log std head outputs."""
        h = np.asarray(obs, np.float32)
        for w, b in zip(self.weights[:-1], self.biases[:-1]):
            h = np.maximum(h @ w + b, 0.0)
        out = h @ self.weights[-1] + self.biases[-1]
        return out[..., :self.act_dim], out[..., self.act_dim:]

    @staticmethod
    def _bounded(raw_log_std: np.ndarray) -> np.ndarray:
        return LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (np.tanh(raw_log_std) + 1.0)

    def _to_env(self, u: np.ndarray) -> np.ndarray:
        # The clip only removes float rounding past a bound (tanh may round to exactly 1).
        return np.clip(self.bias + self.scale * u, self.low, self.high).astype(np.float32)

    def act(self, obs: np.ndarray, deterministic: bool = True,
            rng: np.random.Generator | None = None) -> np.ndarray:
        """Return env actions: tanh(mean) scaled, or a squashed Gaussian sample with ``rng``."""
        if deterministic:
            return self._to_env(np.tanh(self._heads(obs)[0]))
        return self.sample(obs, rng)[0]

    def sample(self, obs: np.ndarray, rng: np.random.Generator | None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Return sampled env actions and ``log pi(u|s)`` of each (float64, shape ``(n,)``).

        The same draw as ``act(obs, False, rng)`` (one float32 standard normal per action
        dimension). The log density is the one of :meth:`Actor.sample`: of the *unit* action
        ``u = tanh(x)`` (the Gaussian density of ``x`` minus ``log(1 - tanh(x)^2)``, no
        action-scale term), computed from the noise, so exact even where ``tanh`` rounds to 1.
        """
        if rng is None:
            raise ValueError('NumpyActor.sample (act with deterministic=False) needs '
                             'rng=Generator; got rng=None')
        mean, raw = self._heads(obs)
        log_std = self._bounded(raw)
        noise = rng.standard_normal(mean.shape, dtype=np.float32)
        x = mean + np.exp(log_std) * noise
        actions = self._to_env(np.tanh(x))
        return actions, self._log_density(noise, log_std, x)

    def log_prob(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Return ``log pi(u|s)`` of given env ``actions`` (float64, shape ``(n,)`` or ``()``).

        Same convention as :meth:`Actor.sample`: ``u = (a - action_bias) / action_scale`` and
        ``x = atanh(u)``; the density of ``u``. ``|u|`` is clipped to ``1 - 1e-6`` first
        (``x`` within about +-7.25), so an action on a bound gets a finite, very low density.
        """
        mean, raw = self._heads(obs)
        log_std = self._bounded(raw).astype(np.float64)
        a = np.asarray(actions, np.float64).reshape(mean.shape)
        u = np.clip((a - self.bias) / self.scale, -1.0 + 1e-6, 1.0 - 1e-6)
        x = np.arctanh(u)
        noise = (x - mean) * np.exp(-log_std)
        return self._log_density(noise, log_std, x)

    @staticmethod
    def _log_density(noise: np.ndarray, log_std: np.ndarray, x: np.ndarray) -> np.ndarray:
        noise, log_std, x = (np.asarray(v, np.float64) for v in (noise, log_std, x))
        # log N(x) - log|du/dx|, with log(1 - tanh(x)^2) = 2 (log 2 - x - softplus(-2x)).
        per_dim = (-0.5 * noise ** 2 - log_std - _HALF_LOG_2PI
                   - 2.0 * (math.log(2.0) - x - np.logaddexp(0.0, -2.0 * x)))
        return per_dim.sum(-1)
