"""Transfer evaluation of a trained student: the unmodified env, Table 3's levels, user levels.

Protocol (paper, section 5.2): every model is rolled out deterministically ``episodes`` times
(10 by default) on each level; episode ``j`` is seeded ``seed + j`` so every model sees the same
initial states. Levels:

- ``default``: the unmodified environment;
- ``level1``..``level3``: Table 3 (gravity, or for Swimmer viscosity as the paper, +0/+11/+33 %;
  gear -22/-45/-45 %);
- Swimmer only, ``level1_density``..``level3_density``: the same changes applied to the fluid
  density instead of the viscosity (viscosity +-30 % is nearly inert in Swimmer-v5, see
  :mod:`ued_ros.core.levels`);
- ``sim2real1``..``sim2real3``: the sim-to-real test levels
  (:data:`ued_ros.core.levels.SIM2REAL_LEVELS`: delay 1 / 2 / 3 control periods, observation
  noise 0.01 / 0.02 / 0.05, friction -30 %, from level 2 mass +20 %, level 3 gear -22 %). They
  are evaluated when named (``--level sim2real1``, or ``--level sim2real`` for all three), not
  in the standard evaluation, so ``transfer.json`` and the Table 3 reports stay as they were;
- any user level ``{name: value}`` (names missing take their default).

The result of a run directory's standard evaluation is ``<run>/transfer.json`` (protagonist) or
``<run>/transfer_<role>.json`` (other roles), format :data:`TRANSFER_FORMAT`. Pure Python: no
rclpy.
"""

from __future__ import annotations

import json
import os
import pathlib
import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ued_ros.core.env_options import option_strings, parse_env_options
from ued_ros.core.errors import CheckpointError, LevelError, UedError, UnknownNameError
from ued_ros.core.evaluation import (DEFAULT_SEED, named_levels, parse_assignments,
                                     parse_level_spec, resolve_levels, sim2real_levels)
from ued_ros.core.levels import Level, level_space

__all__ = [
    'DEFAULT_EPISODES',
    'DEFAULT_SEED',
    'TRANSFER_FORMAT',
    'LoadedPolicy',
    'checkpoint_path',
    'evaluate_policy',
    'evaluate_run',
    'find_run_dir',
    'load_policy',
    'load_transfer',
    'named_levels',
    'parse_assignments',
    'parse_level_spec',
    'resolve_levels',
    'resolve_target',
    'run_max_episode_steps',
    'sim2real_levels',
    'transfer_is_current',
    'transfer_path',
]

TRANSFER_FORMAT = 'ued_ros.transfer/1'
"""Value of ``transfer.json['format']``."""
DEFAULT_EPISODES = 10
"""Rollouts per model and level (paper: 10 per model, 5 models, 50 per table cell)."""
PROTAGONIST = 'protagonist'


@dataclass
class LoadedPolicy:
    """A student rebuilt from a policy checkpoint, acting deterministically."""

    env_id: str
    """Environment the checkpoint was trained on."""
    obs_mode: str
    """Observation mode it was trained with ('full' or 'proprioceptive')."""
    role: str
    """Student role of the checkpoint (protagonist or antagonist)."""
    steps: int
    """Env steps the student had taken when the checkpoint was written."""
    updates_run: int
    """Gradient updates the student had run."""
    checkpoint: str
    """Absolute path of the checkpoint file."""
    agent: Any
    """The rebuilt :class:`~ued_ros.core.sac.agent.SACAgent`."""
    env_options: tuple = ()
    """The env options it was trained with (its model ``xml_file``; () = the env's default)."""
    model: 'dict[str, Any] | None' = None
    """Record of the trained model as loaded now (name, sha256 of its files)."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic (mean) action for a raw observation."""
        return self.agent.act(obs, deterministic=True)


def transfer_path(run_dir: 'str | os.PathLike[str]', role: str = PROTAGONIST) -> pathlib.Path:
    """``<run>/transfer.json`` for the protagonist, ``<run>/transfer_<role>.json`` otherwise."""
    name = 'transfer.json' if role == PROTAGONIST else f'transfer_{role}.json'
    return pathlib.Path(run_dir) / name


def checkpoint_path(run_dir: 'str | os.PathLike[str]', role: str = PROTAGONIST) -> pathlib.Path:
    """The policy checkpoint of ``role`` in a run directory (it may not exist)."""
    return pathlib.Path(run_dir) / 'checkpoints' / f'policy_{role}.pt'


def find_run_dir(path: 'str | os.PathLike[str]') -> 'pathlib.Path | None':
    """The run directory ``path`` is or whose checkpoint it is; None for a lone checkpoint."""
    p = pathlib.Path(path).resolve()
    candidates = [p] if p.is_dir() else [p.parent.parent, p.parent]
    for c in candidates:
        if (c / 'run.json').is_file():
            return c
    return None


def resolve_target(target: 'str | os.PathLike[str]', role: str = PROTAGONIST
                   ) -> 'tuple[pathlib.Path | None, pathlib.Path]':
    """``(run_dir or None, checkpoint)`` of a command's RUN_DIR|CHECKPOINT argument.

    A run directory gives its ``checkpoints/policy_<role>.pt`` (which may not exist yet); a
    checkpoint file gives itself and the run directory it lies in, if any. Raises
    :class:`CheckpointError` for a path that does not exist or a directory without run.json.
    """
    target = pathlib.Path(target)
    if not target.exists():
        raise CheckpointError(f'{str(target)!r} does not exist; allowed: a run directory or a '
                              'policy checkpoint file')
    run_dir = find_run_dir(target)
    if not target.is_dir():
        return run_dir, target
    if run_dir is None:
        raise CheckpointError(f'{str(target)!r} is not a run directory (no run.json)')
    return run_dir, checkpoint_path(run_dir, role)


def run_max_episode_steps(run_dir: 'str | os.PathLike[str]') -> 'int | None':
    """The evaluation time limit the run used (policy ``max_episode_steps``; None = env's)."""
    params = pathlib.Path(run_dir) / 'params.yaml'
    if not params.is_file():
        return None
    from ued_ros.core.params_files import load_params_file

    for key, values in load_params_file(params).items():
        if key.rstrip('/').endswith('policy') and 'max_episode_steps' in values:
            value = int(values['max_episode_steps'])
            return value if value > 0 else None
    return None


def load_policy(path: 'str | os.PathLike[str]') -> LoadedPolicy:
    """Rebuild the SAC student of a ``checkpoints/policy_<role>.pt`` file.

    The replay buffer is neither loaded nor allocated (a two-row buffer is built instead), and
    the networks live on the CPU whatever device trained them.
    """
    from ued_ros.core import checkpoint
    from ued_ros.core.sac.agent import SACAgent
    from ued_ros.core.sac.config import SACConfig

    path = os.path.abspath(os.fspath(path))
    state = checkpoint.load(path)
    try:
        agent_state = dict(state['agent'])
        meta = agent_state['meta']
        config = dict(agent_state['config'])
        env_id = str(state['env'])
    except (KeyError, TypeError):
        keys = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(
            f'checkpoint {path!r} is not a policy checkpoint (keys {keys}); allowed: a '
            "checkpoints/policy_<role>.pt file with 'env' and 'agent'") from None
    num_slots = int(meta.get('num_slots', 1))
    config['hidden_sizes'] = tuple(config['hidden_sizes'])
    config.update(buffer_size=2 * num_slots, device='cpu', fused_adam=False)
    try:
        sac_config = SACConfig(**config)
    except TypeError as exc:
        raise CheckpointError(f'checkpoint {path!r} has an incompatible SAC config: {exc}') \
            from None
    agent = SACAgent(int(meta['obs_dim']), np.asarray(meta['action_low'], np.float32),
                     np.asarray(meta['action_high'], np.float32), sac_config,
                     num_slots=num_slots)
    agent_state['replay'] = None
    agent.load_state_dict(agent_state)
    from ued_ros.core.env_options import checkpoint_model

    options, model = checkpoint_model(state, path, env_id, None, 'evaluated on')
    return LoadedPolicy(env_id=env_id, obs_mode=str(state.get('obs_mode', 'full')),
                        role=str(state.get('role', PROTAGONIST)),
                        steps=int(state.get('steps', 0)),
                        updates_run=int(state.get('updates_run', 0)), checkpoint=path,
                        agent=agent, env_options=options, model=model)


def _summary(returns: Sequence[float]) -> dict[str, float]:
    r = np.asarray(returns, dtype=np.float64)
    return {'mean': float(r.mean()), 'std': float(r.std()), 'min': float(r.min()),
            'max': float(r.max())}


def evaluate_policy(policy: LoadedPolicy, levels: Mapping[str, Level],
                    episodes: int = DEFAULT_EPISODES, seed: int = DEFAULT_SEED,
                    max_episode_steps: 'int | None' = None) -> dict[str, Any]:
    """Roll ``policy`` out on every level; return the JSON-ready result (no file written)."""
    from ued_ros.core.envs import LevelEnv
    from ued_ros.core.evaluation import evaluate

    if int(episodes) < 1:
        raise LevelError(f'episodes must be >= 1; got {episodes!r}')
    space = level_space(policy.env_id, env_options=policy.env_options)
    env = LevelEnv(policy.env_id, space, max_episode_steps, policy.obs_mode)
    obs_dim = int(np.prod(env.observation_space.shape))
    if obs_dim != policy.agent.obs_dim:
        env.close()
        raise CheckpointError(
            f'checkpoint {policy.checkpoint!r} expects {policy.agent.obs_dim} observations but '
            f'{policy.env_id} has {obs_dim}; allowed: a checkpoint of this environment')
    t0 = time.monotonic()
    out_levels: dict[str, Any] = {}
    try:
        for name, level in levels.items():
            t = time.monotonic()
            result = evaluate(policy.act, policy.env_id, level, episodes=int(episodes),
                              seed=int(seed), level_name=name, env=env)
            out_levels[name] = {
                'params': level.as_dict(),
                'in_training_box': space.in_training_box(level),
                'returns': [float(r) for r in result.returns],
                'lengths': [int(n) for n in result.lengths],
                **_summary(result.returns),
                'seconds': time.monotonic() - t,
            }
    finally:
        env.close()
    return {
        'format': TRANSFER_FORMAT,
        'env': policy.env_id,
        'obs_mode': policy.obs_mode,
        'env_options': option_strings(policy.env_options),
        'model': policy.model,
        'role': policy.role,
        'checkpoint': policy.checkpoint,
        'checkpoint_steps': policy.steps,
        'updates_run': policy.updates_run,
        'episodes': int(episodes),
        'eval_seed': int(seed),
        'max_episode_steps': max_episode_steps,
        'created': time.time(),
        'seconds': time.monotonic() - t0,
        'levels': out_levels,
    }


def load_transfer(run_dir: 'str | os.PathLike[str]',
                  role: str = PROTAGONIST) -> 'dict[str, Any] | None':
    """The run's transfer result, or None when there is none (a corrupt file raises)."""
    path = transfer_path(run_dir, role)
    return read_result_file(path, 'transfer', TRANSFER_FORMAT) if path.is_file() else None


def computed_from(data: Mapping[str, Any], ckpt: pathlib.Path) -> bool:
    """Whether a result (``created``, ``checkpoint_steps``) was computed from ``ckpt`` as it
    is now: the checkpoint is not newer than the result, or newer with the same step count
    (the same policy copied or re-saved)."""
    if os.path.getmtime(ckpt) <= float(data.get('created', 0.0)):
        return True
    from ued_ros.core import checkpoint

    steps = checkpoint.policy_steps(ckpt)  # -1: unreadable
    return steps >= 0 and steps == int(data.get('checkpoint_steps', -2))


def read_result_file(path: pathlib.Path, what: str, fmt: str) -> dict[str, Any]:
    """A result file (JSON object with ``format: fmt``); anything else raises
    :class:`CheckpointError` naming the ``what`` file, its path and the allowed format."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(f'{what} file {str(path)!r} is not valid JSON: {exc}') from None
    if not isinstance(data, dict) or data.get('format') != fmt:
        got = data.get('format') if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(f'{what} file {str(path)!r} has format {got!r}; allowed: '
                              f'{fmt!r}')
    return data


def transfer_is_current(run_dir: 'str | os.PathLike[str]', role: str = PROTAGONIST,
                        episodes: int = DEFAULT_EPISODES) -> bool:
    """Whether transfer.json exists, covers every named level with >= ``episodes`` rollouts and
    was computed from the checkpoint now in the run (same step count)."""
    try:
        data = load_transfer(run_dir, role)
    except CheckpointError:
        return False
    ckpt = checkpoint_path(run_dir, role)
    if data is None or not ckpt.is_file():
        return False
    if int(data.get('episodes', 0)) < episodes:
        return False
    if not computed_from(data, ckpt):
        return False
    try:
        env = str(data['env'])
        wanted = set(named_levels(level_space(
            env, env_options=parse_env_options(env, data.get('env_options') or ()))))
    except (KeyError, UedError):
        return False
    return wanted <= set(data.get('levels', {}))


def evaluate_run(run_dir: 'str | os.PathLike[str]', role: str = PROTAGONIST,
                 episodes: int = DEFAULT_EPISODES, seed: int = DEFAULT_SEED,
                 max_episode_steps: 'int | None' = None, write: bool = True) -> dict[str, Any]:
    """Evaluate a run's ``role`` checkpoint on every named level; write transfer.json.

    ``max_episode_steps`` None uses the run's own evaluation time limit (params.yaml).
    """
    run = pathlib.Path(run_dir).resolve()
    if not (run / 'run.json').is_file():
        raise CheckpointError(f'{str(run)!r} is not a run directory (no run.json); allowed: a '
                              "directory written by 'ued-ros train'")
    info = json.loads((run / 'run.json').read_text())
    roles = list(info.get('roles', [PROTAGONIST]))
    if role not in roles:
        raise UnknownNameError(f'role of run {run.name}', role, roles)
    ckpt = checkpoint_path(run, role)
    if not ckpt.is_file():
        raise CheckpointError(f'run {str(run)!r} has no checkpoint {ckpt.name!r} (did the '
                              'run write one? it is saved every checkpoint_every steps)')
    policy = load_policy(ckpt)
    if max_episode_steps is None:
        max_episode_steps = run_max_episode_steps(run)
    result = evaluate_policy(policy, named_levels(level_space(
        policy.env_id, env_options=policy.env_options)), episodes, seed, max_episode_steps)
    result.update(run_dir=str(run), algo=info.get('algo'), run_seed=info.get('seed'),
                  run_steps=info.get('steps'))
    if write:
        path = transfer_path(run, role)
        tmp = path.with_suffix('.json.tmp')
        from ued_ros.analysis.runs import json_safe

        tmp.write_text(json.dumps(json_safe(result), indent=1))
        os.replace(tmp, path)
    return result
