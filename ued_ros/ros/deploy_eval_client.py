"""The in-process rclpy client of ``ued-ros deploy-eval``: it drives the robot stand-in cell by
cell and collects what the robot and the deploy node report.

:class:`DeployEvalClient` is one node (``deploy_eval`` in the evaluation's namespace): it
subscribes to ``robot_episode`` (``ued_ros_msgs/EpisodeResult``) and ``/diagnostics``, sets the
robot's parameters through its parameter services, calls its ``~/reset`` service
(``std_srvs/Trigger``, i.e. ``<ns>/robot/reset``) and waits for the episodes of each cell. The
deploy node is a lifecycle node started unconfigured: the client drives its ``configure`` and
``activate`` transitions (``lifecycle_msgs/ChangeState`` on ``<ns>/deploy/change_state``) when it
opens and ``deactivate`` when it closes, and a cell in which the deploy node latched into safe mode
fails loudly. The processes it talks to (robot,
deploy and recorder nodes) are started by :mod:`ued_ros.cli.deploy_eval`; ``check_alive`` is its
callback that raises when one of them has exited, and ``deploy_report`` returns the deploy
process's log (its path and last lines) for the message of a refused transition.
"""

from __future__ import annotations

import time
from typing import Any, Callable

__all__ = ['DeployEvalClient']


class DeployEvalClient:
    """The evaluator node of one deploy-eval (use :meth:`open` / :meth:`close`)."""

    def __init__(self, ns: str, env_id: str, obs_mode: str, limit: 'int | None',
                 drop_prob: float, recorder: bool,
                 check_alive: 'Callable[[], None]' = lambda: None,
                 deploy_report: 'Callable[[], str]' = lambda: '',
                 env_options: tuple = ()) -> None:
        self.ns, self.env_id, self.obs_mode, self.limit = ns, env_id, obs_mode, limit
        self.env_options = tuple(env_options)
        self.drop_prob, self.recorder, self._check_alive = drop_prob, recorder, check_alive
        self._deploy_report = deploy_report
        self.node = None
        self.executor = None

    def open(self) -> 'DeployEvalClient':
        """Create the node, its subscriptions and clients; wait until the graph is ready."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from lifecycle_msgs.srv import ChangeState
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter_client import AsyncParameterClient
        from std_srvs.srv import Trigger
        from ued_ros_msgs.msg import EpisodeResult

        from ued_ros.ros.common import EVENT_QOS, configure_ros_environment

        configure_ros_environment()
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context)
        self.node = rclpy.create_node('deploy_eval', namespace=self.ns, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.episodes: list = []
        self.diag: dict[str, Any] = {}
        self.node.create_subscription(EpisodeResult, 'robot_episode', self.episodes.append,
                                      EVENT_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)
        self.params = AsyncParameterClient(self.node, f'{self.ns}/robot')
        self.reset = self.node.create_client(Trigger, f'{self.ns}/robot/reset')
        self.change_state = self.node.create_client(ChangeState, f'{self.ns}/deploy/change_state')
        self._wait_ready()
        return self

    def close(self) -> None:
        """Deactivate the deploy node (a zero command and silence before its process stops),
        destroy this node and shut its context down (safe when :meth:`open` failed)."""
        import rclpy

        if self.node is not None:
            try:
                self._transition('deactivate', timeout=5.0)
            except Exception:  # noqa: BLE001 - the deploy process may be gone already
                pass
            self.node.destroy_node()
            rclpy.try_shutdown(context=self.context)
            self.node = None

    def _spin_until(self, done, timeout: float, what: str) -> None:
        from ued_ros.core.errors import UedError

        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() > deadline:
                raise UedError(f'deploy-eval: timed out after {timeout:g} s waiting for {what}')
            self._check_alive()
            self.executor.spin_once(timeout_sec=0.05)

    def _on_diag(self, msg) -> None:
        for status in msg.status:
            self.diag[status.name] = (time.monotonic(), status)

    def _status(self, node: str) -> 'Any | None':
        prefix = f'{self.ns}/{node}'
        for name, (_, status) in self.diag.items():
            if name.startswith(prefix):
                return status
        return None

    def _transition(self, label: str, timeout: float = 30.0) -> None:
        """Drive the deploy node's lifecycle transition ``label`` (configure, activate, ...)."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        from ued_ros.core.errors import UedError

        ids = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE}
        request = ChangeState.Request()
        request.transition.id = ids[label]
        future = self.change_state.call_async(request)
        self._spin_until(future.done, timeout, f'the deploy node to {label}')
        if not future.result().success:
            report = self._deploy_report()
            raise UedError(f'the deploy node refused {label}' + (f'; {report}' if report else ''))

    def _wait_ready(self) -> None:
        n = self.node
        self._spin_until(lambda: self.params.services_are_ready()
                         and self.reset.service_is_ready(), 60.0, 'the robot node')
        self._spin_until(self.change_state.service_is_ready, 60.0, 'the deploy node')
        self._transition('configure')
        self._transition('activate')
        # The deploy node is up when it commands and listens; the recorder when it listens.
        listeners = 2 if self.recorder else 1
        self._spin_until(lambda: n.count_publishers(f'{self.ns}/effort_controller/commands') >= 1
                         and n.count_subscribers(f'{self.ns}/joint_states') >= listeners
                         and self._status('deploy') is not None, 60.0, 'the deploy node')
        if self.recorder:
            self._spin_until(lambda: n.count_subscribers(
                f'{self.ns}/effort_controller/commands') >= 1, 30.0, 'the recorder')
        settle = time.monotonic() + 1.0
        self._spin_until(lambda: time.monotonic() > settle, 5.0, 'settling')

    # -- cells -----------------------------------------------------------------------------
    def _call(self, future, what: str):
        self._spin_until(future.done, 10.0, what)
        return future.result()

    def _deploy_values(self) -> dict[str, float]:
        status = self._status('deploy')
        out = {}
        for kv in (status.values if status is not None else []):
            try:
                out[kv.key] = float(kv.value)
            except ValueError:
                pass
        return out

    def run_cell(self, cell, episodes: int) -> dict[str, Any]:
        """Run ``episodes`` real-time episodes of ``cell``; returns, lengths and figures."""
        from rclpy.parameter import Parameter
        from std_srvs.srv import Trigger

        from ued_ros.core.errors import UedError

        level = ','.join(f'{k}={v:.12g}' for k, v in cell.level.as_dict().items())
        result = self._call(self.params.set_parameters_atomically([
            Parameter('level', value=level),
            Parameter('latency_ms', value=float(cell.latency_ms)),
            Parameter('obs_noise_std', value=float(cell.noise)),
            Parameter('drop_prob', value=float(self.drop_prob)),
            Parameter('paused', value=False)]), 'the robot parameters')
        if not result.result.successful:
            raise UedError(f'robot refused cell {cell.key}: {result.result.reason}')
        before = self._deploy_values()
        self.episodes.clear()
        answer = self._call(self.reset.call_async(Trigger.Request()), 'the robot reset')
        if not answer.success:
            raise UedError(f'robot reset failed: {answer.message}')
        # Episodes of the new numbering end after the reset was answered (each lasts at least
        # one control period); anything stamped before belongs to the interrupted run.
        t_reset = self.node.get_clock().now().nanoseconds
        steps = self.limit or 1000
        mine = []

        def collected() -> bool:
            mine[:] = [m for m in self.episodes
                       if m.stamp.sec * 10**9 + m.stamp.nanosec > t_reset]
            return len(mine) >= episodes

        self._spin_until(collected, episodes * steps * self.policy_dt() * 1.5 + 20.0,
                         f'{episodes} episode(s) of {cell.key}')
        # The diagnostics of the cell's last window, not of the next cell's first one.
        stop_at = time.monotonic() + 1.2
        self._spin_until(lambda: time.monotonic() > stop_at, 5.0, 'diagnostics')
        self._call(self.params.set_parameters([Parameter('paused', value=True)]),
                   'pausing the robot')
        after = self._deploy_values()
        status = self._status('deploy')
        latch = status and {kv.key: kv.value for kv in status.values}.get('latch')
        if latch not in (None, 'none'):
            raise UedError(f'cell {cell.key}: the deploy node latched {latch!r} (zero effort); '
                           f'its diagnostics: {status.message}')
        mine.sort(key=lambda m: m.stamp.sec * 10**9 + m.stamp.nanosec)
        mine = mine[:episodes]
        got = [int(m.episode_index) for m in mine]
        if got != list(range(episodes)):
            raise UedError(f'cell {cell.key}: the robot reported episodes {got} after its reset; '
                           f'expected 0..{episodes - 1} (a robot restarted or reset by someone '
                           'else during the evaluation?)')
        return {
            'returns': [float(m.episode_return) for m in mine],
            'lengths': [int(m.length) for m in mine],
            'fell': [bool(m.terminated) for m in mine],
            'episode_index': [int(m.episode_index) for m in mine],
            'period_p50_ms': after.get('period_p50_ms', float('nan')),
            'period_p99_ms': after.get('period_p99_ms', float('nan')),
            'achieved_rate_hz': after.get('achieved_rate_hz', float('nan')),
            'safe_commands': int(after.get('safe_commands', 0)
                                 - before.get('safe_commands', 0)),
        }

    def policy_dt(self) -> float:
        from ued_ros.robot.obs_mapping import robot_interface

        return robot_interface(self.env_id, self.obs_mode, self.env_options).dt
