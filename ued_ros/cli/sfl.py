"""``ued-ros sfl-diagnose`` and ``ued-ros sfl-cost``: SFL's diagnosis and its scoring cost.

Examples::

    ued-ros sfl-diagnose runs/hop_sfl --others runs/hop_dr --out results/sfl/hopper
    ued-ros sfl-cost runs/hop_sfl runs/hop_dr

``sfl-diagnose`` scores one checkpoint's levels with positive value loss, MaxMC and
learnability, measures its success rate and a regret estimate on the same levels and writes
``levels.csv``, ``correlations.csv``, ``correlations.md`` and ``scatter.png``
(:mod:`ued_ros.analysis.sfl_diagnosis`). ``sfl-cost`` prints each run's env steps by kind
(scoring rollouts, other no-gradient episodes, training) from its ``episodes.csv``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from typing import Any

__all__ = ['add_parser', 'diagnose_main', 'cost_main']


def add_parser(sub: Any) -> None:
    """Register ``sfl-diagnose`` and ``sfl-cost`` on ``sub`` (argparse subparsers)."""
    p = sub.add_parser(
        'sfl-diagnose', help='rank correlations of level scores with success rate and regret',
        description='SFL\'s diagnosis (Rutherford et al. 2024, section 4) for one checkpoint: '
                    'score uniform levels of the training box with positive value loss, MaxMC '
                    'and learnability (sampled-action rollouts), measure the success rate and '
                    'a regret estimate (best mean return of the given policies minus this '
                    'one\'s, deterministic rollouts) and write the Spearman table (CSV, '
                    'markdown) and a scatter figure.')
    p.add_argument('target', metavar='RUN_DIR|CHECKPOINT', help='the policy diagnosed')
    p.add_argument('--others', nargs='*', default=[], metavar='RUN_DIR|CHECKPOINT',
                   help='other policies of the same env (for the regret estimate)')
    p.add_argument('--levels', type=int, default=32, help='levels (default %(default)s)')
    p.add_argument('--episodes', type=int, default=4,
                   help='sampled-action scoring rollouts per level (default %(default)s)')
    p.add_argument('--eval-episodes', type=int, default=3,
                   help='deterministic rollouts per level and policy (default %(default)s)')
    p.add_argument('--rule', default='auto', choices=('auto', 'survival', 'threshold'),
                   help='success rule (auto: survival where the env terminates, else '
                        'threshold at half the default-level return)')
    p.add_argument('--max-episode-steps', type=int, default=None,
                   help="episode time limit (default: the run's own, else the env's)")
    p.add_argument('--seed', type=int, default=20_000, help='levels and rollouts seed')
    p.add_argument('--vary', default='', help='varied level parameters (default: the env\'s)')
    p.add_argument('--out', required=True, help='output directory')
    p.set_defaults(func=diagnose_main)
    c = sub.add_parser('sfl-cost', help='env steps of scoring rollouts vs training per run',
                       description='Per run: env steps of SFL scoring rollouts, of other '
                                   'no-gradient episodes and of training episodes, from '
                                   'logs/protagonist/episodes.csv.')
    c.add_argument('runs', nargs='+', metavar='RUN_DIR')
    c.add_argument('--json', action='store_true', help='print JSON instead of a table')
    c.set_defaults(func=cost_main)


def _load(target: str) -> tuple[Any, 'pathlib.Path | None', pathlib.Path]:
    from ued_ros.core.transfer import load_policy, resolve_target

    run_dir, ckpt = resolve_target(target)
    return load_policy(ckpt), run_dir, ckpt


def diagnose_main(args: argparse.Namespace) -> int:
    """Run the diagnosis and write its files."""
    from ued_ros.analysis.sfl_diagnosis import diagnose, sample_levels, write_outputs
    from ued_ros.core.envs import LevelEnv
    from ued_ros.core.errors import ConfigError
    from ued_ros.core.levels import level_space
    from ued_ros.core.transfer import run_max_episode_steps

    main, run_dir, ckpt = _load(args.target)
    others = {}
    for t in args.others:
        pol, odir, ock = _load(t)
        if pol.env_id != main.env_id:
            raise ConfigError(f'{t!r} is a {pol.env_id} policy; allowed: {main.env_id} '
                              'policies (the same env as the diagnosed one)')
        others[(odir or ock).name] = pol.agent
    if args.episodes < 1 or args.eval_episodes < 1:
        raise ConfigError(f'episodes {args.episodes}, eval-episodes {args.eval_episodes}; '
                          'allowed: each >= 1')
    varied = [v for v in args.vary.split(',') if v] or None
    space = level_space(main.env_id, varied)
    steps = args.max_episode_steps or (run_max_episode_steps(run_dir) if run_dir else None)
    try:
        levels = sample_levels(space, args.levels, args.seed)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    name = (run_dir or ckpt).name

    def progress(i: int, n: int) -> None:
        if i % max(1, n // 8) == 0 or i == n:
            print(f'  {i}/{n} levels', file=sys.stderr, flush=True)

    rows, info = diagnose(main.agent, lambda: LevelEnv(main.env_id, space, steps, main.obs_mode),
                          space, levels, others, episodes=args.episodes,
                          eval_episodes=args.eval_episodes, rule=args.rule, seed=args.seed,
                          name=name, progress=progress)
    info.update(checkpoint=str(ckpt), policy_steps=main.steps, max_episode_steps=steps,
                varied=list(space.varied))
    paths = write_outputs(args.out, rows, info)
    (pathlib.Path(args.out) / 'diagnosis.json').write_text(json.dumps(info, indent=2) + '\n')
    print(paths['md'].read_text())
    print(f'wrote {", ".join(str(p) for p in paths.values())} ({info["env_steps"]} env steps)')
    return 0


def cost_main(args: argparse.Namespace) -> int:
    """Print the env steps per kind of every run."""
    from ued_ros.analysis.sfl_diagnosis import scoring_cost
    from ued_ros.core.errors import ConfigError

    out = {}
    for run in args.runs:
        path = pathlib.Path(run) / 'logs' / 'protagonist' / 'episodes.csv'
        if not path.is_file():
            raise ConfigError(f'{str(path)!r} does not exist; allowed: run directories of '
                              'ued-ros train')
        out[run] = scoring_cost(path)
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print('| run | env steps | scoring | other learn=0 | training | scoring share |')
    print('|---|---|---|---|---|---|')
    for run, c in out.items():
        print(f'| {pathlib.Path(run).name} | {c["total"]:.0f} | {c["scoring"]:.0f} | '
              f'{c["other_no_learn"]:.0f} | {c["train"]:.0f} | '
              f'{100 * c["scoring_fraction"]:.1f} % |')
    return 0
