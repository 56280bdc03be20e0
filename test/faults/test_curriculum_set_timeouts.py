"""A simulator that leaves the curriculum's parameter sets unanswered, twice in a row.

What a restarted simulator does to the curriculum (CI once: the set sent to the dead process
and the first one to its successor both went unanswered, and the successor never got a level).
In-process: the curriculum node and a stand-in for ``protagonist/simulator`` whose parameter
services are its own; ``set_parameters_atomically`` keeps its first two callers waiting (past
``set_timeout_s``) and answers the third at once. Then:

* each unanswered call is given up after ``set_timeout_s`` and its assignment sent again (the
  second one too: a timeout used to fire only once until an answer came, and the assignment of a
  given-up call was lost), so the level arrives with the third call;
* the late answers of the given-up calls do not end the call in flight after them, and a later
  assignment is applied as usual.
"""

import threading
import time

import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('ued_ros_msgs.msg')
from rcl_interfaces import srv  # noqa: E402
from rcl_interfaces.msg import SetParametersResult  # noqa: E402
from rclpy.callback_groups import ReentrantCallbackGroup  # noqa: E402
from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from ued_ros.core.levels import level_space  # noqa: E402

pytestmark = pytest.mark.graph

TIMEOUT_S = 0.5
WAITED = 2  # calls kept waiting


class SlowSimulator(Node):
    """``/t/protagonist/simulator``'s parameter services; the first WAITED sets wait."""

    def __init__(self, context, release: threading.Event):
        super().__init__('simulator', namespace='/t/protagonist', context=context,
                         start_parameter_services=False)
        self.release, self.calls, self.applied = release, 0, []
        group = ReentrantCallbackGroup()
        for name, kind in (('list_parameters', srv.ListParameters),
                           ('get_parameters', srv.GetParameters),
                           ('get_parameter_types', srv.GetParameterTypes),
                           ('describe_parameters', srv.DescribeParameters),
                           ('set_parameters', srv.SetParameters)):
            self.create_service(kind, f'~/{name}', lambda req, res: res, callback_group=group)
        self.create_service(srv.SetParametersAtomically, '~/set_parameters_atomically',
                            self._set, callback_group=group)

    def _set(self, request, response):
        self.calls += 1
        call = self.calls
        if call <= WAITED:
            self.release.wait(30.0)  # unanswered until the test ends it
        values = {p.name: p.value for p in request.parameters}
        self.applied.append((call, values))
        response.result = SetParametersResult(successful=True)
        return response


def _spin(executor, stop):
    while not stop.is_set():
        executor.spin_once(timeout_sec=0.02)


def _wait(predicate, timeout, what):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, \
            f'timed out after {timeout} s: {what() if callable(what) else what}'
        time.sleep(0.02)


def _level_ids(sim):
    return [(call, next(v.integer_value for k, v in values.items() if k == 'env_0.level_id'))
            for call, values in sim.applied]


def test_unanswered_sets_are_given_up_and_sent_again(ctx):
    from ued_ros_msgs.msg import LevelAssignment

    from ued_ros.ros.common import level_to_msg
    from ued_ros.ros.curriculum_node import CurriculumNode

    space = level_space('InvertedPendulum-v5')
    release, stop = threading.Event(), threading.Event()
    sim = SlowSimulator(ctx, release)
    cur = CurriculumNode(context=ctx, namespace='/t', parameter_overrides=[
        Parameter('set_timeout_s', value=TIMEOUT_S), Parameter('heartbeat_timeout_s',
                                                               value=600.0)])
    pub_node = Node('assigner', namespace='/t', context=ctx)
    pub = pub_node.create_publisher(LevelAssignment, 'level_assignment', 10)
    sim_exec = MultiThreadedExecutor(num_threads=4, context=ctx)
    sim_exec.add_node(sim)
    main_exec = SingleThreadedExecutor(context=ctx)
    main_exec.add_node(cur)
    main_exec.add_node(pub_node)
    threads = [threading.Thread(target=_spin, args=(e, stop), daemon=True)
               for e in (sim_exec, main_exec)]
    for t in threads:
        t.start()

    def assign(level_id, episode):
        pub.publish(LevelAssignment(role='protagonist', slot=0, episode_index=episode,
                                    generation=1, level=level_to_msg(
                                        space.default_level(), level_id, True, 'new')))

    try:
        _wait(lambda: pub.get_subscription_count() > 0
              and cur.param_clients['protagonist'].services_are_ready(), 20,
              'the curriculum subscribed and the stand-in\'s services discovered')
        assign(7, 1)
        _wait(lambda: sim.applied, 10 * TIMEOUT_S + 5,
              'the level on the third call (two unanswered calls given up and sent again)')
        assert sim.calls == WAITED + 1 and _level_ids(sim) == [(WAITED + 1, 7)], sim.applied
        _wait(lambda: cur.counters['applied'] == 1, 5, 'the third call\'s answer')
        assert cur.counters['timeouts'] == WAITED, cur.counters
        assert 'protagonist' not in cur.unreachable and not cur.in_flight

        # The given-up calls answer late: that ends nothing of the call sent after them.
        release.set()
        _wait(lambda: len(sim.applied) == WAITED + 1, 5, lambda: f'the late answers ({_level_ids(sim)})')
        _wait(lambda: cur.counters['applied'] == 1 + WAITED, 5, 'the late answers counted')
        assign(8, 2)
        _wait(lambda: 8 in [i for _, i in _level_ids(sim)], 5, 'a later assignment applied')
        assert sim.calls == WAITED + 2 and cur.counters['timeouts'] == WAITED, cur.counters
    finally:
        release.set()
        stop.set()
        for t in threads:
            t.join(timeout=5)
        for e in (sim_exec, main_exec):
            e.shutdown()
        for n in (sim, cur, pub_node):
            n.destroy_node()
