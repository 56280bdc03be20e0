"""RealTimeRobot: delay line, zero-order hold, dropout, noise, exactness, levels, level specs."""

import numpy as np
import pytest

from ued_ros.analysis.transfer import DEFAULT_SEED, parse_level_spec
from ued_ros.core.envs import LevelEnv
from ued_ros.core.errors import ConfigError, LevelError, UnknownNameError
from ued_ros.core.levels import level_space
from ued_ros.robot.obs_mapping import DeployError
from ued_ros.robot.robot_sim import CommandError, RealTimeRobot, RobotSettings

ENV = 'Hopper-v5'
DT = 0.008


def _commands(n: int, seed: int = 0) -> np.ndarray:
    """``n`` distinct efforts per actuated joint (N m; within Hopper's +-200 range)."""
    return np.random.default_rng(seed).uniform(-150.0, 150.0, (n, 3))


def _applied(robot: RealTimeRobot, commands: np.ndarray) -> np.ndarray:
    """Submit command k at time k*dt, step at k*dt; the command held at each step."""
    out = []
    for k, c in enumerate(commands):
        robot.submit(c, k * robot.dt)
        robot.step(k * robot.dt)
        out.append(robot.held_command)
    return np.array(out)


@pytest.fixture(scope='module')
def robot():
    r = RealTimeRobot(ENV, max_episode_steps=1000)
    yield r
    r.close()


def _fresh(robot: RealTimeRobot, **settings) -> RealTimeRobot:
    robot.set_pending_settings(RobotSettings(**settings))
    robot.set_pending_level(robot.space.default_level())
    robot.reset()
    return robot


def test_dt_and_default_order(robot):
    assert robot.dt == pytest.approx(DT)
    assert robot.joints == ('thigh_joint', 'leg_joint', 'foot_joint')
    assert robot.seed == DEFAULT_SEED


@pytest.mark.parametrize('periods', [1, 3])
def test_latency_shifts_applied_commands_by_whole_periods(robot, periods):
    commands = _commands(20)
    ref = _applied(_fresh(robot), commands)
    np.testing.assert_array_equal(ref, commands)  # no latency: applied at its own step
    got = _applied(_fresh(robot, latency_ms=periods * DT * 1000.0), commands)
    np.testing.assert_array_equal(got[:periods], 0.0)  # zeros before the first arrives
    np.testing.assert_array_equal(got[periods:], commands[:-periods])


def test_latency_between_periods_rounds_up(robot):
    commands = _commands(20)
    # 1.2 periods: the first step at >= t + latency is two periods later.
    got = _applied(_fresh(robot, latency_ms=1.2 * DT * 1000.0), commands)
    np.testing.assert_array_equal(got[:2], 0.0)
    np.testing.assert_array_equal(got[2:], commands[:-2])
    # A command that arrives mid-period with no latency is applied at the next step.
    r = _fresh(robot)
    r.submit(commands[0], 0.5 * DT)
    r.step(0.0)
    np.testing.assert_array_equal(r.held_command, 0.0)
    r.step(DT)
    np.testing.assert_array_equal(r.held_command, commands[0])
    # 0.5 periods of latency on a command at 0.6 periods: due at 1.1, applied at step 2.
    r = _fresh(robot, latency_ms=0.5 * DT * 1000.0)
    r.submit(commands[1], 0.6 * DT)
    r.step(DT)
    np.testing.assert_array_equal(r.held_command, 0.0)
    r.step(2 * DT)
    np.testing.assert_array_equal(r.held_command, commands[1])


def test_zero_order_hold_and_newest_wins(robot):
    r = _fresh(robot)
    c = _commands(3)
    r.submit(c[0], 0.0)
    for k in range(5):  # no new command: the previous one stays
        r.step(k * DT)
        np.testing.assert_array_equal(r.held_command, c[0])
    r.submit(c[1], 5 * DT)
    r.submit(c[2], 5 * DT)  # two in one period: the newest is applied
    r.step(5 * DT)
    np.testing.assert_array_equal(r.held_command, c[2])
    assert r.in_flight == 0


def test_delay_line_stays_short_while_paused(robot):
    r = _fresh(robot, latency_ms=3 * DT * 1000.0)
    c = _commands(500)
    for k, cmd in enumerate(c):  # commands keep coming, no step (paused)
        r.submit(cmd, k * DT)
    assert r.in_flight <= 5
    r.step(len(c) * DT)  # the last two are still on their way
    np.testing.assert_array_equal(r.held_command, c[-3])
    r.step((len(c) + 3) * DT)
    np.testing.assert_array_equal(r.held_command, c[-1])


def test_bad_commands_rejected_and_previous_stays(robot):
    r = _fresh(robot)
    before = dict(r.counters)
    c = _commands(1)[0]
    r.submit(c, 0.0)
    with pytest.raises(CommandError, match='2 values; allowed: exactly 3') as e:
        r.submit([1.0, 2.0], 0.0)
    assert e.value.kind == 'length'
    with pytest.raises(CommandError, match='NaN') as e:
        r.submit([1.0, np.nan, 2.0], 0.0)
    assert e.value.kind == 'non_finite'
    r.step(0.0)
    np.testing.assert_array_equal(r.held_command, c)
    assert r.counters['rejected_length'] - before['rejected_length'] == 1
    assert r.counters['rejected_non_finite'] - before['rejected_non_finite'] == 1
    assert r.counters['received'] - before['received'] == 3


def test_dropout_rate_and_reproducible(robot):
    def drops():
        r = _fresh(robot, drop_prob=0.3)
        return np.array([not r.submit(c, k * DT) for k, c in enumerate(_commands(4000))])

    a, b = drops(), drops()
    np.testing.assert_array_equal(a, b)  # reset restarts the seeded stream
    assert a.mean() == pytest.approx(0.3, abs=0.03)  # ~4.4 sigma
    r = _fresh(robot, drop_prob=1.0)
    r.submit(_commands(1)[0], 0.0)
    r.step(0.0)
    np.testing.assert_array_equal(r.held_command, 0.0)  # a dropped command is never applied


def test_noise_std_and_physics_untouched():
    std = 0.05
    clean = RealTimeRobot(ENV, max_episode_steps=1000)
    noisy = RealTimeRobot(ENV, max_episode_steps=1000,
                          settings=RobotSettings(obs_noise_std=std))
    try:
        residuals = []
        for k, c in enumerate(_commands(300, seed=1) * 0.2):
            for r in (clean, noisy):
                r.submit(c, k * DT)
                r.step(k * DT)
            np.testing.assert_array_equal(noisy.env.data.qpos, clean.env.data.qpos)
            np.testing.assert_array_equal(noisy.env.data.qvel, clean.env.data.qvel)
            truth, seen = noisy.true_state(), noisy.observe()
            residuals.append(np.concatenate((seen.position - truth.position,
                                             seen.velocity - truth.velocity)))
        res = np.concatenate(residuals)
        assert res.size == 300 * 12
        assert res.std() == pytest.approx(std, rel=0.05)
        assert abs(res.mean()) < 4 * std / np.sqrt(res.size)
        assert clean.episode_return == noisy.episode_return
        np.testing.assert_array_equal(clean.observe().position, clean.true_state().position)
    finally:
        clean.close()
        noisy.close()


def test_noise_on_floating_base_odometry():
    std = 0.1
    r = RealTimeRobot('Ant-v5', 'proprioceptive', settings=RobotSettings(obs_noise_std=std))
    try:
        truth = r.true_state()
        samples = [r.observe() for _ in range(400)]
        pos = np.array([s.base_position - truth.base_position for s in samples])
        lin = np.array([s.base_linear - truth.base_linear for s in samples])
        assert pos.std() == pytest.approx(std, rel=0.1)
        assert lin.std() == pytest.approx(std, rel=0.1)
        for s in samples[:5]:  # the orientation stays the exact unit quaternion
            np.testing.assert_array_equal(s.base_orientation, truth.base_orientation)
    finally:
        r.close()


def test_ideal_robot_equals_level_env_rollout():
    """No latency, noise or drops: the same seeds and actions give the LevelEnv returns."""
    steps = 120
    space = level_space(ENV)
    _, level = parse_level_spec(space, 'level1')
    robot = RealTimeRobot(ENV, level=level, max_episode_steps=steps)
    env = LevelEnv(ENV, space, steps)
    rng = np.random.default_rng(7)
    try:
        want = []
        for j in range(3):
            env.reset(level, seed=DEFAULT_SEED + j)
            total, done, actions = 0.0, False, []
            while not done:
                effort = rng.uniform(-60.0, 60.0, 3)
                actions.append(effort)
                _, rew, te, tr, _ = env.step(robot.iface.effort_to_action(effort))
                total += rew
                done = te or tr
            want.append((total, len(actions), te, tr, actions))
        got = []
        t = 0.0
        for _, _, _, _, actions in want:
            for effort in actions:
                robot.submit(effort, t)
                result = robot.step(t)
                t += robot.dt
            assert result is not None
            got.append(result)
        for (ret, n, te, tr, _), ep, j in zip(want, got, range(3)):
            assert ep.episode_index == j
            assert ep.episode_return == ret
            assert (ep.length, ep.fell, ep.truncated, ep.fault) == (n, te, tr, False)
            assert ep.level.as_dict() == pytest.approx(level.as_dict(), rel=1e-9)
    finally:
        robot.close()
        env.close()


def test_level_applied_only_at_reset():
    space = level_space(ENV)
    r = RealTimeRobot(ENV, max_episode_steps=10)
    try:
        _, level3 = parse_level_spec(space, 'level3')
        r.step(0.0)
        r.set_pending_level(level3)
        r.set_pending_settings(RobotSettings(latency_ms=8.0))
        assert r.env.read_level() == pytest.approx(space.default_level().as_dict())
        assert r.settings.latency_ms == 0.0
        results = [r.step(k * DT) for k in range(1, 10)]
        first = results[-1]
        assert first is not None and all(x is None for x in results[:-1])
        assert first.level.as_dict() == pytest.approx(space.default_level().as_dict())
        assert first.settings.latency_ms == 0.0
        assert r.env.read_level() == pytest.approx(level3.as_dict())
        assert r.settings.latency_ms == 8.0
        second = None
        while second is None:
            second = r.step(0.0)
        assert second.episode_index == 1 and second.level.as_dict() == pytest.approx(
            level3.as_dict())
        r.reset()  # interrupts, restarts numbering at 0
        assert r.episode_index == 0 and r.episode_length == 0
    finally:
        r.close()


def test_reset_restarts_initial_states():
    r = RealTimeRobot(ENV, max_episode_steps=50)
    try:
        first = r.true_state().position.copy()
        for k in range(20):
            r.step(k * DT)
        r.reset()
        np.testing.assert_array_equal(r.true_state().position, first)
    finally:
        r.close()


def test_bad_settings_and_joints():
    with pytest.raises(ConfigError, match=r'latency_ms = -1.*>= 0'):
        RobotSettings(latency_ms=-1).validate()
    with pytest.raises(ConfigError, match=r'drop_prob = 1.5.*\[0, 1\]'):
        RobotSettings(drop_prob=1.5).validate()
    with pytest.raises(ConfigError, match='obs_noise_std'):
        RobotSettings(obs_noise_std=float('nan')).validate()
    with pytest.raises(DeployError, match='not actuated: rootx'):
        RealTimeRobot(ENV, joints=['rootx', 'leg_joint', 'foot_joint'])


def test_command_order_follows_joints():
    r = RealTimeRobot(ENV, joints=['foot_joint', 'thigh_joint', 'leg_joint'])
    try:
        r.submit([20.0, 200.0, -400.0], 0.0)  # foot, thigh, leg; leg beyond the range
        r.step(0.0)
        np.testing.assert_allclose(r.action(), [1.0, -1.0, 0.1])
        efforts = dict(zip(r.iface.joints, r.joint_efforts()))
        assert efforts['rootx'] == 0.0
        assert efforts['thigh_joint'] == pytest.approx(200.0)
        assert efforts['leg_joint'] == pytest.approx(-200.0)
        assert efforts['foot_joint'] == pytest.approx(20.0)
    finally:
        r.close()


def test_weak_level_reports_real_effort():
    space = level_space(ENV)
    r = RealTimeRobot(ENV, level=space.make({'gear_scale': 0.55}))
    try:
        r.submit([100.0, 100.0, 100.0], 0.0)
        r.step(0.0)
        np.testing.assert_allclose(r.joint_efforts()[-3:], 55.0)
    finally:
        r.close()


@pytest.mark.parametrize('text, name, values', [
    ('default', 'default', {'gravity': 9.81, 'gear_scale': 1.0}),
    ('level1', 'level1', {'gravity': 9.81, 'gear_scale': 0.78}),
    ('2', 'level2', {'gravity': 9.81 * 1.11, 'gear_scale': 0.55}),
    ('gravity=12.0,gear_scale=0.6', 'gravity=12,gear_scale=0.6',
     {'gravity': 12.0, 'gear_scale': 0.6}),
    (' level2 , gravity=12 ', 'level2+gravity=12', {'gravity': 12.0, 'gear_scale': 0.55}),
])
def test_parse_level_spec(text, name, values):
    space = level_space(ENV)
    got_name, level = parse_level_spec(space, text)
    assert got_name == name
    assert level.as_dict() == pytest.approx(space.make(values).as_dict())  # others: default


def test_parse_level_spec_swimmer_density():
    name, level = parse_level_spec(level_space('Swimmer-v5'), 'level3_density')
    assert name == 'level3_density'
    assert level['density'] == pytest.approx(4000.0 * 1.33)


@pytest.mark.parametrize('text, error, pattern', [
    ('gravity=100', LevelError, r"'gravity' = 100 .*\[4.905, 14.715\]"),
    ('gear_scale=0.1', LevelError, r"'gear_scale' = 0.1 .*\[0.5, 1.5\]"),
    ('level9', UnknownNameError, r"'level9'; allowed: default, level1, level2, level3"),
    ('4', UnknownNameError, r"'4'; allowed: default"),
    ('mass=2', UnknownNameError, r"'mass'; allowed: action_delay, action_noise_std, "
                                 'damping_scale, friction_scale, gear_scale, gravity, '
                                 'mass_scale, obs_noise_std'),
    ('gravity=heavy', LevelError, r"got 'heavy'"),
    ('', LevelError, 'empty item'),
    ('level1,', LevelError, 'empty item'),
    ('level1,level2', LevelError, 'names 2 levels'),
    ('gravity=12,level2', LevelError, "puts level 'level2' after an assignment"),
    ('gravity=12,gravity=11', LevelError, 'set twice'),
])
def test_parse_level_spec_errors(text, error, pattern):
    with pytest.raises(error, match=pattern):
        parse_level_spec(level_space(ENV), text)
