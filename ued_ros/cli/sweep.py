"""``ued-ros sweep``: train algorithms x envs x seeds at a named scale, evaluate, report.

Every run is a ``ued-ros train`` subprocess (``python -m ued_ros.cli.main train ...``) with its
own run directory ``OUT/runs/<env>_<algo>_s<seed>``. Up to ``--jobs`` runs go in parallel, each
on its own ROS domain (``--domain-base`` + job slot) with localhost-only discovery, so parallel
runs never see each other's topics. After training, each run's final protagonist checkpoint is
evaluated on the unmodified env and Table 3's transfer levels (``transfer.json``) and, with
``--robustness POINTS``, on a grid over the allowed level range (``robustness.json``, see
:mod:`ued_ros.analysis.robustness`; on by default at the study and paper scales); finally the
report (``OUT/report``: report.md, CSV tables, PNG figures, configs/, manifest.json) is written.

Resumable: a run whose status.json says exit code 0 and whose checkpoint exists is skipped; a
run directory left by an interrupted or failed run with the same configuration is resumed from
its last checkpoint (``ued-ros train --resume``: the records past the checkpoint are dropped),
one with another configuration is deleted and trained from step 0, said in the run's note
(:func:`~ued_ros.cli.sweep_backend.resume_or_restart`). A finished
run whose run.json disagrees with the requested configuration stops the sweep before anything
starts (choose another ``--out``). ``sweep.json`` keeps every invocation (``invocations``: its
start, wall time, runs trained, and the machine load: ``os.getloadavg()`` at the start, at every
summary and at the end, with the min / mean / max of the 1-minute value), which ``ued-ros
report`` sums into the study's wall time. The running invocation is written at every progress
summary too (``interrupted`` null), so a sweep killed from outside keeps its wall time to its
last summary.

Scales (see :data:`SCALES`; ``--list-scales`` prints them):

- ``smoke``: CI check of the whole pipeline (every algorithm trains, is evaluated and reported;
  not that it learns). InvertedPendulum-v5 and Hopper-v5, 1,000 steps, seed 0, the ``smoke``
  training preset (200-step episodes, an update phase every 50 steps), evaluation every 200
  steps, composed graph (one process per run), no bag. Measured: 14 runs in 7 min with 2 jobs
  on 2 (heavily shared, load 6-8) cores; one job took 13 min.
- ``cpu``: a few hours on an 8-core laptop (4 jobs). Hopper-v5 and Walker2d-v5, 100,000 steps,
  seeds 0-2, the ``cpu`` preset (1 gradient update per env step in phases of 1,000; eval every
  5,000 steps), 42 runs. Estimate: ~15 min per one-student run at ~6 ms per update on one
  laptop core (PAIRED, REPAIRED, CLUTR train two students: twice the CPU), ~15 core-hours in
  all (not measured end to end). On the shared 2-core CI box a Hopper run made ~22 steps/s
  (~75 min per run) and its evaluation return was already 1,005 at 5,000 steps; SAC usually
  reaches a few thousand on Hopper by 100,000 steps (literature, not checked here). No
  robustness grid unless ``--robustness 7``.
- ``paper``: Table 2. The six MuJoCo envs, 5,760,000 steps, 16 env slots (``--num-envs 16``),
  update interval 16,000 / 16,000 updates, level buffer 10,000 (``paper`` preset), seeds 0-4:
  210 runs of roughly 40 CPU-days each; each final checkpoint also on the 7 x 7 robustness
  grid (3 rollouts per level).

Parallel jobs default to cores // 2 (a run's 5-7 node processes), or to all cores for composed
runs; each job slot k uses ROS domain ``--domain-base + k`` (0-101 stays outside the Linux
ephemeral port range; up to 232 works with Fast DDS when those ports are free).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import sys
import time
from dataclasses import asdict, dataclass, replace
from typing import Any, Sequence

from ued_ros.cli.sweep_backend import (MAX_DOMAIN_ID, _finished, _loadavg, _mismatch,
                                       check_algo_overrides, overrides_for,
                                       _raise_interrupt)

__all__ = ['SCALES', 'Scale', 'RunPlan', 'add_parser', 'plan_runs', 'run', 'main']


@dataclass(frozen=True)
class Scale:
    """What one named sweep scale runs."""

    name: str
    """Scale name (``--scale``)."""
    preset: str
    """Training preset params/scales/<preset>.yaml passed to ``ued-ros train --scale``."""
    envs: tuple[str, ...]
    """Environments."""
    steps: int
    """Protagonist env steps per run (all slots)."""
    seeds: tuple[int, ...]
    """Seeds per algorithm and env."""
    num_envs: int = 1
    """Env slots per simulator (``--num-envs``; the paper's 16 processes)."""
    composed: bool = False
    """All nodes of a run in one process (less start-up overhead, one core per run)."""
    record: bool = True
    """Record a bag per run."""
    overrides: tuple[str, ...] = ()
    """``--set node.param=value`` overrides passed to every run."""
    env_options: tuple[str, ...] = ()
    """Env constructor options of every run, ``NAME=VALUE`` each (``--env-option``: the robot
    model ``xml_file``, made absolute, or a reward / termination option; ``ued-ros train
    --env-option``); each env of the sweep must accept them."""
    eval_episodes: int = 10
    """Transfer-evaluation rollouts per model and level (paper: 10)."""
    robustness_points: int = 0
    """Robustness grid points per axis after the transfer evaluation (0: off; ``--robustness``)."""
    robustness_episodes: int = 3
    """Rollouts per robustness grid level (``--robustness-episodes``)."""
    description: str = ''
    """One line for ``--list-scales``."""


SCALES: dict[str, Scale] = {
    'smoke': Scale(
        'smoke', 'smoke', ('InvertedPendulum-v5', 'Hopper-v5'), 1000, (0,), composed=True,
        record=False, overrides=('policy.eval_interval=200',),
        description='CI: does every algorithm train, evaluate and report (not: does it learn)'),
    'cpu': Scale(
        'cpu', 'cpu', ('Hopper-v5', 'Walker2d-v5'), 100_000, (0, 1, 2),
        description='a few hours on an 8-core laptop; learning and transfer drops are visible'),
    'study': Scale(
        'study', 'cpu', ('Hopper-v5',), 50_000, (0, 1, 2, 3, 4), composed=True, record=False,
        overrides=('policy.eval_interval=2000',), robustness_points=7,
        description='the cpu preset at 50k steps x 5 seeds on Hopper, 25 evaluation points, '
                    'a 7x7 robustness grid: the first study that can rank (two runs at a time)'),
    'pilot': Scale(
        'pilot', 'hop', ('Hopper-v5',), 300_000, (0,), composed=True, record=False,
        description='issue 24 item 3: the hop preset to 300k steps, one seed, an evaluation '
                    'every 10k (--algos dr,plr_robust): the budget B where DR hops'),
    'hop_study': Scale(
        'hop_study', 'hop', ('Hopper-v5',), 150_000, (0, 1, 2, 3, 4), composed=True,
        record=False, robustness_points=7,
        description='issue 24 item 4: the hop preset x 5 seeds on Hopper, a 7x7 robustness '
                    'grid; --steps B, the budget the pilot measured '
                    '(scripts/experiments/study_hopper.sh passes it and the schedule)'),
    'paper': Scale(
        'paper', 'paper', ('HalfCheetah-v5', 'Ant-v5', 'Swimmer-v5', 'Hopper-v5', 'Walker2d-v5',
                           'Humanoid-v5'), 5_760_000, (0, 1, 2, 3, 4), num_envs=16,
        robustness_points=7,
        description='Table 2: 5.76M steps, 16 env slots, level buffer 10,000, 5 seeds'),
}
PAPER_ALGOS = ('dr', 'plr', 'plr_robust', 'accel', 'paired', 'repaired', 'clutr')


@dataclass
class RunPlan:
    """One run of a sweep."""

    env: str
    algo: str
    seed: int
    run_dir: pathlib.Path
    argv: list[str]
    status: str = 'todo'
    """'todo', 'skip' (finished before), 'running', 'done', 'failed', 'stopped'."""
    domain: int = -1
    seconds: float = 0.0
    returncode: 'int | None' = None
    note: str = ''

    @property
    def name(self) -> str:
        """``<env>_<algo>_s<seed>`` (also the run directory's name)."""
        return f'{self.env}_{self.algo}_s{self.seed}'


def default_jobs(composed: bool, cores: 'int | None' = None) -> int:
    """Parallel runs: cores // 2 (a run's 5-7 node processes keep ~2 cores busy), or all
    cores for composed runs (one process each; measured: 2 composed smoke runs on 2 cores
    take the wall time of one)."""
    cores = cores or os.cpu_count() or 1
    return max(1, cores if composed else cores // 2)


def update_threads_warning(scale: 'Scale', algos: Sequence[str], jobs: int,
                           params_files: Sequence[str] = (),
                           cores: 'int | None' = None) -> 'str | None':
    """A warning when ``jobs`` parallel runs' torch threads in an update outnumber the cores.

    Per policy process an update uses ``sac.update_threads`` (0: ``sac.torch_threads``;
    -1, auto, counts as ``torch_threads``: it backs off from more on shared cores)
    threads, one more with ``sac.critic_threads: 2``; a run has one policy per student. Only
    policies of more than one thread are warned about (one per policy is the default, and
    ``default_jobs`` plans the processes of such runs): OpenMP threads wait at every parallel
    region's barrier, spinning, so runs whose threads outnumber the cores they share slow each
    other down (bench/phase_threads.py: two runs at once with ``update_threads: 2`` on 2
    cores). None when nothing is oversubscribed.
    """
    import tempfile

    from ued_ros.cli.train import RunSpec, build_params, node_key
    from ued_ros.core.algo_graph import algo_graph

    cores = cores or os.cpu_count() or 1
    worst = None
    for algo in algos:
        with tempfile.TemporaryDirectory() as tmp:
            spec = RunSpec(env=scale.envs[0], algo=algo, scale=scale.preset, run_dir=tmp,
                           overrides=list(overrides_for(scale.overrides, algo)),
                           params_files=list(params_files))
            roles = algo_graph(algo).roles
            policy = build_params(spec, roles)[node_key('policy')]
        torch_threads = int(policy.get('sac.torch_threads', 1))
        update = int(policy.get('sac.update_threads', 0))
        # 0: torch_threads; -1 (auto) runs at torch_threads whenever more threads are slower
        update = torch_threads if update in (0, -1) else update
        critic = int(policy.get('sac.critic_threads', 1))
        per_policy = max(torch_threads, update) + critic - 1
        total = jobs * len(roles) * per_policy
        if per_policy > 1 and total > cores and (worst is None or total > worst[0]):
            worst = (total, algo, len(roles), per_policy, torch_threads, update, critic)
    if worst is None:
        return None
    total, algo, students, per_policy, torch_threads, update, critic = worst
    fits = cores // (students * per_policy)
    return (f'warning: {jobs} parallel run(s) x {students} student(s) x {per_policy} threads '
            f'per update ({algo}: sac.torch_threads {torch_threads}, sac.update_threads '
            f'{update}, sac.critic_threads {critic}) = {total} threads on {cores} cores: '
            'threads that outnumber the cores wait for each other at every parallel region '
            '(measured: two runs at once on 2 cores with update_threads 2 took several times '
            'as long as with 0; docs/PERFORMANCE.md); without oversubscription: '
            + (f'--jobs {fits}, or ' if 1 <= fits < jobs else '')
            + 'one thread per update, or auto (--set policy.sac.torch_threads=1 --set '
            'policy.sac.update_threads=-1 --set policy.sac.critic_threads=1)')


def _csv_list(text: str) -> list[str]:
    return [t.strip() for t in text.split(',') if t.strip()]


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register the ``sweep`` subcommand on ``sub`` (an argparse subparsers object)."""
    p = sub.add_parser(
        'sweep', help='train algorithms x envs x seeds at a scale, evaluate, write a report',
        description=__doc__.split('\n\n')[0],
        epilog='Scales: ' + '; '.join(
            f'{s.name}: {", ".join(s.envs)}, {s.steps} steps, seeds '
            f'{",".join(map(str, s.seeds))}' for s in SCALES.values()),
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--scale', default='smoke', help=f'one of {", ".join(SCALES)} '
                   '(default %(default)s)')
    p.add_argument('--out', default='', help='sweep directory (default sweeps/<scale>)')
    p.add_argument('--algos', default='', help='comma list (default: every registered algorithm, '
                   'the paper\'s seven first, then sfl)')
    p.add_argument('--envs', default='', help="comma list (default: the scale's)")
    p.add_argument('--seeds', default='', help="comma list of seeds (default: the scale's)")
    p.add_argument('--steps', type=int, default=0, help="steps per run (default: the scale's)")
    p.add_argument('--num-envs', type=int, default=0, help="env slots (default: the scale's)")
    p.add_argument('--composed', action=argparse.BooleanOptionalAction, default=None,
                   help="all nodes of a run in one process (default: the scale's)")
    p.add_argument('--record', action=argparse.BooleanOptionalAction, default=None,
                   help="record a bag per run (default: the scale's)")
    p.add_argument('--set', action='append', default=[], dest='overrides',
                   metavar='NODE.PARAM=VALUE',
                   help='extra override for every run; teacher.algo_config.X goes to the runs '
                        'whose algorithm has X (e.g. capacity: the level-buffer curricula)')
    p.add_argument('--params-file', action='append', default=[], dest='params_files',
                   help='extra params file for every run')
    p.add_argument('--env-option', action='append', default=[], dest='env_options',
                   metavar='NAME=VALUE',
                   help="an option of the env's constructor for every run (repeatable), as "
                        'ued-ros train --env-option: the robot model xml_file=robots/my.xml '
                        '(copied into each run directory) or a reward / termination option '
                        '(docs/DEPLOY.md, section 4)')
    p.add_argument('--jobs', type=int, default=0,
                   help='runs in parallel (default: cores // 2 = '
                        f'{default_jobs(False)}; cores = {default_jobs(True)} for composed '
                        'runs, which use one process each)')
    p.add_argument('--domain-base', type=int, default=100,
                   help='ROS_DOMAIN_ID of job slot 0; slot k uses base + k (default '
                        '%(default)s)')
    p.add_argument('--eval-episodes', type=int, default=0,
                   help="transfer rollouts per model and level (default: the scale's, 10)")
    p.add_argument('--robustness', type=int, default=None, metavar='POINTS',
                   help='after the transfer evaluation, evaluate each run on a POINTS x POINTS '
                        "grid over the allowed range (ued-ros robustness; 0: off; default: "
                        "the scale's: 7 for study and paper, off for smoke and cpu)")
    p.add_argument('--robustness-episodes', type=int, default=0,
                   help='rollouts per robustness grid level (default: 3)')
    p.add_argument('--run-timeout', type=float, default=0.0,
                   help='seconds before a run is stopped and counted failed (0: none)')
    p.add_argument('--summary-period', type=float, default=30.0,
                   help='seconds between progress summaries (default %(default)s)')
    p.add_argument('--backend', default='local', choices=('local', 'ray'),
                   help='local: this machine\'s process pool (default); ray: one Ray task per '
                        'run on a cluster (docs/CLUSTER.md)')
    p.add_argument('--address', default='', help="Ray cluster: auto (default) or HOST:PORT")
    p.add_argument('--storage', default='shared', choices=('shared', 'none'),
                   help='Ray: run dirs written under --out, which every node sees (shared, '
                        'default), or sent back to the driver (none)')
    p.add_argument('--max-retries', type=int, default=3,
                   help='Ray: retries of a run whose node was lost (default %(default)s)')
    p.add_argument('--cpus-per-run', type=int, default=0,
                   help='Ray: CPUs a run requests (default: 1 composed, else 2 per student)')
    p.add_argument('--scratch', default='',
                   help='Ray, --storage none: node-local work folder (default '
                        '$TMPDIR/ued_ros_sweeps)')
    p.add_argument('--no-report', action='store_true', help='train and evaluate only')
    p.add_argument('--dry-run', action='store_true', help='print the plan and exit')
    p.add_argument('--list-scales', action='store_true', help='print the scales and exit')
    p.set_defaults(func=run)
    return p


def resolve_scale(args: argparse.Namespace) -> Scale:
    """The scale named by ``--scale`` with the command-line changes applied."""
    from ued_ros.core.errors import ConfigError, UnknownNameError

    if args.scale not in SCALES:
        raise UnknownNameError('sweep scale', args.scale, list(SCALES))
    s = SCALES[args.scale]
    changes: dict[str, Any] = {}
    if args.envs:
        changes['envs'] = tuple(_csv_list(args.envs))
    if args.seeds:
        try:
            changes['seeds'] = tuple(int(x) for x in _csv_list(args.seeds))
        except ValueError:
            raise ConfigError(f'--seeds {args.seeds!r}; allowed: a comma list of integers >= 0') \
                from None
    if args.steps:
        changes['steps'] = args.steps
    if args.num_envs:
        changes['num_envs'] = args.num_envs
    if args.composed is not None:
        changes['composed'] = args.composed
    if args.record is not None:
        changes['record'] = args.record
    if args.overrides:
        changes['overrides'] = s.overrides + tuple(args.overrides)
    if args.eval_episodes:
        changes['eval_episodes'] = args.eval_episodes
    if getattr(args, 'env_options', None):
        changes['env_options'] = tuple(args.env_options)
    if args.robustness is not None:
        changes['robustness_points'] = args.robustness
    if args.robustness_episodes:
        changes['robustness_episodes'] = args.robustness_episodes
    s = replace(s, **changes)
    if s.env_options:
        s = replace(s, env_options=_checked_env_options(s.envs, s.env_options))
    if s.robustness_points == 1 or s.robustness_points < 0 or s.robustness_episodes < 1:
        raise ConfigError(f'--robustness {s.robustness_points}, --robustness-episodes '
                          f'{s.robustness_episodes}; allowed: --robustness 0 (off) or >= 2 '
                          'points per axis, --robustness-episodes >= 1')
    if s.steps < 1 or s.num_envs < 1 or s.eval_episodes < 1:
        raise ConfigError(f'steps {s.steps}, num-envs {s.num_envs}, eval-episodes '
                          f'{s.eval_episodes}; allowed: each >= 1')
    if any(x < 0 for x in s.seeds) or not s.seeds:
        raise ConfigError(f'seeds {s.seeds}; allowed: one or more integers >= 0')
    return s


def _checked_env_options(envs: Sequence[str], options: Sequence[str]) -> tuple[str, ...]:
    """``options`` checked against every env of the sweep (``parse_env_options``: a bad one
    names the env, the option and what is allowed), ``xml_file`` made absolute."""
    from ued_ros.core.env_options import option_strings, parse_env_options

    checked = [tuple(option_strings(parse_env_options(env, list(options)))) for env in envs]
    return checked[0] if checked else tuple(options)


def _algos(text: str) -> tuple[str, ...]:
    from ued_ros.core.errors import UnknownNameError
    from ued_ros.core.teachers.base import algorithm_names

    known = algorithm_names()
    if not text:
        return tuple(a for a in PAPER_ALGOS if a in known) + tuple(
            sorted(set(known) - set(PAPER_ALGOS)))
    out = tuple(_csv_list(text))
    for a in out:
        if a not in known:
            raise UnknownNameError('algorithm', a, known)
    return out


def train_argv(scale: Scale, env: str, algo: str, seed: int, run_dir: pathlib.Path,
               params_files: Sequence[str] = ()) -> list[str]:
    """The ``ued-ros train`` command line of one run."""
    argv = [sys.executable, '-m', 'ued_ros.cli.main', 'train', '--env', env, '--algo', algo,
            '--seed', str(seed), '--steps', str(scale.steps), '--num-envs', str(scale.num_envs),
            '--scale', scale.preset, '--run-dir', str(run_dir)]
    if scale.composed:
        argv.append('--composed')
    if not scale.record:
        argv.append('--no-record')
    for o in scale.env_options:
        argv += ['--env-option', o]
    for o in overrides_for(scale.overrides, algo):
        argv += ['--set', o]
    for f in params_files:
        argv += ['--params-file', str(pathlib.Path(f).resolve())]
    return argv


def plan_runs(scale: Scale, algos: Sequence[str], out: pathlib.Path,
              params_files: Sequence[str] = ()) -> list[RunPlan]:
    """Every run of the sweep, marked 'skip' where a finished run of the same config exists.

    Raises :class:`ConfigError` when a finished run directory has another configuration.
    """
    from ued_ros.core.errors import ConfigError

    plans = []
    bad = []
    # Seed-major: an unfinished long sweep already has every algorithm x env for seed 0.
    for seed in scale.seeds:
        for env in scale.envs:
            for algo in algos:
                run_dir = out / 'runs' / f'{env}_{algo}_s{seed}'
                plan = RunPlan(env, algo, seed, run_dir,
                               train_argv(scale, env, algo, seed, run_dir, params_files))
                if _finished(run_dir):
                    diff = _mismatch(run_dir, scale, env, algo, seed, plan.argv)
                    if diff:
                        bad.append(f'{plan.name}: ' + '; '.join(diff))
                    plan.status = 'skip'
                plans.append(plan)
    if bad:
        raise ConfigError(f'{str(out)!r} holds finished runs of another configuration ('
                          + ' | '.join(bad[:3]) + (' ...' if len(bad) > 3 else '')
                          + '); allowed: the same configuration (resume) or another --out')
    return plans


def run(args: argparse.Namespace, out=None) -> int:
    """Execute ``ued-ros sweep``; return 0 (all runs finished), 1 (some failed) or 130."""
    from ued_ros.core import provenance
    from ued_ros.core.errors import ConfigError

    stream = out or sys.stdout
    if args.list_scales:
        for s in SCALES.values():
            print(f'{s.name}: {s.description}\n  envs {", ".join(s.envs)}; {s.steps} steps; '
                  f'seeds {", ".join(map(str, s.seeds))}; num_envs {s.num_envs}; preset '
                  f'{s.preset}; composed {s.composed}; record {s.record}; overrides '
                  f'{list(s.overrides)}', file=stream)
        return 0
    scale = resolve_scale(args)
    from ued_ros.cli import sweep_backend

    backend = sweep_backend.options_from_args(args)
    algos = _algos(args.algos)
    check_algo_overrides(scale.overrides, algos)
    from ued_ros.core.env_options import parse_env_options
    from ued_ros.core.levels import level_space

    for env in scale.envs:
        level_space(env, env_options=parse_env_options(env, list(scale.env_options)))
    model = [o for o in scale.env_options if o.startswith('xml_file=')]
    if model and backend.storage == 'none':
        raise ConfigError(f'--env-option {model[0]!r} with --storage none: the model file '
                          'is not sent to the Ray nodes; allowed: --storage shared with the '
                          'model in a folder every node sees (at the same path), or the local '
                          'backend')
    if args.jobs < 0:
        raise ConfigError(f'--jobs {args.jobs}; allowed: >= 1 (0: automatic)')
    wanted = args.jobs or default_jobs(scale.composed)
    if not 0 <= args.domain_base or args.domain_base + wanted - 1 > MAX_DOMAIN_ID:
        raise ConfigError(f'--domain-base {args.domain_base} with --jobs {wanted} uses ROS '
                          f'domains {args.domain_base}..{args.domain_base + wanted - 1}; '
                          f'allowed: 0..{MAX_DOMAIN_ID}')
    out_dir = pathlib.Path(args.out or pathlib.Path('sweeps') / scale.name).resolve()
    plans = plan_runs(scale, algos, out_dir, args.params_files)
    todo = [p for p in plans if p.status == 'todo']
    jobs = max(1, min(wanted, len(todo) or 1))
    print(f'sweep {scale.name}: {len(algos)} algorithms x {len(scale.envs)} envs x '
          f'{len(scale.seeds)} seeds = {len(plans)} runs ({len(plans) - len(todo)} already '
          f'finished), {scale.steps} steps each, ' + (
              f'{jobs} in parallel on ROS domains {args.domain_base}..'
              f'{args.domain_base + jobs - 1}' if backend.backend == 'local' else
              f'on Ray ({backend.address}), ROS domains from {args.domain_base} per node')
          + f'; out {out_dir}', file=stream, flush=True)
    if backend.backend == 'local':
        warning = update_threads_warning(scale, algos, jobs, args.params_files)
        if warning:
            print(warning, file=stream, flush=True)
    if args.dry_run:
        for p in plans:
            print(f'  {p.status:<5} {p.name}: {" ".join(p.argv[1:])}', file=stream)
        return 0
    out_dir.mkdir(parents=True, exist_ok=True)
    from ued_ros.analysis.study import read_sweep_invocations

    previous = read_sweep_invocations(out_dir / 'sweep.json')
    config = {'scale': asdict(scale), 'algos': list(algos), 'jobs': jobs,
              'domain_base': args.domain_base, 'params_files': args.params_files,
              'backend': {'name': backend.backend}, 'storage': backend.storage,
              'argv': sys.argv, 'started': time.strftime('%Y-%m-%dT%H:%M:%S%z'),
              'provenance': provenance.collect(), 'invocations': previous}
    _write_json(out_dir / 'sweep.json', config)
    sweep = sweep_backend.make_runner(backend, plans, scale, out_dir, jobs, args.domain_base,
                                      args.run_timeout, stream)

    def invocation(interrupted: 'bool | None') -> dict[str, Any]:
        """This invocation as sweep.json records it (``interrupted`` None: still running)."""
        record = {'started': config['started'], 'wall_s': time.time() - sweep.started,
                  'argv': sys.argv,
                  'trained': sum(p.status in ('done', 'failed', 'stopped') for p in plans),
                  'interrupted': interrupted,
                  'load': _load_summary(sweep.load_samples, args.summary_period)}
        if interrupted is None:
            record['note'] = ('recorded to its last progress summary (it was stopped from '
                              'outside, e.g. at a session\'s end, or is still running)')
        return record

    def progress() -> None:
        # A sweep killed from outside (SIGKILL, a session's end) writes no end: sweep.json
        # keeps its wall time and load up to its last progress summary.
        _write_json(out_dir / 'sweep.json',
                    {**config, 'invocations': previous + [invocation(None)]})

    sweep.on_summary = progress
    # Explicit handlers: a sweep started in the background of a script inherits an ignored
    # SIGINT, and SIGTERM (CI timeouts) should stop the runs cleanly too.
    old = {sig: signal.signal(sig, _raise_interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    interrupted = False
    try:
        sweep.execute(args.summary_period)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    wall = time.time() - sweep.started
    config['backend'] = sweep.describe()
    failed = [p for p in plans if p.status == 'failed']
    print(sweep.summary(), file=stream)
    sweep.load_samples.append(_loadavg())
    config['invocations'] = previous + [{**invocation(interrupted), 'wall_s': wall}]
    config.update(wall_s=wall, runs=[{'name': p.name, 'status': p.status, 'seconds': p.seconds,
                                      'domain': p.domain, 'returncode': p.returncode,
                                      'note': p.note, 'run_dir': str(p.run_dir),
                                      'argv': p.argv} for p in plans])
    _write_json(out_dir / 'sweep.json', config)
    if interrupted:
        print(f'interrupted after {wall:.0f} s; run the same command again to resume',
              file=stream)
        return 130
    if not args.no_report:
        _report(plans, scale, algos, out_dir, jobs, wall, config, stream)
    print(f'sweep {scale.name} finished in {wall:.0f} s: {len(plans) - len(failed)} of '
          f'{len(plans)} runs ok' + (f'; failed: {", ".join(p.name for p in failed)} (logs in '
                                     f'{out_dir / "logs"})' if failed else ''), file=stream)
    return 1 if failed else 0


def _write_json(path: pathlib.Path, data: dict[str, Any]) -> None:
    """Write ``path`` whole or not at all (a sweep killed while writing keeps the old file)."""
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(data, indent=2, default=str))
    os.replace(tmp, path)


def _load_summary(samples: Sequence['list[float] | None'],
                  period: float) -> 'dict[str, Any] | None':
    """Machine load of one invocation: the 1/5/15-min load average at its start and end and
    the min / mean / max of the 1-min value over every sample (one per summary period)."""
    ok = [s for s in samples if s]
    if not ok:
        return None
    ones = [s[0] for s in ok]
    return {'start': ok[0], 'end': ok[-1], 'samples': len(ones), 'period_s': period,
            'min': min(ones), 'mean': sum(ones) / len(ones), 'max': max(ones),
            'cpus': os.cpu_count()}


def _report(plans: Sequence[RunPlan], scale: Scale, algos: Sequence[str],
            out_dir: pathlib.Path, jobs: int, wall: float, config: dict[str, Any],
            stream) -> None:
    from ued_ros.cli.report import ensure_transfer, print_provenance
    from ued_ros.analysis.report import build_report, load_run

    runs = [load_run(p.run_dir) for p in plans if (p.run_dir / 'run.json').is_file()]
    ensure_transfer([r for r in runs if r.finished], 'protagonist', scale.eval_episodes, jobs,
                    stream)
    if scale.robustness_points:
        from ued_ros.cli.robustness import ensure_robustness

        ensure_robustness([r for r in runs if r.finished], 'protagonist',
                          scale.robustness_points, scale.robustness_episodes, jobs, stream)
    t = time.time()
    extra = {'sweep': {**config, 'runs': len(plans), 'wall_s': wall,
                       'trained': sum(p.status in ('done', 'failed') for p in plans),
                       'skipped': sum(p.status == 'skip' for p in plans), 'run_status': [
        {'name': p.name, 'status': p.status, 'seconds': p.seconds, 'domain': p.domain}
        for p in plans]}}
    rep = build_report(runs, out_dir / 'report', algos=algos, envs=scale.envs,
                       title=f'ued_ros sweep "{scale.name}"', extra=extra)
    print(f'report: {rep.out_dir / "report.md"} ({len(rep.files)} files, '
          f'{time.time() - t:.0f} s)', file=stream)
    print_provenance(rep, stream)


def main(argv: 'list[str] | None' = None) -> int:
    """Run ``sweep`` without the umbrella command (``python -m ued_ros.cli.sweep``)."""
    from ued_ros.cli.entry import run_subcommand

    return run_subcommand('sweep', add_parser, argv)


if __name__ == '__main__':
    raise SystemExit(main())
