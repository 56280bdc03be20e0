"""``ued-ros``: the umbrella command (train, evaluate, robustness, report, bench)."""

from __future__ import annotations

import argparse

__all__ = ['main', 'build_parser']


def _add_train(sub) -> None:
    p = sub.add_parser('train', help='run the node graph for one training run',
                       description='Start simulator, policy, curriculum, teacher (and recorder) '
                                   'and train until --steps; writes a run directory.')
    p.add_argument('--env', default='Hopper-v5',
                   help='Gymnasium MuJoCo v5 id (default %(default)s)')
    p.add_argument('--algo', default='dr',
                   help='dr, plr, plr_robust, accel, paired, repaired, clutr or sfl '
                        '(default %(default)s)')
    p.add_argument('--steps', type=int, default=20000,
                   help='protagonist env steps over all slots (default %(default)s)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--num-envs', type=int, default=1, help='env slots per simulator')
    p.add_argument('--simulators', type=int, default=1,
                   help='simulator processes per student, --num-envs slots each (the policy '
                        'learns from all of them; docs/SCALING.md)')
    p.add_argument('--obs-mode', default='full', choices=('full', 'proprioceptive'),
                   help="observation: 'full' (Gymnasium default) or 'proprioceptive' (joint "
                        'positions and velocities only, no contact forces or body inertias: '
                        'needed to deploy Ant-v5 and Humanoid-v5 with the deploy node)')
    p.add_argument('--env-option', action='append', default=[], dest='env_options',
                   metavar='NAME=VALUE',
                   help="an option of the env's constructor (repeatable): the robot model "
                        'xml_file=robots/my_robot.xml (an MJCF file, relative to the current '
                        'directory; copied into RUN_DIR/model/) or a reward / termination '
                        'option, e.g. healthy_z_range=0.2,1.0, ctrl_cost_weight=0.1, '
                        'frame_skip=4 (docs/DEPLOY.md, section 4)')
    p.add_argument('--scale', default='small',
                   help='preset params/scales/<scale>.yaml: small, smoke, cpu, hop, paper')
    p.add_argument('--run-dir', default='', help='default runs/<env>_<algo>_s<seed>')
    p.add_argument('--params-file', action='append', default=[], dest='params_files',
                   help='extra ROS params file(s) applied after the presets')
    p.add_argument('--set', action='append', default=[], dest='overrides',
                   metavar='NODE.PARAM=VALUE', help='override one parameter, e.g. '
                   'policy.sac.batch_size=128')
    p.add_argument('--vary', default='', metavar='PARAMS',
                   help='level parameters the curriculum varies: comma-separated names and '
                        'presets (sim2real = gear_scale, friction_scale, mass_scale, '
                        'action_delay, obs_noise_std; sim2real_physics, sim2real_signal, '
                        'paper), e.g. friction_scale,mass_scale (default: the paper\'s, '
                        'gravity and gear_scale; Swimmer viscosity and gear_scale); sets '
                        'teacher.varied')
    p.add_argument('--no-record', action='store_false', dest='record', help='no bag')
    p.add_argument('--composed', action='store_true', help='all nodes in one process')
    p.add_argument('--resume', action='store_true', help='continue an existing run directory')
    p.add_argument('--max-restarts', type=int, default=3)
    p.add_argument('--run-id', default='',
                   help='run id: the nodes live under /ued/<run-id> and accept only messages '
                        'of this run (default: a fresh <env>_<algo>_s<seed>_<6 hex>; --resume '
                        'keeps the run\'s); give the same one on every host of a run')
    p.add_argument('--only', default='all', choices=('all', 'simulators', 'learner'),
                   help='nodes started on this host: all (default), simulators, or learner '
                        '(policies, teacher, curriculum, recorder); see docs/SCALING.md')


def vary_overrides(env: str, vary: str, overrides: 'list[str]',
                   env_options: 'list[str] | None' = None) -> 'list[str]':
    """``--vary a,b`` as the override ``teacher.varied=[a, b]``, before the user's ``--set``.

    The names are checked against the env's level schema now (presets expanded), so a typo
    fails before any node starts.
    """
    import json

    from ued_ros.core.env_options import parse_env_options
    from ued_ros.core.levels import level_space

    names = [n.strip() for n in str(vary).split(',') if n.strip()]
    if not names:
        return list(overrides)
    varied = level_space(env, names, parse_env_options(env, env_options)).varied
    return [f'teacher.varied={json.dumps(list(varied))}', *overrides]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``ued-ros``."""
    parser = argparse.ArgumentParser(prog='ued-ros', description=__doc__)
    sub = parser.add_subparsers(dest='command', required=True)
    _add_train(sub)
    # No try/except: a subcommand module that fails to import is a bug to show as it is (its
    # real ImportError), not a subcommand that silently goes missing.
    from ued_ros.cli import (bench, check, deploy_eval, evaluate, replay_stats, report,
                             robustness, sfl, sweep)

    for module in (evaluate, deploy_eval, robustness, report, sweep, bench, sfl, check,
                   replay_stats):
        module.add_parser(sub)
    return parser


def main(argv: 'list[str] | None' = None) -> int:
    """Entry point; bad input prints one ``error:`` line and exits 2."""
    from ued_ros.cli.entry import command_argv, run_guarded

    args = build_parser().parse_args(command_argv(argv))
    if args.command != 'train':
        return run_guarded(lambda: args.func(args))

    def train_run() -> int:
        from ued_ros.cli.train import RunSpec, train

        spec = RunSpec(env=args.env, algo=args.algo, steps=args.steps, seed=args.seed,
                       num_envs=args.num_envs, simulators=args.simulators,
                       obs_mode=args.obs_mode, scale=args.scale,
                       run_dir=args.run_dir,
                       params_files=args.params_files,
                       overrides=vary_overrides(args.env, args.vary, args.overrides,
                                                args.env_options),
                       env_options=list(args.env_options),
                       record=args.record, composed=args.composed, resume=args.resume,
                       max_restarts=args.max_restarts, run_id=args.run_id,
                       only=args.only)
        return train(spec)

    return run_guarded(train_run)

if __name__ == '__main__':
    raise SystemExit(main())
