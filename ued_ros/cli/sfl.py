"""``ued-ros sfl-diagnose`` and ``ued-ros sfl-cost``: SFL's diagnosis and its scoring cost.

Examples::

    ued-ros sfl-diagnose runs/hop_sfl --others runs/hop_dr      # -> runs/hop_sfl/sfl_diagnosis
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
    p.add_argument('--out', default='',
                   help='output directory (default: RUN_DIR/sfl_diagnosis, where ued-ros '
                        'report finds it; required for a bare checkpoint)')
    p.set_defaults(func=diagnose_main)
    c = sub.add_parser('sfl-cost', help='env steps of scoring rollouts vs training per run',
                       description='Per run: env steps of SFL scoring rollouts, of other '
                                   'no-gradient episodes and of training episodes, from '
                                   'logs/protagonist/episodes.csv. With --plan: the most '
                                   'scoring steps a run of --steps at --scale can take (every '
                                   'scoring episode at its full length), from the parameters '
                                   'ued-ros train would use.')
    c.add_argument('runs', nargs='*', metavar='RUN_DIR')
    c.add_argument('--json', action='store_true', help='print JSON instead of a table')
    c.add_argument('--plan', action='store_true',
                   help='the planned worst case of a run instead of measured runs')
    c.add_argument('--env', default='Hopper-v5', help='--plan: env (default %(default)s)')
    c.add_argument('--scale', default='cpu', help='--plan: scale preset (default %(default)s)')
    c.add_argument('--steps', type=int, default=50_000,
                   help='--plan: run budget in env steps (default %(default)s, the study)')
    c.add_argument('--set', dest='overrides', action='append', default=[],
                   metavar='NODE.PARAM=VALUE', help='--plan: a parameter as ued-ros train '
                                                    '--set takes it')
    c.set_defaults(func=cost_main)


def _load(target: str) -> tuple[Any, 'pathlib.Path | None', pathlib.Path]:
    from ued_ros.analysis.transfer import load_policy, resolve_target

    run_dir, ckpt = resolve_target(target)
    return load_policy(ckpt), run_dir, ckpt


def diagnose_main(args: argparse.Namespace) -> int:
    """Run the diagnosis and write its files."""
    from ued_ros.analysis.sfl_diagnosis import diagnose, sample_levels, write_outputs
    from ued_ros.core.envs import LevelEnv
    from ued_ros.core.errors import ConfigError
    from ued_ros.core.levels import level_space
    from ued_ros.analysis.transfer import run_max_episode_steps

    from ued_ros.analysis.sfl_diagnosis import DIAGNOSIS_DIR

    main, run_dir, ckpt = _load(args.target)
    if not args.out:
        if run_dir is None:
            raise ConfigError(f'{args.target!r} is a checkpoint outside a run directory; '
                              'allowed: a RUN_DIR (writes RUN_DIR/sfl_diagnosis), or --out DIR')
        args.out = str(run_dir / DIAGNOSIS_DIR)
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
    from ued_ros.core.teachers.sfl import NEVER_TERMINATING_ENVS

    if args.rule == 'survival' and main.env_id.split('-', 1)[0] in NEVER_TERMINATING_ENVS:
        raise ConfigError(f'--rule survival on {main.env_id}, which never terminates (every '
                          'episode would succeed); allowed: auto, threshold')
    varied = [v for v in args.vary.split(',') if v] or None
    space = level_space(main.env_id, varied, main.env_options)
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
    from ued_ros.core import provenance

    info.update(checkpoint=str(ckpt), policy_steps=main.steps, max_episode_steps=steps,
                varied=list(space.varied), provenance=provenance.collect())
    paths = write_outputs(args.out, rows, info)
    (pathlib.Path(args.out) / 'diagnosis.json').write_text(json.dumps(info, indent=2) + '\n')
    print(paths['md'].read_text())
    print(f'wrote {", ".join(str(p) for p in paths.values())} ({info["env_steps"]} env steps)')
    return 0


def cost_main(args: argparse.Namespace) -> int:
    """Print the env steps per kind of every run."""
    from ued_ros.analysis.sfl_diagnosis import scoring_cost
    from ued_ros.core.errors import ConfigError

    if args.plan:
        if args.runs:
            raise ConfigError(f'--plan with run directories {args.runs}; allowed: --plan '
                              'alone (a planned run) or run directories (measured runs)')
        return _plan_main(args)
    if not args.runs:
        raise ConfigError('no run directory; allowed: one or more run directories of '
                          'ued-ros train, or --plan')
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


def plan(env: str, scale: str, steps: int, overrides: 'list[str] | tuple[str, ...]' = ()
         ) -> dict[str, Any]:
    """SFL's parameters for ``ued-ros train --algo sfl`` at ``scale`` and their worst-case cost.

    The parameters are the ones the run would get (node defaults, params/algos/sfl.yaml, the
    scale preset, ``overrides``); the cost is :func:`~ued_ros.analysis.sfl_diagnosis.scoring_plan`.
    """
    import tempfile

    import gymnasium

    from ued_ros.analysis.sfl_diagnosis import scoring_plan
    from ued_ros.cli.train import RunSpec, build_params, node_key
    from ued_ros.core.config_io import from_mapping
    from ued_ros.core.teachers.sfl import SFLConfig, auto_outcome

    with tempfile.TemporaryDirectory() as tmp:
        spec = RunSpec(env=env, algo='sfl', steps=steps, scale=scale, run_dir=tmp,
                       overrides=list(overrides))
        params = build_params(spec, ('protagonist',))
    teacher, sim = params[node_key('teacher')], params[node_key('simulator')]
    cfg = from_mapping(SFLConfig, {k.split('.', 1)[1]: v for k, v in teacher.items()
                                   if k.startswith('algo_config.')}, source='ued-ros sfl-cost')
    cfg.validate()
    limit = int(sim.get('max_episode_steps') or 0) or int(gymnasium.spec(env).max_episode_steps)
    cap = int(sim.get('scoring_max_steps') or 0)
    length = min(cap, limit) if cap > 0 else limit
    outcome = auto_outcome(env) if cfg.outcome == 'auto' else cfg.outcome
    reference = outcome == 'threshold' and cfg.threshold_kind == 'relative'
    cost = scoring_plan(int(steps), cfg.rebuild_every, cfg.num_levels, cfg.episodes_per_level,
                        length, reference)
    return {'env': env, 'scale': scale, 'steps': int(steps), 'outcome': outcome,
            'num_levels': cfg.num_levels, 'episodes_per_level': cfg.episodes_per_level,
            'buffer_size': cfg.buffer_size, 'buffer_prob': cfg.buffer_prob,
            'rebuild_every': cfg.rebuild_every, 'scoring_length': length,
            'time_limit': limit, 'reference_level': reference, **cost}


def _plan_main(args: argparse.Namespace) -> int:
    from ued_ros.core.errors import ConfigError

    if args.steps < 1:
        raise ConfigError(f'--steps {args.steps}; allowed: an integer >= 1')
    p = plan(args.env, args.scale, args.steps, args.overrides)
    if args.json:
        print(json.dumps(p, indent=2))
        return 0
    ref = ' + the default level' if p['reference_level'] else ''
    cut = p['rounds_started'] - p['rounds']
    print(f'SFL on {p["env"]}, scale {p["scale"]}, {p["steps"]} env steps ({p["outcome"]}): '
          f'(N = {p["num_levels"]} levels{ref}) x {p["episodes_per_level"]} episodes x '
          f'<= {p["scoring_length"]} steps = <= {p["round_steps"]:.0f} scoring steps per round, '
          f'a round every T = {p["rebuild_every"]} training steps; K = {p["buffer_size"]}, '
          f'rho = {p["buffer_prob"]}')
    print(f'worst case (every scoring episode at full length): {p["rounds"]:.0f} rounds'
          + (f' (+ {cut:.0f} cut short by the budget)' if cut else '') + ', '
          f'{p["scoring"]:.0f} scoring + {p["train"]:.0f} training steps = '
          f'{100 * p["scoring_fraction"]:.1f} % scoring ({p["rounds_if_free"]:.0f} rounds if '
          'scoring cost nothing, as in SFL\'s code); episodes that fall early cost less: '
          'ued-ros sfl-cost RUN_DIR measures a run')
    return 0
