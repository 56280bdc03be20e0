"""The deploy node's lifecycle run-through against the robot stand-in, both real processes.

The deploy node starts unconfigured (the default: ``autostart`` false). The test drives it
through the standard lifecycle services as ``ros2 lifecycle set`` would and records what the
robot receives (every message on ``effort_controller/commands``) in each state:

unconfigured (nothing) -> configure with a missing checkpoint (refused, stays unconfigured,
ERROR naming the file) -> configure (inactive: nothing) -> activate (commands, efforts ramped
from 0 over soft_start_s) -> e-stop topic (zero, latched; reset refused while asserted) ->
reset (commands again) -> e-stop service (zero) -> deactivate (one zero command, then nothing)
-> activate (commands again: re-activation releases the latch) -> deactivate -> cleanup
(unconfigured, no command publisher) -> shutdown (finalized). Configure-time parameters are
refused while configured. Every parameter of both nodes has a value (dumped through a
parameter client).
"""

import time

import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('lifecycle_msgs')

from ued_test_helpers import start_node, stop_node, write_policy_checkpoint  # noqa: E402

pytestmark = pytest.mark.graph

SOFT_START_S = 1.0
GEAR = 200.0  # Hopper's actuator gear: efforts in [-200, 200]


class Operator:
    """In-test node: lifecycle and parameter clients, e-stop, and what the robot receives."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from lifecycle_msgs.srv import ChangeState, GetState
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter_client import AsyncParameterClient
        from std_msgs.msg import Bool, Float64MultiArray
        from std_srvs.srv import Trigger

        self.ctx = rclpy.Context()
        rclpy.init(args=[], context=self.ctx)
        self.node = rclpy.create_node('operator', context=self.ctx)
        self.exe = SingleThreadedExecutor(context=self.ctx)
        self.exe.add_node(self.node)
        self.commands: list[tuple[float, np.ndarray]] = []
        self.diag: list[tuple[float, int, str, dict]] = []
        self.node.create_subscription(
            Float64MultiArray, 'effort_controller/commands',
            lambda m: self.commands.append((time.monotonic(), np.array(m.data))), 1000)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 100)
        self.change = self.node.create_client(ChangeState, '/deploy/change_state')
        self.get = self.node.create_client(GetState, '/deploy/get_state')
        self.estop_srv = self.node.create_client(Trigger, '/deploy/estop')
        self.reset_srv = self.node.create_client(Trigger, '/deploy/reset')
        self.estop_pub = self.node.create_publisher(Bool, 'estop', 10)
        self.deploy_params = AsyncParameterClient(self.node, '/deploy')
        self.robot_params = AsyncParameterClient(self.node, '/robot')
        self.Bool, self.Trigger = Bool, Trigger
        self.ChangeState, self.GetState = ChangeState, GetState
        self.log: list[str] = []

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name.endswith(': controller'):
                self.diag.append((time.monotonic(), s.level[0], s.message,
                                  {kv.key: kv.value for kv in s.values}))

    def spin_until(self, cond, timeout, what):
        deadline = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < deadline, f'timed out waiting for {what}; ' \
                f'last diagnostics {self.diag[-1:]}'
            self.exe.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.exe.spin_once(timeout_sec=0.02)

    def call(self, future, what, timeout=30.0):
        self.spin_until(future.done, timeout, what)
        return future.result()

    def state(self) -> str:
        answer = self.call(self.get.call_async(self.GetState.Request()), 'get_state')
        return answer.current_state.label

    def transition(self, label: str) -> bool:
        from lifecycle_msgs.msg import Transition

        ids = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP,
               'shutdown': Transition.TRANSITION_UNCONFIGURED_SHUTDOWN}
        request = self.ChangeState.Request()
        request.transition.id = ids[label]
        return self.call(self.change.call_async(request), label).success

    def trigger(self, client):
        return self.call(client.call_async(self.Trigger.Request()), client.srv_name)

    def estop(self, value: bool):
        self.estop_pub.publish(self.Bool(data=value))

    def received(self, since: float, until: 'float | None' = None):
        return [c for t, c in self.commands if t >= since and (until is None or t < until)]

    def record(self, phase: str, since: float, until: float):
        got = self.received(since, until)
        peak = max((float(np.max(np.abs(c))) for c in got), default=0.0)
        self.log.append(f'{phase:<34} {len(got):>5} commands, max |effort| {peak:7.2f} N m')
        return got

    def dump(self, client) -> dict:
        """Every parameter of a node through its parameter services (as `ros2 param dump`)."""
        from rcl_interfaces.msg import ParameterType

        self.spin_until(client.services_are_ready, 30.0, 'parameter services')
        names = self.call(client.list_parameters(), 'list_parameters').result.names
        values = self.call(client.get_parameters(list(names)), 'get_parameters').values
        assert len(values) == len(names), (names, values)
        unset = [n for n, v in zip(names, values) if v.type == ParameterType.PARAMETER_NOT_SET]
        assert not unset, f'parameters without a value: {unset}'
        return dict(zip(names, values))

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def test_lifecycle_run_through_against_the_robot(ros_env, tmp_path):
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter

    ckpt = write_policy_checkpoint(tmp_path / 'policy_protagonist.pt')
    missing = tmp_path / 'no_such_policy.pt'
    robot = start_node('robot', ros_env, tmp_path / 'robot.log', 'env:=Hopper-v5')
    deploy = start_node('deploy', ros_env, tmp_path / 'deploy.log', f'checkpoint:={missing}',
                        f'soft_start_s:={SOFT_START_S}', 'state_timeout_s:=30.0')
    op = Operator()
    try:
        op.spin_until(lambda: op.get.service_is_ready() and op.change.service_is_ready(), 60.0,
                      'the lifecycle services of /deploy')
        assert op.state() == 'unconfigured'
        # Item 5: every parameter of both nodes has a value; joints is [] (a string[]).
        params = op.dump(op.deploy_params)
        assert params['joints'].type == ParameterType.PARAMETER_STRING_ARRAY
        assert list(params['joints'].string_array_value) == []
        assert params['autostart'].bool_value is False
        assert {'effort_limits', 'max_effort_step', 'position_limit_margin', 'fall_guard',
                'soft_start_s', 'hold_after_s', 'max_state_age_s', 'state_timeout_s'} <= set(
                    params)
        robot_params = op.dump(op.robot_params)
        assert list(robot_params['joints'].string_array_value) == []

        t = time.monotonic()
        op.spin_for(1.0)
        assert op.record('unconfigured', t, time.monotonic()) == []
        assert op.diag and op.diag[-1][3]['lifecycle_state'] == 'unconfigured'

        # configure with a missing checkpoint: refused, still unconfigured, ERROR naming it.
        assert op.transition('configure') is False
        assert op.state() == 'unconfigured'
        op.spin_until(lambda: op.diag[-1][1] == 2 and str(missing) in op.diag[-1][2], 10.0,
                      'ERROR diagnostics naming the missing checkpoint')
        ok = op.call(op.deploy_params.set_parameters([Parameter('checkpoint',
                                                                value=str(ckpt))]), 'set')
        assert ok.results[0].successful
        assert op.transition('configure') is True
        assert op.state() == 'inactive'
        t = time.monotonic()
        op.spin_for(1.0)
        assert op.record('inactive (configured)', t, time.monotonic()) == []
        refused = op.call(op.deploy_params.set_parameters([Parameter('checkpoint',
                                                                     value='x.pt')]), 'set')
        assert not refused.results[0].successful
        assert 'read at configure' in refused.results[0].reason

        # activate: commands, ramped from 0 over soft_start_s.
        t_act = time.monotonic()
        assert op.transition('activate') is True
        assert op.state() == 'active'
        op.spin_for(SOFT_START_S + 1.5)
        active = op.record('active (first 2.5 s)', t_act, time.monotonic())
        assert len(active) > 100
        for t_recv, c in op.commands:
            if t_recv >= t_act:
                bound = GEAR * min(1.0, (t_recv - t_act) / SOFT_START_S) + 1e-6
                assert np.all(np.abs(c) <= bound), (t_recv - t_act, c)
        early = [c for tc, c in op.commands if t_act <= tc < t_act + 0.1 * SOFT_START_S]
        late = op.received(t_act + SOFT_START_S + 0.2)
        assert early and late
        assert max(np.abs(c).max() for c in late) > max(np.abs(c).max() for c in early)

        # e-stop topic: zero effort within a few periods, latched, ERROR; reset refused.
        t_e = time.monotonic()
        op.estop(True)
        op.spin_until(lambda: op.commands[-1][0] > t_e and np.all(op.commands[-1][1] == 0.0),
                      5.0, 'zero effort after the e-stop')
        t_zero = op.commands[-1][0]
        op.spin_for(0.5)
        assert all(np.all(c == 0.0) for c in op.received(t_zero))
        op.record('e-stop (topic true)', t_zero, time.monotonic())
        op.spin_until(lambda: op.diag[-1][1] == 2 and op.diag[-1][3]['latch'] == 'estop', 5.0,
                      'ERROR with the estop latch')
        answer = op.trigger(op.reset_srv)
        assert not answer.success and 'still true' in answer.message
        op.estop(False)
        op.spin_for(0.3)
        assert all(np.all(c == 0.0) for c in op.received(t_zero))   # false releases nothing
        answer = op.trigger(op.reset_srv)
        assert answer.success, answer.message
        t_r = time.monotonic()
        op.spin_until(lambda: any(np.any(c != 0.0) for c in op.received(t_r)), 10.0,
                      'commands after the reset')
        op.spin_for(0.5)
        op.record('after ~/reset', t_r, time.monotonic())

        # e-stop service, then deactivate: one zero command, then nothing.
        assert op.trigger(op.estop_srv).success
        t_s = time.monotonic()
        op.spin_until(lambda: op.commands[-1][0] > t_s and np.all(op.commands[-1][1] == 0.0),
                      5.0, 'zero effort after the e-stop service')
        op.record('e-stop (service)', t_s, time.monotonic())
        t_d = time.monotonic()
        assert op.transition('deactivate') is True
        assert op.state() == 'inactive'
        op.spin_for(1.0)
        last = op.commands[-1]
        assert np.all(last[1] == 0.0)
        assert op.received(last[0] + 1e-9) == [] and last[0] < time.monotonic() - 0.8
        op.record('deactivate, then inactive 1 s', t_d, time.monotonic())

        # Re-activation releases the latch: commands again.
        t_a2 = time.monotonic()
        assert op.transition('activate') is True
        op.spin_until(lambda: any(np.any(c != 0.0) for c in op.received(t_a2)), 10.0,
                      'commands after re-activation')
        op.spin_for(0.5)
        op.record('re-activated', t_a2, time.monotonic())
        assert op.transition('deactivate') is True
        assert op.transition('cleanup') is True
        assert op.state() == 'unconfigured'
        op.spin_until(lambda: op.node.count_publishers('effort_controller/commands') == 0, 10.0,
                      'the command publisher to go')
        t_c = time.monotonic()
        op.spin_for(0.5)
        assert op.record('cleanup (unconfigured)', t_c, time.monotonic()) == []
        assert op.transition('shutdown') is True
        assert op.state() == 'finalized'
        assert deploy.poll() is None and robot.poll() is None
        print('\nlifecycle run-through, what the robot received:\n  ' + '\n  '.join(op.log))
    finally:
        op.close()
        stop_node(deploy)
        stop_node(robot)
