"""Performance benchmark of the ued_ros graph, side by side with its alternatives, in ONE run.

    .venv/bin/pip install -r requirements-bench.txt      # stable-baselines3 (keeps torch)
    .venv/bin/python bench/perf.py [--quick] [--device cpu|cuda]   # or: ued-ros bench ...

Measures, interleaving the compared programs round by round (A B C, then B C A, ...) so that a
shared machine's load hits all of them alike, and prints a table of raw figures and ratios:

1. training steps/s of the full graph (``ued-ros train``: simulator, policy, curriculum and
   teacher as separate processes, DR teacher, update every step) / Stable-Baselines3 SAC with
   the same hyperparameters in one process, on HalfCheetah-v5 and Humanoid-v5;
2. the same graph / the same learner (EnvSlots + SACAgent) driven in one process without ROS;
3. SAC gradient-update time / its roofline: FLOPs of one update (forward and backward of the
   actor and both critics, target forward; counted by formula and by recording every matmul)
   at the throughput of the update's own (batch x hidden x hidden) matmul measured in the same
   process;
4. collection-only steps/s (no gradient updates; warm-up with random actions and, in full
   mode, policy actions as in evaluation / level scoring) of the graph / gymnasium
   SyncVectorEnv with the same number of envs;
5. replay bytes of 1e6 Humanoid transitions / SB3's default buffer (formula and instantiated);
6. state->action round-trip latency of the graph (median, p99): a timed simulator node in this
   process in lockstep with a real policy process, for both executors;
7. where one training step's wall and CPU time go (``bench/breakdown.py``): the update split
   by network (forward, backward, Adam), the real node code of one lockstep round split by
   part (MuJoCo, conversions, serialisation, acting, replay, normalisers, bookkeeping), and
   the graph's measured round minus both (executor, DDS transport), at 1 and 16 slots;
8. K simulator processes per student (``--simulators K``): collection and training steps/s for
   K = 1, 2, 4 side by side, and the per-step CPU cost of one lockstep stream
   (``bench/simulators.py``).

Writes ``results/bench/<host-tag>.json`` (``--out`` to change). Every ROS process runs with
localhost discovery, a domain of 10-19 (outside the test suite's 20-99) and a temporary
ROS_LOG_DIR.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import shlex
import statistics
import sys
import tempfile
import time
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _harness as H  # noqa: E402
import breakdown as BD  # noqa: E402
import simulators as K  # noqa: E402

TARGETS = {
    'graph_vs_sb3': ('>=', 2.0),  # issue 18's table
    'graph_vs_inprocess': ('>=', 0.95),
    'update_vs_roofline': ('<=', 1.15),
    'collect_vs_syncvec': ('>=', 0.5),
    'replay_bytes_vs_sb3': ('<=', 0.5),
}
TRAIN_ENVS = ('HalfCheetah-v5', 'Humanoid-v5')
PIPELINE_GROUPS = 2
"""simulator.pipeline_groups of the pipelined collection runs (configurations with >= 2 envs)."""
ENV_DIMS = {'HalfCheetah-v5': (17, 6), 'Humanoid-v5': (348, 17)}


def _settings(args: argparse.Namespace) -> dict[str, Any]:
    quick = args.quick
    return {
        'repeats': args.repeats or (1 if quick else 3),
        'window_s': args.window or (12.0 if quick else 30.0),
        'learning_starts': 1000,
        'skip_updates': 20,
        'collect_envs': [16] if quick else [1, 16],
        'collect_modes': ['random'] if quick else ['random', 'policy'],
        'collect_window_s': 8.0 if quick else 15.0,
        'rtt_samples': 1500 if quick else 4000,
        'rtt_warmup': 200,
        'roofline_rounds': 5 if quick else 9,
        'collect_repeats': args.repeats or (1 if quick else 2),
        # Training-rate rounds of these envs also run the graph with the other executor.
        'executor_compare_envs': [] if quick else list(TRAIN_ENVS),
    }


def _graph_overrides(device: str, executor: str) -> list[str]:
    o = ['policy.eval_interval=0', 'policy.checkpoint_every=1000000000',
         'policy.stats_period_s=0.5', f'policy.sac.device={device}',
         # One update thread, as the in-process learner and SB3 at 1 thread beside it: the
         # default -1 (auto) chooses more by timing (bench/phase_threads.py measures that).
         'policy.sac.update_threads=0']
    # The executor of the lockstep pair (teacher and curriculum keep their default).
    o += [f'{n}.executor={executor}' for n in ('simulator', 'policy')]
    return o


# ------------------------------------------------------------------------------ 1 + 2
def _window_rate(run: H.GraphRun, start: Any, window_s: float) -> dict[str, Any]:
    """Run the graph until a ``window_s`` window after ``start(sample)``; its rates + command."""
    run.run(H.window_done(start, window_s), timeout_s=window_s + 240)
    try:
        out = H.rate(run.samples, start)
    except RuntimeError as exc:
        raise RuntimeError(f'{exc}\n{run.tail()}') from None
    out['command'] = shlex.join(run.command())
    return out


def _graph_train(env_id: str, s: dict[str, Any], device: str, executor: str,
                 tmp: pathlib.Path) -> dict[str, Any]:
    run = H.GraphRun(env_id, workdir=tmp / f'graph_{env_id}_{time.monotonic_ns()}',
                     overrides=_graph_overrides(device, executor) + [
                         f'policy.sac.learning_starts={s["learning_starts"]}'])
    return _window_rate(run, lambda x: x.get('updates', 0) >= s['skip_updates'], s['window_s'])


def bench_train(s: dict[str, Any], device: str, executor: str, envs: list[str],
                tmp: pathlib.Path) -> dict[str, Any]:
    """Training steps/s: graph, SB3 and in-process, rotated order, per env and round."""
    out: dict[str, Any] = {}
    for env_id in envs:
        rounds = []
        other = 'events' if executor == 'single' else 'single'
        compare = env_id in s['executor_compare_envs']
        for r in range(s['repeats']):
            order = ['graph', 'sb3', 'inprocess'] + ([f'graph_{other}'] if compare else [])
            order = order[r % len(order):] + order[:r % len(order)]
            row: dict[str, Any] = {'order': order, 'load_before': H.loadavg()}
            for kind in order:
                H.log(f'train {env_id} round {r + 1}/{s["repeats"]}: {kind}')
                wargs = {'env': env_id, 'learning_starts': s['learning_starts'],
                         'window_s': s['window_s'], 'skip_updates': s['skip_updates'],
                         'device': device}
                if kind == 'graph':
                    row[kind] = _graph_train(env_id, s, device, executor, tmp)
                elif kind.startswith('graph_'):
                    row[kind] = _graph_train(env_id, s, device, other, tmp)
                else:
                    row[kind] = H.run_worker(kind, wargs)
                H.log(f'  {kind}: {row[kind]["steps_per_s"]:.1f} steps/s')
            row['graph_vs_sb3'] = row['graph']['steps_per_s'] / row['sb3']['steps_per_s']
            row['graph_vs_inprocess'] = (row['graph']['steps_per_s']
                                         / row['inprocess']['steps_per_s'])
            for ref in ('sb3', 'inprocess'):
                g, o = row['graph'].get('steps_per_cpu_s'), row[ref].get('steps_per_cpu_s')
                row[f'graph_vs_{ref}_cpu'] = g / o if g and o else None
            if compare:
                row[f'graph_{other}_vs_graph'] = (row[f'graph_{other}']['steps_per_s']
                                                  / row['graph']['steps_per_s'])
            row['load_after'] = H.loadavg()
            rounds.append(row)
        out[env_id] = {
            'rounds': rounds,
            'graph_steps_per_s': H.summary([x['graph']['steps_per_s'] for x in rounds]),
            'sb3_steps_per_s': H.summary([x['sb3']['steps_per_s'] for x in rounds]),
            'inprocess_steps_per_s': H.summary([x['inprocess']['steps_per_s'] for x in rounds]),
            'inprocess_update_ms': H.summary([x['inprocess']['update_ms'] for x in rounds]),
            'graph_vs_sb3': H.summary([x['graph_vs_sb3'] for x in rounds]),
            'graph_vs_inprocess': H.summary([x['graph_vs_inprocess'] for x in rounds]),
            # The same ratios per CPU-second (all processes of the graph summed): less
            # sensitive to the shared machine's load than wall-clock rates.
            'graph_vs_sb3_cpu': H.summary([x['graph_vs_sb3_cpu'] for x in rounds]),
            'graph_vs_inprocess_cpu': H.summary([x['graph_vs_inprocess_cpu'] for x in rounds]),
            f'graph_{other}_vs_graph': H.summary([x.get(f'graph_{other}_vs_graph')
                                                  for x in rounds]),
            # Per-step cost the graph adds over the in-process loop (ms), per round.
            'graph_overhead_ms': H.summary([
                1e3 / x['graph']['steps_per_s'] - 1e3 / x['inprocess']['steps_per_s']
                for x in rounds]),
        }
    return out


# ------------------------------------------------------------------------------ 3
def bench_roofline(s: dict[str, Any], device: str, envs: list[str]) -> dict[str, Any]:
    """Update time / roofline for the observation sizes of ``envs``."""
    H.log('roofline: SAC update vs matmul throughput')
    return H.run_worker('roofline', {'dims': {e: ENV_DIMS[e] for e in envs},
                                     'rounds': s['roofline_rounds'], 'device': device})


# ------------------------------------------------------------------------------ 4
def _graph_collect(env_id: str, n: int, mode: str, s: dict[str, Any], device: str,
                   executor: str, tmp: pathlib.Path, groups: int = 1) -> dict[str, Any]:
    # random: the warm-up phase never ends; policy: policy actions from step 0, no updates.
    sac = ([f'policy.sac.learning_starts={10**9}'] if mode == 'random' else
           ['policy.sac.learning_starts=0', 'policy.sac.updates_per_interval=0'])
    if groups > 1:
        sac.append(f'simulator.pipeline_groups={groups}')
    run = H.GraphRun(env_id, num_envs=n, workdir=tmp / f'collect_{n}_{mode}_{time.monotonic_ns()}',
                     overrides=_graph_overrides(device, executor) + sac)
    return _window_rate(run, lambda x: x.get('steps', 0) >= 200 * n, s['collect_window_s'])


def bench_collect(s: dict[str, Any], device: str, executor: str, env_id: str,
                  tmp: pathlib.Path) -> dict[str, Any]:
    """Collection-only steps/s of the graph and of SyncVectorEnv, rotated order."""
    out: dict[str, Any] = {}
    other = 'events' if executor == 'single' else 'single'
    compare = bool(s['executor_compare_envs'])
    for n in s['collect_envs']:
        for mode in s['collect_modes']:
            rounds = []
            for r in range(s['collect_repeats']):
                order = (['graph', 'syncvec'] + ([f'graph_{other}'] if compare else [])
                         + (['graph_pipelined'] if n >= 2 else []))
                order = order[r % len(order):] + order[:r % len(order)]
                row: dict[str, Any] = {'order': order}
                for kind in order:
                    H.log(f'collect {env_id} x{n} {mode} round {r + 1}: {kind}')
                    if kind == 'graph':
                        row[kind] = _graph_collect(env_id, n, mode, s, device, executor, tmp)
                    elif kind == 'graph_pipelined':
                        row[kind] = _graph_collect(env_id, n, mode, s, device, executor, tmp,
                                                   groups=PIPELINE_GROUPS)
                    elif kind.startswith('graph_'):
                        row[kind] = _graph_collect(env_id, n, mode, s, device, other, tmp)
                    else:
                        row[kind] = H.run_worker('syncvec', {
                            'env': env_id, 'num_envs': n, 'actions': mode,
                            'window_s': s['collect_window_s'], 'skip_steps': 200 * n})
                    H.log(f'  {kind}: {row[kind]["steps_per_s"]:.0f} env steps/s')
                row['ratio'] = row['graph']['steps_per_s'] / row['syncvec']['steps_per_s']
                g, o = row['graph'].get('steps_per_cpu_s'), row['syncvec'].get('steps_per_cpu_s')
                row['ratio_cpu'] = g / o if g and o else None
                if compare:
                    row[f'graph_{other}_ratio'] = (row[f'graph_{other}']['steps_per_s']
                                                   / row['syncvec']['steps_per_s'])
                if 'graph_pipelined' in row:
                    gp = row['graph_pipelined']
                    row['pipelined_ratio'] = gp['steps_per_s'] / row['syncvec']['steps_per_s']
                    row['pipelined_ratio_cpu'] = (gp['steps_per_cpu_s'] / o if o and
                                                  gp.get('steps_per_cpu_s') else None)
                rounds.append(row)
            out[f'{n}_{mode}'] = {
                'num_envs': n, 'actions': mode, 'env': env_id, 'rounds': rounds,
                'graph_steps_per_s': H.summary([x['graph']['steps_per_s'] for x in rounds]),
                'syncvec_steps_per_s': H.summary([x['syncvec']['steps_per_s']
                                                  for x in rounds]),
                'ratio': H.summary([x['ratio'] for x in rounds]),
                'ratio_cpu': H.summary([x['ratio_cpu'] for x in rounds]),
                f'graph_{other}_ratio': H.summary([x.get(f'graph_{other}_ratio')
                                                   for x in rounds]),
                'pipeline_groups': PIPELINE_GROUPS if n >= 2 else 1,
                'pipelined_ratio': H.summary([x.get('pipelined_ratio') for x in rounds]),
                'pipelined_ratio_cpu': H.summary([x.get('pipelined_ratio_cpu')
                                                  for x in rounds]),
                # Cost per lockstep step the graph adds over SyncVectorEnv (ms).
                'graph_overhead_ms_per_step': H.summary([
                    1e3 * n / x['graph']['steps_per_s'] - 1e3 * n / x['syncvec']['steps_per_s']
                    for x in rounds]),
            }
    return out


# ------------------------------------------------------------------------------ 6
def _executor(kind: str, ctx):
    """The executor kind of ``ued_ros.ros.common.make_executor``, on context ``ctx``."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=ctx)
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=ctx)


def measure_rtt(env_id: str, executor: str, samples: int, warmup: int, device: str,
                tmp: pathlib.Path) -> dict[str, Any]:
    """State->action round trip: a timed SimulatorNode here, a real policy node process.

    Timed from the entry of the simulator's ``_publish_state`` (message conversion included)
    to the entry of its ``_on_action`` for the same seq: conversion, DDS both ways, the policy's
    whole state handling (transition intake, episode bookkeeping and value scores, numpy-actor
    action) and dispatch. The policy acts with its untrained policy and runs no updates.
    """
    import signal
    import subprocess

    import rclpy
    from rclpy.parameter import Parameter

    from ued_ros.core.procs import stop_groups
    from ued_ros.ros.simulator_node import SimulatorNode

    class TimedSimulator(SimulatorNode):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.rtt_ns: list[int] = []
            self._tp = (-1, 0)

        def _publish_state(self, r, group=0):
            self._tp = (self.seqs[group], time.perf_counter_ns())
            super()._publish_state(r, group)

        def _on_action(self, msg):
            t = time.perf_counter_ns()
            if self.started and msg.seq == self.seqs[0] == self._tp[0]:
                self.rtt_ns.append(t - self._tp[1])
            super()._on_action(msg)

    domain = H.next_domain()
    work = tmp / f'rtt_{executor}_{time.monotonic_ns()}'
    (work / 'ros_logs').mkdir(parents=True)
    env = H.ros_env(domain, work / 'ros_logs')
    ns = '/ued/protagonist'
    cmd = [H.PY, '-m', 'ued_ros.ros.policy_node', '--ros-args', '-r', f'__ns:={ns}',
           '-p', f'env:={env_id}', '-p', 'sac.learning_starts:=0',
           '-p', 'sac.updates_per_interval:=0', '-p', 'sac.buffer_size:=100000',
           '-p', 'eval_interval:=0', '-p', f'executor:={executor}',
           '-p', f'sac.device:={device}']
    fh = open(work / 'policy.log', 'w')
    proc = subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT, cwd=work,
                            start_new_session=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain, args=['--ros-args', '--log-level', 'warn'])
    sim = TimedSimulator(context=ctx, namespace=ns, start_parameter_services=False,
                         parameter_overrides=[Parameter('env', value=env_id),
                                              Parameter('executor', value=executor),
                                              Parameter('initial_level_timeout_s', value=1e9)])
    exe = _executor(executor, ctx)
    exe.add_node(sim)
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < 180 and len(sim.rtt_ns) < samples + warmup:
            exe.spin_once(timeout_sec=0.05)
            if proc.poll() is not None:
                raise RuntimeError(f'policy exited {proc.returncode}: '
                                   f'{(work / "policy.log").read_text()[-2000:]}')
            if not sim.started and sim.state_pub.get_subscription_count() > 0 and \
                    sim.count_publishers(f'{ns}/action') > 0:
                sim._start()
    finally:
        stop_groups([proc], signal.SIGINT, timeout_s=20.0, kill_timeout_s=10.0)
        fh.close()
        exe.shutdown()
        sim.close()
        sim.destroy_node()
        rclpy.shutdown(context=ctx)
    rtt = sorted(x / 1e3 for x in sim.rtt_ns[warmup:])
    if len(rtt) < samples // 2:
        raise RuntimeError(f'rtt {executor}: only {len(rtt)} samples in 180 s')

    def pct(p: float) -> float:
        return rtt[min(len(rtt) - 1, int(math.ceil(p / 100 * len(rtt))) - 1)]

    return {'executor': executor, 'env': env_id, 'samples': len(rtt),
            'median_us': statistics.median(rtt), 'p90_us': pct(90), 'p99_us': pct(99),
            'max_us': rtt[-1], 'mean_us': statistics.fmean(rtt),
            'resends': sim.counters['resends'], 'stale_actions': sim.counters['stale_actions']}


def bench_rtt(s: dict[str, Any], device: str, env_id: str, tmp: pathlib.Path
              ) -> dict[str, Any]:
    """RTT for both executors, alternating, ``repeats`` rounds."""
    out: dict[str, Any] = {'rounds': []}
    for r in range(s['repeats']):
        kinds = ['single', 'events'] if r % 2 == 0 else ['events', 'single']
        row = {}
        for kind in kinds:
            H.log(f'rtt {env_id} round {r + 1}: executor {kind}')
            row[kind] = measure_rtt(env_id, kind, s['rtt_samples'], s['rtt_warmup'], device,
                                    tmp)
            H.log(f'  median {row[kind]["median_us"]:.0f} us, p99 {row[kind]["p99_us"]:.0f} us')
        out['rounds'].append(row)
    for kind in ('single', 'events'):
        out[kind] = {k: H.summary([x[kind][k] for x in out['rounds']])
                     for k in ('median_us', 'p90_us', 'p99_us')}
    return out


# ------------------------------------------------------------------------------ report
def _met(name: str, value: float | None) -> bool | None:
    if value is None:
        return None
    op, target = TARGETS[name]
    return value >= target if op == '>=' else value <= target


def _fmt(x: Any, nd: int = 2) -> str:
    if x is None:
        return '-'
    if isinstance(x, float):
        return f'{x:.{nd}f}' if abs(x) < 1e4 else f'{x:.3g}'
    return str(x)


def _rng(summ: dict[str, Any], nd: int = 2) -> str:
    if not summ or summ.get('median') is None:
        return '-'
    if summ['n'] == 1:
        return _fmt(summ['median'], nd)
    return f'{_fmt(summ["median"], nd)} [{_fmt(summ["min"], nd)}-{_fmt(summ["max"], nd)}]'


def table(res: dict[str, Any]) -> str:
    """Markdown table of raw figures and ratios (median [min-max] over rounds)."""
    lines = ['| measurement | ours | reference | ratio | ratio per CPU-s | target | met |',
             '|---|---|---|---|---|---|---|']

    def row(what, ours, ref, ratio, name, cpu=None):
        op, tgt = TARGETS[name]
        summ = ratio if isinstance(ratio, dict) else {'median': ratio, 'n': 1}
        met = _met(name, summ.get('median'))
        lines.append(f'| {what} | {ours} | {ref} | {_rng(summ)} | {_rng(cpu)} | {op} {tgt} | '
                     f'{"yes" if met else "no" if met is not None else "-"} |')

    for env_id, t in res.get('train', {}).items():
        row(f'train steps/s {env_id}: graph vs SB3 SAC', _rng(t['graph_steps_per_s'], 1),
            _rng(t['sb3_steps_per_s'], 1), t['graph_vs_sb3'], 'graph_vs_sb3',
            t.get('graph_vs_sb3_cpu'))
        row(f'train steps/s {env_id}: graph vs in-process', _rng(t['graph_steps_per_s'], 1),
            _rng(t['inprocess_steps_per_s'], 1), t['graph_vs_inprocess'],
            'graph_vs_inprocess', t.get('graph_vs_inprocess_cpu'))
    for env_id, r in res.get('roofline', {}).get('envs', {}).items():
        row(f'SAC update {env_id} (obs {r["obs_dim"]}): ms vs roofline ms '
            f'({r["flops_counted"] / 1e6:.0f} MFLOP at {r["matmul_gflops"]:.0f} GFLOP/s)',
            _fmt(r['update_ms']), _fmt(r['roofline_ms']), r['update_vs_roofline'],
            'update_vs_roofline')
    for key, c in res.get('collect', {}).items():
        row(f'collect env steps/s {c["env"]} x{c["num_envs"]} ({c["actions"]} actions): '
            'graph vs SyncVectorEnv', _rng(c['graph_steps_per_s'], 0),
            _rng(c['syncvec_steps_per_s'], 0), c['ratio'], 'collect_vs_syncvec',
            c.get('ratio_cpu'))
        if c.get('pipelined_ratio', {}).get('n'):
            gp = H.summary([x['graph_pipelined']['steps_per_s'] for x in c['rounds']])
            row(f'collect env steps/s {c["env"]} x{c["num_envs"]} ({c["actions"]} actions): '
                f'graph with pipeline_groups {c["pipeline_groups"]} vs SyncVectorEnv',
                _rng(gp, 0), _rng(c['syncvec_steps_per_s'], 0), c['pipelined_ratio'],
                'collect_vs_syncvec', c.get('pipelined_ratio_cpu'))
    rp = res.get('replay')
    if rp:
        row(f'replay bytes, 1e6 {rp["env"]} transitions: ours vs SB3 default',
            f'{rp["ours_bytes_instantiated"] / 1e9:.2f} GB',
            f'{rp["sb3_bytes_instantiated"] / 1e9:.2f} GB', rp['ratio'], 'replay_bytes_vs_sb3')
    out = '\n'.join(lines)
    if res.get('breakdown'):
        out += '\n\n' + BD.table(res['breakdown'])
    if res.get('simulators'):
        out += '\n\n' + K.table(res['simulators'])
    for env_id, t in res.get('train', {}).items():
        for key, summ in t.items():
            if key.endswith('_vs_graph') and summ.get('n'):
                out += (f'\n\n{env_id} training steps/s, graph with executor '
                        f'{key.split("_")[1]} / graph with executor {res["executor"]}: '
                        f'{_rng(summ)}')
    for key, c in res.get('collect', {}).items():
        for k, summ in c.items():
            if k.startswith('graph_') and k.endswith('_ratio') and summ.get('n'):
                out += (f'\n\ncollect {c["env"]} x{c["num_envs"]} ({c["actions"]}): graph with '
                        f'executor {k.split("_")[1]} / SyncVectorEnv: {_rng(summ)}')
    rtt = res.get('rtt')
    if rtt:
        out += ('\n\n| state->action round trip (us) | median | p90 | p99 |\n|---|---|---|---|\n')
        for kind in ('single', 'events'):
            k = rtt[kind]
            out += (f'| executor {kind} | {_rng(k["median_us"], 0)} | {_rng(k["p90_us"], 0)} | '
                    f'{_rng(k["p99_us"], 0)} |\n')
    return out


def headline(res: dict[str, Any], executor: str) -> dict[str, Any]:
    """Top-level keys: the worst case over envs / configurations that a target applies to."""
    h: dict[str, Any] = {}
    train = res.get('train', {})
    if train:
        for name in ('graph_vs_sb3', 'graph_vs_inprocess'):
            h[name] = min(t[name]['median'] for t in train.values())
            h[f'{name}_by_env'] = {e: t[name]['median'] for e, t in train.items()}
            h[f'{name}_spread_by_env'] = {e: [t[name]['min'], t[name]['max']]
                                          for e, t in train.items()}
            if all(t.get(f'{name}_cpu', {}).get('median') for t in train.values()):
                h[f'{name}_cpu'] = min(t[f'{name}_cpu']['median'] for t in train.values())
                h[f'{name}_cpu_by_env'] = {e: t[f'{name}_cpu']['median']
                                           for e, t in train.items()}
    roof = res.get('roofline', {}).get('envs', {})
    if roof:
        h['update_vs_roofline'] = max(r['update_vs_roofline'] for r in roof.values())
        h['update_vs_roofline_by_env'] = {e: r['update_vs_roofline'] for e, r in roof.items()}
    col = res.get('collect', {})
    if col:
        # The paper's configuration (16 env slots, warm-up) where measured, else the largest.
        # With several slots, the graph as configured for collection: slot groups pipelined
        # (simulator.pipeline_groups); the one-group figure stays alongside.
        key = '16_random' if '16_random' in col else sorted(col)[-1]
        c = col[key]
        piped = bool(c.get('pipelined_ratio', {}).get('n'))
        pick = 'pipelined_ratio' if piped else 'ratio'
        h['collect_vs_syncvec'] = c[pick]['median']
        h['collect_vs_syncvec_cpu'] = c.get(f'{pick}_cpu', {}).get('median')
        h['collect_vs_syncvec_config'] = key + (f'_pipeline_groups_{c["pipeline_groups"]}'
                                                if piped else '')
        h['collect_vs_syncvec_one_group'] = c['ratio']['median']
        h['collect_vs_syncvec_by_config'] = {k: c['ratio']['median'] for k, c in col.items()}
        h['collect_vs_syncvec_by_config'].update({
            f'{k}_pipeline_groups_{c["pipeline_groups"]}': c['pipelined_ratio']['median']
            for k, c in col.items() if c.get('pipelined_ratio', {}).get('n')})
    if res.get('replay'):
        h['replay_bytes_vs_sb3'] = res['replay']['ratio']
    rtt = res.get('rtt')
    if rtt:
        h['rtt_median_us'] = rtt[executor]['median_us']['median']
        h['rtt_p99_us'] = rtt[executor]['p99_us']['median']
        h['rtt_executor'] = executor
        h['rtt_by_executor'] = {k: {'median_us': rtt[k]['median_us']['median'],
                                    'p99_us': rtt[k]['p99_us']['median']}
                                for k in ('single', 'events')}
    h['targets'] = {name: {'value': h.get(name), 'target': f'{op} {tgt}',
                           'met': _met(name, h.get(name))}
                    for name, (op, tgt) in TARGETS.items()}
    # The same targets on the per-CPU-second ratios (stable under other users' load; the
    # update and replay figures are CPU-time / byte figures already).
    h['targets_cpu'] = {}
    for name in TARGETS:
        value = h.get(f'{name}_cpu', h.get(name) if name in ('update_vs_roofline',
                                                              'replay_bytes_vs_sb3') else None)
        op, tgt = TARGETS[name]
        h['targets_cpu'][name] = {'value': value, 'target': f'{op} {tgt}',
                                  'met': _met(name, value)}
    return h


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of bench/perf.py (shared with ``ued-ros bench``)."""
    p.add_argument('--quick', action='store_true', help='one round, short windows (minutes)')
    p.add_argument('--device', default='cpu', help='torch device of every learner: cpu | cuda')
    p.add_argument('--executor', default='events', choices=('single', 'events'),
                   help='rclpy executor of the graph nodes for the throughput runs')
    p.add_argument('--repeats', type=int, default=0, help='rounds (default 1 quick, 3 full)')
    p.add_argument('--window', type=float, default=0.0,
                   help='seconds of each training-rate window (default 12 quick, 30 full)')
    p.add_argument('--envs', default='', help='comma list of envs (default: '
                   f'{",".join(TRAIN_ENVS)} for perf)')
    p.add_argument('--only', default='', help='comma list of perf sections to run: '
                   'replay,roofline,breakdown,rtt,collect,train,simulators (default all)')
    p.add_argument('--out', default='', help='JSON path (default results/bench/<host-tag>.json)')
    p.add_argument('--host-tag', default='', help='file-name tag (default from the CPU / GPU)')
    p.add_argument('--render', default='', metavar='JSON',
                   help='only recompute the headline keys and print the table of a result file')
    p.add_argument('--merge', default='', metavar='JSON,JSON',
                   help='join the sections of result files measured at the same time by '
                        'parallel runs of this script (each with its own --only) into --out')


def build_parser() -> argparse.ArgumentParser:
    """Arguments of bench/perf.py."""
    p = argparse.ArgumentParser(prog='bench/perf.py', description=__doc__.split('\n')[0])
    add_arguments(p)
    return p


def check_device(device: str) -> None:
    """Raise SystemExit(2) with one line when ``device`` is CUDA but none is usable."""
    if device.startswith('cuda'):
        import torch

        if not torch.cuda.is_available():
            print(f'error: --device {device} but torch.cuda.is_available() is False '
                  f'(torch {torch.__version__})', file=sys.stderr)
            raise SystemExit(2)


def check_sb3(what: str) -> None:
    """Raise SystemExit(2) with one line when ``what`` needs Stable-Baselines3 but it is absent.

    Checked before the first measurement, so a run that would fail at its SB3 section does not
    first spend its other sections' time.
    """
    import importlib.util

    if importlib.util.find_spec('stable_baselines3') is None:
        print(f'error: {what} needs stable-baselines3 (the reference of its ratios), which '
              f'{sys.executable} cannot import; install the bench extras: '
              f'.venv/bin/pip install -r requirements-bench.txt (or scripts/setup.sh --bench)',
              file=sys.stderr)
        raise SystemExit(2)


def main(argv: list[str] | None = None) -> int:
    """``bench/perf.py`` entry point."""
    argv = sys.argv[1:] if argv is None else argv
    return run(build_parser().parse_args(argv), [sys.executable, 'bench/perf.py', *argv])


SECTIONS = ('replay', 'roofline', 'breakdown', 'rtt', 'collect', 'train', 'simulators')


def merge(paths: list[pathlib.Path], out_path: pathlib.Path, executor: str) -> int:
    """Join the sections of ``paths`` (parallel runs, one ``--only`` each) into one result.

    Each part's command, start time, load averages and sections are kept under ``parts``; a
    section present in two files is an error (no silent choice).
    """
    parts = [json.loads(p.read_text()) for p in paths]
    res: dict[str, Any] = {k: parts[0][k] for k in ('host_tag', 'machine', 'settings',
                                                     'executor') if k in parts[0]}
    res['parts'] = []
    for path, part in zip(paths, parts):
        have = [k for k in SECTIONS if k in part]
        dup = [k for k in have if k in res]
        if dup:
            raise SystemExit(f'error: section(s) {dup} of {path} are already in another file')
        if part.get('machine', {}).get('cpu') != res['machine'].get('cpu'):
            raise SystemExit(f'error: {path} was measured on another CPU')
        for k in have:
            res[k] = part[k]
        res['parts'].append({'file': str(path), 'command': part.get('command'),
                             'started': part.get('started'), 'seconds': part.get('seconds'),
                             'load_start': part.get('load_start'),
                             'load_end': part.get('load_end'), 'sections': have})
    res['command'] = ' ; '.join(str(x['command']) for x in res['parts'])
    res['started'] = min(str(x['started']) for x in res['parts'])
    res['load_start'] = res['parts'][0]['load_start']
    res['load_end'] = res['parts'][-1]['load_end']
    res.update(headline(res, res.get('executor', executor)))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(res, indent=2, default=float) + '\n')
    print(table(res))
    print(f'wrote {out_path}')
    return 0


def run(args: argparse.Namespace, command: list[str] | None = None) -> int:
    """Run the benchmark; print the table; write the JSON."""
    if getattr(args, 'render', ''):
        path = pathlib.Path(args.render)
        res = json.loads(path.read_text())
        res.update(headline(res, res.get('executor', 'events')))
        path.write_text(json.dumps(res, indent=2, default=float) + '\n')
        print(table(res))
        return 0
    if getattr(args, 'merge', ''):
        return merge([pathlib.Path(x) for x in args.merge.split(',') if x],
                     pathlib.Path(args.out), args.executor)
    check_device(args.device)
    s = _settings(args)
    envs = [e for e in args.envs.split(',') if e] or list(TRAIN_ENVS)
    sections = [x for x in (args.only or ','.join(SECTIONS)).split(',') if x]
    bad = [x for x in sections if x not in SECTIONS]
    if bad:
        print(f'error: --only {args.only!r}: unknown section(s) {", ".join(map(repr, bad))}; '
              f'allowed: {", ".join(SECTIONS)}', file=sys.stderr)
        raise SystemExit(2)
    sb3_sections = [x for x in sections if x in ('replay', 'train')]
    if sb3_sections:
        check_sb3(f'ued-ros bench (sections {",".join(sb3_sections)})')
    tag = args.host_tag or H.host_tag(args.device)
    out_path = pathlib.Path(args.out) if args.out else H.REPO / 'results' / 'bench' / f'{tag}.json'
    res: dict[str, Any] = {
        'command': shlex.join(command or sys.argv),
        'host_tag': tag, 'machine': H.machine_info(args.device), 'settings': s,
        'executor': args.executor, 'code_commit': H.code_commit(),
        'started': time.strftime('%Y-%m-%dT%H:%M:%S%z'),
        'load_start': H.loadavg()}
    t0 = time.monotonic()

    def save() -> None:
        # After every section: a run stopped later keeps what it measured so far.
        res.update(headline(res, args.executor))
        out_path.parent.mkdir(parents=True, exist_ok=True)
        out_path.write_text(json.dumps(res, indent=2, default=float) + '\n')

    with tempfile.TemporaryDirectory(prefix='ued_bench_') as tmpdir:
        tmp = pathlib.Path(tmpdir)
        if 'replay' in sections:
            H.log('replay bytes')
            res['replay'] = H.run_worker('replay', {'env': 'Humanoid-v5', 'capacity': 10**6})
            save()
        if 'roofline' in sections:
            res['roofline'] = bench_roofline(s, args.device, envs)
            save()
        if 'breakdown' in sections:
            res['breakdown'] = BD.bench_breakdown(BD.settings(args.quick), args.device,
                                                  args.executor, tmp, _graph_overrides,
                                                  ENV_DIMS)
            save()
        if 'rtt' in sections:
            res['rtt'] = bench_rtt(s, args.device, 'HalfCheetah-v5', tmp)
            save()
        if 'collect' in sections:
            res['collect'] = bench_collect(s, args.device, args.executor, 'HalfCheetah-v5', tmp)
            save()
        if 'train' in sections:
            res['train'] = bench_train(s, args.device, args.executor, envs, tmp)
            save()
        if 'simulators' in sections:
            res['simulators'] = K.bench_simulators(K.settings(args.quick, args.repeats),
                                                   args.device, args.executor, tmp)
    res['seconds'] = time.monotonic() - t0
    res['load_end'] = H.loadavg()
    res.update(headline(res, args.executor))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(res, indent=2, default=float) + '\n')
    print(table(res))
    print(f'\nload average start {res["load_start"]} end {res["load_end"]}; '
          f'{res["seconds"]:.0f} s; wrote {out_path}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
