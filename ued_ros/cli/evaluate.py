"""``ued-ros evaluate``: roll a trained student out on the unmodified env, Table 3's levels or
any user level.

Examples::

    ued-ros evaluate runs/Hopper-v5_accel_s0                 # default + level1-3 -> transfer.json
    ued-ros evaluate runs/Hopper-v5_accel_s0 --level level3 --episodes 20
    ued-ros evaluate runs/x/checkpoints/policy_protagonist.pt --set gravity=12 --set gear_scale=0.6
    ued-ros evaluate runs/Swimmer-v5_dr_s0 --level level2_density --json
    ued-ros evaluate runs/Hopper-v5_dr_s0 --level sim2real --json      # sim2real1-3
    ued-ros evaluate runs/Hopper-v5_dr_s0 --set friction_scale=0.6 --set action_delay=2
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from typing import Any

__all__ = ['add_parser', 'run', 'format_result']


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register the ``evaluate`` subcommand on ``sub`` (an argparse subparsers object)."""
    from ued_ros.analysis.transfer import DEFAULT_EPISODES, DEFAULT_SEED

    p = sub.add_parser(
        'evaluate', help='evaluate a checkpoint on default / transfer / user levels',
        description='Deterministic rollouts of a trained student. Without --level and --set: '
                    'the unmodified env and transfer levels 1-3 of the paper\'s Table 3 (and '
                    'Swimmer\'s density variants), written to RUN_DIR/transfer.json.',
        epilog='Level names: default, level1, level2, level3 (Swimmer also level1_density ..'
               ' level3_density), sim2real1 .. sim2real3 (sim-to-real test levels; sim2real: '
               'all three). --set takes any level parameter of the schema (gravity, '
               'gear_scale, friction_scale, mass_scale, damping_scale, action_delay, '
               'obs_noise_std, action_noise_std; Swimmer viscosity, density) and must lie in '
               'its allowed range (0.5x-1.5x of the default; action_delay 0-4 periods, '
               'obs_noise_std 0-0.2).')
    p.add_argument('target', metavar='RUN_DIR|CHECKPOINT',
                   help='a run directory or a checkpoints/policy_<role>.pt file')
    p.add_argument('--level', action='append', default=[], dest='levels', metavar='NAME',
                   help='evaluate this named level (repeatable)')
    p.add_argument('--set', action='append', default=[], dest='assignments',
                   metavar='PARAM=VALUE', help='a user level parameter, e.g. gravity=12.0 '
                   '(repeatable; others keep their default, or the --level values)')
    p.add_argument('--episodes', type=int, default=DEFAULT_EPISODES,
                   help='rollouts per level (default %(default)s, the paper)')
    p.add_argument('--role', default='protagonist',
                   help='student role of a run directory (default %(default)s)')
    p.add_argument('--seed', type=int, default=DEFAULT_SEED,
                   help='seed of episode 0; episode j uses seed + j (default %(default)s)')
    p.add_argument('--max-episode-steps', type=int, default=None,
                   help='episode time limit (default: the run\'s own, else the env\'s)')
    p.add_argument('--json', action='store_true', help='print the result as JSON')
    p.add_argument('--no-write', action='store_true',
                   help='do not write transfer.json for the standard evaluation of a run dir')
    p.set_defaults(func=run)
    return p


def format_result(result: dict[str, Any]) -> str:
    """Human-readable table of an evaluation result."""
    from ued_ros.core.errors import UedError

    levels = result['levels']
    names = list(next(iter(levels.values()))['params']) if levels else []
    try:  # columns: the parameters some level changes (the paper's two at least)
        from ued_ros.core.levels import level_space

        from ued_ros.core.env_options import parse_env_options

        space = level_space(result['env'], env_options=parse_env_options(
            result['env'], result.get('env_options') or ()))
        defaults = dict(zip(space.names, space.defaults.tolist()))
        changed = [n for n in names if any(r['params'].get(n) != defaults.get(n)
                                           for r in levels.values())]
        names = [n for n in names if n in changed or n in names[:2]]
    except UedError:
        pass
    head = (f'{result["env"]} {result.get("algo") or ""} {result["role"]}, checkpoint at '
            f'{result["checkpoint_steps"]} steps, {result["episodes"]} episodes per level '
            f'(time limit {result.get("max_episode_steps") or "env default"})').replace('  ', ' ')
    model = result.get('model')
    if model and not model.get('gymnasium_default'):
        from ued_ros.core.env_options import describe_model

        head += f'; model {describe_model(model)}'

    width = max([len(n) for n in levels] + [5])
    cols = ''.join(f'{n:>12}' for n in names)
    lines = [head, f'{"level":<{width}}{cols}{"mean":>11}{"std":>9}{"min":>9}{"max":>9}  box']
    for name, r in levels.items():
        vals = ''.join(f'{r["params"][n]:>12.4g}' for n in names)
        box = 'train' if r['in_training_box'] else 'out'
        lines.append(f'{name:<{width}}{vals}{r["mean"]:>11.1f}{r["std"]:>9.1f}{r["min"]:>9.1f}'
                     f'{r["max"]:>9.1f}  {box}')
    return '\n'.join(lines)


def run(args: argparse.Namespace, out=None) -> int:
    """Execute ``ued-ros evaluate``; return the exit code."""
    from ued_ros.core.levels import level_space
    from ued_ros.analysis.transfer import (evaluate_policy, evaluate_run, load_policy,
                                       parse_assignments, resolve_levels, resolve_target,
                                       run_max_episode_steps, transfer_path)

    out = out or sys.stdout
    target = pathlib.Path(args.target)
    run_dir, ckpt = resolve_target(target, args.role)
    standard = not args.levels and not args.assignments
    if standard and target.is_dir() and not args.no_write:
        result = evaluate_run(run_dir, args.role, args.episodes, args.seed,
                              args.max_episode_steps, write=True)
    else:
        policy = load_policy(ckpt)
        space = level_space(policy.env_id, env_options=policy.env_options)
        levels = resolve_levels(space, args.levels, parse_assignments(args.assignments, space))
        limit = args.max_episode_steps
        if limit is None and run_dir is not None:
            limit = run_max_episode_steps(run_dir)
        result = evaluate_policy(policy, levels, args.episodes, args.seed, limit)
        if run_dir is not None:
            info = json.loads((run_dir / 'run.json').read_text())
            result.update(run_dir=str(run_dir), algo=info.get('algo'),
                          run_seed=info.get('seed'))
    if args.json:
        print(json.dumps(result, indent=1), file=out)
    else:
        print(format_result(result), file=out)
        if standard and target.is_dir() and not args.no_write:
            print(f'wrote {transfer_path(run_dir, args.role)}', file=out)
    return 0


def main(argv: 'list[str] | None' = None) -> int:
    """Run ``evaluate`` without the umbrella command (``python -m ued_ros.cli.evaluate``)."""
    from ued_ros.cli.entry import run_subcommand

    return run_subcommand('evaluate', add_parser, argv)


if __name__ == '__main__':
    raise SystemExit(main())
