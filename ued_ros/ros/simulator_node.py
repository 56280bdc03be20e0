"""simulator node: MuJoCo env slots stepped in lockstep with a policy node.

Topics (relative to the node's namespace, e.g. /ued/protagonist):
  state          ued_ros_msgs/StateBatch      published, one per step of a slot group (answered
                                              by one action)
  action         ued_ros_msgs/ActionBatch     subscribed
  sim_episode    ued_ros_msgs/EpisodeResult   published at every episode end (raw, unscored)
  level_request  ued_ros_msgs/LevelAssignment published when a slot needs its next level
  sim_stats      ued_ros_msgs/Metrics         published every stats_period_s
Parameters: env, num_envs, seed, role, max_episode_steps, ... and per slot ``env_<i>.<param>``
(level parameters with ranges from the level schema), ``env_<i>.level_id``, ``.learn``,
``.origin``, ``.episode_index``: the level of the slot's next episode, applied at its reset.
The curriculum sets them in one atomic set with a teacher origin and level id; any other set of
a slot's level (e.g. ``ros2 param set .../simulator env_0.gravity 12.0``) is labelled
``manual`` with a fresh level id from ``MANUAL_LEVEL_ID_BASE`` up, so its episode is reported as
what it is and never credited to a teacher's level (``common.label_outside_level_sets``).

K simulators per student (``simulator_index: k``, ``ued_ros.core.simulators``): simulator k
serves the global slots k * num_envs .. (k + 1) * num_envs - 1; every message carries global
slots and ``simulator`` = k, only its ``env_<i>.*`` parameters are local. Simulator k >= 1 lives
in ``<role ns>/sim_<k>`` (own ``action`` and ``sim_stats``) with ``state``, ``sim_episode`` and
``level_request`` remapped to the role's topics.

Pipelining: with ``pipeline_groups: G`` the slots form G contiguous groups, each its own lockstep
stream (StateBatch.first_slot, its own seq). While the policy acts on one group's states the
simulator steps another, so the two processes work at the same time instead of in turn. Every
slot is still stepped exactly once per action of its group.
"""

from __future__ import annotations

import array
import collections
import functools
import itertools
import math
import random
import time

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from ued_ros.core.envs import EnvSlots, SlotLevel, StepResult, split_slots
from ued_ros.core.episodes import new_generation
from ued_ros.core.errors import UedError
from ued_ros.core.levels import (MANUAL_LEVEL_ID_BASE, MANUAL_ORIGIN, TEACHER_ORIGINS,
                                 level_space)
from ued_ros.core.simulators import MAX_SIMULATORS
from ued_ros.ros.common import (EVENT_PUB_QOS, LOCKSTEP_QOS, Connected, declare_env_options,
                                declare_level_slots, declare_param, declare_run_id,
                                label_outside_level_sets, level_to_msg, now_msg, run_node,
                                slot_param, validate_level_params)

__all__ = ['SimulatorNode', 'main']


class SimulatorNode(Node):
    """Steps ``num_envs`` level envs once per received action batch."""

    def __init__(self, **kwargs):
        """Declare parameters, build the env slots, start asking for levels."""
        super().__init__('simulator', **kwargs)

        declare = functools.partial(declare_param, self)

        self.env_id = declare('env', 'Hopper-v5', 'Gymnasium MuJoCo v5 environment id')
        self.obs_mode = declare('obs_mode', 'full',
                                'observation: full (Gymnasium default) or proprioceptive (no '
                                'contact forces / body inertias: what a robot measures; needed '
                                'to deploy Ant and Humanoid)')
        self.num_envs = declare('num_envs', 1, 'number of env slots stepped in lockstep')
        self.seed = declare('seed', 0, 'seed of global slot 0 (global slot i uses seed + i)')
        self.index = declare('simulator_index', 0,
                             'index k of this simulator among its role\'s K simulator processes '
                             '(ued-ros train --simulators K): it serves the global slots '
                             'k * num_envs .. (k + 1) * num_envs - 1 (0 with one simulator)')
        self.role = declare('role', 'protagonist', 'student role (protagonist or antagonist)')
        self.run = declare_run_id(self)
        max_steps = declare('max_episode_steps', 0,
                            'time limit per episode (0: the environment default)')
        self.initial_level_timeout = declare(
            'initial_level_timeout_s', 30.0,
            'how long to wait for the first level of every slot before starting with the '
            'unmodified env')
        self.resend_period = declare('resend_period_s', 30.0,
                                     'republish the current state if no action came for this '
                                     'long (a policy that restarted is also served at once, '
                                     'when its publisher appears; applied live, > 0)',
                                     read_only=False)
        self._check_resend_period(self.resend_period)
        self._policies = 0
        self.stats_period = declare('stats_period_s', 2.0, 'period of sim_stats messages')
        self.executor_kind = declare(
            'executor', 'events', 'rclpy executor: events (default: the lockstep pair spends '
            'least per message) or single')
        groups = declare('pipeline_groups', 1,
                         'lockstep groups of slots, each with its own StateBatch/ActionBatch '
                         'stream: with 2, one group steps while the policy acts on the other '
                         '(1: all slots in one batch)')
        if self.num_envs < 1:
            raise UedError(f'num_envs must be >= 1; got {self.num_envs}')
        if not 1 <= groups <= self.num_envs:
            raise UedError(f'pipeline_groups = {groups} is not allowed; allowed: 1 to num_envs '
                           f'= {self.num_envs}')
        if not 0 <= self.index < MAX_SIMULATORS:
            raise UedError(f'simulator_index = {self.index} is not allowed; allowed: 0 to '
                           f'{MAX_SIMULATORS - 1}')
        # Global slot of local slot 0: messages carry global slots, env_<i>.* parameters local.
        self.slot_offset = self.index * self.num_envs
        self.groups = split_slots(self.num_envs, groups)
        self.env_options = declare_env_options(self, self.env_id)
        self.space = level_space(self.env_id, env_options=self.env_options)
        self.slots = EnvSlots(self.env_id, self.num_envs, self.seed + self.slot_offset, self.space,
                              max_steps or None, self.obs_mode)
        declare_level_slots(self, self.space, self.num_envs)
        scoring_steps = declare(
            'scoring_max_steps', 0, 'step limit of scoring rollouts (levels of origin scoring, '
            'the sfl teacher\'s): they end truncated after this many steps (0: the time limit)',
            ints=(0, 1_000_000_000))
        if scoring_steps > 0:
            self.slots.origin_max_steps = {'scoring': int(scoring_steps)}
        self.instance = random.getrandbits(31)
        # Restart generation (start time in ms): with slot and episode_index the episode key,
        # unique within a run across restarts of this simulator (core.episodes.episode_key).
        self.generation = new_generation()
        # Manual level ids: unique per simulator instance (2**61 + instance * 2**24 + n).
        self._manual_ids = itertools.count(MANUAL_LEVEL_ID_BASE + (self.instance << 24) + 1)
        self.add_pre_set_parameters_callback(self._pre_set)
        self.add_on_set_parameters_callback(self._validate_params)
        self.add_post_set_parameters_callback(self._on_params_set)

        from ued_ros_msgs.msg import (ActionBatch, EpisodeResult, LevelAssignment, Metrics,
                                      StateBatch)

        self._StateBatch, self._EpisodeResult = StateBatch, EpisodeResult
        self._LevelAssignment, self._Metrics = LevelAssignment, Metrics
        pub = lambda *a: self.run.publisher(self.create_publisher(*a))  # noqa: E731
        self.state_pub = pub(StateBatch, 'state', LOCKSTEP_QOS)
        self.episode_pub = pub(EpisodeResult, 'sim_episode', EVENT_PUB_QOS)
        self.request_pub = pub(LevelAssignment, 'level_request', EVENT_PUB_QOS)
        self.stats_pub = pub(Metrics, 'sim_stats', EVENT_PUB_QOS)
        self.action_sub = self.create_subscription(
            ActionBatch, 'action', self.run.checked(self._on_action, 'action'), LOCKSTEP_QOS)

        self._asked_levels = False  # before the start: level requests sent at least once
        self.seqs = [-1] * len(self.groups)
        self.started = False
        self.state_msgs: list = [None] * len(self.groups)
        # When each group's current state was first published (resends keep it): the round trip
        # of a step runs from there to its action, stalls and resends included.
        self._sent_at = [time.monotonic()] * len(self.groups)
        self.counters = dict(steps=0, resends=0, stale_actions=0, future_actions=0,
                             bad_actions=0, faults=0, episodes=0, stale_levels=0)
        self._t0 = time.monotonic()
        self._policy = Connected(self.action_sub.get_publisher_count)
        self._last_publish = time.monotonic()
        self.round_trips: collections.deque = collections.deque(maxlen=100000)
        self._stats_steps = 0
        self._stats_t = time.monotonic()
        self.create_timer(0.1, self._tick)
        self.create_timer(self.stats_period, self._publish_stats)
        self.get_logger().info(
            f'{self.env_id} x{self.num_envs} ({self.role}); level parameters '
            f'{", ".join(self.space.names)}; waiting for levels')

    # -- parameters set at run time --------------------------------------------------------
    @staticmethod
    def _check_resend_period(value) -> None:
        """Raise :class:`UedError` unless ``value`` is a finite number of seconds > 0."""
        if not (isinstance(value, (int, float)) and not isinstance(value, bool)
                and math.isfinite(value) and value > 0):
            raise UedError(f'resend_period_s = {value!r} is not allowed; allowed: a number of '
                           'seconds > 0')

    def _pre_set(self, params: list) -> list:
        params = label_outside_level_sets(self.space, params, lambda: next(self._manual_ids))
        return self._drop_stale_levels(self._keep_manual_levels(params))

    def _drop_stale_levels(self, params: list) -> list:
        """A teacher level for an episode the slot has already begun can never run (a slot
        takes only the level meant for its next episode): it is dropped from the set, so it
        does not replace the level waiting for that next episode (a manual one, or the
        teacher's own). Counted as ``stale_levels``; the teacher records the assignment as
        dropped when the episode's result shows the level it ran.
        """
        out = list(params)
        for i in range(self.num_envs):
            mine = self._teacher_slot_set(out, i)
            index = mine.get('episode_index') if mine else None
            if index is not None and 0 <= index.value < self._upcoming_episode(i):
                self.counters['stale_levels'] += 1
                out = _without(out, mine)
        if params and not out:
            # rclpy refuses a set left empty by this callback: the set stays a successful no-op
            # (re-setting resend_period_s to its value), not a rejection the curriculum reports.
            out = [Parameter('resend_period_s', value=self.resend_period)]
        return out

    def _keep_manual_levels(self, params: list) -> list:
        """A manual level waiting for its slot's next reset runs at that reset.

        The curriculum's level for the same episode, arriving after the outside set, is
        dropped from the set (and logged); its later levels apply as usual.
        """
        out = list(params)
        for i in range(self.num_envs):
            pending = self.slots.pending[i]
            if not (self.slots.fresh_pending[i] and pending.origin == MANUAL_ORIGIN):
                continue
            mine = self._teacher_slot_set(out, i)
            if mine is None or 'level_id' not in mine:
                continue
            index, episode = mine.get('episode_index'), self._upcoming_episode(i)
            if index is not None and index.value not in (-1, episode):
                continue
            self.get_logger().warning(
                f'slot {i}: teacher level {mine["level_id"].value} ({mine["origin"].value}) '
                f'for episode {episode} dropped: manual level {pending.level_id}, set from '
                'outside the curriculum, runs in that episode')
            out = _without(out, mine)
            out += [Parameter(slot_param(i, 'origin'), value=MANUAL_ORIGIN),
                    Parameter(slot_param(i, 'level_id'), value=int(pending.level_id))]
        return out

    @staticmethod
    def _teacher_slot_set(params: list, i: int) -> 'dict | None':
        """Slot ``i``'s parameters in ``params`` by name (``gravity``, ``origin``, ...) when
        they carry a teacher origin (a curriculum set), else None."""
        mine = {p.name.split('.', 1)[1]: p for p in params if p.name.startswith(f'env_{i}.')}
        origin = mine.get('origin')
        return mine if origin is not None and origin.value in TEACHER_ORIGINS else None

    def _upcoming_episode(self, i: int) -> int:
        """The index of slot ``i``'s next episode (0 before the simulator starts)."""
        return self.slots.episode_index[i] + int(self.started)

    def _validate_params(self, params):
        for p in params:
            if p.name == 'resend_period_s':
                try:
                    self._check_resend_period(p.value)
                except UedError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return validate_level_params(self.space, params)

    # -- levels ----------------------------------------------------------------------------
    def _on_params_set(self, params) -> None:
        touched = set()
        for p in params:
            if p.name == 'resend_period_s':
                self.resend_period = float(p.value)
            elif p.name.startswith('env_') and '.' in p.name:
                touched.add(int(p.name[4:].split('.', 1)[0]))
        for i in sorted(touched):
            if i >= self.num_envs:
                continue
            values = {n: self.get_parameter(slot_param(i, n)).value for n in self.space.names}
            level = SlotLevel(
                level_id=int(self.get_parameter(slot_param(i, 'level_id')).value),
                level=self.space.make(values),
                learn=bool(self.get_parameter(slot_param(i, 'learn')).value),
                origin=str(self.get_parameter(slot_param(i, 'origin')).value),
                episode_index=int(self.get_parameter(slot_param(i, 'episode_index')).value))
            before = self.slots.pending[i]
            self.slots.set_pending(i, level)
            if level.origin == MANUAL_ORIGIN and level.level_id != before.level_id:
                self.get_logger().info(
                    f'slot {i}: manual level {level.level_id} ({level.level.as_dict()}, learn '
                    f'{level.learn}) set from outside the curriculum, for the slot\'s next '
                    'reset')

    def _request_level(self, slot: int, episode_index: int) -> None:
        cur = self.slots.current[slot]
        msg = self._LevelAssignment(
            stamp=now_msg(self), role=self.role, slot=self.slot_offset + slot,
            episode_index=episode_index, generation=self.generation,
            instance=self.instance, score=float('nan'),
            level=level_to_msg(cur.level, cur.level_id, cur.learn, cur.origin))
        self.request_pub.publish(msg)

    # -- lockstep --------------------------------------------------------------------------
    def _tick(self) -> None:
        now = time.monotonic()
        if not self.started:
            # Only a level meant for episode 0 counts (a stale one, e.g. set on a restarted
            # simulator for its dead predecessor's episode 57, would not be applied).
            usable = [self.slots.fresh_pending[i]
                      and self.slots.pending[i].episode_index in (-1, 0)
                      for i in range(self.num_envs)]
            ready = all(usable)
            waited = now - self._t0
            # Step only once a policy is there (state 0 would otherwise go unanswered until the
            # resend), and give the other direction of endpoint discovery (its subscription to
            # our state) DISCOVERY_SETTLE_S to complete too.
            policy = self._policy.up(now)
            if (ready or waited > self.initial_level_timeout) and policy:
                if not ready:
                    self.get_logger().warning(
                        f'no level for some slots after {waited:.1f} s: starting them on the '
                        'unmodified environment')
                self._start()
            elif not ready and (now - self._last_publish > 0.5 or not self._asked_levels):
                for i in range(self.num_envs):
                    if not usable[i]:
                        self._request_level(i, 0)
                self._last_publish = now
                self._asked_levels = True
            return
        # Republish the unanswered state when a (restarted) policy has just appeared, or as a
        # fallback after resend_period_s of silence. A live policy busy with a long update
        # phase is not disturbed: its action will come.
        policies = self.action_sub.get_publisher_count()
        joined = policies > self._policies
        self._policies = policies
        silent = now - self._last_publish > self.resend_period
        if self.state_msgs[0] is not None and policies and (joined or silent):
            for msg in self.state_msgs:
                self.state_pub.publish(msg)
                self.counters['resends'] += 1
            self._last_publish = now

    def _start(self) -> None:
        self.started = True
        self._policies = self.action_sub.get_publisher_count()
        self.seqs = [0] * len(self.groups)
        self.slots.reset_all()
        for i in range(self.num_envs):
            self._request_level(i, 1)
        for g, slots in enumerate(self.groups):
            self._publish_state(self.slots.result_of(slots), g)
        self.get_logger().info(
            f'started stepping (simulator {self.index}: global slots {self.slot_offset}..'
            f'{self.slot_offset + self.num_envs - 1}, generation {self.generation})')

    def _on_action(self, msg) -> None:
        if not self.started:
            return
        g = self._group_at(int(msg.first_slot) - self.slot_offset)
        if g is None:
            self.counters['bad_actions'] += 1
            self.get_logger().error(
                f'rejected action batch seq {msg.seq}: first_slot {msg.first_slot} is not the '
                'first slot of a group of this simulator; allowed: '
                f'{[self.slot_offset + r.start for r in self.groups]}')
            return
        seq = self.seqs[g]
        if msg.seq < seq:
            self.counters['stale_actions'] += 1
            return
        if msg.seq > seq:
            self.counters['future_actions'] += 1
            self.get_logger().warning(f'action seq {msg.seq} ahead of state seq {seq} (slots '
                                      f'from {msg.first_slot})')
            return
        slots = self.groups[g]
        expected = len(slots) * self.slots.act_dim
        actions = np.asarray(msg.action, dtype=np.float64)
        if actions.size != expected or not np.all(np.isfinite(actions)):
            self.counters['bad_actions'] += 1
            self.get_logger().error(
                f'rejected action batch seq {msg.seq}: expected {expected} finite values '
                f'({len(slots)} slots x {self.slots.act_dim}), got {actions.size} '
                f'(finite: {bool(np.all(np.isfinite(actions)))})')
            return
        # State out -> its action in (the policy's acting time and the transport, both ways).
        self.round_trips.append(time.monotonic() - self._sent_at[g])
        result = self.slots.step(actions, slots)
        self.seqs[g] += 1
        self.counters['steps'] += 1
        for end in result.ended:
            self._publish_episode(end, self.seqs[g])
            self._request_level(end.slot, end.episode_index + 2)
        self._publish_state(result, g)

    def _group_at(self, first_slot: int) -> 'int | None':
        for g, r in enumerate(self.groups):
            if r.start == first_slot:
                return g
        return None

    def _publish_episode(self, end, end_seq: int) -> None:
        self.counters['episodes'] += 1
        self.counters['faults'] += int(end.fault)
        if end.fault:
            self.get_logger().warning(
                f'slot {end.slot} episode {end.episode_index}: numerical fault (NaN/Inf or '
                'MuJoCo instability); episode truncated and flagged, env reset')
        lv = end.level
        # The level as read back from the MuJoCo model the episode ran in.
        ran = self.space.make(end.model_values) if end.model_values else lv.level
        msg = self._EpisodeResult(
            stamp=now_msg(self), role=self.role, slot=self.slot_offset + end.slot,
            simulator=self.index, episode_index=end.episode_index, end_seq=end_seq,
            generation=self.generation,
            level=level_to_msg(ran, lv.level_id, lv.learn, lv.origin),
            episode_return=end.episode_return, length=end.length, terminated=end.terminated,
            truncated=end.truncated, fault=end.fault, scored=False,
            l1_value_loss=float('nan'), positive_value_loss=float('nan'),
            mean_value=float('nan'))
        self.episode_pub.publish(msg)

    def _publish_state(self, r: StepResult, group: int = 0) -> None:
        msg = self._StateBatch()
        msg.seq = self.seqs[group]
        msg.first_slot = self.slot_offset + self.groups[group].start
        msg.simulator = self.index
        msg.generation = self.generation
        msg.num_envs = len(self.groups[group])
        msg.obs_dim = self.slots.obs_dim
        # array.array skips the generated setter's per-element checks of a list (16 Humanoid
        # slots: 0.83 ms -> 0.04 ms per message; measured by bench/perf.py); same float32s.
        msg.obs = array.array('f', r.obs.astype(np.float32).tobytes())
        msg.reward = r.reward.astype(np.float32).tolist()
        msg.terminated = r.terminated.tolist()
        msg.truncated = r.truncated.tolist()
        msg.fault = r.fault.tolist()
        msg.episode_start = r.episode_start.tolist()
        msg.final_obs = array.array('f', r.final_obs.astype(np.float32).tobytes())
        msg.level_id = [int(x) for x in r.level_id]
        msg.learn = r.learn.tolist()
        self.state_msgs[group] = msg
        self.state_pub.publish(msg)
        self._last_publish = self._sent_at[group] = time.monotonic()

    def _publish_stats(self) -> None:
        now = time.monotonic()
        rate = (self.counters['steps'] - self._stats_steps) / max(now - self._stats_t, 1e-9)
        self._stats_steps, self._stats_t = self.counters['steps'], now
        stats = dict(self.counters, foreign=self.run.foreign, steps_per_s=rate,
                     level_repeats=self.slots.level_repeats, seq=min(self.seqs))
        self.stats_pub.publish(self._Metrics(
            stamp=now_msg(self), step=max(min(self.seqs), 0),
            source=f'simulator/{self.role}' + (f'/{self.index}' if self.index else ''),
            names=list(stats), values=[float(v) for v in stats.values()]))

    def close(self) -> None:
        """Log the state -> action round trips and the step counters; close the envs."""
        if self.round_trips:
            rtt = np.asarray(self.round_trips) * 1e3
            self.get_logger().info(
                f'round trip state -> action over {rtt.size} steps: p50 {np.median(rtt):.2f} '
                f'ms, mean {rtt.mean():.2f} ms, p99 {np.percentile(rtt, 99):.2f} ms, max '
                f'{rtt.max():.0f} ms; counters '
                f'{dict(self.counters, foreign=self.run.foreign)}')
        self.slots.close()


def _without(params: list, mine: dict) -> list:
    """``params`` less the parameter objects in ``mine``."""
    dropped = {id(p) for p in mine.values()}
    return [p for p in params if id(p) not in dropped]


def main(args=None) -> int:
    """Console entry point: ``simulator --ros-args -p env:=Hopper-v5 -p num_envs:=4``."""
    return run_node(SimulatorNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
