"""The SAC student: acting, value estimates, transition intake and the gradient update.

Collection and learning are separate (as in SB3): :meth:`SACAgent.observe` stores transitions
and returns how many gradient updates the :class:`UpdateSchedule` says are now due; the caller
runs them with :meth:`SACAgent.update`. The whole update is in one readable method (CleanRL).

Scales. Observations are normalised inside the agent (callers pass raw observations). The
critics learn on rewards divided by :meth:`SACAgent.reward_scale` (and clipped), so Q values
and :meth:`SACAgent.value` are in that *normalised reward scale*; multiply by
``reward_scale()`` for an approximate raw-return scale.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from typing import Any

import numpy as np
import torch
from torch.nn import functional as F

from ued_ros.core.errors import CheckpointError, ConfigError
from ued_ros.core.sac.config import SACConfig
from ued_ros.core.sac.fused import FusedUpdate, lerp_all_, limit_blas_threads, make_adam
from ued_ros.core.sac.networks import Actor, NumpyActor, TwinQ
from ued_ros.core.sac.normalize import ObsNormalizer, RewardNormalizer
from ued_ros.core.sac.phase_threads import AUTO, AutoThreads, idle_seconds, usable_cores
from ued_ros.core.sac.replay import Batch, ReplayBuffer

__all__ = ['CHECKPOINT_FORMAT', 'METRIC_KEYS', 'NonFiniteLossError', 'SACAgent', 'UpdateSchedule',
           'soft_td_target']

CHECKPOINT_FORMAT = 'ued_ros.sac/1'
"""Value of ``state_dict()['format']``."""

METRIC_KEYS = ('train/critic_loss', 'train/actor_loss', 'train/alpha_loss', 'train/alpha',
               'train/entropy', 'train/q_mean', 'train/update_threads')
"""Keys of the dict returned by :meth:`SACAgent.update` (always all present;
``train/update_threads``: the torch threads the updates ran on, averaged over them)."""


class NonFiniteLossError(FloatingPointError):
    """A loss became NaN or Inf; raised before the optimiser step that would apply it."""

    def __init__(self, metric: str, value: float, update: int):
        self.metric = metric
        self.value = value
        self.update = update
        super().__init__(
            f'{metric} = {value} at gradient update {update}; allowed: a finite loss. The '
            f'optimiser step for it was skipped (the weights are those before this loss).')


def soft_td_target(rewards: torch.Tensor, terminated: torch.Tensor, next_q: torch.Tensor,
                   next_log_prob: torch.Tensor, gamma: float, alpha: float) -> torch.Tensor:
    """Soft Bellman target ``r + gamma (1 - terminated) (Q'(s', a') - alpha log pi(a'|s'))``.

    ``terminated`` is 1.0 only for true terminal states; a time-limit truncation is 0.0 so the
    target bootstraps through it. ``next_q`` is the min of the twin target critics.
    """
    return rewards + gamma * (1.0 - terminated) * (next_q - alpha * next_log_prob)


class UpdateSchedule:
    """Count env steps and say how many gradient updates are due.

    An update phase of ``updates_per_interval`` updates is due whenever the step count reaches
    a multiple of ``update_interval`` that is at least ``learning_starts``. Interval 1 with 1
    update per phase is CleanRL's update-every-step; 16000 / 16000 is the paper's schedule.
    """

    def __init__(self, learning_starts: int, update_interval: int, updates_per_interval: int,
                 steps: int = 0):
        if update_interval <= 0:
            raise ValueError(f'UpdateSchedule update_interval = {update_interval!r}; allowed: > 0')
        self.learning_starts = int(learning_starts)
        self.update_interval = int(update_interval)
        self.updates_per_interval = int(updates_per_interval)
        self.steps = int(steps)

    def _phases(self, steps: int) -> int:
        first = max(self.learning_starts, 1)
        return max(0, steps // self.update_interval - (first - 1) // self.update_interval)

    def advance(self, num_steps: int = 1) -> int:
        """Count ``num_steps`` more env steps; return the gradient updates that became due."""
        before = self._phases(self.steps)
        self.steps += int(num_steps)
        return (self._phases(self.steps) - before) * self.updates_per_interval

    @property
    def warmup(self) -> bool:
        """True while fewer than ``learning_starts`` steps were counted (act randomly)."""
        return self.steps < self.learning_starts

    def state_dict(self) -> dict[str, int]:
        """Return the step counter and settings as python ints."""
        return {'steps': self.steps, 'learning_starts': self.learning_starts,
                'update_interval': self.update_interval,
                'updates_per_interval': self.updates_per_interval}

    def load_state_dict(self, state: dict[str, int]) -> None:
        """Restore the step counter (the settings stay those of the current config)."""
        self.steps = int(state['steps'])


class SACAgent:
    """Soft actor-critic with twin critics, alpha autotuning, normalisers and replay.

    ``num_slots`` is the number of env slots whose transitions arrive through :meth:`observe`
    (one replay sub-ring and one reward-return accumulator each).
    """

    def __init__(self, obs_dim: int, action_low: np.ndarray, action_high: np.ndarray,
                 config: SACConfig | None = None, num_slots: int = 1):
        config = copy.deepcopy(config) if config is not None else SACConfig()
        config.validate()
        if num_slots < 1:
            raise ConfigError(f'SACAgent num_slots = {num_slots!r} is not allowed; allowed: >= 1')
        if config.buffer_size // num_slots < 2:
            raise ConfigError(
                f'SACConfig.buffer_size = {config.buffer_size!r} is not allowed for '
                f'{num_slots} slots; allowed: >= 2 * num_slots = {2 * num_slots}')
        self.config = config
        self.obs_dim = int(obs_dim)
        self.action_low = np.asarray(action_low, np.float32).reshape(-1).copy()
        self.action_high = np.asarray(action_high, np.float32).reshape(-1).copy()
        if self.action_low.shape != self.action_high.shape:
            raise ValueError(f'action_low shape {self.action_low.shape} differs from '
                             f'action_high shape {self.action_high.shape}')
        self.act_dim = int(self.action_low.size)
        self.num_slots = int(num_slots)
        self.device = torch.device(config.device)
        torch.set_num_threads(config.torch_threads)
        self.fallbacks: list[str] = []
        """What this agent runs other than configured (no fused Adam kernel, ...), one per line."""
        limit_blas_threads(config.torch_threads, self.fallbacks)
        if config.critic_threads != 1 and config.update_impl != 'fused':
            self.fallbacks.append(
                f'critic_threads {config.critic_threads} has no effect with update_impl '
                f'{config.update_impl!r}: the twin critics run on two threads in the fused '
                'update only; this update runs on one')

        # Initialise the weights from the config seed without touching torch's global RNG.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            self.actor = Actor(self.obs_dim, self.act_dim, config.hidden_sizes,
                               self.action_low, self.action_high).to(self.device)
            self.critic = TwinQ(self.obs_dim, self.act_dim, config.hidden_sizes).to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.numpy_actor = NumpyActor(self.actor)

        self.actor_opt = make_adam(list(self.actor.parameters()), config.actor_lr,
                                   config.fused_adam, self.fallbacks)
        self.critic_opt = make_adam(list(self.critic.parameters()), config.critic_lr,
                                    config.fused_adam, self.fallbacks)
        self.log_alpha = torch.tensor(math.log(config.init_alpha), device=self.device,
                                      requires_grad=config.autotune_alpha)
        self.alpha_opt = (make_adam([self.log_alpha], config.alpha_lr, config.fused_adam,
                                    self.fallbacks) if config.autotune_alpha else None)
        self.alpha = float(config.init_alpha)
        self.target_entropy = float(config.target_entropy if config.target_entropy is not None
                                    else -self.act_dim)

        self.obs_norm = ObsNormalizer(self.obs_dim, config.obs_clip,
                                      enabled=config.normalize_obs)
        self.reward_norm = RewardNormalizer(self.num_slots, config.gamma, config.reward_clip,
                                            enabled=config.normalize_reward)
        self.replay = ReplayBuffer(config.buffer_size, self.obs_dim, self.act_dim,
                                   self.num_slots)
        self.schedule = UpdateSchedule(config.learning_starts, config.update_interval,
                                       config.updates_per_interval)

        # Independent random streams, so that acting or value queries never shift the updates.
        seeds = np.random.SeedSequence(config.seed).spawn(4)
        self.act_rng = np.random.default_rng(seeds[0])
        self.sample_rng = np.random.default_rng(seeds[1])
        self.update_gen = torch.Generator(device=self.device)
        self.update_gen.manual_seed(int(seeds[2].generate_state(1)[0]))
        self.value_gen = torch.Generator(device=self.device)
        self.value_gen.manual_seed(int(seeds[3].generate_state(1)[0]))

        self._critic_params = list(self.critic.parameters())
        self._target_params = list(self.critic_target.parameters())
        self._fused: FusedUpdate | None = None  # buffers of update_impl='fused'
        self._screen_mats: list[torch.Tensor] | None = None  # of update_threads -1's screen
        self._screen_out: dict[int, torch.Tensor] = {}  # its product at each thread count
        self._bits_checked = False  # whether updates at auto's more threads were compared
        # More threads only for updates on the CPU (elsewhere they would time the wrong thing).
        more = min(usable_cores(), 4) if self.device.type == 'cpu' else config.torch_threads
        self.auto_threads = AutoThreads(config.torch_threads, more, screen=self._screen_matmul,
                                        idle=idle_seconds if self.device.type == 'cpu' else None)
        """The thread choice of ``update_threads: -1`` (its ``last`` phase: threads, probes)."""
        self.env_steps = 0  # env steps passed to observe(), stored or not
        self.num_updates = 0  # gradient updates run so far

    # ----------------------------------------------------------------------------- acting
    @property
    def in_warmup(self) -> bool:
        """True before ``learning_starts`` stored steps: pass ``random=agent.in_warmup``."""
        return self.schedule.warmup

    @property
    def fused_adam_active(self) -> bool:
        """Whether the critic optimiser really uses the fused Adam kernel."""
        return bool(self.critic_opt.param_groups[0].get('fused'))

    def _obs_batch(self, obs: np.ndarray) -> tuple[np.ndarray, bool]:
        obs = np.asarray(obs, np.float32)
        if obs.shape[-1:] != (self.obs_dim,) or obs.ndim > 2:
            raise ValueError(f'observation shape {obs.shape}; allowed: ({self.obs_dim},) or '
                             f'(n, {self.obs_dim})')
        return obs.reshape(-1, self.obs_dim), obs.ndim == 1

    def act(self, obs: np.ndarray, deterministic: bool = False,
            random: bool = False) -> np.ndarray:
        """Return env actions in [low, high] for raw observations (obs_dim,) or (n, obs_dim).

        ``random=True`` draws uniform actions in [low, high] (warm-up exploration); otherwise
        the policy's mean action (``deterministic``) or a sample from it is returned.
        """
        batch, single = self._obs_batch(obs)
        if random:
            actions = self._uniform(batch.shape[0])
        else:
            actions = self.numpy_actor.act(self.obs_norm.normalize(batch), deterministic,
                                           self.act_rng)
        return actions[0] if single else actions

    def _uniform(self, n: int) -> np.ndarray:
        return self.act_rng.uniform(self.action_low, self.action_high,
                                    size=(n, self.act_dim)).astype(np.float32)

    def act_with_log_prob(self, obs: np.ndarray, random: bool = False
                          ) -> tuple[np.ndarray, np.ndarray]:
        """Return sampled env actions and ``log pi(u|s)`` of each under the current policy.

        The actions are exactly those of ``act(obs, random=random)`` (same random draws).
        ``log pi`` is the density of the unit action as in :meth:`Actor.sample` (tanh
        Jacobian included, no action-scale term), float64, shape ``(n,)`` (``()`` for one
        observation): what the soft TD error of the PLR scores needs.

        Warm-up rule (``random=True``): the log density *of the uniform action under the
        current policy*, computed from the stored action (:meth:`NumpyActor.log_prob`), not
        the uniform density ``-act_dim log 2``. For any action ``a`` the soft TD error is the
        critic's Bellman residual ``r + gamma V(s') - Q(s, a)`` (mean 0 whichever action was
        taken) plus the soft advantage ``Q(s, a) - alpha log pi(a|s) - V(s)`` of the policy
        whose V is used. That advantage has mean 0 over the policy's actions and is 0 for
        *every* action at the max-entropy optimum (``pi ~ exp(Q / alpha)``), so a random action
        adds only what the policy has still to learn about it; the uniform density would add a
        constant ``alpha act_dim log 2`` unrelated to the policy.
        """
        batch, single = self._obs_batch(obs)
        normed = self.obs_norm.normalize(batch)
        if random:
            actions = self._uniform(batch.shape[0])
            log_prob = self.numpy_actor.log_prob(normed, actions)
        else:
            actions, log_prob = self.numpy_actor.sample(normed, self.act_rng)
        return (actions[0], log_prob[0]) if single else (actions, log_prob)

    def value(self, obs: np.ndarray) -> np.ndarray:
        """Return ``V(s) = E_{u~pi}[min(Q1, Q2)(s, u) - alpha log pi(u|s)]`` per observation.

        Estimated with ``config.value_samples`` policy samples per state, in the normalised
        reward scale (multiply by :meth:`reward_scale` for the raw scale). Float64, shape
        ``(n,)`` (a float array of shape ``()`` for a single observation).
        """
        batch, single = self._obs_batch(obs)
        k = self.config.value_samples
        with torch.no_grad():
            o = self.obs_norm.normalize_torch(torch.from_numpy(batch).to(self.device))
            o = o.repeat_interleave(k, dim=0)
            u, log_prob = self.actor.sample(o, self.value_gen)
            q1, q2 = self.critic(o, u)
            v = (torch.min(q1, q2) - self.alpha * log_prob).view(-1, k).mean(dim=1)
        out = v.double().cpu().numpy()
        return out[0] if single else out

    def reward_scale(self) -> float:
        """Return the divisor of rewards (raw value ~= normalised value * reward_scale())."""
        return self.reward_norm.scale()

    # ----------------------------------------------------------------------------- intake
    def observe(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray,
                next_obs: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
                learn: np.ndarray | None = None, slots: np.ndarray | None = None) -> int:
        """Take one env step of several slots; return the gradient updates now due.

        Row i of every array is slot ``slots[i]`` (default: row i is slot i). ``next_obs`` is
        the true next observation (``final_obs`` where the episode ended). Rows with
        ``learn`` false (no-gradient levels) are not stored and do not update the normaliser
        statistics; they still count in :attr:`env_steps`. The update schedule and the warm-up
        count stored steps only.
        """
        obs = np.asarray(obs, np.float32).reshape(-1, self.obs_dim)
        n = obs.shape[0]
        slots = np.arange(n) if slots is None else np.asarray(slots, np.int64).reshape(n)
        terminated = np.asarray(terminated, bool).reshape(n)
        ends = terminated | np.asarray(truncated, bool).reshape(n)
        learn = np.ones(n, bool) if learn is None else np.asarray(learn, bool).reshape(n)
        self.env_steps += n
        for slot in slots[~learn]:
            self.replay.close(int(slot))
        self.reward_norm.reset(slots[~learn & ends])
        if not learn.any():
            return 0
        if not learn.all():
            idx = np.flatnonzero(learn)
            obs, slots, terminated, ends = obs[idx], slots[idx], terminated[idx], ends[idx]
            actions, rewards = np.asarray(actions)[idx], np.asarray(rewards)[idx]
            next_obs = np.asarray(next_obs)[idx]
        actions = np.asarray(actions, np.float32).reshape(-1, self.act_dim)
        rewards = np.asarray(rewards, np.float64).reshape(-1)
        next_obs = np.asarray(next_obs, np.float32).reshape(-1, self.obs_dim)
        self.obs_norm.update(obs)
        self.reward_norm.update(slots, rewards, ends)
        self.replay.add_batch(slots, obs, actions, rewards, next_obs, terminated, ends)
        return self.schedule.advance(slots.size)

    # ----------------------------------------------------------------------------- update
    def _prepare(self, batch: Batch) -> Batch:
        """Normalise a raw replay batch (obs, rewards) and map actions to unit actions."""
        return Batch(obs=self.obs_norm.normalize_torch(batch.obs),
                     actions=self.actor.to_unit(batch.actions).clamp_(-1.0, 1.0),
                     rewards=self.reward_norm.normalize_torch(batch.rewards),
                     next_obs=self.obs_norm.normalize_torch(batch.next_obs),
                     terminated=batch.terminated)

    def _checked(self, name: str, loss: torch.Tensor) -> float:
        return self._finite(name, loss.item())

    def _finite(self, name: str, value: float) -> float:
        if not math.isfinite(value):
            raise NonFiniteLossError(name, value, self.num_updates + 1)
        return value

    def update(self, num_updates: int = 1) -> dict[str, float]:
        """Run ``num_updates`` gradient updates; return metrics averaged over them.

        Keys are :data:`METRIC_KEYS`. Raises :class:`NonFiniteLossError` on a NaN/Inf loss.
        """
        sums = dict.fromkeys(METRIC_KEYS, 0.0)
        if num_updates <= 0:
            return sums
        step = self._fused_update if self.config.update_impl == 'fused' else self._autograd_update
        threads = self.config.update_threads
        before = torch.get_num_threads()

        def run(n: int, k: int) -> None:
            if k != torch.get_num_threads():
                torch.set_num_threads(k)
            self._updates(n, step, sums)
            sums['train/update_threads'] += k * n

        try:
            if threads == AUTO:
                rest = num_updates
                if self.num_updates == 0:  # the first update builds buffers: not a timing
                    run(1, before)
                    rest -= 1
                if rest >= self.auto_threads.min_phase:
                    self.auto_threads.run(rest, run)
                elif rest:  # one update per env step: a cycle of a window of such calls
                    self.auto_threads.cycle(rest, run)
            else:
                run(num_updates, threads if num_updates > 1 and threads > 0 else before)
        finally:
            if torch.get_num_threads() != before:
                torch.set_num_threads(before)
        self.numpy_actor.sync(self.actor)
        return {k: v / num_updates for k, v in sums.items()}

    def _screen_matmul(self, threads: int) -> float:
        """Seconds of the update's main matmul (batch x hidden by hidden x hidden) at
        ``threads``, the fastest of 3 (:class:`AutoThreads`' screen)."""
        if self._screen_mats is None:
            b, h = self.config.batch_size, self.config.hidden_sizes[0]
            gen = torch.Generator().manual_seed(0)  # neither torch's global nor an update RNG
            self._screen_mats = [torch.randn(b, h, generator=gen),
                                 torch.randn(h, h, generator=gen), torch.empty(b, h)]
        x, w, out = self._screen_mats
        torch.set_num_threads(threads)
        best = math.inf
        for _ in range(3):
            t = time.perf_counter()
            torch.mm(x, w, out=out)
            best = min(best, time.perf_counter() - t)
        # The choice must not change the result: a matmul whose bits depend on the threads
        # (a kernel that splits its sums by thread) turns auto off for this agent.
        # (Checked as soon as both thread counts ran once, whichever ran first.)
        if threads not in self._screen_out:
            self._screen_out[threads] = out.clone()
        auto = self.auto_threads
        ref, other = self._screen_out.get(auto.base), self._screen_out.get(auto.more)
        if (ref is not None and other is not None and auto.more != auto.base
                and not torch.equal(ref, other)):
            self._threads_change_bits(f'the update\'s matmul at {auto.more} threads differs '
                                      f'from {auto.base}')
        elif threads == auto.more != auto.base and not self._bits_checked:
            # Then whole updates (every product and sum of this agent's shapes), once.
            self._bits_checked = True
            if not torch.equal(self._update_bits(auto.base), self._update_bits(auto.more)):
                self._threads_change_bits(f'updates at {auto.more} threads differ from '
                                          f'{auto.base}')
        return best

    def _threads_change_bits(self, what: str) -> None:
        """Turn auto's more threads off: ``what`` differs between thread counts here."""
        auto = self.auto_threads
        self.fallbacks.append(
            f'update_threads -1 (auto): {what} in its last bits on this machine; updates stay '
            f'at {auto.base} thread(s) so that a run does not depend on the machine\'s load '
            '(set update_threads to a number to choose)')
        auto.more = auto.base

    def _update_bits(self, threads: int) -> torch.Tensor:
        """The weights after two updates at ``threads`` of a fresh agent of this one's
        networks, batch size and update implementation, on a replay of random transitions
        (the same at every call): what must not depend on the threads."""
        before = torch.get_num_threads()
        cfg = self.config.replace(update_threads=0, learning_starts=0,
                                  buffer_size=2 * self.config.batch_size)
        try:
            probe = SACAgent(self.obs_dim, self.action_low, self.action_high, cfg)
            rng = np.random.default_rng(0)
            obs = rng.standard_normal((1, self.obs_dim))
            for t in range(cfg.batch_size + 1):
                nxt = rng.standard_normal((1, self.obs_dim))
                probe.observe(obs, rng.uniform(self.action_low, self.action_high)[None],
                              rng.standard_normal(1), nxt, [t % 7 == 6], [t % 11 == 10])
                obs = nxt
            torch.set_num_threads(threads)
            probe.update(2)
            return torch.cat([p.detach().flatten() for p in
                              [*probe.actor.parameters(), *probe.critic.parameters()]])
        finally:
            torch.set_num_threads(before)

    def _updates(self, num_updates: int, step: Any, sums: dict[str, float]) -> None:
        for _ in range(num_updates):
            b = self._prepare(self.replay.sample(self.config.batch_size, self.sample_rng,
                                                 self.device))
            step(b, sums)
            with torch.no_grad():
                # One multi-tensor op instead of one lerp_ per parameter (same arithmetic).
                lerp_all_(self._target_params, self._critic_params, self.config.tau)
            sums['train/alpha'] += self.alpha
            self.num_updates += 1

    def _autograd_update(self, b: Batch, sums: dict[str, float]) -> None:
        """One update with modules and ``loss.backward()`` (the readable reference)."""
        cfg = self.config
        # Critic: regress both Q heads on the clipped double-Q soft target.
        with torch.no_grad():
            next_u, next_log_prob = self.actor.sample(b.next_obs, self.update_gen)
            tq1, tq2 = self.critic_target(b.next_obs, next_u)
            target = soft_td_target(b.rewards, b.terminated, torch.min(tq1, tq2),
                                    next_log_prob, cfg.gamma, self.alpha)
        q1, q2 = self.critic(b.obs, b.actions)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        sums['train/critic_loss'] += self._checked('train/critic_loss', critic_loss)
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.critic_opt.step()

        # Actor: maximise E[min Q(s, u) - alpha log pi(u|s)] (critic weights frozen).
        self.critic.requires_grad_(False)
        u, log_prob = self.actor.sample(b.obs, self.update_gen)
        pq1, pq2 = self.critic(b.obs, u)
        actor_loss = (self.alpha * log_prob - torch.min(pq1, pq2)).mean()
        self.critic.requires_grad_(True)
        sums['train/actor_loss'] += self._checked('train/actor_loss', actor_loss)
        self.actor_opt.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.actor_opt.step()

        # Temperature: move log alpha so the entropy tracks the target.
        if self.alpha_opt is not None:
            alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
            sums['train/alpha_loss'] += self._checked('train/alpha_loss', alpha_loss)
            self.alpha_opt.zero_grad(set_to_none=True)
            alpha_loss.backward()
            self.alpha_opt.step()
            self.alpha = self.log_alpha.exp().item()
        with torch.no_grad():
            sums['train/entropy'] -= log_prob.mean().item()
            sums['train/q_mean'] += 0.5 * (q1.mean() + q2.mean()).item()

    def _fused_update(self, b: Batch, sums: dict[str, float]) -> None:
        """The same update with hand-written backward passes (:mod:`ued_ros.core.sac.fused`)."""
        f = self._fused
        if f is None or f.batch != b.obs.shape[0]:
            f = self._fused = FusedUpdate(self, b.obs.shape[0])
        critic_loss, q_mean = f.critic_loss(b.obs, b.actions, b.rewards, b.next_obs,
                                            b.terminated)
        sums['train/critic_loss'] += self._finite('train/critic_loss', critic_loss)
        f.critic_step()
        actor_loss, mean_log_prob = f.actor_loss(b.obs)
        sums['train/actor_loss'] += self._finite('train/actor_loss', actor_loss)
        f.actor_step(b.obs)
        if self.alpha_opt is not None:
            g = -(mean_log_prob + self.target_entropy)
            sums['train/alpha_loss'] += self._finite('train/alpha_loss',
                                                     self.log_alpha.item() * g)
            f.alpha_step(g)
            self.alpha = self.log_alpha.exp().item()
        sums['train/entropy'] -= mean_log_prob
        sums['train/q_mean'] += q_mean

    # ----------------------------------------------------------------------------- checkpoints
    def _meta(self) -> dict[str, Any]:
        return {'obs_dim': self.obs_dim, 'act_dim': self.act_dim,
                'hidden_sizes': list(self.config.hidden_sizes), 'num_slots': self.num_slots,
                'action_low': self.action_low.tolist(), 'action_high': self.action_high.tolist()}

    def state_dict(self, include_replay: bool = False) -> dict[str, Any]:
        """Return everything needed to resume; loadable with ``torch.load(weights_only=True)``.

        The replay buffer (possibly gigabytes) is included only with ``include_replay``.
        """
        config = {f.name: getattr(self.config, f.name) for f in dataclasses.fields(self.config)}
        config['hidden_sizes'] = list(config['hidden_sizes'])
        return {
            'format': CHECKPOINT_FORMAT,
            'meta': self._meta(),
            'config': config,
            'actor': self.actor.state_dict(),
            'critic': self.critic.state_dict(),
            'critic_target': self.critic_target.state_dict(),
            'actor_opt': self.actor_opt.state_dict(),
            'critic_opt': self.critic_opt.state_dict(),
            'alpha_opt': self.alpha_opt.state_dict() if self.alpha_opt is not None else None,
            'log_alpha': self.log_alpha.detach().cpu().clone(),
            'obs_norm': self.obs_norm.state_dict(),
            'reward_norm': self.reward_norm.state_dict(),
            'schedule': self.schedule.state_dict(),
            'counters': {'env_steps': self.env_steps, 'num_updates': self.num_updates},
            'rng': {'act': self.act_rng.bit_generator.state,
                    'sample': self.sample_rng.bit_generator.state,
                    'update': self.update_gen.get_state(), 'value': self.value_gen.get_state()},
            'replay': self.replay.state_dict() if include_replay else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output into this agent (its config's lrs are kept).

        Raises :class:`CheckpointError` naming every shape setting that differs.
        """
        if not isinstance(state, dict) or state.get('format') != CHECKPOINT_FORMAT:
            got = state.get('format') if isinstance(state, dict) else type(state).__name__
            raise CheckpointError(
                f'SAC checkpoint format {got!r}; allowed: {CHECKPOINT_FORMAT!r}')
        mine, theirs = self._meta(), state['meta']
        keys = ['obs_dim', 'act_dim', 'hidden_sizes', 'action_low', 'action_high']
        if state.get('replay') is not None:
            keys.append('num_slots')
        diff = [f'{k} is {theirs.get(k)!r} in the checkpoint but {mine[k]!r} in this agent'
                for k in keys if theirs.get(k) != mine[k]]
        if diff:
            raise CheckpointError('SAC checkpoint does not match this agent: ' + '; '.join(diff))
        self._fused = None  # its cached optimiser-state lists would point at replaced tensors
        self.actor.load_state_dict(state['actor'])
        self.critic.load_state_dict(state['critic'])
        self.critic_target.load_state_dict(state['critic_target'])
        self._load_opt(self.actor_opt, state['actor_opt'], self.config.actor_lr)
        self._load_opt(self.critic_opt, state['critic_opt'], self.config.critic_lr)
        if self.alpha_opt is not None and state['alpha_opt'] is not None:
            self._load_opt(self.alpha_opt, state['alpha_opt'], self.config.alpha_lr)
        with torch.no_grad():
            self.log_alpha.copy_(state['log_alpha'])
        self.alpha = self.log_alpha.exp().item()
        self.obs_norm.load_state_dict(state['obs_norm'])
        self.reward_norm.load_state_dict(state['reward_norm'])
        self.schedule.load_state_dict(state['schedule'])
        self.env_steps = int(state['counters']['env_steps'])
        self.num_updates = int(state['counters']['num_updates'])
        self.act_rng.bit_generator.state = state['rng']['act']
        self.sample_rng.bit_generator.state = state['rng']['sample']
        self.update_gen.set_state(state['rng']['update'])
        self.value_gen.set_state(state['rng']['value'])
        if state.get('replay') is not None:
            self.replay.load_state_dict(state['replay'])
        self.numpy_actor.sync(self.actor)

    @staticmethod
    def _load_opt(opt: torch.optim.Optimizer, state: dict[str, Any], lr: float) -> None:
        keep = [{k: g.get(k) for k in ('fused', 'foreach')} for g in opt.param_groups]
        opt.load_state_dict(state)
        for group, kept in zip(opt.param_groups, keep):
            group.update(kept)
            group['lr'] = lr
