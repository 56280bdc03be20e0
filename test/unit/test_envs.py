"""Level application to MuJoCo models and lockstep env slots."""

import numpy as np
import pytest

from ued_ros.core.envs import EnvSlots, LevelEnv, SlotLevel, split_slots
from ued_ros.core.levels import level_space


@pytest.fixture(scope='module')
def hopper():
    env = LevelEnv('Hopper-v5')
    yield env
    env.close()


def test_level_scales_from_captured_defaults_not_cumulatively(hopper):
    space = hopper.space
    gear0 = hopper.model.actuator_gear[:, 0].copy()
    lv = space.make({'gravity': 12.0, 'gear_scale': 0.8})
    for _ in range(3):  # applying twice must not compound
        hopper.reset(lv, seed=0)
    assert hopper.model.opt.gravity == pytest.approx([0, 0, -12.0])
    assert hopper.model.actuator_gear[:, 0] == pytest.approx(gear0 * 0.8)
    assert hopper.read_level() == pytest.approx(lv.as_dict())
    assert hopper.read_level()['gear_scale'] == pytest.approx(0.8)
    hopper.reset(space.default_level(), seed=0)
    assert hopper.model.actuator_gear[:, 0] == pytest.approx(gear0)


def test_swimmer_fluid_parameters():
    env = LevelEnv('Swimmer-v5')
    lv = env.space.make({'viscosity': 0.12, 'density': 3000.0, 'gear_scale': 1.2})
    env.reset(lv, seed=0)
    assert env.model.opt.viscosity == pytest.approx(0.12)
    assert env.model.opt.density == pytest.approx(3000.0)
    assert env.read_level()['gear_scale'] == pytest.approx(1.2)
    env.close()


def test_gear_scale_changes_dynamics(hopper):
    space = hopper.space
    ends = []
    for g in (0.6, 1.4):
        obs = hopper.reset(space.make({'gear_scale': g}), seed=1)
        for _ in range(5):
            obs, *_ = hopper.step(np.ones(3))
        ends.append(obs.copy())
    assert not np.allclose(ends[0], ends[1])


def test_pending_level_applies_only_at_reset():
    slots = EnvSlots('Hopper-v5', num_envs=2, seed=0, max_episode_steps=20)
    space = slots.space
    first = SlotLevel(1, space.make({'gravity': 8.0}), episode_index=0)
    slots.set_pending(0, first)
    r = slots.reset_all()
    assert list(r.level_id) == [1, 0]
    slots.set_pending(0, SlotLevel(2, space.make({'gravity': 11.0}), episode_index=1))
    ended = []
    for t in range(20):
        r = slots.step(np.zeros((2, 3)))
        if t < 19:
            # mid-episode the model still runs level 1
            assert slots.envs[0].read_level()['gravity'] == pytest.approx(8.0)
        ended += r.ended
    e0 = [e for e in ended if e.slot == 0]
    assert e0 and e0[0].level.level_id == 1 and e0[0].model_values['gravity'] == 8.0
    assert e0[0].truncated and not e0[0].terminated
    assert slots.current[0].level_id == 2
    assert slots.envs[0].read_level()['gravity'] == pytest.approx(11.0)
    assert r.episode_start[0] and not np.allclose(r.obs[0], r.final_obs[0])
    slots.close()


def test_level_meant_for_another_episode_is_not_used():
    slots = EnvSlots('Hopper-v5', num_envs=1, seed=0, max_episode_steps=5)
    space = slots.space
    slots.reset_all()
    slots.set_pending(0, SlotLevel(7, space.make({'gravity': 8.0}), episode_index=5))
    for _ in range(5):
        slots.step(np.zeros((1, 3)))
    assert slots.current[0].level_id == 0
    assert slots.level_repeats == 1  # no level for this episode: the current one reruns
    slots.close()


def test_numerical_fault_truncates_and_flags(hopper):
    hopper.reset(hopper.space.default_level(), seed=0)
    hopper.data.qvel[:] = np.nan
    obs, r, te, tr, fault = hopper.step(np.zeros(3))
    assert fault and tr and not te
    assert np.all(np.isfinite(obs))


def test_nan_action_is_rejected():
    slots = EnvSlots('Hopper-v5', num_envs=1, seed=0)
    slots.reset_all()
    with pytest.raises(FloatingPointError, match='NaN'):
        slots.step(np.full((1, 3), np.nan))
    slots.close()


def test_same_seed_same_trajectory():
    outs = []
    for _ in range(2):
        slots = EnvSlots('Hopper-v5', num_envs=2, seed=4)
        r = slots.reset_all()
        rng = np.random.default_rng(0)
        for _ in range(30):
            r = slots.step(rng.uniform(-1, 1, (2, 3)))
        outs.append(r.obs)
        slots.close()
    np.testing.assert_array_equal(outs[0], outs[1])


def test_unknown_env_lists_allowed():
    from ued_ros.core.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match='Hopper-v5'):
        level_space('Hoper-v5')


def test_split_slots_into_contiguous_groups():
    assert split_slots(16, 2) == [range(0, 8), range(8, 16)]
    assert split_slots(5, 2) == [range(0, 2), range(2, 5)]
    assert split_slots(3, 3) == [range(0, 1), range(1, 2), range(2, 3)]
    assert split_slots(4, 1) == [range(0, 4)]
    with pytest.raises(ValueError, match=r'groups = 3; allowed: 1 to num_envs = 2'):
        split_slots(2, 3)


def test_stepping_slot_groups_equals_stepping_all_slots():
    """Each group stepped on its own gives the trajectory of the whole-batch lockstep."""
    whole, piped = (EnvSlots('Hopper-v5', num_envs=3, seed=4) for _ in range(2))
    whole.reset_all()
    piped.reset_all()
    groups = split_slots(3, 2)
    assert [piped.result_of(g).obs.shape[0] for g in groups] == [1, 2]
    rng = np.random.default_rng(0)
    ends_whole, ends_piped = [], []
    for _ in range(60):
        a = rng.uniform(-1, 1, (3, 3))
        r = whole.step(a)
        ends_whole += [(e.slot, e.episode_index, e.length) for e in r.ended]
        # The second group first: the order of groups does not matter.
        parts = {g.start: piped.step(a[g.start:g.stop], g) for g in reversed(groups)}
        for p in parts.values():
            ends_piped += [(e.slot, e.episode_index, e.length) for e in p.ended]
        np.testing.assert_array_equal(np.concatenate([parts[0].obs, parts[1].obs]), r.obs)
        np.testing.assert_array_equal(np.concatenate([parts[0].reward, parts[1].reward]),
                                      r.reward)
        np.testing.assert_array_equal(
            np.concatenate([parts[0].episode_start, parts[1].episode_start]), r.episode_start)
    assert sorted(ends_piped) == sorted(ends_whole) and ends_whole  # absolute slot ids
    with pytest.raises(ValueError, match='allowed: a non-empty range'):
        piped.step(np.zeros((1, 3)), range(2, 4))
    whole.close()
    piped.close()


def test_env_slots_flag_a_numerical_fault_in_one_slot_only():
    slots = EnvSlots('Hopper-v5', num_envs=3, seed=1)
    slots.reset_all()
    slots.step(np.zeros((3, 3)))
    slots.envs[1].data.qvel[:] = 1e12  # a real instability: MuJoCo warns and the state blows up
    r = slots.step(np.zeros((3, 3)))
    assert r.fault.tolist() == [False, True, False]
    assert r.truncated.tolist() == [False, True, False] and not r.terminated[1]
    assert np.all(np.isfinite(r.final_obs)) and np.isfinite(r.reward).all()
    assert [(e.slot, e.fault, e.truncated, e.length) for e in r.ended] == [(1, True, True, 2)]
    assert r.episode_start.tolist() == [False, True, False]  # slot 1 was reset
    r = slots.step(np.zeros((3, 3)))
    assert not r.fault.any()
    slots.close()
