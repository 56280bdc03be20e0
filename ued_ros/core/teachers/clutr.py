"""CLUTR (Azad et al. 2023): PAIRED whose generator acts in a pretrained VAE latent space.

Before the curriculum starts, a small VAE (:mod:`ued_ros.core.teachers.vae`) is trained,
unsupervised, on random levels of the training box (unit-cube coordinates), or loaded from the
cache file of the same environment, parameter names, latent size, seed and VAE
hyperparameters. It then stays fixed. The PAIRED teacher's PPO generator outputs a latent
vector in ``[-latent_bound, latent_bound]^latent_dim`` in one step (CLUTR's contextual-bandit
teacher); the decoder's sigmoid output is the level in the unit cube, mapped to physical values
by :meth:`LevelSpace.from_unit`, so every decoded level lies inside the training box. Roles,
regret and learning (``learn=True``) are PAIRED's.

Latent size: by default equal to the number of varied parameters. A level here is a point of a
2-3 dimensional box with no lower-dimensional structure, so a smaller latent loses levels
(measured: held-out mean reconstruction error ~0.08 of the box width for 3 -> 2 against
~0.015 for 3 -> 3); what CLUTR contributes is the fixed, smooth, prior-shaped latent space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ued_ros.core.errors import CheckpointError
from ued_ros.core.levels import Level
from ued_ros.core.teachers.base import register
from ued_ros.core.teachers.paired import PairedConfig, PairedTeacher
from ued_ros.core.teachers.ppo import PPOConfig, PPOGenerator, config_error
from ued_ros.core.teachers.vae import VAEConfig, load_or_train_vae
from ued_ros.core.validation import is_number

__all__ = ['ClutrConfig', 'ClutrTeacher']


@dataclass
class ClutrConfig(VAEConfig, PairedConfig):
    """CLUTR: PAIRED's generator and regret fields, the VAE's ``vae_*`` fields, the cache."""

    latent_bound: float = 3.0
    """Generator actions lie in [-bound, bound] per latent dim (3 sigma of the VAE prior)."""
    cache_dir: str = ''
    """Directory of cached pretrained VAEs ('' = always pretrain, never cache)."""

    def __post_init__(self) -> None:
        """Normalise both parents' list fields (YAML) to tuples."""
        PPOConfig.__post_init__(self)
        VAEConfig.__post_init__(self)

    def validate(self) -> 'ClutrConfig':
        """Raise :class:`ConfigError` naming the field, the bad value and what is allowed."""
        PairedConfig.validate(self)
        VAEConfig.validate(self)
        bound = self.latent_bound
        if not is_number(bound) or not 0.0 < bound <= 10.0 or not math.isfinite(bound):
            raise config_error(self, 'latent_bound', 'a number in (0, 10]')
        if not isinstance(self.cache_dir, str):
            raise config_error(self, 'cache_dir', "a directory path string ('' = no cache)")
        return self


@register
class ClutrTeacher(PairedTeacher):
    """CLUTR: regret-maximising PPO teacher over a fixed, pretrained VAE latent space."""

    name = 'clutr'
    config_cls = ClutrConfig
    config: ClutrConfig
    origin = 'latent'

    @property
    def latent_dim(self) -> int:
        """Latent size (``vae_latent_dim``, or the number of varied parameters if 0)."""
        return self.config.vae_latent_dim or self.space.dim

    def _make_generator(self) -> PPOGenerator:
        """Pretrain the VAE first (the curriculum must not start before), then the generator."""
        self._pretrain_vae()
        bound = float(self.config.latent_bound)
        return PPOGenerator(self.latent_dim, self.config, self.seed, low=-bound, high=bound)

    def _pretrain_vae(self) -> None:
        key = {'env_id': self.space.env_id, 'params': list(self.space.varied)}
        self.vae, self.vae_metrics, self.vae_source = load_or_train_vae(
            self.space.dim, self.latent_dim, self.config, self.seed, self.config.cache_dir, key)
        self.vae.requires_grad_(False)

    def _action_to_level(self, action: np.ndarray) -> Level:
        """Decode a latent vector into a level inside the training box."""
        return self.space.from_unit(self.decode(action))

    @torch.no_grad()
    def decode(self, latent: np.ndarray) -> np.ndarray:
        """Unit-cube coordinates (in [0, 1]) of the level a latent vector stands for."""
        z = torch.as_tensor(np.asarray(latent, dtype=np.float32).reshape(1, -1))
        return self.vae.decode(z)[0].double().numpy()

    def stats(self) -> dict[str, float]:
        """PAIRED statistics plus the VAE's pretraining quality and where it came from."""
        out = super().stats()
        out['vae_recon_mae'] = float(self.vae_metrics.get('recon_mae', math.nan))
        out['vae_from_cache'] = float(self.vae_source == 'cache')
        return out

    def state_dict(self) -> dict[str, Any]:
        """PAIRED state plus the VAE weights (a resumed run decodes with the same manifold)."""
        state = super().state_dict()
        state['vae'] = dict(self.vae.state_dict())
        state['vae_metrics'] = dict(self.vae_metrics)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output, VAE weights included."""
        super().load_state_dict(state)
        try:
            self.vae.load_state_dict(state['vae'])
            self.vae_metrics = {k: float(v) for k, v in state['vae_metrics'].items()}
        except (KeyError, RuntimeError) as exc:
            raise CheckpointError(f'clutr checkpoint VAE does not match this config: {exc}'
                                  ) from None
