"""Running observation and reward normalisers (float64 statistics, checkpointable)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ['RunningMeanStd', 'ObsNormalizer', 'RewardNormalizer']


class RunningMeanStd:
    """Running mean and (population) variance, merged batch by batch (Chan et al. 1979).

    Before the first update the statistics are mean 0, var 1 and count ``prior_count``, so
    normalising is the identity. With ``prior_count`` 0 (the SAC normalisers) the statistics
    after updates equal ``np.mean`` / ``np.var`` of all samples seen; with ``prior_count`` > 0
    (the PPO generator's 1e-4, as SB3 / dcd) the prior mean 0 / var 1 counts as that many
    samples in the merge.
    """

    def __init__(self, shape: tuple[int, ...] = (), prior_count: float = 0):
        self.shape = tuple(shape)
        self.mean = np.zeros(self.shape, np.float64)
        self.var = np.ones(self.shape, np.float64)
        self.count: float = prior_count

    def update(self, batch: np.ndarray) -> None:
        """Merge a batch of samples of shape ``(n, *shape)`` into the statistics."""
        batch = np.asarray(batch, np.float64).reshape((-1,) + self.shape)
        n = batch.shape[0]
        if n == 0:
            return
        if n == 1:
            # One sample (one env slot per step): its mean is itself and its variance 0
            # (nan where it is not finite, as np.var), without np.var's passes over it.
            batch_mean = batch[0].copy()
            batch_var = np.square(batch_mean - batch_mean)
        else:
            batch_mean = np.asarray(batch.mean(axis=0))
            batch_var = np.asarray(batch.var(axis=0))
        if self.count == 0:
            self.mean, self.var, self.count = batch_mean, batch_var, n
            return
        total = self.count + n
        delta = batch_mean - self.mean
        m2 = self.var * self.count + batch_var * n + delta ** 2 * (self.count * n / total)
        self.mean = np.asarray(self.mean + delta * (n / total))
        self.var = np.asarray(m2 / total)
        self.count = total

    def state_dict(self) -> dict[str, Any]:
        """Return the statistics as tensors and a python count (int, or float with a prior)."""
        return {'mean': torch.from_numpy(np.array(self.mean, np.float64)),
                'var': torch.from_numpy(np.array(self.var, np.float64)),
                'count': _plain_count(self.count)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore statistics written by :meth:`state_dict`."""
        mean = np.asarray(state['mean'], np.float64)
        if mean.shape != self.shape:
            raise ValueError(
                f'RunningMeanStd shape {mean.shape} in the state does not match {self.shape}')
        self.mean = mean.copy()
        self.var = np.asarray(state['var'], np.float64).copy()
        self.count = _plain_count(state['count'])

    def std(self, eps: float = 0.0) -> np.ndarray:
        """Return ``sqrt(var + eps)``."""
        return np.sqrt(self.var + eps)


def _plain_count(count: float) -> float:
    """Return a sample count as a python int, or a float where a prior count makes it one."""
    return int(count) if float(count).is_integer() else float(count)


class ObsNormalizer:
    """Normalise observations to ``clip((x - mean) / sqrt(var + eps), -clip, clip)``."""

    def __init__(self, obs_dim: int, clip: float = 10.0, eps: float = 1e-8,
                 enabled: bool = True):
        self.rms = RunningMeanStd((obs_dim,))
        self.clip = float(clip)
        self.eps = float(eps)
        self.enabled = enabled
        self._refresh()

    def _refresh(self) -> None:
        # Cached float32 copies so normalising a batch-1 observation costs two numpy ops.
        self._mean32 = self.rms.mean.astype(np.float32)
        self._inv_std32 = (1.0 / np.sqrt(self.rms.var + self.eps)).astype(np.float32)
        self._torch_cache: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def update(self, obs: np.ndarray) -> None:
        """Add a batch ``(n, obs_dim)`` of raw observations to the statistics."""
        if self.enabled:
            self.rms.update(obs)
            self._refresh()

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """Return float32 normalised and clipped observations (unchanged if disabled)."""
        obs = np.asarray(obs, np.float32)
        if not self.enabled:
            return obs
        return np.clip((obs - self._mean32) * self._inv_std32, -self.clip, self.clip)

    def normalize_torch(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalise a float32 tensor on its own device with the current statistics."""
        if not self.enabled:
            return obs
        key = str(obs.device)
        if key not in self._torch_cache:
            self._torch_cache[key] = (torch.from_numpy(self._mean32).to(obs.device),
                                      torch.from_numpy(self._inv_std32).to(obs.device))
        mean, inv_std = self._torch_cache[key]
        return ((obs - mean) * inv_std).clamp_(-self.clip, self.clip)

    def state_dict(self) -> dict[str, Any]:
        """Return the running statistics (tensors / python scalars)."""
        return {'rms': self.rms.state_dict(), 'clip': self.clip, 'eps': self.eps,
                'enabled': self.enabled}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output."""
        self.rms.load_state_dict(state['rms'])
        self.clip = float(state['clip'])
        self.eps = float(state['eps'])
        self.enabled = bool(state['enabled'])
        self._refresh()


class RewardNormalizer:
    """Scale rewards by the running std of the discounted return, per env slot (VecNormalize).

    Every slot keeps its own discounted return accumulator ``ret = gamma * ret + r``; all
    accumulators feed one shared :class:`RunningMeanStd`. A slot's accumulator is reset to 0
    at its episode end. Rewards are scaled, never shifted: ``clip(r / scale(), -clip, clip)``.
    """

    def __init__(self, num_slots: int, gamma: float, clip: float = 10.0, eps: float = 1e-8,
                 enabled: bool = True):
        self.num_slots = int(num_slots)
        self.gamma = float(gamma)
        self.clip = float(clip)
        self.eps = float(eps)
        self.enabled = enabled
        self.rms = RunningMeanStd(())
        self.returns = np.zeros(self.num_slots, np.float64)

    def update(self, slots: np.ndarray | list[int], rewards: np.ndarray,
               episode_end: np.ndarray) -> None:
        """Accumulate one step of ``rewards`` for ``slots``; reset the slots whose episode ended.

        ``slots`` must not repeat an index within one call (one step per slot).
        """
        if not self.enabled:
            return
        slots = np.asarray(slots, np.int64).reshape(-1)
        if slots.size == 0:
            return
        rewards = np.asarray(rewards, np.float64).reshape(-1)
        ends = np.asarray(episode_end, bool).reshape(-1)
        ret = self.returns[slots] * self.gamma + rewards
        self.rms.update(ret)
        ret[ends] = 0.0
        self.returns[slots] = ret

    def reset(self, slots: np.ndarray | list[int] | None = None) -> None:
        """Zero the return accumulators of ``slots`` (all slots if None)."""
        if slots is None:
            self.returns[:] = 0.0
        else:
            self.returns[np.asarray(slots, np.int64)] = 0.0

    def scale(self) -> float:
        """Return the divisor ``sqrt(var + eps)`` (1.0 when disabled)."""
        if not self.enabled:
            return 1.0
        return float(np.sqrt(self.rms.var + self.eps))

    def normalize(self, rewards: np.ndarray) -> np.ndarray:
        """Return float32 scaled and clipped rewards (unchanged if disabled)."""
        rewards = np.asarray(rewards, np.float32)
        if not self.enabled:
            return rewards
        return np.clip(rewards / np.float32(self.scale()), -self.clip, self.clip)

    def normalize_torch(self, rewards: torch.Tensor) -> torch.Tensor:
        """Scale and clip a reward tensor with the current statistics."""
        if not self.enabled:
            return rewards
        return (rewards / self.scale()).clamp_(-self.clip, self.clip)

    def state_dict(self) -> dict[str, Any]:
        """Return statistics and per-slot accumulators (tensors / python scalars)."""
        return {'rms': self.rms.state_dict(), 'returns': torch.from_numpy(self.returns.copy()),
                'gamma': self.gamma, 'clip': self.clip, 'eps': self.eps,
                'enabled': self.enabled}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output; a different slot count resets the accumulators."""
        self.rms.load_state_dict(state['rms'])
        returns = np.asarray(state['returns'], np.float64)
        if returns.shape == self.returns.shape:
            self.returns = returns.copy()
        else:
            self.returns[:] = 0.0
        self.gamma = float(state['gamma'])
        self.clip = float(state['clip'])
        self.eps = float(state['eps'])
        self.enabled = bool(state['enabled'])
