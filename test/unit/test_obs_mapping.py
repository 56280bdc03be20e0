"""The robot-message -> observation map equals each env's own observation (recorded states)."""

import mujoco
import numpy as np
import pytest

from ued_ros.core.envs import EnvSlots, make_gym_env
from ued_ros.core.errors import UnknownNameError
from ued_ros.robot.obs_mapping import (DeployError, JointStateMapper, MissingJointError,
                                      gym_kwargs, quat_to_matrix, robot_interface, robot_state)

DEPLOYABLE = [('Hopper-v5', 'full', 11), ('Walker2d-v5', 'full', 17),
              ('HalfCheetah-v5', 'full', 17), ('Swimmer-v5', 'full', 8),
              ('Ant-v5', 'proprioceptive', 27), ('Humanoid-v5', 'proprioceptive', 45),
              ('InvertedPendulum-v5', 'full', 4),
              ('Hopper-v5', 'proprioceptive', 11)]


def _recorded(env_id, obs_mode, steps=150, seed=3):
    """(qpos, qvel, env observation) of a seeded random rollout, resets included."""
    env = make_gym_env(env_id, obs_mode=obs_mode)
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    data = env.unwrapped.data
    out = [(data.qpos.copy(), data.qvel.copy(), obs)]
    for _ in range(steps):
        obs, _, te, tr, _ = env.step(env.action_space.sample())
        out.append((data.qpos.copy(), data.qvel.copy(), obs))
        if te or tr:
            obs, _ = env.reset()
            out.append((data.qpos.copy(), data.qvel.copy(), obs))
    env.close()
    return out


@pytest.mark.parametrize('env_id,obs_mode,obs_dim', DEPLOYABLE)
def test_joint_state_maps_to_the_env_observation(env_id, obs_mode, obs_dim):
    iface = robot_interface(env_id, obs_mode)
    assert iface.obs_dim == obs_dim
    mapper = JointStateMapper(iface)
    rng = np.random.default_rng(0)
    worst = 0.0
    for qpos, qvel, obs in _recorded(env_id, obs_mode):
        state = robot_state(iface, qpos, qvel)
        order = rng.permutation(len(state.names))  # a robot may list joints in any order
        names = [state.names[i] for i in order] + ['some_other_joint']
        got = mapper.observation(
            names, np.r_[state.position[order], 1e9], np.r_[state.velocity[order], -1e9],
            base_position=state.base_position, base_orientation=state.base_orientation,
            base_linear=state.base_linear, base_angular=state.base_angular)
        assert got.shape == obs.shape
        worst = max(worst, float(np.max(np.abs(got - obs))))
    assert worst < 1e-9


def test_velocity_clip_of_hopper_matches_gymnasium():
    iface = robot_interface('Hopper-v5')
    qpos = np.zeros(iface.nq)
    qvel = np.array([25.0, -30.0, 3.0, 0.5, -11.0, 9.0])
    obs = iface.observation(qpos, qvel)
    # Gymnasium Hopper-v5: qpos[1:] then clip(qvel, -10, 10).
    assert obs.tolist() == [0.0] * 5 + [10.0, -10.0, 3.0, 0.5, -10.0, 9.0]


def test_odometry_twist_is_in_the_body_frame():
    iface = robot_interface('Ant-v5', 'proprioceptive')
    env = make_gym_env('Ant-v5', obs_mode='proprioceptive')
    env.reset(seed=1)
    for _ in range(30):
        env.step(env.action_space.sample())
    m, d = env.unwrapped.model, env.unwrapped.data
    mujoco.mj_forward(m, d)
    local = np.zeros(6)  # MuJoCo: [angular, linear] of the torso in its own frame
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, 1, local, 1)
    state = robot_state(iface, d.qpos, d.qvel)
    np.testing.assert_allclose(state.base_angular, local[:3], atol=1e-9)
    np.testing.assert_allclose(state.base_linear, local[3:], atol=1e-9)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, d.qpos[3:7])
    np.testing.assert_allclose(quat_to_matrix(d.qpos[3:7]), mat.reshape(3, 3), atol=1e-12)
    env.close()


def test_missing_joint_is_named():
    mapper = JointStateMapper(robot_interface('Hopper-v5'))
    names = ['rootx', 'rootz', 'rooty', 'thigh_joint', 'leg_joint']
    with pytest.raises(MissingJointError, match='foot_joint'):
        mapper.observation(names, np.zeros(5), np.zeros(5))


def test_short_arrays_and_missing_base_are_errors():
    iface = robot_interface('Hopper-v5')
    with pytest.raises(DeployError, match='6 names but 5 positions'):
        JointStateMapper(iface).observation(iface.joints, np.zeros(5), np.zeros(6))
    ant = robot_interface('Ant-v5', 'proprioceptive')
    with pytest.raises(DeployError, match='odom'):
        JointStateMapper(ant).observation(ant.joints, np.zeros(8), np.zeros(8))


def test_non_proprioceptive_observations_are_refused_with_their_terms():
    with pytest.raises(DeployError, match='cfrc_ext') as exc:
        robot_interface('Ant-v5', 'full')
    assert 'proprioceptive' in str(exc.value)
    with pytest.raises(DeployError, match='cinert.*cvel.*qfrc_actuator.*cfrc_ext'):
        robot_interface('Humanoid-v5')
    with pytest.raises(UnknownNameError, match='Reacher-v5'):
        robot_interface('Reacher-v5')
    with pytest.raises(UnknownNameError, match='obs_mode'):
        gym_kwargs('Hopper-v5', 'camera')


def test_proprioceptive_mode_reaches_the_env_slots():
    assert gym_kwargs('Hopper-v5', 'proprioceptive') == {}
    assert gym_kwargs('Ant-v5', 'proprioceptive') == {'include_cfrc_ext_in_observation': False}
    slots = EnvSlots('Ant-v5', 1, obs_mode='proprioceptive')
    assert slots.obs_dim == 27  # 13 qpos (no x, y) + 14 qvel
    slots.close()


def test_command_order_and_effort_conversion():
    iface = robot_interface('Ant-v5', 'proprioceptive')
    # Ant's actuators drive hip_4, ankle_4, hip_1, ... (actuator order is not joint order).
    assert iface.actuated[:2] == ('hip_4', 'ankle_4')
    order = iface.command_order(list(reversed(iface.actuated)))
    assert order.tolist() == list(range(7, -1, -1))
    with pytest.raises(DeployError, match='not actuated: root.*missing: ankle_3'):
        iface.command_order([*iface.actuated[:-1], 'root'])
    with pytest.raises(DeployError, match='repeated: hip_4'):
        iface.command_order([*iface.actuated, 'hip_4'])
    hopper = robot_interface('Hopper-v5')
    # Hopper: gear 200 on every actuator, control range [-1, 1].
    effort = hopper.action_to_effort(np.array([0.5, -2.0, 1.0]))
    assert effort.tolist() == [100.0, -200.0, 200.0]
    assert hopper.effort_to_action(np.array([100.0, -500.0, 20.0])).tolist() == [0.5, -1.0, 0.1]
    assert hopper.rate_hz == pytest.approx(125.0)
