"""Gymnasium v5's observation rule per env and the ``obs_mode`` options training passes to
``gymnasium.make`` (no rclpy).

Training (:func:`ued_ros.core.envs.make_gym_env`) and the robot side
(:mod:`ued_ros.robot.obs_mapping`) both read these rules; they live here so the arrow runs from
the robot side to core and never back.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

from ued_ros.core.errors import ConfigError, UnknownNameError

__all__ = ['OBS_MODES', 'ObsRule', 'gym_kwargs']


OBS_MODES = ('full', 'proprioceptive')
"""Observation modes: Gymnasium's default, or only what joint encoders and odometry measure."""


@dataclass(frozen=True)
class ObsRule:
    """Gymnasium v5's observation rule of one env (its ``_get_obs``)."""

    position_skip: int
    """Leading ``qpos`` entries left out (world x, or x and y)."""
    velocity_clip: 'float | None' = None
    """Symmetric clip of ``qvel`` (Hopper and Walker2d: 10), or None."""
    non_proprioceptive: Mapping[str, str] = field(default_factory=dict)
    """Gymnasium option -> the term it adds (what a robot cannot measure directly)."""


_RULES: dict[str, ObsRule] = {
    'Hopper-v5': ObsRule(1, 10.0),
    'Walker2d-v5': ObsRule(1, 10.0),
    'HalfCheetah-v5': ObsRule(1),
    'Swimmer-v5': ObsRule(2),
    'Ant-v5': ObsRule(2, None, {'include_cfrc_ext_in_observation': 'cfrc_ext (contact forces)'}),
    'Humanoid-v5': ObsRule(2, None, {
        'include_cinert_in_observation': 'cinert (body inertias)',
        'include_cvel_in_observation': 'cvel (body com velocities)',
        'include_qfrc_actuator_in_observation': 'qfrc_actuator (actuator forces)',
        'include_cfrc_ext_in_observation': 'cfrc_ext (contact forces)'}),
    'InvertedPendulum-v5': ObsRule(0),
}


def _rule(env_id: str) -> ObsRule:
    if env_id not in _RULES:
        raise UnknownNameError('deployable environment (joint-space observation)', env_id,
                               list(_RULES))
    return _RULES[env_id]


def gym_kwargs(env_id: str, obs_mode: str = 'full') -> dict[str, bool]:
    """Gymnasium ``make`` options of ``obs_mode`` for ``env_id`` (``full``: none).

    ``proprioceptive`` turns off every non-proprioceptive term the env has (none for the planar
    robots, whose default observation is already joint positions and velocities).
    """
    if obs_mode not in OBS_MODES:
        raise UnknownNameError('obs_mode', obs_mode, OBS_MODES)
    if obs_mode == 'full':
        return {}
    if env_id not in _RULES:
        raise ConfigError(
            f'obs_mode {obs_mode!r} is defined for {", ".join(_RULES)}; {env_id!r} has no '
            "joint-space observation rule; allowed for it: obs_mode 'full'")
    return {option: False for option in _RULES[env_id].non_proprioceptive}
