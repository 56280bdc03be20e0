"""A recorder started after the publishers still records what they sent before it joined.

Discovery takes a moment, and a volatile subscription misses what a publisher sent before the
two matched: a recorder started last by ``ued-ros train`` missed the first 7-10 episodes of a
run under CI load, and ``ued-ros check`` rightly reported the bag and episodes.csv disagreeing.
The graph's event publishers offer transient-local durability (``EVENT_PUB_QOS``) and the
recorder asks for it where every publisher of a topic offers it; ``catch_up: false`` (a
restarted recorder) takes only what is new, and a volatile publisher is still recorded.
"""

import signal
import time

import pytest
from fault_helpers import wait_for

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('ued_ros_msgs.msg')

from ued_ros.bag import read_bag  # noqa: E402

pytestmark = pytest.mark.graph

EARLY = 40
"""Messages each publisher sends before the recorder starts."""


def _steps(bag, topic):
    return [m.msg.step for m in read_bag(bag, [topic])]


def _record_late(ros_env, tmp_path, procs, *params, join_volatile=False):
    """Publish EARLY messages on a transient-local, a volatile and a best-effort topic,
    start the recorder, publish for 2 s once it subscribed; return (bag path, messages each
    publisher sent, recorder log text)."""
    from rclpy.qos import QoSProfile, QoSReliabilityPolicy

    from ued_ros.ros.common import EVENT_PUB_QOS, EVENT_QOS

    bag = tmp_path / 'bag'
    rclpy.init()
    node = rclpy.create_node('publisher', namespace='/ued')
    latched = node.create_publisher(msgs.Metrics, 'teacher_state', EVENT_PUB_QOS)
    volatile = node.create_publisher(msgs.Metrics, 'policy_stats', EVENT_QOS)
    best_effort = node.create_publisher(msgs.Metrics, 'sim_stats', QoSProfile(
        depth=10, reliability=QoSReliabilityPolicy.BEST_EFFORT))
    pubs = [latched, volatile, best_effort]

    def publish(steps):
        for step in steps:
            for pub in pubs:
                pub.publish(msgs.Metrics(source='test', step=step, names=[], values=[]))
            rclpy.spin_once(node, timeout_sec=0.005)

    try:
        publish(range(EARLY))
        rec = procs.node('recorder_node', ros_env, 'recorder', '/ued',
                         'topics:=[teacher_state, policy_stats, sim_stats]', f'bag_path:={bag}',
                         *params)
        wait_for(lambda: (rclpy.spin_once(node, timeout_sec=0.1),
                          rec.log.read_text().count('recording /ued/') == 3)[1], 60,
                 what='the recorder to subscribe to the three topics')
        if join_volatile:
            # A volatile publisher joining the transient-local subscription does not match it.
            pubs.append(node.create_publisher(msgs.Metrics, 'teacher_state', EVENT_QOS))
            wait_for(lambda: (rclpy.spin_once(node, timeout_sec=0.1),
                              'offers volatile durability' in rec.log.read_text())[1], 30,
                     what='the incompatible-QoS warning')
        # The volatile topic's subscription has matched once a message of the second batch
        # arrives; publishing for 2 s leaves discovery that long.
        t_end = time.monotonic() + 2.0
        step = EARLY
        while time.monotonic() < t_end:
            publish([step])
            step += 1
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        rec.send_signal(signal.SIGINT)
        assert rec.wait(20) == 0, rec.log.read_text()
    finally:
        node.destroy_node()
        rclpy.shutdown()
    return bag, step, rec.log.read_text()


def test_a_late_recorder_records_the_history_of_transient_local_publishers(ros_env, tmp_path,
                                                                           procs):
    bag, sent, log = _record_late(ros_env, tmp_path, procs)
    assert 'recording /ued/teacher_state [ued_ros_msgs/msg/Metrics] with what was published' \
        in log
    assert 'recording /ued/policy_stats [ued_ros_msgs/msg/Metrics]\n' in log
    # Every message of the transient-local publisher, the ones before the recorder included.
    assert _steps(bag, '/ued/teacher_state') == list(range(sent))
    # The volatile publisher: adapted to (a transient-local subscription would not match it),
    # recorded from some point after the recorder joined, gap-free from there.
    volatile = _steps(bag, '/ued/policy_stats')
    assert volatile and volatile[0] >= EARLY, volatile[:3]
    assert volatile == list(range(volatile[0], sent))
    # A best-effort publisher: recorded too (a reliable subscription would not match it).
    best_effort = _steps(bag, '/ued/sim_stats')
    assert best_effort and best_effort[0] >= EARLY and best_effort[-1] >= sent - 10, \
        best_effort[-3:]
    assert 'offers an incompatible' not in log


def test_catch_up_false_records_only_what_is_new(ros_env, tmp_path, procs):
    bag, sent, log = _record_late(ros_env, tmp_path, procs, 'catch_up:=false')
    assert 'with what was published before' not in log
    got = _steps(bag, '/ued/teacher_state')
    assert got and got[0] >= EARLY and got == list(range(got[0], sent)), got[:3]


def test_a_volatile_publisher_joining_later_is_named(ros_env, tmp_path, procs):
    bag, sent, log = _record_late(ros_env, tmp_path, procs, join_volatile=True)
    assert 'offers volatile durability' in log and 'catch_up:=false' in log
    # The transient-local publisher's messages are all there, each once: the volatile one's
    # copies (the same steps) were not recorded.
    assert _steps(bag, '/ued/teacher_state') == list(range(sent))


def test_every_topic_a_run_records_has_transient_local_publishers(ctx, tmp_path):
    """The graph's own nodes, built in-process: a publisher of a recorded topic left volatile
    would bring the start-up race back for that topic (the recorder falls back to volatile)."""
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSDurabilityPolicy

    from ued_ros.core.algo_graph import algo_graph
    from ued_ros.ros.curriculum_node import CurriculumNode
    from ued_ros.ros.policy_node import PolicyNode
    from ued_ros.ros.simulator_node import SimulatorNode
    from ued_ros.ros.teacher_node import TeacherNode

    ns = '/ued/qos'
    kw = {'context': ctx, 'start_parameter_services': False}
    env = Parameter('env', value='InvertedPendulum-v5')
    nodes = [SimulatorNode(namespace=f'{ns}/protagonist', parameter_overrides=[env], **kw),
             PolicyNode(namespace=f'{ns}/protagonist', parameter_overrides=[
                 env, Parameter('log_dir', value=str(tmp_path / 'logs')),
                 Parameter('checkpoint_path', value=str(tmp_path / 'policy.pt'))], **kw),
             TeacherNode(namespace=ns, parameter_overrides=[
                 env, Parameter('algo', value='plr'),
                 Parameter('checkpoint_path', value=str(tmp_path / 'teacher.pt'))], **kw),
             CurriculumNode(namespace=ns, **kw)]
    try:
        offered = {}
        for node in nodes:
            for pub in node.publishers:
                offered.setdefault(pub.topic_name, []).append(pub.qos_profile.durability)
        recorded = [f'{ns}/{t}' for t in algo_graph('plr').recorder_topics()]
        assert [t for t in recorded if t not in offered] == []  # every one has a publisher
        volatile = {t: d for t in recorded for d in offered[t]
                    if d != QoSDurabilityPolicy.TRANSIENT_LOCAL}
        assert volatile == {}
    finally:
        for node in nodes:
            getattr(node, 'close', lambda: None)()
            node.destroy_node()
