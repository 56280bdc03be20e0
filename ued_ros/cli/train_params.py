"""The parameters of a run: node defaults, algorithm overlay, scale preset, user files and
``--set`` flags merged into one params file (:func:`build_params`)."""

from __future__ import annotations

import pathlib
from typing import Any

from ued_ros.cli.run_spec import NODES, RunSpec, node_key, params_dir
from ued_ros.core.algo_graph import algo_graph
from ued_ros.core.env_options import ENV_NODES
from ued_ros.core.errors import ConfigError
from ued_ros.core.params_files import NodeParams, load_params_file, merge, parse_value

__all__ = ['build_params', 'ENV_NODES', 'run_env_options']


def _parse_override(text: str) -> tuple[str, str, Any]:
    if '=' not in text or '.' not in text.split('=', 1)[0]:
        raise ConfigError(f'override {text!r} must look like node.param=value '
                          f'(node: one of {", ".join(NODES)})')
    lhs, rhs = text.split('=', 1)
    node, param = lhs.split('.', 1)
    if node not in NODES:
        raise ConfigError(f'override {text!r}: unknown node {node!r}; allowed: '
                          f'{", ".join(NODES)}')
    return node, param, parse_value(rhs, f'override {text!r}')  # as rcl reads -p values


def _check_warmup_scoring(params: NodeParams, graph) -> None:
    """``policy.score_warmup_episodes: false`` needs students that learn on new levels.

    Unscored episodes are not stored by a PLR-family teacher by default; under PLR⊥ and ACCEL
    the warm-up (``sac.learning_starts`` learned steps) is made of replays of stored levels, so
    with every warm-up episode unscored nothing would be stored, nothing replayed and the
    warm-up would never end, unless the teacher stores unscored new levels
    (``teacher.algo_config.unscored_new_levels: lowest``).
    """
    value = params.get(node_key('policy'), {}).get('score_warmup_episodes', True)
    keep = params.get(node_key('teacher'), {}).get('algo_config.unscored_new_levels', 'ignore')
    if (value is False and graph.score_episodes and not graph.learns_on_new_levels
            and keep != 'lowest'):
        raise ConfigError(
            f'policy.score_warmup_episodes = false is not allowed with --algo {graph.algo} and '
            f'teacher.algo_config.unscored_new_levels = {keep!r}: its students learn only on '
            'replayed levels, and a level whose episode is unscored would never be stored, so '
            'the warm-up would never end; allowed: true, or unscored_new_levels = lowest (the '
            'unscored levels are stored at the lowest score and scored when replayed), or an '
            'algorithm that learns on new levels (plr)')


def build_params(spec: RunSpec, roles: tuple[str, ...]) -> NodeParams:
    """Merge node defaults, the scale preset, the algorithm overlay, user files and flags."""
    pdir = params_dir()
    layers = [load_params_file(pdir / f'{n}.yaml') for n in NODES]
    scale_file = pdir / 'scales' / f'{spec.scale}.yaml'
    if not scale_file.is_file():
        scales = sorted(p.stem for p in (pdir / 'scales').glob('*.yaml'))
        from ued_ros.core.errors import UnknownNameError

        raise UnknownNameError('scale', spec.scale, scales)
    # Order: node defaults, the algorithm's paper values, the scale preset, user files, flags.
    algo_file = pdir / 'algos' / f'{spec.algo}.yaml'
    if algo_file.is_file():
        layers.append(load_params_file(algo_file))
    # Value scores cost the policy a forward pass over every finished episode: only the
    # algorithms that read them get them (user files and --set can still turn them on).
    graph = algo_graph(spec.algo)
    layers.append({node_key('policy'): {'score_episodes': graph.score_episodes}})
    layers.append(_only_algo_fields(load_params_file(scale_file), spec.algo))
    layers += [_user_file(spec, p) for p in spec.params_files]
    params = merge(*layers)
    options = run_env_options(spec, params)
    run = pathlib.Path(spec.run_dir).resolve()
    common = {'env': spec.env, 'seed': spec.seed}
    flags: NodeParams = {
        node_key('simulator'): {**common, 'num_envs': spec.num_envs, 'obs_mode': spec.obs_mode},
        node_key('policy'): {'env': spec.env, 'num_envs': spec.num_envs * spec.simulators,
                             'simulators': spec.simulators, 'total_steps': spec.steps,
                             'obs_mode': spec.obs_mode,
                             'sac.seed': spec.seed, 'log_dir': str(run / 'logs'),
                             'resume': True},
        node_key('teacher'): {**common, 'algo': spec.algo,
                              'checkpoint_path': str(run / 'checkpoints' / 'teacher.pt'),
                              'log_dir': str(run / 'logs'), 'resume': True},
        node_key('curriculum'): {'roles': list(roles), 'simulators': spec.simulators,
                                 'num_envs': spec.num_envs},
        node_key('recorder'): {'bag_path': str(run / 'bag'),
                               'topics': graph.recorder_topics(spec.simulators)},
    }
    params = merge(params, flags)
    for text in spec.overrides:
        node, param, value = _parse_override(text)
        params.setdefault(node_key(node), {})[param] = value
        spec.sources[(node, param)] = f'--set {text!r}'
    _check_warmup_scoring(params, graph)
    options = run_env_options(spec, params, options)
    set_env_options(params, options)
    from ued_ros.core.levels import level_space

    return _floats_where_floats(params, merge(*layers[:len(NODES)]),
                                level_space(spec.env, env_options=options).float_names)


def run_env_options(spec: RunSpec, params: NodeParams, flags: 'tuple | None' = None) -> tuple:
    """The run's checked env options: ``--env-option`` (``spec.env_options``), else one value
    the params files / ``--set`` give ``env_options`` of every node that builds the env.

    Different values for different nodes (or besides ``--env-option``) are refused naming
    them: every node of a run loads the same model. ``spec.env_options`` becomes the checked
    texts (``xml_file`` absolute).
    """
    from ued_ros.core.env_options import (node_env_options, one_env_options, option_strings,
                                          parse_env_options)

    given = node_env_options(spec.env, params)
    if flags is None:
        flags = parse_env_options(spec.env, spec.env_options)
    chosen = flags if spec.env_options else next(iter(given.values()), ())
    one_env_options(given, chosen,
                    f'--env-option {option_strings(flags)}; ' if spec.env_options else '')
    spec.env_options = option_strings(chosen)
    return chosen


def set_env_options(params: NodeParams, options: tuple) -> None:
    """Give every node that builds the env ``env_options`` (and no other node any): the texts
    of ``options``; none at all for the env's defaults (rcl cannot type an empty list)."""
    from ued_ros.core.env_options import option_strings

    for key, values in params.items():
        values.pop('env_options', None)
    if options:
        for name in ENV_NODES:
            params.setdefault(node_key(name), {})['env_options'] = option_strings(options)


def _floats_where_floats(params: NodeParams, defaults: NodeParams,
                         level_names: 'tuple[str, ...] | list[str]') -> NodeParams:
    """``gravity=12`` is YAML int 12: make it 12.0 where the parameter is a double.

    Doubles are the level parameters ``env_<i>.<name>`` and every key whose default is a float.
    """
    import re

    for node, values in params.items():
        for key, value in values.items():
            level = re.fullmatch(r'env_\d+\.(\w+)', key)
            is_double = (level is not None and level.group(1) in level_names) or \
                isinstance(defaults.get(node, {}).get(key), float)
            if is_double and isinstance(value, int) and not isinstance(value, bool):
                values[key] = float(value)
    return params


def _user_file(spec: RunSpec, path: str) -> NodeParams:
    """Load a user params file; every node key must match a ued_ros node; note the sources."""
    layer = load_params_file(path)
    for key, values in layer.items():
        last = key.rstrip('/').rsplit('/', 1)[-1]
        if last not in NODES and last not in ('*', '**'):
            raise ConfigError(
                f'params file {str(path)!r}: node key {key!r} matches no ued_ros node; allowed: '
                f'{", ".join(node_key(n) for n in NODES)} (or /ued[/<role>]/<node>)')
        for param in values:
            for node in (NODES if last in ('*', '**') else (last,)):
                spec.sources[(node, param)] = f'params file {str(path)!r}'
    return layer


def algo_config_fields(algo: str) -> set[str]:
    """The fields of ``algo``'s typed config (its teacher's ``algo_config.*`` parameters)."""
    import dataclasses

    from ued_ros.core.teachers.base import REGISTRY, algorithm_names

    algorithm_names()
    cls = REGISTRY.get(algo)
    return {f.name for f in dataclasses.fields(cls.config_cls)} \
        if cls is not None and cls.config_cls is not None else set()


def _only_algo_fields(layer: NodeParams, algo: str) -> NodeParams:
    """Keep a preset's ``algo_config.*`` teacher keys only where ``algo`` has that field.

    Scale presets set buffer sizes, PPO rollouts and VAE steps for every algorithm at once; a
    user's own params file is not filtered (an unknown key there is an error).
    """
    fields = algo_config_fields(algo)
    out: NodeParams = {}
    for node, params in layer.items():
        out[node] = {k: v for k, v in params.items()
                     if not (node == node_key('teacher') and k.startswith('algo_config.')
                             and k.split('.', 1)[1] not in fields)}
    return out
