"""teacher node: a curriculum algorithm from the registry, fed by episode-result topics.

Topics (relative to the node's namespace, e.g. /ued):
  <role>/level_request  ued_ros_msgs/LevelAssignment  subscribed: a slot needs its next level
  <role>/episode        ued_ros_msgs/EpisodeResult    subscribed: scored results (policy node)
  level_assignment      ued_ros_msgs/LevelAssignment  published: the teacher's choices
  teacher_events        ued_ros_msgs/TeacherEvent     published: insert/replay/edit/regret/...
  teacher_state         ued_ros_msgs/Metrics          published: buffer size, scores, counters
Parameters: ``algo`` (one of the registry), ``env``, ``seed``, ``varied``, checkpointing, and
the algorithm's own hyperparameters as ``algo_config.<field>``.

Start. A slot's first level (episode 0) is answered once every role's simulator has asked
for it and every role's policy has published on ``<role>/episode`` for ``DISCOVERY_SETTLE_S``
(simulators repeat the request until then), so no early result is lost to endpoint discovery.

Resume. With ``resume`` the teacher state (level buffer, generator, VAE, RNG: the teacher's
``state_dict``) is restored from ``checkpoint_path``; a checkpoint of another algorithm or env,
or a malformed one, is rejected with exit code 2. Level ids continue after the largest id in
``teacher_levels.csv`` (ids handed out after the checkpoint are never reused for other
levels), and ``teacher_events.csv`` is cut back to the checkpoint, whose state it describes.

Records. Every event published on ``teacher_events`` is written to ``teacher_events.csv`` by
the same call (``_publish_event``: proposals, manual_ignored, fault_ignored, dropped and the
algorithm's own events). ``teacher_levels.csv`` has, per episode key (role, slot, generation,
episode_index), the level assigned, the level that ran (from the episode's result) and any
assignment that did not run, with the reason (``core.level_log``).
"""

from __future__ import annotations

import functools
import math
import os
import time

from rclpy.node import Node

from ued_ros.core import checkpoint as ckpt
from ued_ros.core.errors import CheckpointError, UedError
from ued_ros.core.level_log import LevelLog, handed_out_ids
from ued_ros.core.levels import MANUAL_ORIGIN, level_space
from ued_ros.core.teachers.base import EpisodeOutcome, REGISTRY, algorithm_names, make_teacher
from ued_ros.ros.common import (EVENT_PUB_QOS, EVENT_QOS, Connected, declare_config,
                                declare_env_options, declare_param, declare_run_id, level_to_msg,
                                msg_to_level, now_msg, run_node)
from ued_ros.ros.csvlog import CsvLog, read_rows

__all__ = ['TeacherNode', 'main']


class TeacherNode(Node):
    """Moves messages between ROS topics and a pure :class:`~ued_ros.core.teachers.Teacher`."""

    def __init__(self, **kwargs):
        """Declare parameters, build the algorithm, subscribe to every role it needs."""
        super().__init__('teacher', **kwargs)

        declare = functools.partial(declare_param, self)

        algos = algorithm_names()
        self.algo = declare('algo', 'dr', f'curriculum algorithm: one of {", ".join(algos)}')
        self.env_id = declare('env', 'Hopper-v5', 'Gymnasium MuJoCo v5 environment id')
        self.seed = declare('seed', 0, 'seed of the teacher\'s random number generators')
        self.run = declare_run_id(self)
        varied = declare('varied', [''], 'level parameters the curriculum varies (empty: the '
                         'schema default for the env)')
        self.checkpoint_path = declare('checkpoint_path', '',
                                       'teacher checkpoint file ("" disables checkpoints)')
        self.checkpoint_every = declare('checkpoint_every_episodes', 100,
                                        'episodes between teacher checkpoints')
        resume = declare('resume', False, 'load checkpoint_path at start if it exists')
        self.log_dir = declare('log_dir', '',
                               'directory for teacher_levels.csv / teacher_events.csv ("": none)')
        self.stats_period = declare('stats_period_s', 1.0, 'period of teacher_state messages')
        self.event_hold = declare(
            'event_hold_s', 10.0, 'teacher_events published before any subscriber (the '
            'recorder) matched are held up to this long after start-up and sent, in order, once '
            'one has (a restarted teacher is discovered in 1-3 s; 0: never held)',
            floats=(0.0, 120.0))
        self.executor_kind = declare('executor', 'single', 'rclpy executor: single or events')
        threads = declare('torch_threads', 1, 'torch threads for generator/VAE updates (one per '
                          'process: two collapse when another process holds a core)')
        if self.algo not in REGISTRY:
            from ued_ros.core.errors import UnknownNameError

            raise UnknownNameError('algorithm', self.algo, algos)
        varied = [v for v in varied if v]
        self.env_options = declare_env_options(self, self.env_id)
        self.space = level_space(self.env_id, varied or None, self.env_options)
        cls = REGISTRY[self.algo]
        read_config = None
        config = None
        if cls.config_cls is not None:
            read_config = declare_config(self, 'algo_config', cls.config_cls())
            config = read_config()
        if threads > 0:
            import torch

            torch.set_num_threads(threads)
        self.teacher = make_teacher(self.algo, self.space, config, self.seed)
        self._make_teacher = lambda: make_teacher(self.algo, self.space, config, self.seed)
        self.logs: dict[str, CsvLog] = {}
        if self.log_dir:
            self.logs = {name: CsvLog(os.path.join(self.log_dir, f'teacher_{name}.csv'))
                         for name in ('levels', 'events')}
        if resume and self.checkpoint_path and os.path.exists(self.checkpoint_path):
            state = self.verify_checkpoint(self.checkpoint_path, self.teacher)
            if 'events' in self.logs:
                self.logs['events'].resume_at((state.get('logs') or {}).get('events'))
            self.get_logger().info(
                f'resumed teacher from {self.checkpoint_path} '
                f'({self.teacher.episodes_observed} episodes observed)')
        # teacher_levels.csv: per episode key the level assigned, the one that ran, and any
        # assignment that did not run, with the reason (core.level_log).
        self.level_log = LevelLog()
        if resume and 'levels' in self.logs:
            rows = read_rows(self.logs['levels'].path)
            self.level_log.restore(rows)
            ids = handed_out_ids(rows)
            if ids and self.teacher.skip_level_ids(max(ids)):
                self.get_logger().info(
                    f'level ids continue at {max(ids) + 1} (ids up to {max(ids)} were handed '
                    'out before the restart)')

        from ued_ros_msgs.msg import EpisodeResult, LevelAssignment, Metrics, TeacherEvent

        self._LevelAssignment, self._Metrics, self._Event = LevelAssignment, Metrics, TeacherEvent
        pub = lambda *a: self.run.publisher(self.create_publisher(*a))  # noqa: E731
        # role -> the link from its policy's episode results to us (see _on_request).
        self._results_link: dict[str, Connected] = {}
        self.assign_pub = pub(LevelAssignment, 'level_assignment', EVENT_PUB_QOS)
        self.event_pub = pub(TeacherEvent, 'teacher_events', EVENT_PUB_QOS)
        # Events held until the recorder (any subscriber) matched: _release_events.
        self._held: 'list | None' = [] if self.event_hold > 0 else None
        self._t_start = time.monotonic()
        self.state_pub = pub(Metrics, 'teacher_state', EVENT_PUB_QOS)
        for role in self.teacher.roles:
            topic = f'{role}/level_request'
            self.create_subscription(LevelAssignment, topic,
                                     self.run.checked(self._on_request, topic), EVENT_QOS)
            topic = f'{role}/episode'
            sub = self.create_subscription(EpisodeResult, topic,
                                           self.run.checked(self._on_episode, topic), EVENT_QOS)
            self._results_link[role] = Connected(sub.get_publisher_count)
        # Episode key (role, slot, generation, episode_index) -> assignment message (idempotent
        # answers to repeated requests, one propose() call per episode).
        self._answers: dict[tuple, object] = {}
        self._roles_ready: dict[int, set[str]] = {}
        self._episodes_since_ckpt = 0
        self._dirty = False  # nothing to save before the first request or result
        self.counters = {'requests': 0, 'proposals': 0, 'results': 0, 'ignored_faults': 0,
                         'ignored_manual': 0, 'stale_requests': 0}
        self.create_timer(self.stats_period, self._publish_state)
        self.get_logger().info(
            f'algo {self.algo} on {self.env_id} ({", ".join(self.space.varied)}); roles '
            f'{", ".join(self.teacher.roles)}')

    # -- requests and proposals ------------------------------------------------------------
    def _on_request(self, msg) -> None:
        self.counters['requests'] += 1
        self._dirty = True
        # Students that play the same levels (PAIRED family) start together: the first level
        # of a slot is handed out once every role's simulator has asked for it (a simulator
        # repeats its request until answered). Otherwise a protagonist whose processes came up
        # first could run far ahead of an antagonist still starting.
        # Nor does a slot start before every role's policy can deliver its episode results
        # here: the first episodes of Hopper end within a second, and a result published
        # before the policy's publisher has matched our subscription is lost (volatile topic),
        # its level never scored.
        ready = self._roles_ready.setdefault(int(msg.slot), set())
        ready.add(msg.role)
        if msg.episode_index == 0:
            links_up = [link.up() for link in self._results_link.values()]  # each wait runs
            if not (ready >= set(self.teacher.roles) and all(links_up)):
                return
        key = (msg.role, int(msg.slot), int(msg.generation), int(msg.episode_index))
        answer = self._answers.get(key)
        if answer is None and self.level_log.reported(*key):
            # Stale: the episode already ran and reported (the request was repeated, or read
            # after the result); an assignment now could never run (core.level_log).
            self.counters['stale_requests'] += 1
            return
        if answer is None:
            proposal = self.teacher.propose(msg.role, int(msg.slot))
            self.counters['proposals'] += 1
            answer = self._LevelAssignment(
                stamp=now_msg(self), role=msg.role, slot=msg.slot,
                episode_index=msg.episode_index, generation=msg.generation,
                instance=msg.instance, score=float(proposal.score),
                level=level_to_msg(proposal.level, proposal.level_id, proposal.learn,
                                   proposal.origin))
            self._answers[key] = answer
            self._answers.pop(key[:3] + (key[3] - 3,), None)
            self._publish_event(proposal.origin, proposal.level_id, proposal.score,
                                self._episode_name(msg))
            for row in self.level_log.assigned(
                    msg.role, msg.slot, msg.generation, msg.episode_index, proposal.level_id,
                    proposal.origin, proposal.learn, proposal.score, proposal.level.as_dict()):
                self._log('levels', row)
        self.assign_pub.publish(answer)

    @staticmethod
    def _episode_name(msg) -> str:
        """An episode's key in event details: '<role> slot S generation G episode E'."""
        return (f'{msg.role} slot {msg.slot} generation {msg.generation} episode '
                f'{msg.episode_index}')

    def _log_ran(self, msg, reason: str = '') -> None:
        """teacher_levels.csv: the level episode ``msg`` ran, and an assignment it displaced."""
        lv = msg.level
        for row in self.level_log.ran(
                msg.role, msg.slot, msg.generation, msg.episode_index, lv.level_id, lv.origin,
                lv.learn, dict(zip(lv.names, lv.values)), msg.episode_return, reason):
            self._log('levels', row)
            if row['status'] == 'dropped':
                self._publish_event('dropped', int(row['level_id']), float('nan'),
                                    f'{msg.role} slot {msg.slot} generation {row["generation"]} '
                                    f'episode {row["episode_index"]}: {row["reason"]}')

    def _on_episode(self, msg) -> None:
        self.counters['results'] += 1
        self._dirty = True
        if msg.level.origin == MANUAL_ORIGIN:
            # Set on the simulator from outside the curriculum: not a teacher's level, and its
            # return says nothing about one (docs/CURRICULA.md).
            self.counters['ignored_manual'] += 1
            self._log_ran(msg, 'manual level (set from outside the curriculum): not scored')
            self._publish_event('manual_ignored', msg.level.level_id, msg.episode_return,
                                f'{self._episode_name(msg)}: manual level (set from outside '
                                'the curriculum), not scored')
            return
        if msg.fault:
            self.counters['ignored_faults'] += 1
            self._log_ran(msg, 'numerical fault: not a real return, not scored')
            self._publish_event('fault_ignored', msg.level.level_id, msg.episode_return,
                                f'{self._episode_name(msg)}: numerical fault, not a real return')
            return
        try:
            level = msg_to_level(self.space, msg.level)
        except UedError as exc:
            self.get_logger().error(f'episode result with invalid level ignored: {exc}')
            self._log_ran(msg, f'invalid level, not scored: {exc}')
            return
        self._log_ran(msg)
        outcome = EpisodeOutcome(
            level_id=int(msg.level.level_id), level=level, role=msg.role, slot=int(msg.slot),
            episode_return=float(msg.episode_return), length=int(msg.length),
            terminated=bool(msg.terminated), learn=bool(msg.level.learn),
            l1_value_loss=float(msg.l1_value_loss),
            positive_value_loss=float(msg.positive_value_loss),
            mean_value=float(msg.mean_value))
        for event in self.teacher.observe(outcome):
            self._publish_event(event.kind, event.level_id, event.value, event.detail)
        self._episodes_since_ckpt += 1
        if self.checkpoint_path and self._episodes_since_ckpt >= self.checkpoint_every:
            self.save_checkpoint()

    def _log(self, name: str, row: dict) -> None:
        log = self.logs.get(name)
        if log is not None:
            log.write(row)

    def _publish_event(self, kind: str, level_id: int, value: float, detail: str) -> None:
        """The one writer of teacher events: the ``teacher_events`` topic and its CSV.

        Until a subscriber has matched (at most ``event_hold_s`` after start-up) events are
        held and then sent in order, so the bag of a restarted teacher misses none of them.
        """
        value = float(value) if value is not None else math.nan
        msg = self._Event(stamp=now_msg(self), algo=self.algo, kind=kind,
                          level_id=int(level_id), value=value, detail=detail)
        if self._held is not None:
            self._held.append(msg)
            self._release_events()
        else:
            self.event_pub.publish(msg)
        self._log('events', {'time': time.time(), 'episodes': self.teacher.episodes_observed,
                             'kind': kind, 'level_id': int(level_id), 'value': value,
                             'detail': detail})

    def _release_events(self) -> None:
        """Send the held events once a subscriber matched or ``event_hold_s`` passed."""
        if self._held is None:
            return
        matched = self.event_pub.get_subscription_count() > 0
        if matched or time.monotonic() - self._t_start >= self.event_hold:
            held, self._held = self._held, None
            for msg in held:
                self.event_pub.publish(msg)
            if held and not matched:
                self.get_logger().info(
                    f'{len(held)} teacher events sent after {self.event_hold:.0f} s without a '
                    'subscriber (none records them)')

    def _publish_state(self) -> None:
        self._release_events()
        stats = {k: float(v) for k, v in self.teacher.stats().items()}
        stats.update({k: float(v) for k, v in self.counters.items()})
        stats['foreign'] = float(self.run.foreign)
        self.state_pub.publish(self._Metrics(
            stamp=now_msg(self), source=f'teacher/{self.algo}',
            step=int(self.teacher.episodes_observed), names=list(stats),
            values=list(stats.values())))

    def verify_checkpoint(self, path: str, teacher=None) -> dict:
        """Load ``path``, check algorithm and env, restore it into ``teacher``.

        ``teacher`` defaults to a throw-away instance; raises :class:`CheckpointError` naming the
        file and what differs.
        """
        state = ckpt.load(path)
        if state.get('algo') != self.algo or state.get('env') != self.env_id:
            raise CheckpointError(
                f'teacher checkpoint {path!r} is for algo {state.get("algo")!r} env '
                f'{state.get("env")!r}; this node runs algo {self.algo!r} env {self.env_id!r}')
        teacher = teacher if teacher is not None else self._make_teacher()
        try:
            teacher.load_state_dict(state['teacher'])
        except CheckpointError as exc:
            raise CheckpointError(f'teacher checkpoint {path!r}: {exc}') from None
        except (KeyError, TypeError, ValueError, RuntimeError, IndexError) as exc:
            raise CheckpointError(f'teacher checkpoint {path!r} is malformed or does not '
                                  f'match {self.algo!r}: {type(exc).__name__}: {exc}') from None
        return state

    def save_checkpoint(self) -> None:
        """Write the teacher state and log offsets atomically to ``checkpoint_path``."""
        if not self.checkpoint_path:
            return
        t = time.monotonic()
        ckpt.save(self.checkpoint_path, {
            'algo': self.algo, 'env': self.env_id, 'teacher': self.teacher.state_dict(),
            'logs': {name: log.offset() for name, log in self.logs.items()}})
        self._episodes_since_ckpt = 0
        self.get_logger().debug(f'teacher checkpoint in {time.monotonic() - t:.3f} s')

    def close(self) -> None:
        """Save a last checkpoint (if anything happened since the start)."""
        try:
            if self._dirty:
                self.save_checkpoint()
        except Exception as exc:  # noqa: BLE001 - never lose the shutdown to a save error
            self.get_logger().error(f'final teacher checkpoint failed: {exc}')
        for log in self.logs.values():
            log.close()


def main(args=None) -> int:
    """Console entry point: ``teacher --ros-args -p algo:=plr_robust``."""
    return run_node(TeacherNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
