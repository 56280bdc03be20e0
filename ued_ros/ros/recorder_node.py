"""recorder node: writes selected topics to a rosbag2 bag with rosbags (MCAP or sqlite3).

Subscribes to each topic of ``topics`` in serialized form (no decoding) once it has a
publisher in the ROS graph, with its type taken from the graph, and writes the CDR bytes with
the message definitions, so ``ros2 bag info`` / ``AnyReader`` read the bag. Parameters:
``topics`` (names, relative names resolve in the node's namespace), ``bag_path``, ``storage``
(mcap | sqlite3), ``flush_every_s`` (make what was written survive a SIGKILL every N s),
``split_every_s`` (close the bag and start ``<bag_path>_<k>`` every N s; 0 = one bag),
``catch_up``.

Late joining: discovery takes a moment, and a volatile subscription misses what a publisher
sent before the two matched. The graph's event publishers keep their last messages for late
joiners (``EVENT_PUB_QOS``, transient-local), and the recorder asks for them where every
publisher of a topic offers that (as ``ros2 bag record`` adapts its QoS to the publishers, and
best-effort where one publisher is), so a recorder started after the graph still records its
first episodes. ``catch_up: false`` takes only what is new: a recorder restarted beside running
publishers, whose history the previous bag already holds, would otherwise record it twice.

Crash safety: rosbags writes nothing durable before ``close()`` (see :mod:`ued_ros.bag`), so the
recorder flushes the bag every ``flush_every_s``; a recorder killed with SIGKILL leaves an
unfinished bag holding everything up to the last flush, which ``python -m ued_ros.bag repair``
(run by ``ued-ros train`` itself) turns into a finished one. The bag is created at the first
timer tick or message, after the parameters were checked: a rejected start writes nothing.
"""

from __future__ import annotations

import copy
import functools
import importlib
import os
import time

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSDurabilityPolicy, QoSPolicyKind, QoSReliabilityPolicy

from ued_ros.bag import STORAGES, BagWriter
from ued_ros.core.errors import ConfigError, UnknownNameError
from ued_ros.ros.common import (EVENT_PUB_QOS, EVENT_QOS, declare_param, declare_run_id,
                                run_node)

__all__ = ['RecorderNode', 'main']


def _msg_class(type_name: str):
    pkg, _, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


class RecorderNode(Node):
    """Records topics to a bag."""

    def __init__(self, **kwargs):
        """Declare parameters, open the bag, start discovering topics."""
        super().__init__('recorder', **kwargs)

        declare = functools.partial(declare_param, self)

        topics = declare('topics', ['teacher_events', 'teacher_state', 'level_assignment'],
                         'topics to record (relative names resolve in this namespace)')
        self.bag_path = declare('bag_path', 'ued_bag', 'bag directory to create')
        self.storage = declare('storage', 'mcap', f'bag storage: {" or ".join(STORAGES)}')
        self.split_every = declare('split_every_s', 0.0,
                                   'close the bag and start <bag_path>_<k> every this many '
                                   'seconds (0: one bag)')
        self.flush_every = declare('flush_every_s', 1.0,
                                   'flush the bag every this many seconds, so that a SIGKILL '
                                   'loses at most this much (0: only at close)')
        self.executor_kind = declare('executor', 'single', 'rclpy executor: single or events')
        self.catch_up = declare('catch_up', True,
                                'record what publishers sent before this recorder joined, where '
                                'all of a topic\'s publishers keep it (transient-local, up to '
                                f'{EVENT_PUB_QOS.depth} messages); false: only what is new (a '
                                'restarted recorder, whose earlier bag holds the rest)')
        self.run = declare_run_id(self)
        if self.storage not in STORAGES:
            raise UnknownNameError('bag storage', self.storage, STORAGES)
        if self.split_every < 0 or self.flush_every < 0:
            raise ConfigError(f'split_every_s = {self.split_every!r}, flush_every_s = '
                              f'{self.flush_every!r}; allowed: >= 0 (0: off)')
        if self.bag_path and os.path.exists(self.bag_path):
            raise ConfigError(f'bag path {self.bag_path!r} already exists; allowed: a path '
                              'that does not exist yet')
        self.topics = [self.resolve_topic_name(t) for t in topics if t]
        self._part = 0
        self._opened = time.monotonic()
        self.bag: 'BagWriter | None' = None
        self.paths: list[str] = []
        self.subscribed: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self.create_timer(0.5, self._tick)
        if self.flush_every:
            self.create_timer(self.flush_every, self._flush)
        self._discover()  # subscribe at once; the bag itself opens at the first tick/message

    def _next_path(self) -> str:
        """``bag_path`` first, then the first free ``<bag_path>_<k>``."""
        path = self.bag_path
        while os.path.exists(path):
            self._part += 1
            path = f'{self.bag_path}_{self._part}'
        return path

    def _open(self) -> None:
        path = self._next_path()
        self.bag = BagWriter(path, self.storage)
        self.paths.append(path)
        self._opened = time.monotonic()
        for topic, type_name in self.subscribed.items():
            self.bag.add_topic(topic, type_name)

    def _tick(self) -> None:
        if self.bag is None:
            self._open()
        self._discover()

    def _discover(self) -> None:
        if self.bag is not None and self.split_every and \
                time.monotonic() - self._opened > self.split_every:
            self._rotate()
        for topic in self.topics:
            if topic in self.subscribed:
                continue
            # Only a topic with a publisher: the type and the durability come from what it offers.
            offered = self.get_publishers_info_by_topic(topic)
            if not offered:
                continue
            type_name = offered[0].topic_type
            if self.bag is not None:
                self.bag.add_topic(topic, type_name)
            self.subscribed[topic] = type_name
            self.counts[topic] = 0
            cls = _msg_class(type_name)
            # A ued_ros message of another run is not recorded (decoded only to check its id).
            stamped = cls if hasattr(cls, 'run_id') else None
            latched = self.catch_up and all(
                i.qos_profile.durability == QoSDurabilityPolicy.TRANSIENT_LOCAL for i in offered)
            qos = copy.copy(EVENT_PUB_QOS if latched else EVENT_QOS)
            if any(i.qos_profile.reliability == QoSReliabilityPolicy.BEST_EFFORT
                   for i in offered):
                qos.reliability = QoSReliabilityPolicy.BEST_EFFORT  # matches every publisher
            self.create_subscription(
                cls, topic, lambda data, topic=topic, cls=stamped: self._write(topic, data, cls),
                qos, raw=True, event_callbacks=SubscriptionEventCallbacks(
                    incompatible_qos=lambda event, topic=topic: self._incompatible(topic, event)))
            self.get_logger().info(f'recording {topic} [{type_name}]'
                                   + (' with what was published before' if latched else ''))

    def _incompatible(self, topic: str, event) -> None:
        """A publisher that joined after the subscription offers QoS it does not match."""
        kind = getattr(event, 'last_policy_kind', None)
        if kind == QoSPolicyKind.DURABILITY:
            what = ('volatile durability, which this recorder\'s transient-local subscription '
                    'does not match: its messages are not recorded (start the recorder with '
                    'catch_up:=false to record every publisher)')
        else:
            name = kind.name.lower() if kind is not None else 'a QoS policy'
            what = (f'an incompatible {name} policy: its messages are not recorded (the '
                    'subscription was made for the publishers there at the start)')
        self.get_logger().warning(f'{topic}: a publisher that joined later offers {what}')

    def _flush(self) -> None:
        if self.bag is not None:
            self.bag.flush()

    def _write(self, topic: str, data: bytes, cls=None) -> None:
        if cls is not None:
            from rclpy.serialization import deserialize_message

            if not self.run.accepts(deserialize_message(data, cls), topic):
                return
        if self.bag is None:
            self._open()
        self.bag.write(topic, self.get_clock().now().nanoseconds, data)
        self.counts[topic] += 1

    def _rotate(self) -> None:
        self.bag.close()
        self._open()

    def close(self) -> None:
        """Finish the bag."""
        if self.bag is None:
            return
        self.bag.close()
        self.get_logger().info(f'bag {", ".join(self.paths)}: {self.counts}')


def main(args=None) -> int:
    """Console entry point: ``recorder --ros-args -p topics:=[teacher_events] -p bag_path:=b``."""
    return run_node(RecorderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
