"""Parameter sets at run time, on nodes built in-process: refused with a reason or applied.

Issue 11, items 13 and 14. A level set on a simulator from outside the curriculum is labelled
``manual`` with its own level id (never a teacher's); the curriculum's atomic set with a teacher
origin and level id passes unchanged; unknown origins, a teacher origin without a level id and
a level id without an origin are refused naming what is allowed. Parameters read only at
start-up are read-only, so a set is refused instead of reported successful and ignored.
"""

import pytest

rclpy = pytest.importorskip('rclpy')
msgs = pytest.importorskip('ued_ros_msgs.msg')
from rclpy.parameter import Parameter  # noqa: E402

from ued_ros.core.levels import (MANUAL_LEVEL_ID_BASE, MANUAL_ORIGIN, ORIGINS,  # noqa: E402
                                 SIM2REAL_PARAMS, TEACHER_ORIGINS)


def _node(ctx, cls, **params):
    return cls(context=ctx, start_parameter_services=False,
               parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])


@pytest.fixture
def sim(ctx):
    from ued_ros.ros.simulator_node import SimulatorNode

    node = _node(ctx, SimulatorNode, env='Hopper-v5', num_envs=2)
    yield node
    node.close()
    node.destroy_node()


def _labels(node, slot):
    return {k: node.get_parameter(f'env_{slot}.{k}').value
            for k in ('level_id', 'origin', 'learn', 'episode_index')}


def test_outside_level_set_is_labelled_manual(sim):
    [res] = sim.set_parameters([Parameter('env_0.gravity', value=12.5)])
    assert res.successful, res.reason
    labels = _labels(sim, 0)
    assert labels['origin'] == MANUAL_ORIGIN
    assert labels['level_id'] >= MANUAL_LEVEL_ID_BASE
    assert labels['learn'] is True and labels['episode_index'] == -1
    pending = sim.slots.pending[0]
    assert sim.slots.fresh_pending[0]
    assert pending.origin == MANUAL_ORIGIN and pending.level_id == labels['level_id']
    assert pending.level.as_dict()['gravity'] == 12.5
    assert _labels(sim, 1)['origin'] == 'fixed'  # the other slot is untouched
    # A second outside set is a level of its own: a fresh id.
    [res] = sim.set_parameters([Parameter('env_0.gear_scale', value=0.8)])
    assert res.successful, res.reason
    second = _labels(sim, 0)['level_id']
    assert second > labels['level_id']
    assert sim.slots.pending[0].level.as_dict() == pytest.approx(sim.space.make(
        {'gravity': 12.5, 'gear_scale': 0.8}).as_dict())  # the sim-to-real ones: default
    # learn given in the same set is kept.
    res = sim.set_parameters_atomically([Parameter('env_1.gravity', value=8.0),
                                         Parameter('env_1.learn', value=False)])
    assert res.successful, res.reason
    assert sim.slots.pending[1].origin == MANUAL_ORIGIN and not sim.slots.pending[1].learn


def test_curriculum_atomic_set_keeps_the_teacher_label(sim):
    res = sim.set_parameters_atomically([
        Parameter('env_1.gravity', value=11.0), Parameter('env_1.gear_scale', value=1.1),
        Parameter('env_1.level_id', value=7), Parameter('env_1.learn', value=False),
        Parameter('env_1.origin', value='new'), Parameter('env_1.episode_index', value=3)])
    assert res.successful, res.reason
    p = sim.slots.pending[1]
    assert (p.level_id, p.origin, p.learn, p.episode_index) == (7, 'new', False, 3)
    assert p.level.as_dict() == pytest.approx(sim.space.make(
        {'gravity': 11.0, 'gear_scale': 1.1}).as_dict())  # the sim-to-real ones: default


def _teacher_set(sim, slot, level_id, episode, gravity):
    return sim.set_parameters_atomically([
        Parameter(f'env_{slot}.gravity', value=gravity),
        Parameter(f'env_{slot}.level_id', value=level_id), Parameter(f'env_{slot}.learn', value=True),
        Parameter(f'env_{slot}.origin', value='new'),
        Parameter(f'env_{slot}.episode_index', value=episode)])


def test_a_stale_teacher_level_never_replaces_the_waiting_one(sim):
    """Slot 1 runs its episode 5: a teacher level for episode 5 arrives late (CI: on a fast
    machine the slot had moved on) and is dropped, so the level waiting for episode 6, the
    teacher's or a manual one, still runs there."""
    sim.started = True
    sim.slots.episode_index[1] = 5
    assert _teacher_set(sim, 1, 7, 6, 11.0).successful
    assert (sim.slots.pending[1].level_id, sim.slots.pending[1].episode_index) == (7, 6)
    res = _teacher_set(sim, 1, 8, 5, 8.0)
    assert res.successful, res.reason
    p = sim.slots.pending[1]
    assert (p.level_id, p.episode_index) == (7, 6) and p.level.as_dict()['gravity'] == 11.0
    assert sim.counters['stale_levels'] == 1
    [res] = sim.set_parameters([Parameter('env_1.gravity', value=12.5)])
    assert res.successful and sim.slots.pending[1].origin == MANUAL_ORIGIN
    assert _teacher_set(sim, 1, 9, 4, 9.0).successful
    assert sim.slots.pending[1].origin == MANUAL_ORIGIN and sim.counters['stale_levels'] == 2
    assert sim.slots.pending[1].level.as_dict()['gravity'] == 12.5
    # Slot 0 is untouched by slot 1's episodes: its level for episode 0 is stale once started.
    assert _teacher_set(sim, 0, 10, 1, 10.0).successful
    assert sim.slots.pending[0].level_id == 10


@pytest.mark.parametrize('params, words', [
    ([('env_0.origin', 'bogus')], ['bogus', 'not a known origin', *ORIGINS]),
    ([('env_0.origin', 'replay')], ['replay', 'teacher origin', 'env_0.level_id', 'manual']),
    ([('env_0.level_id', 5)], ['env_0.level_id = 5', 'without env_0.origin']),
    ([('env_0.origin', 'dr'), ('env_0.level_id', MANUAL_LEVEL_ID_BASE + 3)],
     ['teacher level ids 0 to']),
    ([('env_0.origin', 'manual'), ('env_0.level_id', 9)], ["'manual' level", 'leave it out']),
    ([('env_0.gravity', 100.0)], ['100', '14.7']),
], ids=['unknown_origin', 'teacher_origin_alone', 'level_id_alone', 'teacher_manual_id',
        'manual_teacher_id', 'out_of_range'])
def test_bad_level_sets_are_refused_with_reason(sim, params, words):
    before = sim.slots.pending[0]
    res = sim.set_parameters_atomically([Parameter(k, value=v) for k, v in params])
    assert not res.successful
    for w in words:
        assert w in res.reason, res.reason
    assert sim.slots.pending[0] is before
    assert _labels(sim, 0)['origin'] == 'fixed'


def test_origins_come_from_the_level_schema():
    from ued_ros.core.teachers import base

    assert base.ORIGINS is TEACHER_ORIGINS
    assert ORIGINS == TEACHER_ORIGINS + (MANUAL_ORIGIN,)


def test_resend_period_is_applied_live_with_validation(sim):
    for bad in (-1.0, 0.0, float('nan')):
        [res] = sim.set_parameters([Parameter('resend_period_s', value=bad)])
        assert not res.successful and 'allowed: a number of seconds > 0' in res.reason
    assert sim.resend_period == 30.0
    [res] = sim.set_parameters([Parameter('resend_period_s', value=2.5)])
    assert res.successful and sim.resend_period == 2.5


def test_resend_period_checked_at_start_up(ctx):
    from ued_ros.core.errors import UedError
    from ued_ros.ros.simulator_node import SimulatorNode

    with pytest.raises(UedError, match='resend_period_s = -2.0'):
        _node(ctx, SimulatorNode, env='Hopper-v5', resend_period_s=-2.0)


# Parameters applied live (everything else is read at start-up only, hence read-only).
LIVE = {'simulator': {'resend_period_s'}}
SLOT_LIVE = ('gravity', 'gear_scale', 'level_id', 'learn', 'origin', 'episode_index',
             *SIM2REAL_PARAMS)


def _nodes(ctx, tmp_path):
    from ued_ros.ros.curriculum_node import CurriculumNode
    from ued_ros.ros.policy_node import PolicyNode
    from ued_ros.ros.recorder_node import RecorderNode
    from ued_ros.ros.simulator_node import SimulatorNode
    from ued_ros.ros.teacher_node import TeacherNode

    return [
        _node(ctx, SimulatorNode, env='Hopper-v5'),
        _node(ctx, PolicyNode, env='Hopper-v5', eval_interval=0, **{'sac.buffer_size': 1000}),
        _node(ctx, TeacherNode, algo='plr_robust', env='Hopper-v5'),
        _node(ctx, CurriculumNode),
        _node(ctx, RecorderNode, bag_path=str(tmp_path / 'bag')),
    ]


def test_every_parameter_is_read_only_or_live(ctx, tmp_path):
    nodes = _nodes(ctx, tmp_path)
    try:
        for node in nodes:
            live = LIVE.get(node.get_name(), set()) | {'use_sim_time'}
            writable = {n for n, d in node._descriptors.items() if not d.read_only}
            writable = {n for n in writable
                        if not (n.startswith('env_') and n.split('.', 1)[1] in SLOT_LIVE)}
            assert writable <= live, (node.get_name(), sorted(writable - live))
        policy, teacher = nodes[1], nodes[2]
        assert policy.get_parameter('sac.batch_size').value > 0
        cases = [(policy, 'sac.batch_size', -5), (policy, 'sac.batch_size', 64),
                 (teacher, 'algo_config.replay_prob', 5.0),
                 (teacher, 'algo_config.replay_prob', 0.5), (policy, 'total_steps', 10)]
        for node, name, value in cases:
            before = node.get_parameter(name).value
            [res] = node.set_parameters([Parameter(name, value=value)])
            assert not res.successful, (name, value)
            assert 'read-only' in res.reason and name in res.reason, res.reason
            assert node.get_parameter(name).value == before
            desc = node.describe_parameter(name)
            assert desc.read_only
        assert 'start-up' in policy.describe_parameter('sac.batch_size').additional_constraints
    finally:
        for node in nodes:
            closer = getattr(node, 'close', None)
            if closer is not None:
                closer()
            node.destroy_node()


def test_teacher_does_not_score_manual_episodes(ctx):
    from ued_ros.ros.teacher_node import TeacherNode

    teacher = _node(ctx, TeacherNode, algo='plr', env='Hopper-v5')
    try:
        proposal = teacher.teacher.propose('protagonist', 0)

        def result(level_id, origin, gravity):
            lv = msgs.Level(level_id=level_id, env_id='Hopper-v5',
                            names=['gravity', 'gear_scale'], values=[gravity, 1.0],
                            learn=True, origin=origin)
            return msgs.EpisodeResult(role='protagonist', slot=0, episode_index=1, level=lv,
                                      episode_return=10.0, length=20, scored=True,
                                      l1_value_loss=0.5, positive_value_loss=0.3,
                                      mean_value=1.0)

        observed = teacher.teacher.episodes_observed
        # Manual, even when it carries the id of the teacher's pending level: not scored.
        teacher._on_episode(result(proposal.level_id, MANUAL_ORIGIN, 12.5))
        teacher._on_episode(result(MANUAL_LEVEL_ID_BASE + 1, MANUAL_ORIGIN, 12.5))
        assert teacher.teacher.episodes_observed == observed
        assert teacher.counters['ignored_manual'] == 2
        assert teacher.teacher.stats().get('buffer_size', 0) == 0
        # The teacher's own level is still scored when it comes back.
        teacher._on_episode(result(proposal.level_id, proposal.origin,
                                   proposal.level.as_dict()['gravity']))
        assert teacher.teacher.episodes_observed == observed + 1
    finally:
        teacher.close()
        teacher.destroy_node()


def test_manual_level_keeps_its_episode_against_a_later_curriculum_set(sim):
    def teacher_set(slot, level_id, episode):
        return [Parameter(f'env_{slot}.gravity', value=7.0),
                Parameter(f'env_{slot}.level_id', value=level_id),
                Parameter(f'env_{slot}.learn', value=True),
                Parameter(f'env_{slot}.origin', value='replay'),
                Parameter(f'env_{slot}.episode_index', value=episode)]

    [res] = sim.set_parameters([Parameter('env_0.gravity', value=12.5)])
    manual = sim.slots.pending[0]
    # The curriculum's level for the same (next) episode comes after it: slot 0's part is
    # dropped, slot 1's applies.
    res = sim.set_parameters_atomically(teacher_set(0, 4, 0) + teacher_set(1, 5, 0))
    assert res.successful, res.reason
    assert sim.slots.pending[0] == manual and sim.slots.fresh_pending[0]
    assert _labels(sim, 0)['origin'] == MANUAL_ORIGIN
    assert sim.get_parameter('env_0.gravity').value == 12.5
    assert (sim.slots.pending[1].level_id, sim.slots.pending[1].origin) == (5, 'replay')
    # Once the manual level ran (the slot reset), the curriculum's levels apply again.
    sim.slots.reset_all()
    assert sim.slots.current[0] == manual
    res = sim.set_parameters_atomically(teacher_set(0, 6, 1))
    assert res.successful, res.reason
    assert (sim.slots.pending[0].level_id, sim.slots.pending[0].origin) == (6, 'replay')


def test_integer_level_parameter_has_an_integer_descriptor(sim):
    """action_delay is whole control periods: an integer ROS parameter with the schema range."""
    from rcl_interfaces.msg import ParameterType

    [desc] = sim.describe_parameters(['env_0.action_delay'])
    assert desc.type == ParameterType.PARAMETER_INTEGER
    assert (desc.integer_range[0].from_value, desc.integer_range[0].to_value) == (0, 4)
    assert sim.get_parameter('env_0.action_delay').value == 0
    res = sim.set_parameters_atomically([
        Parameter('env_1.action_delay', value=2), Parameter('env_1.friction_scale', value=0.7),
        Parameter('env_1.obs_noise_std', value=0.02), Parameter('env_1.level_id', value=9),
        Parameter('env_1.origin', value='dr')])
    assert res.successful, res.reason
    level = sim.slots.pending[1].level
    assert (level['action_delay'], level['friction_scale'], level['obs_noise_std']) == \
        (2.0, 0.7, 0.02)
    [res] = sim.set_parameters([Parameter('env_0.action_delay', value=5)])
    assert not res.successful
    [res] = sim.set_parameters([Parameter('env_0.action_delay', value=1.0)])
    assert not res.successful                  # a double for an integer parameter
