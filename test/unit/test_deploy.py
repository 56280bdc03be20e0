"""ued_ros.robot.deploy: the acting-only policy loader and the watchdog controller (no ROS)."""

import numpy as np
import pytest

from ued_ros.core import checkpoint
from ued_ros.robot.deploy import (LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, SAFE_REASONS,
                                 DeployController, load_deploy_policy)
from ued_ros.core.errors import CheckpointError, UedError
from ued_ros.core.sac.agent import SACAgent
from ued_ros.core.sac.networks import NumpyActor
from ued_ros.robot.obs_mapping import DeployError, JointStateMapper, robot_state
from ued_test_helpers import write_policy_checkpoint


@pytest.fixture(scope='module')
def hopper_ckpt(tmp_path_factory):
    return write_policy_checkpoint(tmp_path_factory.mktemp('ckpt') / 'policy_protagonist.pt')


@pytest.fixture(scope='module')
def policy(hopper_ckpt):
    return load_deploy_policy(hopper_ckpt)


def hopper_state(rng, iface):
    """Joint positions and velocities of a plausible Hopper state, in model joint order."""
    pos = rng.normal(0.0, 0.3, size=len(iface.joints))
    pos[1] += 1.25
    return pos, rng.normal(0.0, 1.0, size=len(iface.joints))


# -- loader --------------------------------------------------------------------------------

def test_loader_acts_like_the_full_agent(hopper_ckpt, policy):
    from ued_ros.analysis.transfer import load_policy

    ref = load_policy(hopper_ckpt)
    rng = np.random.default_rng(0)
    obs = rng.normal(0.0, 3.0, size=(64, policy.obs_dim))
    np.testing.assert_array_equal(policy.act(obs), ref.act(obs))
    for row in obs[:8]:
        np.testing.assert_array_equal(policy.act(row), ref.act(row))
    assert (policy.env_id, policy.obs_mode, policy.role, policy.steps) == \
        ('Hopper-v5', 'full', 'protagonist', 1234)
    assert policy.checkpoint == str(hopper_ckpt.resolve())
    assert isinstance(policy.actor, NumpyActor)
    assert policy.act(obs[0]).dtype == np.float32


def test_loader_builds_no_agent(hopper_ckpt, monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError('load_deploy_policy must not build a SACAgent')

    monkeypatch.setattr(SACAgent, '__init__', refuse)
    policy = load_deploy_policy(hopper_ckpt, 'Hopper-v5', 'full')
    assert not hasattr(policy, 'critic') and not hasattr(policy, 'replay')


def test_loader_refuses_another_env(hopper_ckpt):
    with pytest.raises(DeployError) as err:
        load_deploy_policy(hopper_ckpt, env_id='Walker2d-v5')
    assert "'Hopper-v5'" in str(err.value) and "'Walker2d-v5'" in str(err.value)


def test_loader_refuses_another_obs_mode(hopper_ckpt):
    with pytest.raises(DeployError) as err:
        load_deploy_policy(hopper_ckpt, obs_mode='proprioceptive')
    assert "'full'" in str(err.value) and "'proprioceptive'" in str(err.value)
    with pytest.raises(UedError, match="'bogus'"):
        load_deploy_policy(hopper_ckpt, obs_mode='bogus')


def test_loader_refuses_corrupt_missing_and_foreign_files(tmp_path):
    bad = tmp_path / 'policy_protagonist.pt'
    bad.write_bytes(b'\x80\x04 this is not a checkpoint')
    with pytest.raises(CheckpointError, match='corrupt') as err:
        load_deploy_policy(bad)
    assert str(bad) in str(err.value)
    with pytest.raises(CheckpointError, match='does not exist'):
        load_deploy_policy(tmp_path / 'missing.pt')
    other = tmp_path / 'teacher.pt'
    checkpoint.save(other, {'teacher': {'x': 1}})
    with pytest.raises(CheckpointError, match='not a policy checkpoint'):
        load_deploy_policy(other)


def test_loader_refuses_ant_full_and_names_the_terms(tmp_path):
    # Ant-v5's full observation: 105 values (27 joint-space + 78 contact forces), 8 actions.
    path = write_policy_checkpoint(tmp_path / 'policy_protagonist.pt', 'Ant-v5', obs_dim=105,
                                   act_low=-np.ones(8), act_high=np.ones(8))
    with pytest.raises(DeployError, match='cfrc_ext') as err:
        load_deploy_policy(path)
    assert 'proprioceptive' in str(err.value)


def test_loader_refuses_weights_that_do_not_fit_the_env(tmp_path):
    path = write_policy_checkpoint(tmp_path / 'policy_protagonist.pt', 'Hopper-v5', obs_dim=7,
                                   act_low=-np.ones(3), act_high=np.ones(3))
    with pytest.raises(DeployError, match='obs_dim 7'):
        load_deploy_policy(path)


# -- controller: commands ------------------------------------------------------------------

def test_command_is_the_policy_effort_and_matches_by_name(policy):
    iface = policy.interface
    rng = np.random.default_rng(1)
    pos, vel = hopper_state(rng, iface)
    obs = JointStateMapper(iface).observation(iface.joints, pos, vel)
    expected = iface.action_to_effort(policy.act(obs))

    model = DeployController(policy)
    model.joint_state(iface.joints, pos, vel, 0.0)
    cmd = model.tick(0.001)
    assert cmd.reason is None and not cmd.safe
    np.testing.assert_array_equal(cmd.effort, expected)

    # Names in another order, with an extra joint, give the same command.
    perm = rng.permutation(len(iface.joints))
    names = [iface.joints[i] for i in perm] + ['camera_pan']
    shuffled = DeployController(policy)
    shuffled.joint_state(names, np.append(pos[perm], 9.0), np.append(vel[perm], -9.0), 0.0)
    np.testing.assert_array_equal(shuffled.tick(0.001).effort, expected)

    # Another command order permutes the efforts accordingly.
    joints = list(reversed(iface.actuated))
    reordered = DeployController(policy, joints=joints)
    reordered.joint_state(iface.joints, pos, vel, 0.0)
    np.testing.assert_array_equal(reordered.tick(0.001).effort, expected[::-1])


def test_bad_command_joints_are_named(policy):
    with pytest.raises(DeployError, match='not actuated: rootx'):
        DeployController(policy, joints=['rootx', 'thigh_joint', 'leg_joint', 'foot_joint'])
    with pytest.raises(DeployError, match='missing: foot_joint'):
        DeployController(policy, joints=['thigh_joint', 'leg_joint'])
    with pytest.raises(DeployError, match='repeated: leg_joint'):
        DeployController(policy, joints=['thigh_joint', 'leg_joint', 'leg_joint', 'foot_joint'])
    with pytest.raises(UedError, match="'brake'"):
        DeployController(policy, safe_command='brake')
    with pytest.raises(DeployError, match='-1'):
        DeployController(policy, max_state_age_s=-1.0)


def test_default_age_limit_is_three_control_periods(policy):
    assert DeployController(policy).max_state_age_s == pytest.approx(3 * 0.008)
    assert DeployController(policy, max_state_age_s=0.5).max_state_age_s == 0.5


def test_no_state_then_fresh_then_stale_then_fresh(policy):
    iface = policy.interface
    pos, vel = hopper_state(np.random.default_rng(2), iface)
    c = DeployController(policy, max_state_age_s=0.05)
    assert c.tick(0.0).reason == 'no_state'
    c.joint_state(iface.joints, pos, vel, 0.010)
    good = c.tick(0.020)
    assert good.reason is None and np.any(good.effort != 0.0)
    assert c.tick(0.060).reason is None            # 50 ms old: still fresh
    stale = c.tick(0.061)
    assert stale.reason == 'stale'
    np.testing.assert_array_equal(stale.effort, np.zeros(3))
    c.joint_state(iface.joints, pos, vel, 0.100)
    again = c.tick(0.101)
    assert again.reason is None
    np.testing.assert_array_equal(again.effort, good.effort)
    assert c.safe_counts['no_state'] == 1 and c.safe_counts['stale'] == 1
    assert c.commands == 5 and c.policy_commands == 3


def test_non_finite_and_missing_joints_give_safe_commands_counted(policy):
    iface = policy.interface
    pos, vel = hopper_state(np.random.default_rng(3), iface)
    c = DeployController(policy, max_state_age_s=1.0)
    c.joint_state(iface.joints, pos, vel, 0.0)
    assert c.tick(0.0).reason is None
    for bad_pos, bad_vel in ((np.where(np.arange(6) == 4, np.nan, pos), vel),
                             (pos, np.where(np.arange(6) == 0, np.inf, vel))):
        # inf in a velocity would be clipped to +-10 by Hopper's observation rule: refused first.
        c.joint_state(iface.joints, bad_pos, bad_vel, 0.1)
        cmd = c.tick(0.1)
        assert cmd.reason == 'non_finite' and np.all(cmd.effort == 0.0)
    assert 'leg_joint' in c.last_error or 'rootx' in c.last_error
    names = [n for n in iface.joints if n != 'foot_joint']
    c.joint_state(names, pos[:5], vel[:5], 0.2)
    cmd = c.tick(0.2)
    assert cmd.reason == 'missing_joints' and 'foot_joint' in c.last_error
    assert c.level(0.2)[0] == LEVEL_ERROR and 'foot_joint' in c.level(0.2)[1]
    c.joint_state(iface.joints, pos[:4], vel, 0.3)
    assert c.tick(0.3).reason == 'malformed'
    assert c.safe_counts == {'no_state': 0, 'stale': 0, 'missing_joints': 1, 'non_finite': 2,
                             'malformed': 1, 'non_finite_command': 0}
    health = c.health(0.3)
    assert health.values['safe_commands'] == '4' and health.values['safe_non_finite'] == '2'
    assert set(f'safe_{r}' for r in SAFE_REASONS) <= set(health.values)


def test_hold_repeats_the_last_policy_command_zero_does_not(policy):
    iface = policy.interface
    pos, vel = hopper_state(np.random.default_rng(4), iface)
    for mode in ('hold', 'zero'):
        c = DeployController(policy, safe_command=mode, max_state_age_s=0.05)
        first = c.tick(0.0)                   # before any policy command: zeros in both modes
        assert first.reason == 'no_state' and np.all(first.effort == 0.0)
        c.joint_state(iface.joints, pos, vel, 0.0)
        good = c.tick(0.01)
        c.joint_state(iface.joints, np.full(6, np.nan), vel, 0.02)
        bad = c.tick(0.02)
        stale = c.tick(1.0)
        assert (bad.reason, stale.reason) == ('non_finite', 'stale')
        expected = good.effort if mode == 'hold' else np.zeros(3)
        np.testing.assert_array_equal(bad.effort, expected)
        np.testing.assert_array_equal(stale.effort, expected)


def test_commands_always_finite_and_within_effort_limits(policy):
    iface = policy.interface
    rng = np.random.default_rng(5)
    c = DeployController(policy, max_state_age_s=0.05)
    t = 0.0
    for _ in range(300):
        t += 0.008
        pos, vel = rng.normal(0.0, 50.0, size=(2, 6))  # far outside training: saturates
        kind = rng.integers(4)
        if kind == 1:
            pos[rng.integers(6)] = rng.choice([np.nan, np.inf, -np.inf])
        if kind != 2:  # kind 2: no new state (goes stale)
            c.joint_state(iface.joints, pos, vel, t)
        cmd = c.tick(t + (0.1 if kind == 3 else 0.0))
        assert cmd.effort.shape == (3,) and np.all(np.isfinite(cmd.effort))
        assert np.all(cmd.effort >= iface.effort_low) and np.all(cmd.effort <= iface.effort_high)


def test_a_non_finite_policy_output_falls_back_to_zero(hopper_ckpt):
    broken = load_deploy_policy(hopper_ckpt)
    broken.actor.weights[0][:] = np.nan
    iface = broken.interface
    pos, vel = hopper_state(np.random.default_rng(6), iface)
    c = DeployController(broken, safe_command='hold')
    c.joint_state(iface.joints, pos, vel, 0.0)
    cmd = c.tick(0.0)
    assert cmd.reason == 'non_finite_command' and np.all(cmd.effort == 0.0)
    assert c.safe_counts['non_finite_command'] == 1


def test_watchdog_only_speaks_without_a_fresh_state(policy):
    iface = policy.interface
    pos, vel = hopper_state(np.random.default_rng(7), iface)
    c = DeployController(policy, max_state_age_s=0.05)
    assert c.watchdog(0.0).reason == 'no_state'
    c.joint_state(iface.joints, pos, vel, 0.01)
    assert c.watchdog(0.02) is None
    assert c.watchdog(0.07).reason == 'stale'
    assert c.commands == 2


def test_floating_base_needs_odom_and_round_trips(tmp_path):
    path = write_policy_checkpoint(tmp_path / 'policy_protagonist.pt', 'Ant-v5',
                                   obs_mode='proprioceptive')
    policy = load_deploy_policy(path, 'Ant-v5')
    iface = policy.interface
    rng = np.random.default_rng(8)
    qpos = np.zeros(iface.nq)
    qpos[:3] = (0.3, -0.2, 0.6)
    quat = rng.normal(size=4)
    qpos[3:7] = quat / np.linalg.norm(quat)
    qpos[7:] = rng.normal(0.0, 0.3, size=iface.nq - 7)
    qvel = rng.normal(0.0, 0.5, size=iface.nv)
    state = robot_state(iface, qpos, qvel)
    expected = iface.action_to_effort(policy.act(iface.observation(qpos, qvel)))

    c = DeployController(policy, max_state_age_s=0.1)
    c.joint_state(state.names, state.position, state.velocity, 0.0)
    assert c.tick(0.0).reason == 'no_state'        # joints but no odom yet
    c.odom(state.base_position, state.base_orientation, state.base_linear, state.base_angular,
           0.0)
    cmd = c.tick(0.01)
    assert cmd.reason is None
    np.testing.assert_allclose(cmd.effort, expected, rtol=1e-6, atol=1e-6)
    # A dead odometry makes the state stale even while joint_states keep coming.
    c.joint_state(state.names, state.position, state.velocity, 0.2)
    assert c.tick(0.2).reason == 'stale'
    c.odom(state.base_position, [np.nan, 0, 0, 1], state.base_linear, state.base_angular, 0.2)
    assert c.tick(0.2).reason == 'non_finite' and 'odom' in c.last_error


# -- controller: statistics and health -----------------------------------------------------

def test_period_statistics_from_tick_times(policy):
    c = DeployController(policy, window=200)
    rng = np.random.default_rng(9)
    intervals = np.full(200, 0.008)
    intervals[rng.choice(200, 4, replace=False)] = 0.020   # 2 % late ticks
    t = 10.0
    c.tick(t)
    for dt in intervals:
        t += dt
        c.tick(t)
    stats = c.period_stats()
    assert stats['n'] == 200
    assert stats['p50'] == pytest.approx(0.008)
    assert stats['p99'] == pytest.approx(0.020)
    assert stats['max'] == pytest.approx(0.020)
    assert stats['rate_hz'] == pytest.approx(200 / intervals.sum())
    # The window rolls: 200 more regular ticks forget the late ones.
    for _ in range(200):
        t += 0.008
        c.tick(t)
    stats = c.period_stats()
    assert stats['p99'] == pytest.approx(0.008) and stats['rate_hz'] == pytest.approx(125.0)
    health = c.health(t)
    assert health.values['period_p50_ms'] == '8.000'
    assert health.values['achieved_rate_hz'] == '125.00'


def test_health_levels(policy):
    iface = policy.interface
    pos, vel = hopper_state(np.random.default_rng(10), iface)
    c = DeployController(policy, max_state_age_s=0.05, warn_window_s=1.0, start_time=100.0)
    assert c.level(100.01)[0] == LEVEL_WARN                     # waiting, within the age limit
    level, message = c.level(100.06)
    assert level == LEVEL_ERROR and 'no state received' in message
    c.tick(100.06)                                              # a no_state safe command
    c.joint_state(iface.joints, pos, vel, 100.1)
    c.tick(100.1)
    assert c.level(100.1)[0] == LEVEL_WARN                      # safe command 40 ms ago
    for k in range(1, 200):
        c.joint_state(iface.joints, pos, vel, 100.1 + 0.008 * k)
        c.tick(100.1 + 0.008 * k)
    now = 100.1 + 0.008 * 199
    assert c.level(now) == (LEVEL_OK, 'commanding from fresh states')
    assert c.health(now).level_name == 'OK'
    level, message = c.level(now + 0.051)
    assert level == LEVEL_WARN and 'stale' in message
