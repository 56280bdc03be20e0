"""Test-only fault injection, loaded by every Python process that has this folder on PYTHONPATH.

``UED_FAULT_INJECT`` holds a JSON object; each key arms one fault in the processes that run the
matching ued_ros node module (seen in ``sys.orig_argv``), nothing happens elsewhere:

``sim_unstable_every`` (simulator): every N-th env step sets the MuJoCo velocities to 1e12
  first, a real instability (MuJoCo warns "Nan, Inf or huge value in QVEL") that
  ``EnvSlots.step`` / ``LevelEnv.step`` must flag as a fault.
``policy_nan_update`` (policy): at the N-th ``SACAgent.update`` call the actor's weights become
  NaN first, so the update hits a real non-finite loss.
``policy_nan_action`` (policy): the N-th ``SACAgent.act`` call after learning started returns
  NaN actions.
Production code has no hook for any of this.
"""

import json
import os
import sys

_SPEC = json.loads(os.environ.get('UED_FAULT_INJECT', '{}') or '{}')
_ARGV = ' '.join(getattr(sys, 'orig_argv', sys.argv))


def _arm_simulator(every: int) -> None:
    from ued_ros.core import envs

    original = envs.LevelEnv.step_raw  # the env step under both fault-checking paths
    count = {'n': 0}

    def step_raw(self, action):
        count['n'] += 1
        if count['n'] % every == 0:
            self.data.qvel[:] = 1e12
        return original(self, action)

    envs.LevelEnv.step_raw = step_raw


def _arm_policy(nan_update: int, nan_action: int) -> None:
    import torch

    from ued_ros.core.sac import agent as agent_mod

    calls = {'update': 0, 'act': 0}
    update, act = agent_mod.SACAgent.update, agent_mod.SACAgent.act

    def poisoned_update(self, num_updates=1):
        calls['update'] += 1
        if nan_update and calls['update'] == nan_update:
            with torch.no_grad():
                for p in self.actor.parameters():
                    p.fill_(float('nan'))
        return update(self, num_updates)

    def poisoned_act(self, obs, *args, **kwargs):
        out = act(self, obs, *args, **kwargs)
        if nan_action and not self.in_warmup:
            calls['act'] += 1
            if calls['act'] == nan_action:
                out = out * float('nan')
        return out

    agent_mod.SACAgent.update = poisoned_update
    agent_mod.SACAgent.act = poisoned_act


if _SPEC and ('ued_ros.ros.simulator_node' in _ARGV or 'ued_ros.ros.composed' in _ARGV):
    if _SPEC.get('sim_unstable_every'):
        _arm_simulator(int(_SPEC['sim_unstable_every']))
if _SPEC and ('ued_ros.ros.policy_node' in _ARGV or 'ued_ros.ros.composed' in _ARGV):
    if _SPEC.get('policy_nan_update') or _SPEC.get('policy_nan_action'):
        _arm_policy(int(_SPEC.get('policy_nan_update', 0)), int(_SPEC.get('policy_nan_action', 0)))
