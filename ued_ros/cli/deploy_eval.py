"""``ued-ros deploy-eval``: a trained student on the robot stand-in in real time, beside its
lockstep evaluation.

Examples::

    ued-ros deploy-eval runs/Hopper-v5_dr_s0                           # default + level1-3
    ued-ros deploy-eval runs/Hopper-v5_dr_s0 --level default --latency-ms 0,10,20 --noise 0,0.01
    ued-ros deploy-eval runs/x --level gravity=12.0,gear_scale=0.6 --episodes 5
    ued-ros deploy-eval runs/x --level sim2real1 --level sim2real2 --set friction_scale=0.6

A level's ``action_delay`` and ``obs_noise_std`` act in the robot as in the lockstep evaluation
(the same :class:`~ued_ros.core.sim2real.SignalChain`); ``--latency-ms`` and ``--noise`` are the
robot's own knobs on top: ``ceil(latency / dt) + action_delay`` periods of delay, noise std
``hypot(--noise, obs_noise_std)``.

It starts three processes in a private namespace ``/deploy_eval_<pid>``: ``robot`` (the MuJoCo
stand-in, free-running on the wall clock), ``deploy`` (the policy on ``joint_states`` ->
``effort_controller/commands``) and ``recorder`` (a bag of both topics and the episode results
in ``<run>/deploy_eval_bag``). For each cell (level x latency x noise) it sets the robot's
parameters, calls its ``reset`` service and collects ``--episodes`` real-time episodes, seeded
as the lockstep evaluation of the same checkpoint (same levels, seeds and time limit), and reads
the deploy node's control-period statistics and safe-command count from ``/diagnostics``.
Writes ``<run>/deploy_eval.json`` and ``deploy_eval.md``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time
from typing import Any

__all__ = ['add_parser', 'run']


def add_parser(sub: Any) -> argparse.ArgumentParser:
    """Register the ``deploy-eval`` subcommand on ``sub``."""
    from ued_ros.analysis.transfer import DEFAULT_EPISODES, DEFAULT_SEED

    p = sub.add_parser(
        'deploy-eval', help='real-time deployment (deploy node -> robot stand-in) vs lockstep',
        description='Run a checkpoint through the deploy node against the real-time robot '
                    'stand-in on levels x latencies x noise levels, beside the lockstep '
                    'evaluation of the same checkpoint on the same levels and seeds.')
    p.add_argument('target', metavar='RUN_DIR|CHECKPOINT',
                   help='a run directory or a checkpoints/policy_<role>.pt file')
    p.add_argument('--level', action='append', default=[], dest='levels', metavar='LEVEL',
                   help='default, 1, 2, 3 (Table 3; also level1..), sim2real1..sim2real3, or '
                        'gravity=..,gear_scale=.. (any level parameter; repeatable; default: '
                        'default and levels 1-3)')
    p.add_argument('--set', action='append', default=[], dest='assignments',
                   metavar='PARAM=VALUE', help='a level parameter applied on top of every '
                   '--level (alone: one custom level), e.g. friction_scale=0.6 or '
                   'action_delay=2 (repeatable)')
    p.add_argument('--latency-ms', default='0',
                   help='comma-separated actuation latencies in ms (default %(default)s)')
    p.add_argument('--noise', default='0',
                   help='comma-separated observation-noise stds, absolute in joint units '
                        '(default %(default)s)')
    p.add_argument('--drop-prob', type=float, default=0.0,
                   help='probability that a command is lost (default %(default)s)')
    p.add_argument('--episodes', type=int, default=DEFAULT_EPISODES,
                   help='real-time episodes per cell (default %(default)s)')
    p.add_argument('--role', default='protagonist', help='student role (default %(default)s)')
    p.add_argument('--seed', type=int, default=DEFAULT_SEED,
                   help='seed of episode 0, episode j uses seed + j (default %(default)s)')
    p.add_argument('--max-episode-steps', type=int, default=None,
                   help="episode time limit (default: the run's own, else the env's)")
    p.add_argument('--trigger', default='state', choices=('timer', 'state'),
                   help='deploy node trigger: act as soon as a robot state arrives (default: '
                        'the stand-in publishes at the control rate, as a ros2_control loop '
                        'whose controller runs right after read()), or on the newest state at '
                        'each tick of its own timer (up to one control period of phase lag)')
    p.add_argument('--realtime-priority', type=int, default=50, metavar='N',
                   help='run the robot and deploy loops under SCHED_FIFO priority N (1-99; '
                        'default %(default)s, as ros2_control\'s controller manager; without '
                        'root / CAP_SYS_NICE the nodes warn and run at normal priority); 0: '
                        'normal scheduling')
    p.add_argument('--no-bag', action='store_false', dest='bag', help='record no bag')
    p.add_argument('--out', default='', help='result file (default <run>/deploy_eval.json)')
    p.set_defaults(func=run)
    return p


def _resolve(args: argparse.Namespace):
    from ued_ros.core.errors import CheckpointError
    from ued_ros.analysis.transfer import resolve_target

    run_dir, ckpt = resolve_target(args.target, args.role)
    if run_dir is not None and pathlib.Path(args.target).is_dir() and not ckpt.is_file():
        raise CheckpointError(f'run {str(run_dir)!r} has no checkpoint {ckpt.name!r}')
    return run_dir, ckpt.resolve()


def run(args: argparse.Namespace, out=None) -> int:
    """Execute ``ued-ros deploy-eval``; return the exit code."""
    import json

    from ued_ros.core import provenance
    from ued_ros.analysis.deploy_eval import (DEPLOY_EVAL_FORMAT, deploy_eval_path, format_table,
                                          parse_number_list, plan_cells, summarize_cell,
                                          write_result)
    from ued_ros.core.errors import ConfigError
    from ued_ros.core.levels import level_space
    from ued_ros.robot.obs_mapping import robot_interface
    from ued_ros.analysis.transfer import (evaluate_policy, load_policy, named_levels,
                                       parse_assignments, parse_level_spec,
                                       run_max_episode_steps)

    out = out or sys.stdout
    if args.episodes < 1:
        raise ConfigError(f'--episodes {args.episodes}; allowed: >= 1')
    if not 0.0 <= args.drop_prob <= 1.0:
        raise ConfigError(f'--drop-prob {args.drop_prob:g}; allowed: a number in [0, 1]')
    latencies = parse_number_list(args.latency_ms, '--latency-ms', 0.0, 10_000.0)
    noises = parse_number_list(args.noise, '--noise', 0.0, 1e6)
    run_dir, ckpt = _resolve(args)
    policy = load_policy(ckpt)
    # Refuses non-deployable ones; the model is the checkpoint's (load_policy checked its hash).
    iface = robot_interface(policy.env_id, policy.obs_mode, policy.env_options)
    space = level_space(policy.env_id, env_options=policy.env_options)
    assignments = parse_assignments(getattr(args, 'assignments', []), space)
    if args.levels:
        levels = {}
        for text in args.levels:
            name, level = parse_level_spec(space, text)
            if name in levels:  # a repeat would silently replace the first level's cells
                raise ConfigError(f'--level {text!r} is level {name!r} again; allowed: each '
                                  'level once')
            levels[name] = level
        if assignments:  # --set on top of every level, named as resolve_levels does
            suffix = ','.join(f'{k}={v:g}' for k, v in assignments.items())
            levels = {f'{k}+{suffix}': space.make({**lv.as_dict(), **assignments})
                      for k, lv in levels.items()}
    elif assignments:
        levels = {'custom': space.make(assignments)}
    else:
        levels = {k: v for k, v in named_levels(space).items() if 'density' not in k}
    limit = args.max_episode_steps
    if limit is None and run_dir is not None:
        limit = run_max_episode_steps(run_dir)
    if args.out:
        path = pathlib.Path(args.out)
    elif run_dir is not None:
        path = deploy_eval_path(run_dir, args.role)
    else:
        raise ConfigError(f'{str(ckpt)!r} is not inside a run directory: give --out FILE')
    cells = plan_cells(levels, latencies, noises)
    steps = limit or 1000
    from ued_ros.core.env_options import describe_model, option_strings

    print(f'{policy.env_id} ({policy.obs_mode}, model {describe_model(policy.model)}) '
          f'checkpoint at {policy.steps} steps: '
          f'{len(cells)} cell(s) x {args.episodes} real-time episode(s) of up to {steps} steps '
          f'at {iface.rate_hz:g} Hz (<= {len(cells) * args.episodes * steps * iface.dt / 60:.1f}'
          ' min)', file=out, flush=True)

    t0 = time.monotonic()
    lockstep = evaluate_policy(policy, levels, args.episodes, args.seed, limit)
    print(f'lockstep evaluation: {time.monotonic() - t0:.1f} s', file=out, flush=True)

    base = path.parent if run_dir is None else run_dir
    with _DeployGraph(policy, ckpt, args, limit, base) as graph:
        rows = []
        for cell in cells:
            got = graph.run_cell(cell, args.episodes)
            row = summarize_cell(cell, got['returns'], got['lengths'], got['fell'],
                                 lockstep['levels'][cell.level_name]['returns'],
                                 {k: v for k, v in got.items()
                                  if k not in ('returns', 'lengths', 'fell')})
            rows.append(row)
            print(f'  {cell.key}: real-time {row["mean"]:.1f} vs lockstep '
                  f'{row["lockstep_mean"]:.1f} (ratio {row["ratio"]:.2f}), period p50/p99 '
                  f'{row.get("period_p50_ms", float("nan")):.2f}/'
                  f'{row.get("period_p99_ms", float("nan")):.2f} ms, safe commands '
                  f'{row.get("safe_commands")}', file=out, flush=True)
        bag = str(graph.bag_path) if graph.bag_path else None
    info = {}
    if run_dir is not None and (run_dir / 'run.json').is_file():
        info = json.loads((run_dir / 'run.json').read_text())
    result = {
        'format': DEPLOY_EVAL_FORMAT, 'env': policy.env_id, 'obs_mode': policy.obs_mode,
        'env_options': option_strings(policy.env_options), 'model': policy.model,
        'algo': info.get('algo'), 'run_seed': info.get('seed'), 'role': policy.role,
        'run_dir': str(run_dir) if run_dir else None, 'checkpoint': str(ckpt),
        'checkpoint_steps': policy.steps, 'episodes': args.episodes, 'eval_seed': args.seed,
        'max_episode_steps': limit, 'rate_hz': iface.rate_hz, 'trigger': args.trigger,
        'drop_prob': args.drop_prob, 'realtime_priority': args.realtime_priority, 'bag': bag,
        'created': time.time(),
        'seconds': time.monotonic() - t0, 'command': ' '.join(sys.argv),
        'provenance': provenance.collect(), 'cells': rows}
    write_result(path, result)
    print(format_table(result), file=out)
    print(f'wrote {path} and {path.with_suffix(".md")}', file=out)
    return 0


class _DeployGraph:
    """The robot, deploy and recorder processes and the in-process evaluator node
    (:class:`~ued_ros.ros.deploy_eval_client.DeployEvalClient`)."""

    def __init__(self, policy, ckpt: pathlib.Path, args: argparse.Namespace,
                 limit: 'int | None', base: pathlib.Path):
        self.policy, self.ckpt, self.args, self.limit, self.base = policy, ckpt, args, limit, base
        self.ns = f'/deploy_eval_{os.getpid()}'
        self.procs: list = []
        self.bag_path: 'pathlib.Path | None' = None
        self.client = None

    # -- processes -------------------------------------------------------------------------
    def _start(self, name: str, module: str, params: list[str]) -> None:
        from ued_ros.cli.processes import _Proc, _ros_env

        logs = self.base / 'deploy_eval_logs'
        logs.mkdir(parents=True, exist_ok=True)
        env = _ros_env(self.base)
        env['ROS_LOG_DIR'] = str(logs / 'ros')
        argv = [sys.executable, '-m', f'ued_ros.ros.{module}', '--ros-args', '-r',
                f'__ns:={self.ns}', *[a for p in params for a in ('-p', p)]]
        proc = _Proc(name, argv, env, logs / f'{name}.log')
        proc.start()
        self.procs.append(proc)

    def __enter__(self) -> '_DeployGraph':
        from ued_ros.ros.deploy_eval_client import DeployEvalClient

        p, a = self.policy, self.args
        env_p = [f'env:={p.env_id}', f'obs_mode:={p.obs_mode}']
        rt = f'realtime_priority:={a.realtime_priority}'
        # The robot is the checkpoint's model (checkpoint:=, its file hash checked there too).
        self._start('robot', 'robot_node', [*env_p, rt, f'seed:={a.seed}', 'paused:=true',
                                            f'max_episode_steps:={self.limit or 0}',
                                            f'checkpoint:={self.ckpt}'])
        # The deploy node starts unconfigured (a real robot's default); the evaluator drives
        # configure and activate itself (DeployEvalClient.open). The fall guard is off: the
        # stand-in ends and resets an episode by the env's own rule, and a noisy reading past
        # the rule would latch the guard for the rest of the cell.
        self._start('deploy', 'deploy_node', [*env_p, rt, f'checkpoint:={self.ckpt}',
                                              f'trigger:={a.trigger}', 'fall_guard:=false'])
        if a.bag:
            self.bag_path = self.base / 'deploy_eval_bag'
            k = 1
            while self.bag_path.exists():
                self.bag_path = self.base / f'deploy_eval_bag_{k}'
                k += 1
            topics = ['joint_states', 'effort_controller/commands', 'robot_episode']
            from ued_ros.robot.obs_mapping import robot_interface

            if robot_interface(p.env_id, p.obs_mode, p.env_options).free_joint:
                topics.append('odom')
            self._start('recorder', 'recorder_node', [
                f'bag_path:={self.bag_path}', 'topics:=[' + ','.join(topics) + ']'])
        self.client = DeployEvalClient(self.ns, p.env_id, p.obs_mode, self.limit, a.drop_prob,
                                       bool(a.bag), self._check_alive, self._deploy_report,
                                       p.env_options)
        self.client.open()
        return self

    def __exit__(self, *exc) -> None:
        from ued_ros.core.procs import stop_groups

        if self.client is not None:
            self.client.close()
        stop_groups([p.popen for p in self.procs if p.popen is not None])

    def _check_alive(self) -> None:
        from ued_ros.core.errors import UedError

        for proc in self.procs:
            code = proc.poll()
            if code is not None:
                raise UedError(f'the {proc.name} process exited with code {code}:\n'
                               f'{proc.tail(8)}')

    def _deploy_report(self) -> str:
        """The deploy process's log path and last lines (for a refused lifecycle transition)."""
        proc = next(p for p in self.procs if p.name == 'deploy')
        return f"its log {self.base / 'deploy_eval_logs' / 'deploy.log'}:\n{proc.tail(8)}"

    def run_cell(self, cell, episodes: int) -> dict[str, Any]:
        """Run ``episodes`` real-time episodes of ``cell``; returns, lengths and figures."""
        return self.client.run_cell(cell, episodes)
