"""The robot side of an env: its joints, its commands, and the map from robot messages to the
observation vector a policy was trained on (no rclpy).

A robot speaks ``sensor_msgs/JointState`` (joint names, positions, velocities) and, for a
floating base, ``nav_msgs/Odometry`` (base pose and twist); it takes efforts for its actuated
joints (``std_msgs/Float64MultiArray`` of ros2_control's forward command controller). This
module derives, once per env and from the MuJoCo model alone, everything needed to turn those
into the Gymnasium v5 observation and back:

- :class:`RobotInterface`: the joints a ``JointState`` carries (every non-free joint, in model
  order), the free joint of a floating base (Ant, Humanoid: ``root``), the actuated joint of
  each actuator, nominal gears and control ranges, the control period ``dt``;
- :meth:`RobotInterface.observation`: Gymnasium v5's observation rule (``qpos`` without the
  excluded world x (and y), then ``qvel``, clipped to +-10 for Hopper and Walker2d);
- :class:`JointStateMapper`: names, positions and velocities of a message (matched by name,
  never by index; cached per name order) plus the base pose and body-frame twist into
  ``qpos``/``qvel`` and the observation;
- :func:`robot_state`: the inverse, from a MuJoCo state to what a robot publishes.

Observation modes (``obs_mode``): ``full`` is Gymnasium's default observation; ``proprioceptive``
drops the terms a robot cannot measure with joint encoders and an odometry estimate (Ant's
contact forces ``cfrc_ext``; Humanoid's ``cinert``, ``cvel``, ``qfrc_actuator``, ``cfrc_ext``)
through Gymnasium's own ``include_*_in_observation`` options. A policy trained on ``full`` for
those two envs cannot be deployed: :func:`robot_interface` refuses it and names the terms.

Efforts are in joint units (N m for hinges, N for slides): ``effort = action * gear`` with the
model's nominal gear, so a level's ``gear_scale`` on the robot acts as an actuator that is
stronger or weaker than the policy believes.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ued_ros.core.errors import UedError
from ued_ros.core.obs_rules import OBS_MODES, ObsRule, _rule, gym_kwargs

__all__ = [
    'OBS_MODES',
    'DeployError',
    'MissingJointError',
    'ObsRule',
    'RobotInterface',
    'JointStateMapper',
    'gym_kwargs',
    'robot_interface',
    'robot_state',
    'quat_to_matrix',
]


class DeployError(UedError):
    """An env, checkpoint or robot message that cannot be deployed as asked."""


class MissingJointError(DeployError):
    """A JointState lacks joints the observation needs (the message names them)."""

    def __init__(self, missing: Sequence[str], got: Sequence[str]):
        self.missing = tuple(missing)
        super().__init__(
            f'joint_states lacks joint(s) {", ".join(self.missing)} (got '
            f'{", ".join(got) or "none"}); allowed: a JointState naming every joint of '
            'the observation, in any order')


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of quaternion (w, x, y, z), as MuJoCo's ``mju_quat2Mat``.

    The quaternion is normalised first: MuJoCo's ``qpos`` right after a Gymnasium reset is the
    initial pose plus uniform noise, not quite unit, and MuJoCo normalises it when it uses it.
    """
    q = np.asarray(quat_wxyz, np.float64)
    w, x, y, z = (float(v) for v in q / np.linalg.norm(q))
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@dataclass(frozen=True)
class RobotInterface:
    """What a robot of one env publishes and takes, derived from its MuJoCo model."""

    env_id: str
    obs_mode: str
    joints: tuple[str, ...]
    """Joints a JointState carries: every non-free joint, in model order."""
    joint_qpos: np.ndarray
    """qpos address of each of :attr:`joints`."""
    joint_dof: np.ndarray
    """qvel address of each of :attr:`joints`."""
    free_joint: 'str | None'
    """The floating base's free joint (pose and twist come from Odometry), or None."""
    free_qpos: int
    """qpos address of the free joint (7 values: x y z, qw qx qy qz); -1 without one."""
    free_dof: int
    """qvel address of the free joint (6: world linear velocity, local angular velocity)."""
    actuated: tuple[str, ...]
    """The joint each actuator drives, in actuator order (the default command order)."""
    gear: np.ndarray
    """Nominal gear of each actuator (``actuator_gear[:, 0]`` of the unmodified model)."""
    ctrl_low: np.ndarray
    """Lower control bound of each actuator (the env's action space)."""
    ctrl_high: np.ndarray
    """Upper control bound of each actuator."""
    nq: int
    nv: int
    obs_dim: int
    dt: float
    """Control period (s): the env's ``dt`` (frame_skip x timestep)."""
    rule: ObsRule
    env_options: tuple = ()
    """The env options the interface was read under (the model ``xml_file``; () = default)."""
    actuated_qpos: 'np.ndarray | None' = None
    """qpos address of each actuator's joint (actuator order)."""
    actuated_low: 'np.ndarray | None' = None
    """Lower position limit of each actuator's joint (the model's ``jnt_range``; -inf where the
    joint is not limited)."""
    actuated_high: 'np.ndarray | None' = None
    """Upper position limit of each actuator's joint (+inf where not limited)."""

    @property
    def rate_hz(self) -> float:
        """Control rate 1/dt (Hopper 125 Hz, HalfCheetah 20 Hz)."""
        return 1.0 / self.dt

    @property
    def effort_low(self) -> np.ndarray:
        """Smallest effort per actuator (ctrl_low x gear, in joint units)."""
        return np.minimum(self.ctrl_low * self.gear, self.ctrl_high * self.gear)

    @property
    def effort_high(self) -> np.ndarray:
        """Largest effort per actuator."""
        return np.maximum(self.ctrl_low * self.gear, self.ctrl_high * self.gear)

    def observation(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Gymnasium v5's observation of a state (float64, like the env's)."""
        position = np.asarray(qpos, np.float64)[self.rule.position_skip:]
        velocity = np.asarray(qvel, np.float64)
        if self.rule.velocity_clip is not None:
            velocity = np.clip(velocity, -self.rule.velocity_clip, self.rule.velocity_clip)
        return np.concatenate((position, velocity))

    def command_order(self, joints: 'Sequence[str] | None' = None) -> np.ndarray:
        """Actuator index of each name of ``joints`` (default: :attr:`actuated`).

        Raises :class:`DeployError` naming a joint that is not actuated, a repeated one, or
        the actuated joints that are missing.
        """
        joints = tuple(joints) if joints else self.actuated
        unknown = [j for j in joints if j not in self.actuated]
        repeated = sorted({j for j in joints if joints.count(j) > 1})
        missing = [j for j in self.actuated if j not in joints]
        if unknown or repeated or missing:
            parts = []
            if unknown:
                parts.append(f'not actuated: {", ".join(unknown)}')
            if repeated:
                parts.append(f'repeated: {", ".join(repeated)}')
            if missing:
                parts.append(f'missing: {", ".join(missing)}')
            raise DeployError(
                f'joints {list(joints)} of {self.env_id} ({"; ".join(parts)}); allowed: each '
                f'actuated joint once, in any order: {", ".join(self.actuated)}')
        return np.array([self.actuated.index(j) for j in joints], dtype=np.int64)

    def action_to_effort(self, action: np.ndarray) -> np.ndarray:
        """Efforts (joint units) of an env action, clipped to the actuator range."""
        ctrl = np.clip(np.asarray(action, np.float64), self.ctrl_low, self.ctrl_high)
        return ctrl * self.gear

    def effort_to_action(self, effort: np.ndarray) -> np.ndarray:
        """The env action (actuator control) that commands ``effort``, clipped to its range."""
        return np.clip(np.asarray(effort, np.float64) / self.gear, self.ctrl_low,
                       self.ctrl_high)


@functools.lru_cache(maxsize=None)
def robot_interface(env_id: str, obs_mode: str = 'full',
                    env_options: tuple = ()) -> RobotInterface:
    """The :class:`RobotInterface` of ``env_id`` under ``obs_mode`` (built once, cached).

    ``env_options`` (:func:`ued_ros.core.env_options.parse_env_options`): the model they load
    (the user's ``xml_file``) gives the joints, addresses, gears, control and joint ranges and
    ``dt`` (``frame_skip``); ``exclude_current_positions_from_observation=false`` keeps the
    world position in the observation. Raises :class:`DeployError` when the observation has
    terms a robot cannot measure (Ant and Humanoid with ``obs_mode='full'``), naming them and
    the mode that leaves them out.
    """
    import dataclasses

    import mujoco

    from ued_ros.core.envs import make_gym_env

    rule = _rule(env_id)
    env_options = tuple(env_options)
    if dict(env_options).get('exclude_current_positions_from_observation') is False:
        rule = dataclasses.replace(rule, position_skip=0)
    kwargs = gym_kwargs(env_id, obs_mode)
    present = [term for option, term in rule.non_proprioceptive.items()
               if kwargs.get(option, True)]
    if present:
        raise DeployError(
            f'{env_id} with obs_mode {obs_mode!r} observes {", ".join(present)}, which a robot '
            "does not measure; allowed: a policy trained with obs_mode 'proprioceptive' "
            "(ued-ros train --obs-mode proprioceptive)")
    env = make_gym_env(env_id, obs_mode=obs_mode, env_options=env_options)
    try:
        m = env.unwrapped.model
        joints, qpos_adr, dof_adr = [], [], []
        free, free_qpos, free_dof = None, -1, -1
        for j in range(m.njnt):
            name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
            if int(m.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_FREE):
                free, free_qpos, free_dof = name, int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
                continue
            if int(m.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE),
                                          int(mujoco.mjtJoint.mjJNT_SLIDE)):
                raise DeployError(f'{env_id}: joint {name!r} is a ball joint; allowed: hinge, '
                                  'slide and one free joint')
            joints.append(name)
            qpos_adr.append(int(m.jnt_qposadr[j]))
            dof_adr.append(int(m.jnt_dofadr[j]))
        actuated, act_qpos, act_low, act_high = [], [], [], []
        for a in range(m.nu):
            if int(m.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
                raise DeployError(f'{env_id}: actuator {a} does not drive a joint')
            j = int(m.actuator_trnid[a, 0])
            actuated.append(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j))
            act_qpos.append(int(m.jnt_qposadr[j]))
            limited = bool(m.jnt_limited[j])
            act_low.append(float(m.jnt_range[j, 0]) if limited else -np.inf)
            act_high.append(float(m.jnt_range[j, 1]) if limited else np.inf)
        obs_dim = int(np.prod(env.observation_space.shape))
        iface = RobotInterface(
            env_id=env_id, obs_mode=obs_mode, joints=tuple(joints),
            joint_qpos=np.array(qpos_adr, np.int64), joint_dof=np.array(dof_adr, np.int64),
            free_joint=free, free_qpos=free_qpos, free_dof=free_dof, actuated=tuple(actuated),
            gear=m.actuator_gear[:, 0].astype(np.float64).copy(),
            ctrl_low=m.actuator_ctrlrange[:, 0].astype(np.float64).copy(),
            ctrl_high=m.actuator_ctrlrange[:, 1].astype(np.float64).copy(),
            nq=int(m.nq), nv=int(m.nv), obs_dim=obs_dim, dt=float(env.unwrapped.dt), rule=rule,
            env_options=env_options, actuated_qpos=np.array(act_qpos, np.int64),
            actuated_low=np.array(act_low, np.float64),
            actuated_high=np.array(act_high, np.float64))
    finally:
        env.close()
    expected = iface.nq - rule.position_skip + iface.nv
    if expected != iface.obs_dim:
        raise DeployError(f'{env_id} ({obs_mode}): observation has {iface.obs_dim} values but '
                          f'the joint-space rule gives {expected}')
    return iface


@dataclass(frozen=True)
class RobotState:
    """What a robot publishes for one MuJoCo state."""

    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    base_position: 'np.ndarray | None' = None
    """World position of the floating base (x, y, z), or None."""
    base_orientation: 'np.ndarray | None' = None
    """Orientation quaternion (w, x, y, z), or None."""
    base_linear: 'np.ndarray | None' = None
    """Linear velocity in the base (child) frame, as nav_msgs/Odometry's twist."""
    base_angular: 'np.ndarray | None' = None
    """Angular velocity in the base frame."""


def robot_state(iface: RobotInterface, qpos: np.ndarray, qvel: np.ndarray) -> RobotState:
    """The JointState and Odometry contents of the MuJoCo state ``(qpos, qvel)``."""
    qpos = np.asarray(qpos, np.float64)
    qvel = np.asarray(qvel, np.float64)
    state = RobotState(iface.joints, qpos[iface.joint_qpos].copy(),
                       qvel[iface.joint_dof].copy())
    if iface.free_joint is None:
        return state
    p, v = iface.free_qpos, iface.free_dof
    quat = qpos[p + 3:p + 7].copy()
    rot = quat_to_matrix(quat)
    return RobotState(state.names, state.position, state.velocity, qpos[p:p + 3].copy(), quat,
                      rot.T @ qvel[v:v + 3], qvel[v + 3:v + 6].copy())


class JointStateMapper:
    """Observation vectors from JointState (matched by name) and Odometry contents."""

    def __init__(self, iface: RobotInterface):
        self.iface = iface
        self._index: dict[tuple[str, ...], np.ndarray] = {}

    def index(self, names: Sequence[str]) -> np.ndarray:
        """Position in ``names`` of each of the interface's joints (cached per name order).

        Extra names are ignored; missing ones raise :class:`MissingJointError`.
        """
        key = tuple(names)
        idx = self._index.get(key)
        if idx is None:
            where = {n: i for i, n in enumerate(key)}
            missing = [j for j in self.iface.joints if j not in where]
            if missing:
                raise MissingJointError(missing, key)
            idx = np.array([where[j] for j in self.iface.joints], np.int64)
            if len(self._index) < 64:
                self._index[key] = idx
        return idx

    def qpos_qvel(self, names: Sequence[str], position: Sequence[float],
                  velocity: Sequence[float], base_position=None, base_orientation=None,
                  base_linear=None, base_angular=None) -> tuple[np.ndarray, np.ndarray]:
        """The MuJoCo ``qpos`` and ``qvel`` of a JointState (plus the base for a free joint).

        Raises :class:`DeployError` for position/velocity arrays shorter than the names, or a
        floating-base robot without a base pose and twist.
        """
        iface = self.iface
        idx = self.index(names)
        position = np.asarray(position, np.float64)
        velocity = np.asarray(velocity, np.float64)
        if position.size < len(names) or velocity.size < len(names):
            raise DeployError(
                f'joint_states has {len(names)} names but {position.size} positions and '
                f'{velocity.size} velocities; allowed: one position and one velocity per name')
        qpos = np.zeros(iface.nq)
        qvel = np.zeros(iface.nv)
        qpos[iface.joint_qpos] = position[idx]
        qvel[iface.joint_dof] = velocity[idx]
        if iface.free_joint is not None:
            if base_position is None or base_orientation is None or base_linear is None \
                    or base_angular is None:
                raise DeployError(f'{iface.env_id} has a floating base ({iface.free_joint!r}): '
                                  'its pose and twist come from odom (nav_msgs/Odometry), '
                                  'none received')
            p, v = iface.free_qpos, iface.free_dof
            quat = np.asarray(base_orientation, np.float64)
            qpos[p:p + 3] = base_position
            qpos[p + 3:p + 7] = quat
            qvel[v:v + 3] = quat_to_matrix(quat) @ np.asarray(base_linear, np.float64)
            qvel[v + 3:v + 6] = base_angular
        return qpos, qvel

    def observation(self, names: Sequence[str], position: Sequence[float],
                    velocity: Sequence[float], **base) -> np.ndarray:
        """The Gymnasium observation of a JointState (and base pose/twist keyword arguments)."""
        qpos, qvel = self.qpos_qvel(names, position, velocity, **base)
        return self.iface.observation(qpos, qvel)
