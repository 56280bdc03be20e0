"""Hyperparameters of the SAC student (defaults: the paper's Table 2 and Haarnoja et al. 2018)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ued_ros.core.errors import ConfigError
from ued_ros.core.scores import TD_FORMS
from ued_ros.core.validation import (BOOL, FINITE_POSITIVE, NON_NEGATIVE_INT, POSITIVE_INT, SIZES,
                                      check_fields, config_error, is_int, is_number)

__all__ = ['SACConfig', 'UPDATE_IMPLS', 'VALUE_SCORE_TDS']

UPDATE_IMPLS = ('fused', 'autograd')
"""Allowed values of :attr:`SACConfig.update_impl` (same arithmetic, see ``sac/fused.py``)."""
VALUE_SCORE_TDS = TD_FORMS
"""Allowed values of :attr:`SACConfig.value_score_td` (``scores.TD_FORMS``: soft, plain)."""


@dataclass
class SACConfig:
    """Soft actor-critic hyperparameters; plain types so YAML / ROS parameters can fill them."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor and of each of the twin critics."""
    actor_lr: float = 3e-4
    """Adam learning rate of the policy network."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin Q networks."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log(alpha) when autotune_alpha is true."""
    batch_size: int = 256
    """Transitions per gradient update, sampled uniformly with replacement from the buffer."""
    buffer_size: int = 1_000_000
    """Replay rows in total (split evenly over env slots; episode ends use one extra row)."""
    gamma: float = 0.99
    """Discount factor of the soft Bellman target."""
    tau: float = 0.005
    """Polyak factor of the target critics: target <- (1 - tau) target + tau online."""
    learning_starts: int = 5000
    """Stored env steps acted with uniform random actions before the policy is used."""
    update_interval: int = 16000
    """Stored env steps between update phases (1 with 1 update per phase = update every step)."""
    updates_per_interval: int = 16000
    """Gradient updates run in each update phase."""
    autotune_alpha: bool = True
    """Learn the entropy coefficient alpha so the policy entropy tracks target_entropy."""
    init_alpha: float = 1.0
    """Initial alpha (SB3 / CleanRL autotune start); the fixed alpha if autotune_alpha is false."""
    target_entropy: float | None = None
    """Entropy target of alpha autotuning; None means -act_dim (Haarnoja et al. 2018)."""
    normalize_obs: bool = True
    """Normalise observations with running mean / std (stats from stored transitions only)."""
    normalize_reward: bool = True
    """Divide rewards by the running std of the per-slot discounted return (VecNormalize)."""
    obs_clip: float = 10.0
    """Normalised observations are clipped to [-obs_clip, obs_clip]."""
    reward_clip: float = 10.0
    """Normalised rewards are clipped to [-reward_clip, reward_clip]."""
    value_samples: int = 4
    """Policy action samples per state for the V(s) = E[min Q - alpha log pi] estimate."""
    value_score_td: str = 'soft'
    """TD error of the PLR scores: soft (r - alpha log pi(a|s) + gamma V' - V, mean 0) or plain."""
    torch_threads: int = 1
    """torch.set_num_threads and numpy BLAS thread cap, set when the agent is built (process)."""
    update_threads: int = -1
    """torch threads of the updates (-1: auto, timed per phase or window; 0: torch_threads; N: in
    calls of several updates)."""
    critic_threads: int = 1
    """Threads of the fused update's twin-critic passes: 1, or 2 (Q2 beside Q1; policy.yaml)."""
    device: str = 'cpu'
    """Torch device of the networks and the update (cpu or cuda[:N])."""
    fused_adam: bool = True
    """Use the fused Adam kernel when this torch build supports it on the device."""
    update_impl: str = 'fused'
    """Gradient update code: fused (hand-written backward, preallocated) or autograd (reference)."""
    seed: int = 0
    """Seed of network initialisation, exploration noise and replay sampling."""

    def __post_init__(self) -> None:
        """Accept a list for hidden_sizes (YAML) and store it as a tuple."""
        if isinstance(self.hidden_sizes, list):
            self.hidden_sizes = tuple(self.hidden_sizes)

    def validate(self) -> SACConfig:
        """Raise :class:`ConfigError` naming the field, the bad value and what is allowed."""
        def bad(name: str, allowed: str) -> ConfigError:
            return config_error(self, name, allowed.removeprefix('allowed: '))

        check_fields(self, [
            (('hidden_sizes',), SIZES),
            (('actor_lr', 'critic_lr', 'alpha_lr', 'init_alpha', 'obs_clip', 'reward_clip'),
             FINITE_POSITIVE),
            (('batch_size', 'update_interval', 'value_samples', 'torch_threads'), POSITIVE_INT),
            (('learning_starts', 'updates_per_interval'), NON_NEGATIVE_INT)])
        if not is_int(self.update_threads) or self.update_threads < -1:
            raise bad('update_threads', 'allowed: an integer >= 0 (0: torch_threads) or -1 '
                      '(auto: timed in every update phase, sac/phase_threads.py)')
        if not is_int(self.critic_threads) or self.critic_threads not in (1, 2):
            raise bad('critic_threads', 'allowed: 1 or 2')
        if not is_int(self.buffer_size) or self.buffer_size < 2:
            raise bad('buffer_size', 'allowed: an integer >= 2 (>= 2 rows per env slot)')
        if not is_number(self.gamma) or not 0.0 <= self.gamma < 1.0:
            raise bad('gamma', 'allowed: a number in [0, 1)')
        if not is_number(self.tau) or not 0.0 < self.tau <= 1.0:
            raise bad('tau', 'allowed: a number in (0, 1]')
        if self.target_entropy is not None and (
                not is_number(self.target_entropy) or not math.isfinite(self.target_entropy)):
            raise bad('target_entropy', 'allowed: a finite number or null (= -act_dim)')
        check_fields(self, [(('autotune_alpha', 'normalize_obs', 'normalize_reward', 'fused_adam'),
                             BOOL)])
        if not isinstance(self.device, str) or not (
                self.device == 'cpu' or self.device.startswith(('cuda', 'mps', 'xpu'))):
            raise bad('device', "allowed: 'cpu', 'cuda', 'cuda:N' (or another torch device)")
        if self.update_impl not in UPDATE_IMPLS:
            raise bad('update_impl', f'allowed: one of {", ".join(UPDATE_IMPLS)}')
        if self.value_score_td not in VALUE_SCORE_TDS:
            raise bad('value_score_td', f'allowed: one of {", ".join(VALUE_SCORE_TDS)}')
        if not is_int(self.seed) or self.seed < 0:
            raise bad('seed', 'allowed: an integer >= 0')
        return self

    def replace(self, **changes: object) -> SACConfig:
        """Return a validated copy with ``changes`` applied."""
        return dataclasses.replace(self, **changes).validate()
