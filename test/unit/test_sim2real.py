"""The sim-to-real level parameters: each changes the physics or the signal as documented.

Physics (friction, mass, damping) are checked against the MuJoCo model by hand-derived rules;
delay and noise through the one :class:`~ued_ros.core.sim2real.SignalChain`, in the lockstep
slots (:class:`~ued_ros.core.envs.EnvSlots`) and in the robot stand-in
(:class:`~ued_ros.robot.robot_sim.RealTimeRobot`).
"""

import math

import numpy as np
import pytest

from ued_ros.core.envs import EnvSlots, LevelEnv, SlotLevel
from ued_ros.core.errors import LevelError
from ued_ros.core.levels import level_space
from ued_ros.core.sim2real import ActionDelay, SignalChain
from ued_ros.robot.robot_sim import RealTimeRobot, RobotSettings

mujoco = pytest.importorskip('mujoco')

ENV = 'Hopper-v5'


@pytest.fixture
def hopper():
    env = LevelEnv(ENV, max_episode_steps=1000)
    yield env
    env.close()


def _forward_distance(env: LevelEnv, level, action) -> tuple[float, int]:
    """Forward distance (m) and steps until the env ends the episode, under a fixed action."""
    env.reset(level, seed=0)
    x0, n = float(env.data.qpos[0]), 0
    while True:
        _, _, terminated, truncated, _ = env.step(np.asarray(action, np.float64))
        n += 1
        if terminated or truncated:
            return float(env.data.qpos[0]) - x0, n


# -- friction_scale ---------------------------------------------------------------------------

def test_friction_scales_every_geom_and_the_contact_coefficient(hopper):
    space = hopper.space
    f0 = hopper.model.geom_friction.copy()
    hopper.reset(space.make({'friction_scale': 0.5}), seed=0)
    np.testing.assert_allclose(hopper.model.geom_friction[:, 0], 0.5 * f0[:, 0])
    np.testing.assert_array_equal(hopper.model.geom_friction[:, 1:], f0[:, 1:])  # torsion/roll
    for _ in range(30):                     # let the foot land
        hopper.step(np.zeros(3))
    data = hopper.data
    assert data.ncon >= 1
    # MuJoCo takes the larger coefficient of the pair: floor 1.0 and foot 2.0 -> 2.0 nominal,
    # max(0.5, 1.0) = 1.0 at half friction.
    assert {float(c.friction[0]) for c in data.contact[:data.ncon]} == {1.0}
    assert hopper.read_level()['friction_scale'] == pytest.approx(0.5)


def test_half_friction_shortens_the_hoppers_forward_distance(hopper):
    space = hopper.space
    action = [0.0, 0.0, 0.5]                # a fixed push of the foot joint, then it falls
    slippery, n_slip = _forward_distance(hopper, space.make({'friction_scale': 0.5}), action)
    nominal, n_nom = _forward_distance(hopper, space.default_level(), action)
    # Measured (seed 0): 0.634 m in 94 steps against 0.851 m in 128 steps.
    assert nominal == pytest.approx(0.8513, abs=1e-3) and n_nom == 128
    assert slippery == pytest.approx(0.6336, abs=1e-3) and n_slip == 94
    assert slippery < nominal - 0.2


# -- mass_scale -------------------------------------------------------------------------------

def _mass_matrix(env: LevelEnv, qpos: np.ndarray) -> np.ndarray:
    env.data.qpos[:] = qpos
    mujoco.mj_forward(env.model, env.data)
    m = np.zeros((env.model.nv, env.model.nv))
    mujoco.mj_fullM(env.model, env.data, m)
    return m


def test_mass_scales_masses_inertias_and_the_mass_matrix(hopper):
    space = hopper.space
    m0, i0 = hopper.model.body_mass.copy(), hopper.model.body_inertia.copy()
    qpos = np.array([0.0, 1.25, 0.1, -0.3, -0.4, 0.2])
    hopper.reset(space.default_level(), seed=0)
    full0 = _mass_matrix(hopper, qpos)
    armature = np.diag(hopper.model.dof_armature)       # rotor inertia: not a link's, unscaled
    hopper.reset(space.make({'mass_scale': 1.4}), seed=0)
    np.testing.assert_allclose(hopper.model.body_mass, 1.4 * m0)
    np.testing.assert_allclose(hopper.model.body_inertia, 1.4 * i0)
    # mj_setConst ran: the world's subtree mass is the new total.
    assert hopper.model.body_subtreemass[0] == pytest.approx(1.4 * m0.sum())
    # M(q) is linear in masses and inertias: M = 1.4 (M0 - armature) + armature.
    np.testing.assert_allclose(_mass_matrix(hopper, qpos), 1.4 * (full0 - armature) + armature,
                               rtol=1e-9, atol=1e-12)
    assert hopper.read_level()['mass_scale'] == pytest.approx(1.4)
    for _ in range(2):                                  # never cumulative
        hopper.reset(space.make({'mass_scale': 0.6}), seed=0)
    np.testing.assert_allclose(hopper.model.body_mass, 0.6 * m0)
    hopper.reset(space.default_level(), seed=0)
    np.testing.assert_array_equal(hopper.model.body_mass, m0)
    np.testing.assert_allclose(_mass_matrix(hopper, qpos), full0, rtol=1e-12)


# -- damping_scale ----------------------------------------------------------------------------

def test_damping_scales_the_damping_force(hopper):
    space = hopper.space
    d0 = hopper.model.dof_damping.copy()
    assert d0.tolist() == [0.0, 0.0, 0.0, 1.0, 1.0, 1.0]   # root dofs undamped: stay undamped
    hopper.reset(space.make({'damping_scale': 1.5}), seed=0)
    qvel = np.array([0.3, -0.2, 0.5, 2.0, -1.0, 0.5])
    hopper.data.qvel[:] = qvel
    mujoco.mj_forward(hopper.model, hopper.data)
    # qfrc_damper = -damping * qvel: -1.5 x [0, 0, 0, 2, -1, 0.5] on the hinge joints.
    np.testing.assert_allclose(hopper.data.qfrc_damper, [0, 0, 0, -3.0, 1.5, -0.75])
    assert hopper.read_level()['damping_scale'] == pytest.approx(1.5)


def test_envs_without_contacts_or_damping_leave_the_parameter_out():
    swimmer = level_space('Swimmer-v5')
    assert 'friction_scale' not in swimmer.names and 'damping_scale' not in swimmer.names
    assert {'mass_scale', 'action_delay', 'obs_noise_std'} <= set(swimmer.names)
    pendulum = level_space('InvertedPendulum-v5')       # read from the model: no contacts
    assert 'friction_scale' not in pendulum.names and 'damping_scale' in pendulum.names


# -- action_delay -----------------------------------------------------------------------------

def test_delay_line_by_hand():
    line = ActionDelay(1, 2)
    out = [float(line(np.array([float(a)]))[0]) for a in (1, 2, 3, 4)]
    assert out == [0.0, 0.0, 1.0, 2.0]
    line.reset()
    assert float(line(np.array([9.0]))[0]) == 0.0     # cleared: nothing crosses a reset
    assert ActionDelay(1, 0)(np.array([5.0]))[0] == 5.0
    with pytest.raises(LevelError, match=r'action delay 1.5; allowed: a whole number'):
        ActionDelay(1, 1.5)


@pytest.mark.parametrize('d', [1, 2, 4])
def test_delay_shifts_the_applied_actions_by_exactly_d_periods_in_the_slots(d):
    rng = np.random.default_rng(d)
    actions = rng.uniform(-0.2, 0.2, (30, 3))     # gentle: the hopper stays up for 30 steps
    runs = {}
    for delay in (0, d):
        slots = EnvSlots(ENV, 1, seed=5, max_episode_steps=1000)
        level = slots.space.make({'action_delay': delay})
        slots.set_pending(0, SlotLevel(1, level, origin='dr'))
        slots.reset_all()
        ctrl, qpos = [], []
        fed = actions if delay == d else np.vstack([np.zeros((d, 3)), actions])
        for a in fed:
            res = slots.step(a[None])
            assert not res.ended, 'the fixed actions must not end the episode here'
            ctrl.append(slots.envs[0].data.ctrl.copy())
            qpos.append(slots.envs[0].data.qpos.copy())
        assert slots.envs[0].read_level()['action_delay'] == delay
        runs[delay] = (np.array(ctrl), np.array(qpos))
        slots.close()
    ctrl, qpos = runs[d]
    np.testing.assert_array_equal(ctrl[:d], 0.0)                 # nothing due yet
    np.testing.assert_array_equal(ctrl[d:], actions[:-d])        # a_{t-d}
    # The physics under delay d equals the undelayed env fed d zero actions first.
    np.testing.assert_array_equal(qpos, runs[0][1][:len(actions)])


@pytest.mark.parametrize('latency_periods, d', [(0, 2), (1, 2), (2, 0)])
def test_delay_in_the_robot_adds_to_its_latency(latency_periods, d):
    space = level_space(ENV)
    applied = {}
    for delay in (0, d):
        robot = RealTimeRobot(ENV, level=space.make({'action_delay': delay}),
                              max_episode_steps=1000,
                              settings=RobotSettings(latency_ms=latency_periods * 8.0))
        try:
            assert robot.dt == pytest.approx(0.008)
            efforts = np.random.default_rng(1).uniform(-40, 40, (30, 3))
            rows = []
            for t, e in enumerate(efforts):
                robot.submit(e, t * robot.dt)
                assert robot.step(t * robot.dt) is None
                rows.append(robot.env.data.ctrl.copy())
            applied[delay] = np.array(rows)
            assert robot.model_level['action_delay'] == delay
        finally:
            robot.close()
    k = latency_periods
    expected = np.vstack([np.zeros((d, 3)), applied[0][:len(applied[0]) - d]])
    np.testing.assert_array_equal(applied[d], expected)
    # The undelayed robot applies command t at step t + latency periods (zero-order hold).
    effort0 = np.random.default_rng(1).uniform(-40, 40, (30, 3))
    np.testing.assert_allclose(applied[0][k + 1], np.clip(effort0[1] / 200.0, -1, 1))


# -- obs_noise_std ----------------------------------------------------------------------------

def test_observation_noise_has_the_stated_std_and_never_touches_the_physics():
    std = 0.02
    obs, final, qpos = {}, {}, {}
    for noise in (0.0, std):
        slots = EnvSlots(ENV, 2, seed=3, max_episode_steps=1000)
        level = slots.space.make({'obs_noise_std': noise})
        for i in range(2):
            slots.set_pending(i, SlotLevel(1, level, origin='dr'))
        first = slots.reset_all()
        o, f, q = [first.obs], [], []
        for _ in range(60):
            res = slots.step(np.zeros((2, 3)))
            assert not res.ended
            o.append(res.obs)
            f.append(res.final_obs)
            q.append(np.stack([e.data.qpos.copy() for e in slots.envs]))
        obs[noise], final[noise], qpos[noise] = np.array(o), np.array(f), np.array(q)
        slots.close()
    np.testing.assert_array_equal(qpos[std], qpos[0.0])          # the physics: unchanged
    np.testing.assert_array_equal(final[std], obs[std][1:])      # obs t+1 is final obs of t
    diff = obs[std] - obs[0.0]                                   # (61, 2 slots, 11)
    n = diff[:, 0].size
    assert n == 61 * 11
    # Sample std of n Gaussian draws: relative standard error 1 / sqrt(2 n) = 2.7 %.
    assert np.std(diff[:, 0]) == pytest.approx(std, rel=0.12)
    assert np.std(diff[:, 1]) == pytest.approx(std, rel=0.12)
    assert abs(np.mean(diff)) < 4 * std / math.sqrt(diff.size)
    # Seeded per slot: the two slots draw different noise (same states, seeds 3 and 4).
    assert not np.allclose(diff[:, 0], diff[:, 1])


def test_observation_noise_is_reproducible_per_seeded_episode(hopper):
    level = hopper.space.make({'obs_noise_std': 0.05})
    a = hopper.reset(level, seed=11)
    b = hopper.reset(level, seed=11)
    c = hopper.reset(level, seed=12)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_robot_sensor_noise_combines_the_level_and_its_settings():
    space = level_space(ENV)
    robot = RealTimeRobot(ENV, level=space.make({'obs_noise_std': 0.04}),
                          settings=RobotSettings(obs_noise_std=0.03), max_episode_steps=1000)
    try:
        assert robot.obs_noise_std == pytest.approx(0.05)          # hypot(0.03, 0.04)
        true = robot.true_state()
        diff = np.concatenate([np.r_[s.position - true.position, s.velocity - true.velocity]
                               for s in (robot.observe() for _ in range(200))])
        assert diff.size == 200 * 12
        assert np.std(diff) == pytest.approx(0.05, rel=0.08)
    finally:
        robot.close()


# -- action_noise_std -------------------------------------------------------------------------

def test_action_noise_has_the_stated_std_on_the_applied_action(hopper):
    level = hopper.space.make({'action_noise_std': 0.1})
    hopper.reset(level, seed=0)
    applied = []
    for _ in range(100):
        hopper.step(np.zeros(3))
        applied.append(hopper.data.ctrl.copy())
        np.testing.assert_array_equal(hopper.applied_action, applied[-1])
    applied = np.array(applied)
    assert np.std(applied) == pytest.approx(0.1, rel=0.12)          # 300 draws, SE 4 %
    assert np.all(np.abs(applied) <= 1.0)


def test_chain_streams_are_independent():
    chain = SignalChain(2, -np.ones(2), np.ones(2), seed=0)
    chain.configure(obs_noise_std=0.1)
    chain.reset(seed=1)
    only_obs = [chain.observation(np.zeros(2)) for _ in range(3)]
    chain.configure(obs_noise_std=0.1, action_noise_std=0.2)
    chain.reset(seed=1)
    both = []
    for _ in range(3):
        chain.action(np.zeros(2))
        both.append(chain.observation(np.zeros(2)))
    np.testing.assert_array_equal(only_obs, both)
    assert chain.active and chain.delay.periods == 0


# -- evaluation levels ------------------------------------------------------------------------

def test_evaluation_applies_the_levels_delay_and_noise():
    """A PD controller that balances InvertedPendulum for 300 steps fails under delay 2."""
    from ued_ros.core.evaluation import evaluate

    space = level_space('InvertedPendulum-v5')

    def act(obs):
        return np.clip([obs[0] + 10.0 * obs[1] + obs[2] + obs[3]], -3.0, 3.0)

    def returns(**values):
        return evaluate(act, 'InvertedPendulum-v5', space.make(values), episodes=3,
                        max_episode_steps=300).returns

    assert returns() == returns(action_delay=1) == (300.0,) * 3
    assert returns(action_delay=2) == (34.0, 35.0, 27.0)          # measured, seeds 10000-2
    assert max(returns(obs_noise_std=0.2)) < 100
    assert returns(obs_noise_std=0.2) == returns(obs_noise_std=0.2)   # seeded per episode


def test_train_vary_sets_the_teachers_varied_parameters():
    from ued_ros.cli.main import build_parser, vary_overrides
    from ued_ros.core.errors import UnknownNameError

    args = build_parser().parse_args(['train', '--vary', 'sim2real', '--set', 'a.b=1'])
    assert vary_overrides(args.env, args.vary, args.overrides) == [
        'teacher.varied=["gear_scale", "friction_scale", "mass_scale", "action_delay", '
        '"obs_noise_std"]', 'a.b=1']
    assert vary_overrides('Hopper-v5', ' friction_scale, mass_scale ', []) == [
        'teacher.varied=["friction_scale", "mass_scale"]']
    assert vary_overrides('Hopper-v5', '', ['x.y=2']) == ['x.y=2']     # default: the paper's
    with pytest.raises(UnknownNameError, match="'frction_scale'; allowed: .*friction_scale"):
        vary_overrides('Hopper-v5', 'frction_scale', [])
