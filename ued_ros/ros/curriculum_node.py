"""curriculum node: applies the teacher's level assignments to simulators via ROS parameters.

Subscribes ``level_assignment`` (ued_ros_msgs/LevelAssignment) and sets, atomically, the
parameters ``env_<slot>.<param>``, ``env_<slot>.level_id``, ``.learn``, ``.origin`` and
``.episode_index`` on the simulator node of the assignment's role
(``<role>/<simulator_name>``, resolved in this node's namespace). Publishes what it applied or
what the simulator rejected on ``curriculum_events`` (ued_ros_msgs/TeacherEvent).

K simulators per role (``simulators``, ``num_envs`` slots each; ``ued_ros.core.simulators``):
an assignment names a global slot; the curriculum sets it as local slot ``slot - k * num_envs``
on simulator k (``<role>/<simulator_name>`` for k = 0, ``<role>/sim_<k>/<simulator_name>``),
one parameter client and one heartbeat (``sim_stats``) per simulator.

Calls are asynchronous (no ``spin_until_future_complete``, which costs 10-36 ms per call):
completion callbacks handle the answers. The newest assignment per (role, slot) wins.

Faults. Each simulator's ``<role>/sim_stats`` (every ``stats_period_s``, 2 s by default) is its
heartbeat: after ``heartbeat_timeout_s`` without one the simulator is logged as silent (dead or
restarting) and the assignments waiting for it are dropped (they answer the dead instance's
requests; a restarted simulator asks again); it is logged again when it is back. A parameter
set that gets no answer within ``set_timeout_s`` is given up (logged once until the simulator
answers again) and its assignments go back to the queue unless a newer one for the slot came
meanwhile: the next flush sends them again. Every call that stays unanswered is given up so
(a request lost to a restarting simulator, twice in a row, no longer stalls its slots), and the
late answer of a given-up call does not end the call sent after it.
"""

from __future__ import annotations

import functools
import time

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from ued_ros.core.errors import UedError
from ued_ros.core.levels import typed_value
from ued_ros.core.simulators import check_simulators, locate, simulator_namespace, slot_range

from ued_ros.ros.common import (EVENT_PUB_QOS, EVENT_QOS, declare_param, declare_run_id, now_msg,
                                run_node, slot_param)

__all__ = ['CurriculumNode', 'main']


class CurriculumNode(Node):
    """Sets level parameters on simulators as the teacher decides."""

    def __init__(self, **kwargs):
        """Declare parameters and subscribe to assignments."""
        super().__init__('curriculum', **kwargs)

        declare = functools.partial(declare_param, self)

        self.roles = list(declare('roles', ['protagonist'],
                                  'student roles whose simulators this node drives'))
        self.sim_name = declare('simulator_name', 'simulator',
                                'node name of each role\'s simulator (under <role>/)')
        self.simulators = declare(
            'simulators', 1, 'simulator processes per role (ued-ros train --simulators K): '
            'simulator k lives under <role>/sim_<k>/ (k = 0: under <role>/) and serves the '
            'global slots k * num_envs .. (k + 1) * num_envs - 1')
        self.sim_slots = declare('num_envs', 1, 'env slots of each simulator (with simulators '
                                 '> 1: maps a global slot to its simulator and local slot)')
        self.timeout = declare('set_timeout_s', 5.0,
                               'log a simulator as unreachable after this long without answer')
        self.heartbeat_timeout = declare(
            'heartbeat_timeout_s', 6.0,
            'log a simulator as silent (dead or restarting?) after this long without sim_stats')
        self.executor_kind = declare('executor', 'single', 'rclpy executor: single or events')
        self.run = declare_run_id(self)
        from ued_ros_msgs.msg import LevelAssignment, Metrics, TeacherEvent

        self._Event = TeacherEvent
        check_simulators(self.simulators, 'simulators =')
        if self.sim_slots < 1:
            raise UedError(f'num_envs = {self.sim_slots} is not allowed; allowed: >= 1')
        # One target per simulator: '<role>' (simulator 0) or '<role>/sim_<k>'; the node is
        # '<target>/<simulator_name>', its heartbeat '<target>/sim_stats'.
        self.targets = {(f'{r}/{simulator_namespace(k)}' if k else r): (r, k)
                        for r in self.roles for k in range(self.simulators)}
        self.param_clients = {t: AsyncParameterClient(self, f'{t}/{self.sim_name}')
                              for t in self.targets}
        self.pending: dict[tuple[str, int], object] = {}
        self.in_flight: dict[str, tuple[float, int, list]] = {}
        """Per target: (sent at, call number, assignments) of its unanswered call."""
        self._calls = 0
        self.unreachable: set[str] = set()
        self.counters = {'applied': 0, 'rejected': 0, 'superseded': 0, 'timeouts': 0}
        self.event_pub = self.run.publisher(
            self.create_publisher(TeacherEvent, 'curriculum_events', EVENT_PUB_QOS))
        self.create_subscription(LevelAssignment, 'level_assignment',
                                 self.run.checked(self._on_assignment, 'level_assignment'),
                                 EVENT_QOS)
        self.heartbeat: dict[str, float] = {}
        self.silent: set[str] = set()
        for role in self.targets:
            self.create_subscription(Metrics, f'{role}/sim_stats', self.run.checked(
                lambda m, role=role: self._on_heartbeat(role), f'{role}/sim_stats'), EVENT_QOS)
        self.create_timer(0.05, self._flush)
        self.create_timer(0.5, self._check_heartbeats)

    def _on_heartbeat(self, role: str) -> None:
        self.heartbeat[role] = time.monotonic()
        if role in self.silent:
            self.silent.discard(role)
            self.get_logger().info(f'simulator {role}/{self.sim_name} is back')

    def _check_heartbeats(self) -> None:
        now = time.monotonic()
        for role, seen in self.heartbeat.items():
            if role in self.silent or now - seen <= self.heartbeat_timeout:
                continue
            self.silent.add(role)
            dropped = [k for k in self.pending if k[0] == role]
            for k in dropped:
                del self.pending[k]
            self.in_flight.pop(role, None)
            self.get_logger().error(
                f'simulator {role}/{self.sim_name} silent for {now - seen:.1f} s (no sim_stats): '
                f'dead or restarting? dropped {len(dropped)} pending level assignment(s); '
                'waiting for it to come back')

    def _on_assignment(self, msg) -> None:
        if msg.role not in self.roles:
            self.get_logger().warning(
                f'assignment for unknown role {msg.role!r} ignored; roles: {self.roles}')
            return
        k = 0
        if self.simulators > 1:
            try:
                k, _ = locate(int(msg.slot), self.sim_slots, self.simulators)
            except ValueError as exc:
                self.get_logger().warning(f'assignment for {msg.role} ignored: {exc}')
                return
        key = (f'{msg.role}/{simulator_namespace(k)}' if k else msg.role, int(msg.slot))
        if key in self.pending:
            self.counters['superseded'] += 1
        self.pending[key] = msg
        self._flush()

    def _flush(self) -> None:
        now = time.monotonic()
        for role, client in self.param_clients.items():
            call = self.in_flight.get(role)
            if call is not None:
                if now - call[0] <= self.timeout:
                    continue
                self._give_up(role, call)
            keys = [k for k in self.pending if k[0] == role]
            if not keys or not client.services_are_ready():
                continue
            msgs = [self.pending.pop(k) for k in keys]
            self._send(role, client, msgs)

    def _send(self, role: str, client: AsyncParameterClient, msgs: list) -> None:
        params = []
        # Messages carry global slots; the simulator's env_<i>.* parameters are its own.
        offset = slot_range(self.targets[role][1], self.sim_slots).start
        for msg in msgs:
            lv = msg.level
            i = int(msg.slot) - (offset if self.simulators > 1 else 0)
            params += [Parameter(slot_param(i, n), value=typed_value(n, v))  # int: action_delay
                       for n, v in zip(lv.names, lv.values)]
            params += [Parameter(slot_param(i, 'level_id'), value=int(lv.level_id)),
                       Parameter(slot_param(i, 'learn'), value=bool(lv.learn)),
                       Parameter(slot_param(i, 'origin'), value=str(lv.origin)),
                       Parameter(slot_param(i, 'episode_index'), value=int(msg.episode_index))]
        self._calls += 1
        call = self.in_flight[role] = (time.monotonic(), self._calls, msgs)
        future = client.set_parameters_atomically(params)
        future.add_done_callback(lambda f, role=role, msgs=msgs, n=call[1]:
                                 self._done(role, msgs, f, n))

    def _give_up(self, role: str, call: tuple) -> None:
        """A call unanswered past ``set_timeout_s``: requeue its assignments (newest wins)."""
        del self.in_flight[role]
        self.counters['timeouts'] += 1
        requeued = 0
        for msg in call[2]:
            key = (role, int(msg.slot))
            if key not in self.pending:
                self.pending[key] = msg
                requeued += 1
        if role not in self.unreachable:
            self.unreachable.add(role)
            self.get_logger().error(
                f'simulator {role}/{self.sim_name} did not answer a parameter set within '
                f'{self.timeout:.1f} s (dead or restarting?); {requeued} assignment(s) sent '
                'again at the next try')

    def _done(self, role: str, msgs: list, future, call: int = 0) -> None:
        current = self.in_flight.get(role)
        if current is not None and current[1] == call:
            self.in_flight.pop(role)
        if role in self.unreachable:
            self.unreachable.discard(role)
            self.get_logger().info(f'simulator {role}/{self.sim_name} reachable again')
        try:
            result = future.result().result
        except Exception as exc:  # noqa: BLE001 - report any transport failure
            self.get_logger().error(f'setting levels on {role}: {exc}')
            return
        ok = bool(result.successful)
        kind = 'applied' if ok else 'rejected'
        self.counters[kind] += len(msgs)
        for msg in msgs:
            if not ok:
                self.get_logger().error(
                    f'{role} slot {msg.slot}: level {msg.level.level_id} rejected: '
                    f'{result.reason}')
            self.event_pub.publish(self._Event(
                stamp=now_msg(self), algo='', kind=kind, level_id=int(msg.level.level_id),
                value=float(msg.episode_index),
                detail=f'{role} slot {msg.slot}' + ('' if ok else f': {result.reason}')))


def main(args=None) -> int:
    """Console entry point: ``curriculum --ros-args -p roles:=[protagonist,antagonist]``."""
    return run_node(CurriculumNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
