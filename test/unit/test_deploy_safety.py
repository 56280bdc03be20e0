"""Safety rules that act (ued_ros.robot.safety and the DeployController): each rule triggered
with the commands before and after it, its count and its reason (no ROS, no clock).

Hopper-v5 by hand: actuators thigh, leg, foot with gear 200 and ctrl range [-1, 1] (efforts
in [-200, 200] N m); joint ranges thigh and leg [-150 deg, 0], foot [-45 deg, 45 deg]; health
rule: z = qpos[1] > 0.7, |angle = qpos[2]| < 0.2, every other state value within +-100.
"""

import math

import numpy as np
import pytest

from ued_ros.core.errors import ConfigError
from ued_ros.robot.deploy import (HELD, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, DeployController,
                                  load_deploy_policy)
from ued_ros.robot.safety import CommandLimiter, EnvHealthRule, SafetyConfig, WatchdogConfig
from ued_test_helpers import write_policy_checkpoint

DT = 0.008
OFF = dict(fall_guard=False, position_limits=False, soft_start_s=0.0)


@pytest.fixture(scope='module')
def policy(tmp_path_factory):
    return load_deploy_policy(write_policy_checkpoint(
        tmp_path_factory.mktemp('ckpt') / 'policy_protagonist.pt'))


def upright(rng=None, scale=0.05):
    """A healthy Hopper state inside every joint range (rootx, rootz, rooty, thigh, leg, foot)."""
    rng = rng or np.random.default_rng(0)
    pos = np.array([0.0, 1.25, 0.0, -0.3, -0.3, 0.1]) + rng.normal(0.0, scale, 6)
    return pos, rng.normal(0.0, 0.5, 6)


def bare_command(policy, pos, vel):
    """The policy's command without any safety rule (the 'before')."""
    c = DeployController(policy)
    c.joint_state(policy.interface.joints, pos, vel, 0.0)
    return c.tick(0.0).effort


def feed(c, policy, pos, vel, t):
    c.joint_state(policy.interface.joints, pos, vel, t)
    return c.tick(t)


# -- effort limits ---------------------------------------------------------------------------

def test_effort_limits_clip_each_joint_and_count(policy):
    pos, vel = upright(np.random.default_rng(1), 0.3)
    before = bare_command(policy, pos, vel)
    assert np.all(np.abs(before) > 1.0)
    # thigh and foot limited to half of what the policy asks; leg at the actuator limit.
    limits = np.array([abs(before[0]) / 2, 200.0, abs(before[2]) / 2])
    c = DeployController(policy, safety=SafetyConfig(effort_limits=tuple(limits), **OFF))
    after = feed(c, policy, pos, vel, 0.0)
    assert after.reason is None
    np.testing.assert_allclose(after.effort, [np.sign(before[0]) * limits[0], before[1],
                                              np.sign(before[2]) * limits[2]])
    assert c.limiter.counts['effort'] == 1
    assert c.health(0.0).values['limited_effort'] == '1'


def test_effort_limits_above_the_actuator_or_of_the_wrong_length_are_refused(policy):
    with pytest.raises(ConfigError, match='exceed the actuator range'):
        DeployController(policy, safety=SafetyConfig(effort_limits=(500.0, 1.0, 1.0), **OFF))
    with pytest.raises(ConfigError, match='effort_limits has 2 values'):
        DeployController(policy, safety=SafetyConfig(effort_limits=(1.0, 1.0), **OFF))
    with pytest.raises(ConfigError, match=r'effort_limits = \[-1.0'):
        SafetyConfig(effort_limits=(-1.0, 1.0, 1.0)).validate()


# -- rate limit ------------------------------------------------------------------------------

def test_rate_limit_bounds_the_change_per_command(policy):
    step = 0.05  # x the effort span 400 N m: 20 N m per command
    c = DeployController(policy, safety=SafetyConfig(max_effort_step=step, **OFF))
    bare = DeployController(policy)
    rng = np.random.default_rng(2)
    previous, limited = np.zeros(3), 0
    for k in range(40):
        pos, vel = upright(rng, 0.3)
        t = k * DT
        want = feed(bare, policy, pos, vel, t).effort
        got = feed(c, policy, pos, vel, t).effort
        assert np.all(np.abs(got - previous) <= 20.0 + 1e-9)
        # Each component moves toward the policy's command by at most the step.
        np.testing.assert_allclose(got, np.clip(want, previous - 20.0, previous + 20.0))
        limited += int(not np.allclose(got, want))
        previous = got
    assert limited > 0 and c.limiter.counts['rate'] == limited


def test_safe_commands_are_not_rate_limited(policy):
    c = DeployController(policy, safety=SafetyConfig(max_effort_step=0.01, **OFF),
                         watchdog=WatchdogConfig(max_state_age_s=0.05))
    pos, vel = upright()
    for k in range(300):  # ramp up to the full policy command at 4 N m per command
        feed(c, policy, pos, vel, k * DT)
    assert np.any(np.abs(c.last_good) > 4.0)
    stale = c.tick(300 * DT + 0.1)
    assert stale.reason == 'stale' and np.all(stale.effort == 0.0)  # at once, not ramped


# -- position soft limits --------------------------------------------------------------------

def test_position_limits_cut_only_effort_pushing_further_out():
    # thigh past its upper soft limit, leg past its lower one, foot inside.
    jl = np.radians([-150.0, -150.0, -45.0])
    jh = np.radians([0.0, 0.0, 45.0])
    lim = CommandLimiter(SafetyConfig(position_limit_margin=0.1, soft_start_s=0.0),
                         np.full(3, -200.0), np.full(3, 200.0), jl, jh)
    width = jh - jl
    assert lim.soft_high[0] == pytest.approx(-0.1 * width[0])
    q = np.array([-0.05, jl[1] + 0.05 * width[1], 0.0])  # within 10 % of the ends: past soft
    before = np.array([80.0, -60.0, 30.0])
    after = lim.apply(before, q, np.zeros(3), 1.0)
    np.testing.assert_array_equal(after, [0.0, 0.0, 30.0])
    back = lim.apply(np.array([-80.0, 60.0, 30.0]), q, np.zeros(3), 1.0)  # back inside: passes
    np.testing.assert_array_equal(back, [-80.0, 60.0, 30.0])
    assert lim.counts['position'] == 1 and lim.last_kinds == ()


def test_position_limits_from_the_model_in_the_controller(policy):
    iface = policy.interface
    np.testing.assert_allclose(iface.actuated_low, np.radians([-150, -150, -45]))
    np.testing.assert_allclose(iface.actuated_high, np.radians([0, 0, 45]))
    c = DeployController(policy, safety=SafetyConfig(fall_guard=False, soft_start_s=0.0))
    rng = np.random.default_rng(3)
    found = False
    for _ in range(100):  # a state whose thigh is past a limit and whose effort pushes further
        pos, vel = upright(rng, 0.3)
        for thigh, sign in ((0.02, 1.0), (iface.actuated_low[0] - 0.02, -1.0)):
            pos[3:] = (thigh, -0.3, 0.1)
            before = bare_command(policy, pos, vel)
            if sign * before[0] > 0:
                found = True
                break
        if found:
            break
    assert found
    after = feed(c, policy, pos, vel, 0.0).effort
    assert after[0] == 0.0
    np.testing.assert_array_equal(after[1:], before[1:])
    assert c.health(0.0).values['limited_position'] == '1'


# -- soft start ------------------------------------------------------------------------------

def test_soft_start_ramps_from_zero_after_activation_and_reset(policy):
    pos, vel = upright()
    full = bare_command(policy, pos, vel)
    c = DeployController(policy, start_time=10.0,
                         safety=SafetyConfig(soft_start_s=0.5, fall_guard=False,
                                             position_limits=False))
    for t, scale in ((10.0, 0.0), (10.125, 0.25), (10.25, 0.5), (10.5, 1.0), (11.0, 1.0)):
        np.testing.assert_allclose(feed(c, policy, pos, vel, t).effort, scale * full)
    c.activate(20.0)  # re-activation ramps again
    np.testing.assert_allclose(feed(c, policy, pos, vel, 20.25).effort, 0.5 * full)


# -- fall guard ------------------------------------------------------------------------------

def test_fall_guard_latches_on_the_envs_own_health_rule(policy):
    c = DeployController(policy, safety=SafetyConfig(position_limits=False, soft_start_s=0.0))
    assert 'healthy_z_range (0.7, inf)' in c.health(0.0).values['fall_guard']
    pos, vel = upright()
    before = feed(c, policy, pos, vel, 0.0)
    assert before.reason is None and np.any(before.effort != 0.0)
    fallen = pos.copy()
    fallen[1] = 0.6  # torso below Hopper's healthy_z_range
    after = feed(c, policy, fallen, vel, DT)
    assert after.reason == 'fall' and np.all(after.effort == 0.0)
    # Latched: upright again, still zero effort, ERROR naming the rule.
    again = feed(c, policy, pos, vel, 2 * DT)
    assert again.reason == 'fall' and np.all(again.effort == 0.0)
    level, message = c.level(2 * DT)
    assert level == LEVEL_ERROR and 'fall latched' in message and 'healthy_z_range' in message
    assert c.latch_counts['fall'] == 1 and c.safe_counts['fall'] == 2
    ok, text = c.reset(3 * DT)
    assert ok and 'fall' in text
    resumed = feed(c, policy, pos, vel, 4 * DT)
    np.testing.assert_array_equal(resumed.effort, before.effort)
    tilted = pos.copy()
    tilted[2] = 0.25  # the angle rule
    assert feed(c, policy, tilted, vel, 5 * DT).reason == 'fall'


def test_fall_confirm_needs_consecutive_unhealthy_states(policy):
    c = DeployController(policy, safety=SafetyConfig(position_limits=False, soft_start_s=0.0,
                                                     fall_confirm=3))
    pos, vel = upright()
    fallen = pos.copy()
    fallen[1] = 0.5
    reasons = [feed(c, policy, p, vel, k * DT).reason
               for k, p in enumerate([fallen, fallen, pos, fallen, fallen, fallen])]
    assert reasons == [None, None, None, None, None, 'fall']
    assert c.unhealthy_states == 5


def test_envs_without_a_health_rule_have_no_guard():
    rule = EnvHealthRule('HalfCheetah-v5')
    try:
        assert not rule.available and rule(np.zeros(9), np.zeros(9))
        assert 'no health rule' in rule.describe()
    finally:
        rule.close()
    ant = EnvHealthRule('Ant-v5', 'proprioceptive')
    try:
        qpos = ant.unwrapped.init_qpos.copy()
        assert ant(qpos, np.zeros(ant.unwrapped.model.nv))
        qpos[2] = 0.1  # torso below Ant's healthy_z_range (0.2, 1.0)
        assert not ant(qpos, np.zeros(ant.unwrapped.model.nv))
    finally:
        ant.close()


# -- e-stop ----------------------------------------------------------------------------------

def test_estop_service_and_topic_latch_zero_effort(policy):
    c = DeployController(policy, safety=SafetyConfig(soft_start_s=0.0, position_limits=False))
    pos, vel = upright()
    before = feed(c, policy, pos, vel, 0.0)
    assert before.reason is None and np.any(before.effort != 0.0)
    c.estop('service')
    after = feed(c, policy, pos, vel, DT)
    assert after.reason == 'estop' and np.all(after.effort == 0.0)
    assert c.level(DT)[0] == LEVEL_ERROR and 'estop latched' in c.level(DT)[1]
    assert c.reset(2 * DT)[0]
    np.testing.assert_array_equal(feed(c, policy, pos, vel, 3 * DT).effort, before.effort)
    # The topic: true latches; a reset is refused while it stays true; false alone releases
    # nothing.
    c.estop_input(True)
    assert feed(c, policy, pos, vel, 4 * DT).reason == 'estop'
    ok, message = c.reset(5 * DT)
    assert not ok and 'still true' in message
    c.estop_input(False)
    assert feed(c, policy, pos, vel, 6 * DT).reason == 'estop'
    assert c.reset(7 * DT)[0]
    assert feed(c, policy, pos, vel, 8 * DT).reason is None
    assert c.latch_counts['estop'] == 2
    health = c.health(8 * DT).values
    assert health['latches_estop'] == '2' and health['latch'] == 'none'


def test_activation_with_the_estop_input_asserted_stays_latched(policy):
    c = DeployController(policy)
    c.estop_input(True)
    c.activate(1.0)
    assert c.latch == 'estop'


# -- the staged watchdog ---------------------------------------------------------------------

def test_watchdog_stages_hold_then_safe_then_latched_error(policy):
    wd = WatchdogConfig()  # defaults: 3, 12 and 125 control periods
    c = DeployController(policy, watchdog=wd, warn_window_s=0.5)
    assert (c.hold_after_s, c.max_state_age_s, c.state_timeout_s) == pytest.approx(
        (3 * DT, 12 * DT, 125 * DT))
    pos, vel = upright()
    good = feed(c, policy, pos, vel, 0.0)
    assert good.reason is None
    # Stage 1: 30 ms without a new state holds the last command; the level stays OK.
    held = c.tick(0.030)
    assert held.reason == HELD and not held.safe
    np.testing.assert_array_equal(held.effort, good.effort)
    assert c.level(0.030)[0] == LEVEL_OK and 'holding' in c.level(0.030)[1]
    # Stage 2: past 96 ms the safe (zero) command and WARN.
    stale = c.tick(0.097)
    assert stale.reason == 'stale' and np.all(stale.effort == 0.0)
    assert c.level(0.097)[0] == LEVEL_WARN
    # Hysteresis: the first fresh state after that still gives zero ('recovering'), the second
    # resumes the policy; WARN lasts warn_window_s after the last safe command.
    assert feed(c, policy, pos, vel, 0.100).reason == 'recovering'
    assert feed(c, policy, pos, vel, 0.108).reason is None
    assert c.level(0.110)[0] == LEVEL_WARN
    feed(c, policy, pos, vel, 0.695)
    assert c.level(0.700)[0] == LEVEL_OK
    # Stage 3: an outage past 1 s latches ERROR; states coming back do not re-arm it.
    assert c.tick(1.5).reason == 'stale'
    assert c.tick(1.8).reason == 'timeout'
    back = feed(c, policy, pos, vel, 1.9)
    assert back.reason == 'timeout' and np.all(back.effort == 0.0)
    level, message = c.level(1.9)
    assert level == LEVEL_ERROR and 'timeout latched' in message
    assert c.reset(2.0)[0]
    assert c.tick(2.01).reason == 'no_state'   # waits for a fresh state after a reset
    feed(c, policy, pos, vel, 2.02)
    assert c.tick(2.03).reason is None
    assert c.held_commands == 1 and c.safe_counts['stale'] == 2
    assert c.latch_counts['timeout'] == 1


def test_no_first_state_is_error_but_not_latched(policy):
    c = DeployController(policy, watchdog=WatchdogConfig(), start_time=0.0)
    assert c.tick(5.0).reason == 'no_state'
    assert c.level(5.0)[0] == LEVEL_ERROR and c.latch is None
    pos, vel = upright()
    assert feed(c, policy, pos, vel, 5.01).reason is None


def test_watchdog_limits_must_be_ordered_and_in_range():
    with pytest.raises(ConfigError, match='hold_after_s <= max_state_age_s'):
        WatchdogConfig(hold_after_s=0.5, max_state_age_s=0.1).resolve(DT)
    with pytest.raises(ConfigError, match=r'state_timeout_s = -1'):
        WatchdogConfig(state_timeout_s=-1.0).resolve(DT)
    explicit = WatchdogConfig(max_state_age_s=0.01).resolve(DT)   # hold never above the limit
    assert explicit.hold_after_s == 0.01 and explicit.state_timeout_s == pytest.approx(1.0)
    with pytest.raises(ConfigError, match='position_limit_margin = 0.9'):
        SafetyConfig(position_limit_margin=0.9).validate()
    with pytest.raises(ConfigError, match='fall_confirm'):
        SafetyConfig(fall_confirm=0).validate()
    assert math.isclose(SafetyConfig().soft_start_s, 0.5)
