"""policy node: the SAC student, answering every simulator state with one action batch.

Topics (relative to the node's namespace, e.g. /ued/protagonist):
  state         ued_ros_msgs/StateBatch     subscribed (lockstep; gaps and repeats detected)
  action        ued_ros_msgs/ActionBatch    published, one per state
  sim_episode   ued_ros_msgs/EpisodeResult  subscribed: raw results from the simulator
  episode       ued_ros_msgs/EpisodeResult  published: the same results with value scores
  policy_stats  ued_ros_msgs/Metrics        published: losses, alpha, steps/s, returns
Parameters: env, role, total_steps, checkpointing, evaluation, and every SAC hyperparameter as
``sac.<field>`` (descriptions from :class:`~ued_ros.core.sac.SACConfig`).

Episodes. Recording, value scoring (soft TD error by default, ``sac.value_score_td``) and the
pairing of scores with the simulator's results are :mod:`ued_ros.core.episodes`.

K simulators (``simulators``, ``ued_ros.core.simulators``): one lockstep stream per (simulator,
slot group), keyed by the global ``StateBatch.first_slot``; simulator k's actions go out on its
own topic (``action`` for 0, ``sim_<k>/action``). ``num_envs`` is all simulators' slots.

Faults. A simulator that goes silent for ``state_timeout_s`` is logged once (and again when it
is back); a simulator restart (state seq going back) discards the interrupted episodes of that
simulator's slots only (the others go on): their partial records are dropped and any result
not yet matched is forgotten, so no interrupted episode is ever reported as a real return.
Episodes this node joined mid-way (after its own restart) are reported with the simulator's
return but unscored. A NaN/Inf loss or action stops the node with exit code 3 without writing
a checkpoint (the last good one stays); a checkpoint with non-finite weights is never written.
Exit codes: 0 finished (total_steps reached), 2 bad input, 3 numerical fault, 130 stopped
before finishing (SIGINT/SIGTERM; a checkpoint is saved).
Checkpoints record the byte offset of every CSV log; a resumed node cuts its logs back to it,
so the metrics continue without gaps or duplicated steps.
"""

from __future__ import annotations

import array
import collections
import functools
import json
import math
import os
import time

import numpy as np
from rclpy.node import Node

from ued_ros.core import checkpoint as ckpt
from ued_ros.core.env_options import check_same_model, model_record, option_strings, record_of
from ued_ros.core.envs import LevelEnv
from ued_ros.core.episodes import Paired, score_episode
from ued_ros.core.errors import CheckpointError, UedError
from ued_ros.core.evaluation import evaluate
from ued_ros.core.levels import level_space
from ued_ros.core.lockstep import Arrival, PolicyStreams, Stream
from ued_ros.core.sac import SACAgent, SACConfig
from ued_ros.core.sac.agent import NonFiniteLossError
from ued_ros.core.sac.phase_threads import AUTO as AUTO_THREADS
from ued_ros.core.simulators import (check_simulators, simulator_namespace, simulator_topic,
                                     slot_range)
from ued_ros.ros.common import (EVENT_PUB_QOS, EVENT_QOS, LOCKSTEP_QOS, as_array, declare_config,
                                declare_env_options, declare_param, declare_run_id, now_msg,
                                run_node)
from ued_ros.ros.csvlog import CsvLog

__all__ = ['PolicyNode', 'main']

EXIT_STREAM_LOST = 5
"""Exit code after ``give_up_after_s`` without a state (a checkpoint was saved)."""
STREAM_LOST_MARK = 'simulator stream lost'
"""Start of the error line of that exit."""


class PolicyNode(Node):
    """SAC student in lockstep with one simulator."""

    def __init__(self, **kwargs):
        """Declare parameters, build the agent (optionally resumed), subscribe."""
        super().__init__('policy', **kwargs)

        declare = functools.partial(declare_param, self)

        self.env_id = declare('env', 'Hopper-v5', 'Gymnasium MuJoCo v5 environment id')
        self.obs_mode = declare('obs_mode', 'full',
                                'observation: full or proprioceptive (as the simulator; '
                                'recorded in checkpoints for the deploy node)')
        self.role = declare('role', 'protagonist', 'student role (protagonist or antagonist)')
        self.run = declare_run_id(self)
        self.num_envs = declare('num_envs', 1, 'env slots of all its simulators together (replay '
                                'sub-rings): simulators x each one\'s num_envs')
        self.simulators = declare(
            'simulators', 1, 'simulator processes serving this policy (ued-ros train '
            '--simulators): simulator k serves the global slots k * num_envs / simulators .. and '
            'gets its actions on action (k = 0) or sim_<k>/action')
        self.total_steps = declare('total_steps', 0,
                                   'stop after this many env steps, all slots (0: never)')
        self.gae_lambda = declare('gae_lambda', 0.95, 'GAE lambda of the PLR value scores')
        self.score_episodes = declare(
            'score_episodes', True,
            'compute value scores of finished episodes (GAE L1 / positive value loss, mean V). '
            'Only value-scored teachers (plr, plr_robust, accel) use them; ued-ros train and '
            'the launch file set this from the algorithm')
        self.score_warmup = declare(
            'score_warmup_episodes', True,
            'value-score episodes with a step acted in the warm-up (uniform random actions '
            'before sac.learning_starts), whose scores come from an untrained critic; false: '
            'report them unscored (a PLR-family teacher then ignores them: their levels are '
            'not stored)')
        self.checkpoint_path = declare('checkpoint_path', '', 'checkpoint file ("": none)')
        self.checkpoint_every = declare('checkpoint_every', 10000,
                                        'env steps between checkpoints')
        self.checkpoint_replay = declare('checkpoint_replay', False,
                                         'include the replay buffer in checkpoints (large)')
        resume = declare('resume', False, 'load checkpoint_path at start if it exists')
        self.log_dir = declare('log_dir', '', 'directory for episodes.csv / eval.csv ("": none)')
        self.eval_interval = declare('eval_interval', 16000,
                                     'env steps between evaluations on the unmodified env '
                                     '(paper: 16000; 0 disables)')
        self.eval_episodes = declare('eval_episodes', 10, 'rollouts per evaluation (paper: 10)')
        self.max_episode_steps = declare('max_episode_steps', 0,
                                         'time limit of evaluation episodes (0: env default)')
        self.stats_period = declare('stats_period_s', 2.0, 'period of policy_stats messages')
        self.state_timeout = declare('state_timeout_s', 5.0,
                                     'log the simulator as silent (dead or restarting?) when '
                                     'no state came this long after an action')
        self.give_up_after = declare(
            'give_up_after_s', 300.0,
            'stop with exit code 5 (a checkpoint saved: --resume continues) when a simulator '
            'sent no state this long after an action: a link or host that is gone (0: never)',
            floats=(0.0, 1e9))
        self.executor_kind = declare(
            'executor', 'events', 'rclpy executor: events (default: the lockstep pair spends '
            'least per message) or single')
        read_sac = declare_config(self, 'sac', SACConfig())
        self.sac_config = read_sac()
        check_simulators(self.simulators, 'simulators =')
        if self.num_envs < 1 or self.num_envs % self.simulators:
            raise UedError(f'num_envs = {self.num_envs} is not allowed with simulators = '
                           f'{self.simulators}; allowed: a multiple of simulators (their slots '
                           'together, the same number each)')
        self.slots_per_sim = self.num_envs // self.simulators

        self.env_options = declare_env_options(self, self.env_id)
        self.space = level_space(self.env_id, env_options=self.env_options)
        # The model the student learns on (name, sha256 of its files), in every checkpoint.
        self.model = model_record(self.env_id, self.env_options)
        probe = LevelEnv(self.env_id, self.space, self.max_episode_steps or None,
                         self.obs_mode)
        self.obs_dim = int(np.prod(probe.observation_space.shape))
        self.act_dim = int(np.prod(probe.action_space.shape))
        self.eval_env = probe
        self.agent = SACAgent(self.obs_dim, probe.action_space.low, probe.action_space.high,
                              self.sac_config, num_slots=self.num_envs)
        self.steps = 0
        self.updates_run = 0
        self.next_eval = self.eval_interval
        self.next_ckpt = self.checkpoint_every
        self.last_eval_step = -1
        self.refilling = False
        self.logs: dict[str, CsvLog] = {}
        if self.log_dir:
            self.logs = {name: CsvLog(os.path.join(self.log_dir, f'{name}.csv'))
                         for name in ('episodes', 'eval')}
        self.resumed_from = None
        if resume and self.checkpoint_path and os.path.exists(self.checkpoint_path):
            self._load(self.checkpoint_path)

        from ued_ros_msgs.msg import ActionBatch, EpisodeResult, Metrics, StateBatch

        self._ActionBatch, self._EpisodeResult, self._Metrics = ActionBatch, EpisodeResult, Metrics
        pub = lambda *a: self.run.publisher(self.create_publisher(*a))  # noqa: E731
        self.action_pub = pub(ActionBatch, 'action', LOCKSTEP_QOS)
        self.episode_pub = pub(EpisodeResult, 'episode', EVENT_PUB_QOS)
        self.stats_pub = pub(Metrics, 'policy_stats', EVENT_PUB_QOS)
        self.create_subscription(StateBatch, 'state', self.run.checked(self._on_state, 'state'),
                                 LOCKSTEP_QOS)
        self.create_subscription(EpisodeResult, 'sim_episode',
                                 self.run.checked(self._on_sim_episode, 'sim_episode'), EVENT_QOS)

        # One action topic per simulator, all made now: a simulator starts stepping only once
        # a policy publishes on its action topic.
        self.action_pubs = {0: self.action_pub}
        for k in range(1, self.simulators):
            self.action_pubs[k] = self.run.publisher(self.create_publisher(
                ActionBatch, simulator_topic(k, 'action'), LOCKSTEP_QOS))
        self.sim_steps = [0] * self.simulators  # env steps per simulator (not checkpointed)
        self._soft_td = self.score_episodes and self.sac_config.value_score_td == 'soft'
        self.counters = dict(lost=0, repeats=0, restarts=0, episodes=0, unscored_warmup=0)
        # Slots whose episode in flight had a step acted in the warm-up (score_warmup_episodes).
        self._warm = np.zeros(self.num_envs, bool)
        # Streams by StateBatch.first_slot (global slots), their seq checks and restarts, the
        # episodes in flight and the pairing of their scores with sim_episode results.
        self.lockstep = PolicyStreams(self.num_envs, self.simulators, counters=self.counters)
        self.streams, self.book = self.lockstep.streams, self.lockstep.book
        self.recent_returns: collections.deque = collections.deque(maxlen=20)
        self.last_metrics: dict[str, float] = {}
        self._auto_said: int | None = None  # threads of the last auto phase logged
        self.done = False
        self.finished = False
        self.exit_code = 0
        self.no_save = False
        self._rate_t, self._rate_steps = time.monotonic(), self.steps
        self._last_action_t: 'float | None' = None
        # Per simulator: when its last action went out, moved on by this node's own update /
        # evaluation / checkpoint time (which is not the simulator's silence); silent ones.
        self._sim_action_t: dict[int, float] = {}
        self._silent: set[int] = set()
        self.create_timer(self.stats_period, self._publish_stats)
        self.create_timer(0.5, self._watchdog)
        self.get_logger().info(
            f'SAC on {self.env_id} ({self.role}): obs {self.obs_dim}, act {self.act_dim}, '
            f'schedule {self.sac_config.update_interval}/{self.sac_config.updates_per_interval}, '
            f'learning starts at {self.sac_config.learning_starts}')
        # A configured speed-up this machine cannot run (e.g. no fused Adam kernel) is said once.
        self.counters['fallbacks'] = len(self.agent.fallbacks)
        for note in self.agent.fallbacks:
            self.get_logger().warning(note)

    # -- checkpoints -----------------------------------------------------------------------
    def _load(self, path: str) -> None:
        state = self.verify_checkpoint(path, self.agent)
        self.steps = int(state['steps'])
        self.updates_run = int(state['updates_run'])
        self.next_eval = int(state['next_eval'])
        self.last_eval_step = int(state.get('last_eval_step', -1))
        self.next_ckpt = self.steps + self.checkpoint_every
        # Without the replay buffer the restored schedule would sample an empty buffer: wait
        # until a batch is stored again.
        self.refilling = state['agent'].get('replay') is None
        offsets = state.get('logs') or {}
        for name, log in self.logs.items():
            log.resume_at(offsets.get(name), self.steps)
        self.resumed_from = (path, self.steps)
        self.get_logger().info(
            f'resumed from {path} at step {self.steps} ({self.updates_run} updates; replay '
            f'buffer {"restored" if not self.refilling else "not in checkpoint, refilling"})')

    def verify_checkpoint(self, path: str, agent: 'SACAgent | None' = None,
                          role: 'str | None' = None) -> dict:
        """Load ``path`` and check it fits this node (env, ``role``, network shapes).

        Restores it into ``agent`` (default: a throw-away copy of this node's agent); raises
        :class:`CheckpointError` naming the file and what differs.
        """
        role = self.role if role is None else role
        state = ckpt.load(path)
        if state.get('env') != self.env_id or state.get('role') != role:
            raise CheckpointError(
                f'checkpoint {path!r} is for env {state.get("env")!r} role '
                f'{state.get("role")!r}; this node runs {self.env_id!r} role {role!r}')
        try:
            check_same_model(record_of(state, self.env_id)[1], self.model,
                             f'checkpoint {path!r} was trained on', 'this policy node runs')
        except UedError as exc:
            raise CheckpointError(str(exc)) from None
        if agent is None:
            agent = SACAgent(self.obs_dim, self.agent.action_low, self.agent.action_high,
                             self.sac_config, num_slots=self.num_envs)
        try:
            agent.load_state_dict(state['agent'])
            for key in ('steps', 'updates_run', 'next_eval'):
                int(state[key])
        except CheckpointError as exc:
            raise CheckpointError(f'checkpoint {path!r}: {exc}') from None
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f'checkpoint {path!r} is malformed or does not match this '
                                  f'agent: {type(exc).__name__}: {exc}') from None
        return state

    def _weights_finite(self) -> bool:
        import torch

        nets = (self.agent.actor, self.agent.critic, self.agent.critic_target)
        return all(bool(torch.isfinite(p).all()) for n in nets for p in n.parameters()) and \
            bool(torch.isfinite(self.agent.log_alpha).all())

    def save_checkpoint(self) -> None:
        """Write the agent, counters and log offsets atomically to ``checkpoint_path``.

        Never writes non-finite weights (the last good checkpoint is kept instead).
        """
        if not self.checkpoint_path or self.no_save:
            return
        if not self._weights_finite():
            self.no_save = True
            self.get_logger().error(
                f'weights are not finite at step {self.steps}: checkpoint NOT written; the '
                f'last good one stays at {self.checkpoint_path!r}')
            return
        ckpt.save(self.checkpoint_path, {
            'env': self.env_id, 'obs_mode': self.obs_mode, 'role': self.role,
            'env_options': option_strings(self.env_options), 'model': self.model,
            'steps': self.steps, 'updates_run': self.updates_run, 'next_eval': self.next_eval,
            'last_eval_step': self.last_eval_step,
            'logs': {name: log.offset() for name, log in self.logs.items()},
            'agent': self.agent.state_dict(include_replay=self.checkpoint_replay)})

    def _numerical_fault(self, what: str) -> None:
        self.get_logger().error(
            f'{what}; stopping at step {self.steps} with exit code 3 and NOT saving: the last '
            f'good checkpoint stays at {self.checkpoint_path!r}')
        self.done, self.exit_code, self.no_save = True, 3, True

    # -- lockstep --------------------------------------------------------------------------
    def _on_state(self, msg) -> None:
        seq = int(msg.seq)
        if self.done:
            return
        f, n, d = int(msg.first_slot), int(msg.num_envs), int(msg.obs_dim)
        sim = int(msg.simulator)
        if not self.lockstep.fits(sim, f, n) or d != self.obs_dim:
            mine = slot_range(min(sim, self.simulators - 1), self.slots_per_sim)
            self.get_logger().error(
                f'state batch of simulator {sim} has slots {f}..{f + n - 1} x obs {d}; this '
                f'policy expects simulators 0..{self.simulators - 1} with {self.slots_per_sim} '
                f'slots each (simulator {sim}: within {mine.start}..{mine.stop - 1}) x obs '
                f'{self.obs_dim} (check num_envs, simulators, simulator_index and env)')
            return
        if sim in self._silent:
            self._silent.discard(sim)
            self.get_logger().info(f'simulator{self._sim_name(sim)} is back (state seq {seq})')
        arrival = self.lockstep.arrive(sim, f, seq, int(msg.generation))
        st = arrival.stream
        if arrival.kind == 'repeat':
            self.action_pubs[sim].publish(st.last_action)
            return
        obs = as_array(msg.obs, np.float32, (n, d))
        if arrival.restarted is not None:
            self._simulator_restarted(arrival, seq)
        elif arrival.lost is not None:
            self.get_logger().error(
                f'lost states {arrival.lost[0]}..{arrival.lost[1]} (slots from {f})')
            self._break_chains(range(f, f + n))
        due = 0
        if arrival.kind == 'next':
            due = self._transitions(msg, st, obs, n, d)
            if self.done:
                return
        else:
            # A first state or one after a gap: episodes that did not start here are partial.
            self.lockstep.begin(st, obs, msg.episode_start)
            self._warm[f:f + n] = False  # (a restarted simulator's episodes begin afresh)
        if self.agent.in_warmup:
            self._warm[f:f + n] = True
        if self._soft_td:
            actions, log_probs = self.agent.act_with_log_prob(obs, random=self.agent.in_warmup)
            self.book.record_log_probs(f, log_probs)
        else:
            actions = self.agent.act(obs, random=self.agent.in_warmup)
        actions = actions.astype(np.float32)
        if not np.all(np.isfinite(actions)):
            self._numerical_fault(f'policy produced NaN/Inf actions for state seq {seq}')
            return
        # array.array: the float32 bytes go in as one block (a list is checked element-wise).
        out = self._ActionBatch(seq=seq, first_slot=f, num_envs=n, act_dim=self.act_dim,
                                action=array.array('f', actions.tobytes()))
        self.action_pubs[sim].publish(out)
        self._last_action_t = sent = time.monotonic()
        self._sim_action_t[sim] = sent
        self.lockstep.answered(st, seq, out, obs, actions, msg.learn)
        # Gradient updates run after the action is out: the simulator steps the env while the
        # learner updates (the next action uses the updated weights; this one used the weights
        # of the previous update, i.e. one update behind, as any pipelined learner).
        self._run_updates(due)
        if self.done:
            return
        self._after_step()
        # An evaluation or checkpoint just now is our own time, not the simulator's silence.
        self._last_action_t = now = time.monotonic()
        for k in self._sim_action_t:
            self._sim_action_t[k] = now if k == sim else self._sim_action_t[k] + (now - sent)

    def _sim_name(self, k: int) -> str:
        """'' with one simulator, else ' <k> (<its namespace>)' for log lines."""
        return '' if self.simulators == 1 else f' {k} ({simulator_namespace(k) or "role ns"})'

    def _simulator_restarted(self, arrival: Arrival, seq: int) -> None:
        """Simulator ``st.sim`` restarted (new generation or seq back): its episodes are gone.

        ``PolicyStreams.arrive`` discarded them (that simulator's slots only: the others go on);
        here its slots' replay chains end and their reward-normaliser accumulators restart.
        """
        k, slots, dropped = arrival.stream.sim, arrival.restarted, arrival.dropped
        self.agent.reward_norm.reset(np.arange(slots.start, slots.stop))
        self._break_chains(slots)
        why = (f'state seq went back from {arrival.prev_seq} to {seq}' if seq < arrival.prev_seq
               else f'state generation {arrival.prev_generation} -> {arrival.stream.generation} '
               f'at seq {seq}')
        self.get_logger().warning(
            f'{why}: simulator{self._sim_name(k)} restarted; interrupted episodes discarded '
            f'({dropped} in flight on slots {slots.start}..{slots.stop - 1}'
            + ('' if self.simulators == 1 else '; the other simulators go on') + ')')

    def _break_chains(self, slots: range) -> None:
        """End the replay chains of ``slots`` (their next stored step starts a new chain)."""
        for i in slots:
            self.agent.replay.close(i)

    def _transitions(self, msg, st: Stream, obs, n, d) -> int:
        """Store the transitions that ``msg`` completes; return the gradient updates due."""
        final = as_array(msg.final_obs, np.float32, (n, d))
        tr = self.lockstep.transitions(st, msg.reward, msg.terminated, msg.truncated, msg.fault,
                                       final)
        due = self.agent.observe(tr.obs, tr.act, tr.reward, tr.next_obs, tr.terminated,
                                 tr.done, learn=tr.learn, slots=tr.slots)
        self.steps += n
        self.sim_steps[st.sim] += n
        for end in self.lockstep.step_episodes(st, int(msg.seq), tr.reward, obs,
                                               msg.episode_start, final, tr.terminated,
                                               msg.fault):
            # A fault episode is reported (flagged, unscored) like any other, at its end; one
            # joined mid-way gets the simulator's return but no (wrong) value scores.
            scores = None
            warm, self._warm[end.slot] = self._warm[end.slot], False
            if not (end.episode.partial or end.fault or not self.score_episodes):
                if warm and not self.score_warmup:
                    self.counters['unscored_warmup'] += 1
                else:
                    scores = self._value_scores(end.episode, end.final_obs, end.terminated)
            self._deliver(self.book.add_scores(end.key, scores, self.steps))
        return due

    def _run_updates(self, due: int) -> None:
        if due and self.refilling:
            if len(self.agent.replay) < self.sac_config.batch_size:
                self.counters['updates_skipped'] = self.counters.get('updates_skipped', 0) + due
                return
            self.refilling = False
        if due:
            t = time.monotonic()
            try:
                self.last_metrics = self.agent.update(due)
            except NonFiniteLossError as exc:
                self._numerical_fault(f'non-finite loss: {exc}')
                return
            self.last_metrics['train/update_s'] = (time.monotonic() - t) / due
            self.updates_run += due
            if self.sac_config.update_threads == AUTO_THREADS:
                self._say_auto_threads()

    def _say_auto_threads(self) -> None:
        """Log the threads ``update_threads: -1`` chose when they differ from the last
        phase's (or window's: one update per env step)."""
        auto = self.agent.auto_threads
        last = auto.last
        threads = round(last['threads'])
        if auto.planned == 0 or threads == self._auto_said:
            return
        self._auto_said = threads
        per, what = (('round', f'window of {auto.window} update calls')
                     if auto.last_unit == 'call' else ('update', 'phase'))
        probes = [text for key, text in (
            ('base_ms', f'{auto.base} thread(s) {last["base_ms"]:.2f} ms per {per}'),
            ('idle', f'{last["idle"]:.2f} idle core(s) beside it'),
            ('screen', f'matmul screen {auto.more} / {auto.base} threads {last["screen"]:.2f}'),
            ('more_ms', f'{auto.more} threads {last["more_ms"]:.2f} ms per {per}'))
            if not math.isnan(last[key])]
        self.get_logger().info(
            f'updates at {threads} torch thread(s) in the last {what} (update_threads -1, auto; '
            + (f'probed: {", ".join(probes)})' if probes else
               f'not probed: {auto.more} usable thread(s))'))

    def _value_scores(self, ep, final_obs, terminated: bool) -> dict:
        """Value scores of a finished episode in raw reward units (``core.episodes``)."""
        cfg = self.sac_config
        return score_episode(
            ep, final_obs, terminated, self.agent.value, reward_scale=self.agent.reward_scale(),
            alpha=self.agent.alpha, gamma=cfg.gamma, lam=self.gae_lambda,
            td=cfg.value_score_td, reward_clip=cfg.reward_clip if cfg.normalize_reward
            else float('inf'))

    def _on_sim_episode(self, msg) -> None:
        if self.done:
            return
        # The key of PolicyStreams' episode ends: (slot, generation, end_seq).
        self._deliver(self.book.add_result(
            (int(msg.slot), int(msg.generation), int(msg.end_seq)), msg))

    def _deliver(self, paired: 'Paired | None') -> None:
        """Publish a result whose two halves (scores, simulator result) are both in."""
        if paired is not None:
            self._publish_scored(paired.result, paired.scores, paired.step)

    def _publish_scored(self, raw, scores: 'dict | None', step: int) -> None:
        msg = raw
        if scores is not None:
            msg.scored = True
            msg.l1_value_loss = scores['l1_value_loss']
            msg.positive_value_loss = scores['positive_value_loss']
            msg.mean_value = scores['mean_value']
        self.episode_pub.publish(msg)
        if not raw.fault:
            self.counters['episodes'] += 1
            self.recent_returns.append(float(raw.episode_return))
        self._log_row('episodes', {
            'step': step, 'time': time.time(), 'slot': raw.slot, 'simulator': raw.simulator,
            'generation': raw.generation, 'episode_index': raw.episode_index,
            'level_id': raw.level.level_id, 'origin': raw.level.origin, 'learn': int(raw.level.learn),
            **{f'level.{n}': v for n, v in zip(raw.level.names, raw.level.values)},
            'return': raw.episode_return, 'length': raw.length,
            'terminated': int(raw.terminated), 'fault': int(raw.fault),
            'l1_value_loss': msg.l1_value_loss, 'positive_value_loss': msg.positive_value_loss,
            'mean_value': msg.mean_value})

    # -- schedule: evaluation, checkpoints, stop -------------------------------------------
    def _after_step(self) -> None:
        if self.eval_interval and self.steps >= self.next_eval:
            self._evaluate()
            while self.next_eval <= self.steps:
                self.next_eval += self.eval_interval
        if self.checkpoint_path and self.steps >= self.next_ckpt:
            self.save_checkpoint()
            self.next_ckpt = self.steps + self.checkpoint_every
        if self.total_steps and self.steps >= self.total_steps:
            if self.eval_interval:
                self._evaluate()
            self.save_checkpoint()
            self.get_logger().info(f'reached total_steps {self.total_steps}; stopping')
            self.done = self.finished = True
            self._publish_stats()  # the final counters (a short run may end between periods)

    def _evaluate(self) -> None:
        if self.last_eval_step == self.steps:
            return  # already evaluated at this step (schedule and final evaluation coincide)
        self.last_eval_step = self.steps
        t = time.monotonic()
        result = evaluate(lambda o: self.agent.act(o, deterministic=True), self.env_id,
                          episodes=self.eval_episodes, env=self.eval_env, level_name='default')
        row = {'step': self.steps, 'time': time.time(), 'mean_return': result.mean,
               'std_return': float(np.std(result.returns)),
               'returns': json.dumps([round(r, 3) for r in result.returns]),
               'seconds': time.monotonic() - t}
        self._log_row('eval', row)
        self.last_metrics['eval/mean_return'] = result.mean
        self.get_logger().info(f'step {self.steps}: eval return {result.mean:.1f} '
                               f'({self.eval_episodes} episodes)')

    def _log_row(self, name: str, row: dict) -> None:
        log = self.logs.get(name)
        if log is None:
            return
        first = log._fh is None
        log.write(row)
        if first and log.removed_rows:
            self.get_logger().info(
                f'{log.path}: removed {log.removed_rows} rows written after the checkpoint this '
                'node resumed from (they are trained again)')

    def _watchdog(self) -> None:
        if self.done:
            return
        now = time.monotonic()
        for k, t in self._sim_action_t.items():
            waited = now - t
            if self.give_up_after and waited > self.give_up_after:
                return self._give_up(k, waited)
            if k in self._silent or waited <= self.state_timeout:
                continue
            self._silent.add(k)
            seqs = ', '.join(str(s.last_seq) for s in self.streams.values() if s.sim == k)
            self.get_logger().error(
                f'no state from the simulator{self._sim_name(k)} for {waited:.1f} s after '
                f'action seq {seqs} (dead or restarting?); waiting for it, the episodes in '
                'flight will be discarded if it restarts'
                + ('' if self.simulators == 1 else '; the other simulators go on'))

    def _give_up(self, sim: int, waited: float) -> None:
        """End the node with exit code 5 after a simulator's long silence, checkpoint saved."""
        self.get_logger().error(
            f'{STREAM_LOST_MARK}: no state from the simulator{self._sim_name(sim)} for '
            f'{waited:.1f} s (give_up_after_s {self.give_up_after:g}): its link or host is '
            f'gone; saving a checkpoint at step {self.steps} and stopping with exit code '
            f'{EXIT_STREAM_LOST}; continue with ued-ros train --run-dir RUN --resume')
        self.save_checkpoint()
        self.done, self.exit_code = True, EXIT_STREAM_LOST

    def _publish_stats(self) -> None:
        now = time.monotonic()
        rate = (self.steps - self._rate_steps) / max(now - self._rate_t, 1e-9)
        self._rate_t, self._rate_steps = now, self.steps
        stats = {'steps': self.steps, 'steps_per_s': rate, 'updates': self.updates_run,
                 'recent_return': float(np.mean(self.recent_returns))
                 if self.recent_returns else float('nan'),
                 'replay_size': len(self.agent.replay), **self.counters,
                 'foreign': self.run.foreign, **self.last_metrics}
        if self.simulators > 1:
            stats.update({f'steps_sim_{k}': v for k, v in enumerate(self.sim_steps)})
        self.stats_pub.publish(self._Metrics(
            stamp=now_msg(self), source=f'policy/{self.role}', step=self.steps,
            names=list(stats), values=[float(v) for v in stats.values()]))

    def close(self) -> None:
        """Save a final checkpoint (unless finished or faulted) and close files."""
        try:
            if not self.done and self.started_running:
                self.save_checkpoint()
        except Exception as exc:  # noqa: BLE001 - never lose the shutdown to a save error
            self.get_logger().error(f'final checkpoint failed: {exc}')
        for log in self.logs.values():
            log.close()
        self.eval_env.close()

    @property
    def started_running(self) -> bool:
        """True once a state was answered (a node stopped before that has nothing to save)."""
        return self._last_action_t is not None


def main(args=None) -> int:
    """Console entry point: ``policy --ros-args -p env:=Hopper-v5``."""
    return run_node(PolicyNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
