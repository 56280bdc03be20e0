"""A small VAE over levels in unit-cube coordinates, pretrained for CLUTR (Azad et al. 2023).

CLUTR learns a latent task manifold *before* the curriculum starts, unsupervised, from random
levels, and keeps it fixed while its teacher searches the latent space. Here a level is a short
vector of continuous parameters in the unit cube of the training box, so the VAE is a tiny MLP
(Kingma and Welling 2013): the encoder gives q(z|x) = N(mu, diag(exp(logvar))), the decoder's
sigmoid output is the level back in the unit cube. The training data are fresh uniform samples
of the cube every step (random levels are free to draw, so no finite data set is kept).

Loss per level: sum of squared unit-cube errors + ``vae_kl_weight`` x KL(q(z|x) || N(0, I))
(a Gaussian decoder with a fixed variance; the KL weight trades reconstruction against a latent
space that matches the prior the teacher samples from).

The trained weights can be cached in a file keyed by everything that determines them
(:func:`load_or_train_vae`), so a restarted run reuses the same task manifold.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ued_ros.core.teachers.ppo import config_error
from ued_ros.core.validation import is_int, is_number

__all__ = ['VAEConfig', 'LevelVAE', 'train_vae', 'load_or_train_vae', 'vae_cache_path']

CACHE_FORMAT = 1
"""Version of the cache file layout; part of the cache key."""
EVAL_SAMPLES = 4096
"""Held-out random levels on which the reconstruction error is reported."""


@dataclass
class VAEConfig:
    """Hyperparameters of CLUTR's level VAE (fields prefixed ``vae_`` to flatten into CLUTR)."""

    vae_latent_dim: int = 0
    """Latent size; 0 = number of varied parameters (a box has no lower-dimensional manifold)."""
    vae_hidden_sizes: tuple[int, ...] = (32, 32)
    """ReLU MLP widths of the encoder and (mirrored) of the decoder."""
    vae_lr: float = 1e-3
    """Adam learning rate of the pretraining (Kingma and Ba 2015 default)."""
    vae_steps: int = 2000
    """Pretraining steps, each on fresh uniform random levels (held-out error ~0.013 of box)."""
    vae_batch_size: int = 256
    """Random levels per pretraining step."""
    vae_kl_weight: float = 0.01
    """Weight of KL(q(z|x) || N(0, I)) against the summed squared unit-cube error."""

    def __post_init__(self) -> None:
        """Accept a list for vae_hidden_sizes (YAML) and store it as a tuple."""
        if isinstance(self.vae_hidden_sizes, list):
            self.vae_hidden_sizes = tuple(self.vae_hidden_sizes)

    def validate(self) -> 'VAEConfig':
        """Raise :class:`ConfigError` naming the field, the bad value and what is allowed."""
        if not is_int(self.vae_latent_dim) or not 0 <= self.vae_latent_dim <= 64:
            raise config_error(self, 'vae_latent_dim', 'an integer in [0, 64] (0 = auto)')
        sizes = self.vae_hidden_sizes
        if (not isinstance(sizes, tuple) or not sizes
                or not all(is_int(h) and h > 0 for h in sizes)):
            raise config_error(self, 'vae_hidden_sizes', 'a non-empty list of positive integers')
        for name in ('vae_lr', 'vae_kl_weight'):
            value = getattr(self, name)
            if not is_number(value) or not 0 < value < math.inf:
                raise config_error(self, name, 'a finite number > 0')
        for name in ('vae_steps', 'vae_batch_size'):
            if not is_int(getattr(self, name)) or getattr(self, name) < 1:
                raise config_error(self, name, 'an integer >= 1')
        return self

    def vae_fields(self) -> dict[str, Any]:
        """Only the VAE hyperparameters (what, with the level space and seed, fixes the VAE)."""
        return {f.name: _plain(getattr(self, f.name)) for f in dataclasses.fields(VAEConfig)}


def _plain(value: Any) -> Any:
    return list(value) if isinstance(value, tuple) else value


def _relu_mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes, sizes[1:])):
        layers.append(nn.Linear(n_in, n_out))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class LevelVAE(nn.Module):
    """MLP VAE: unit-cube level (input_dim) <-> latent (latent_dim)."""

    def __init__(self, input_dim: int, latent_dim: int, hidden_sizes: tuple[int, ...]):
        """Encoder input -> hidden -> (mu, logvar); decoder latent -> reversed hidden -> input."""
        super().__init__()
        self.input_dim, self.latent_dim = input_dim, latent_dim
        self.hidden_sizes = tuple(hidden_sizes)
        self.encoder = _relu_mlp([input_dim, *hidden_sizes, 2 * latent_dim])
        self.decoder = _relu_mlp([latent_dim, *reversed(hidden_sizes), input_dim])

    def encode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance of q(z|x)."""
        mu, logvar = self.encoder(x).chunk(2, dim=-1)
        return mu, logvar.clamp(-20.0, 10.0)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Level in unit-cube coordinates (sigmoid output, inside [0, 1])."""
        return torch.sigmoid(self.decoder(z))

    def loss(self, x: torch.Tensor, eps: torch.Tensor,
             kl_weight: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(loss, summed squared error, KL) averaged over the batch; ``eps`` ~ N(0, I)."""
        mu, logvar = self.encode(x)
        z = mu + (0.5 * logvar).exp() * eps
        sq_err = (self.decode(z) - x).pow(2).sum(-1).mean()
        kl = (0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar).sum(-1)).mean()
        return sq_err + kl_weight * kl, sq_err, kl

    @torch.no_grad()
    def reconstruct(self, x: torch.Tensor) -> torch.Tensor:
        """Decode the posterior mean of each level."""
        return self.decode(self.encode(x)[0])


def train_vae(input_dim: int, latent_dim: int, config: VAEConfig,
              seed: int) -> tuple[LevelVAE, dict[str, float]]:
    """Pretrain a :class:`LevelVAE` on uniform random unit-cube levels (deterministic in seed).

    Returns the model (in eval mode) and metrics: final ``loss``, ``kl``, and the held-out
    ``recon_mae`` / ``recon_max_error`` of posterior-mean reconstructions.
    """
    rng = torch.Generator().manual_seed(int(seed))
    with torch.random.fork_rng(devices=[]):  # seeded init, global RNG left untouched
        torch.manual_seed(int(seed))
        vae = LevelVAE(input_dim, latent_dim, config.vae_hidden_sizes)
    optimizer = torch.optim.Adam(vae.parameters(), lr=config.vae_lr)
    shape = (config.vae_batch_size, input_dim)
    loss = kl = torch.zeros(())
    for _ in range(config.vae_steps):
        x = torch.rand(shape, generator=rng)
        eps = torch.randn((config.vae_batch_size, latent_dim), generator=rng)
        loss, _, kl = vae.loss(x, eps, config.vae_kl_weight)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    vae.eval()
    held_out = torch.rand((EVAL_SAMPLES, input_dim), generator=rng)
    error = (vae.reconstruct(held_out) - held_out).abs()
    return vae, {'loss': loss.item(), 'kl': kl.item(), 'recon_mae': error.mean().item(),
                 'recon_max_error': error.max().item()}


def vae_cache_path(cache_dir: str | os.PathLike, key: dict[str, Any]) -> Path:
    """Cache file of the VAE described by ``key`` (a JSON-able dict) under ``cache_dir``."""
    digest = hashlib.sha256(_key_json(key).encode()).hexdigest()[:16]
    env = ''.join(c if c.isalnum() or c in '-_.' else '_' for c in str(key.get('env_id', 'env')))
    return Path(cache_dir).expanduser() / f'clutr_vae-{env}-{digest}.pt'


def _key_json(key: dict[str, Any]) -> str:
    return json.dumps(dict(key, cache_format=CACHE_FORMAT), sort_keys=True)


def load_or_train_vae(input_dim: int, latent_dim: int, config: VAEConfig, seed: int,
                      cache_dir: str | os.PathLike | None,
                      key: dict[str, Any]) -> tuple[LevelVAE, dict[str, float], str]:
    """The VAE from the cache file of ``key`` if present and valid, else trained (and cached).

    ``key`` must hold everything else that determines the VAE (env id, parameter names); the
    dims, seed and VAE hyperparameters are added here. Returns (vae, metrics, source) with
    source 'cache' or 'trained'. A missing, unreadable or mismatching file is (re)written
    atomically; ``cache_dir`` None or '' disables caching.
    """
    key = dict(key, input_dim=input_dim, latent_dim=latent_dim, seed=int(seed),
               **config.vae_fields())
    path = vae_cache_path(cache_dir, key) if cache_dir else None
    if path is not None:
        cached = _load_cached(path, key, input_dim, latent_dim, config)
        if cached is not None:
            return cached[0], cached[1], 'cache'
    vae, metrics = train_vae(input_dim, latent_dim, config, seed)
    if path is not None:
        _save_atomic(path, {'key': _key_json(key), 'model': dict(vae.state_dict()),
                            'metrics': metrics})
    return vae, metrics, 'trained'


def _load_cached(path: Path, key: dict[str, Any], input_dim: int, latent_dim: int,
                 config: VAEConfig) -> tuple[LevelVAE, dict[str, float]] | None:
    if not path.is_file():
        return None
    try:
        blob = torch.load(path, weights_only=True)
        if blob.get('key') != _key_json(key):
            return None
        vae = LevelVAE(input_dim, latent_dim, config.vae_hidden_sizes)
        vae.load_state_dict(blob['model'])
    except Exception as exc:  # noqa: BLE001 - any unreadable cache file is retrained, and said
        logging.getLogger(__name__).warning(
            'VAE cache %s is unreadable (%s: %s); pretraining the VAE again and rewriting it',
            path, type(exc).__name__, exc)
        return None
    vae.eval()
    return vae, {k: float(v) for k, v in blob.get('metrics', {}).items()}


def _save_atomic(path: Path, blob: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name, suffix='.tmp', dir=path.parent)
    os.close(fd)
    try:
        torch.save(blob, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
