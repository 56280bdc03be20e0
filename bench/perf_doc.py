"""Write docs/PERFORMANCE.md from the benchmark JSON files (no figure is typed by hand).

    .venv/bin/python bench/perf_doc.py [--perf results/bench/X.json] [--e2e ...] [--out ...]

Defaults: the newest ``results/bench/<host>.json`` perf result that has a ``breakdown``
section, the newest ``results/bench/study_e2e_*.json`` and, when given, a ``--before`` perf or
breakdown result of the starting code (its breakdown is printed beside the new one; default: the
newest ``results/bench/parts_before_*.json``). "Newest" is the run's own ``started`` time.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _harness as H  # noqa: E402
import breakdown as BD  # noqa: E402
import perf  # noqa: E402
import phase_threads as PT  # noqa: E402

BENCH = H.REPO / 'results' / 'bench'

INTRO = """# Performance

Every figure on this page is generated from the JSON files under `results/bench/` by
`bench/perf_doc.py` (rerun it after a benchmark; do not edit the tables by hand). How the
benchmark measures (rotated order, ratios taken within one round, CPU-second rates beside
wall-clock rates) is in [bench/README.md](../bench/README.md).

```bash
.venv/bin/pip install -r requirements-bench.txt
.venv/bin/ued-ros bench                        # full run (about an hour on 2 shared cores)
.venv/bin/ued-ros bench --quick                # minutes
.venv/bin/ued-ros bench --only breakdown       # where a training step's time goes
.venv/bin/python bench/study_e2e.py --before /path/to/old/worktree --steps 50000
.venv/bin/python bench/update_threads.py        # 1 vs 2 update threads beside a light load
.venv/bin/python bench/critic_threads.py        # critic_threads 1 vs 2 in the graph; SB3 threads
.venv/bin/python bench/phase_threads.py         # update_threads 0 vs 2: one run, two at once
.venv/bin/python bench/phase_threads.py --threads 0,-1   # 0 vs auto (-1)
.venv/bin/python bench/perf_doc.py             # regenerate this page
```
"""

AUTO_NOTE = """With `update_threads: -1` the policy logs each change of the threads its phases run at,
with the probe's milliseconds per update at each thread count and the matmul screen's ratio
(more / base threads; tens on shared cores, below 1 on free ones); `train/update_threads` in
`policy_stats` is the latest phase's average. What auto gives up against a fixed number: the
first updates of every phase run at one thread to time the reference, and a probe in a noisy
moment keeps that phase at one thread. The ratios here and those of the fixed 2 in the
section above are each against `update_threads: 0` in their own run (different code, other
hours of this shared machine): read them side by side, not as one measurement."""

ROUNDS_NOTE = """At one update per env step (the `small` scale, the README's main job) the
calls are too short to be phases: auto plans windows of 500 calls instead (the same
reference, idle-core check, screen, probe and guard), each call timed to the start of the
next, so a call's time is the whole lockstep round (the simulator steps on the other core
while the policy updates), judged by medians (a pause before a call is not a slow round).
A second thread shortens such a round less than it shortens a phase's update (the policy
logs 0.8-0.9 of the round at 1 thread where it gains): about 1.5 ms of the round is not the
update, the simulator's step shares the second core, and a window whose probe gains less
than 10 % stays at one thread. The gain for one run is smaller than the spread between
rounds here; what the table shows is that two runs at once lose nothing measurable."""

WHAT = """## What changed for speed (issue 18)

- **numpy BLAS threads follow `sac.torch_threads`** (`core/sac/fused.limit_blas_threads`,
  threadpoolctl). The numpy actor's products on many env slots ran in OpenBLAS's default pool
  (one spinning thread per core) against the simulator process; the parts rows
  "policy: acting" before and after show the difference at 16 slots.
- **One-sample normaliser updates** skip `np.mean`/`np.var` (exact same statistics).
- **`sac.update_threads`**: torch threads for an update phase of several updates (the `cpu`,
  `hop` and `paper` schedules). 0 = `torch_threads` (1); the default is -1 (auto, the next
  item). A fixed second thread is faster
  only on a core nothing else wakes on (the section "Two update threads on two cores"). In
  the update phase of one run the simulator idles and the other nodes hardly wake, and 2
  threads shorten the run; two runs at once on two cores (a study's `--jobs 2`) compete for
  every core and are several times slower (the section "Two update threads in update
  phases"). `ued-ros sweep` warns, naming the values, when its parallel runs' update threads
  outnumber the cores.
- **`sac.update_threads: -1`** (auto, `core/sac/phase_threads.py`): each update phase times
  its first updates at `torch_threads`, checks that the cores more threads need were idle
  meanwhile (`/proc/stat`: a probe times this process only, and a thread that takes another
  run's core can look faster here while that run slows down) and, with a few milliseconds of
  the update's main matmul, that more threads are not slower (shared cores), probes whole
  updates at up to 4
  threads, runs the rest of the phase at the faster and falls back as soon as the cores
  become shared. It gains most of the second thread for one run and loses nothing measurable
  for two runs at once (the section "Update threads chosen per phase"). A run must not
  depend on the machine's load: the fused update runs its narrow products (weight gradients
  of fewer than 16 rows, whose sum over the batch this torch's MKL split across 2 threads:
  HalfCheetah's 6-row head gradient differed in its last bits until then) at one thread, and
  before auto first runs more threads the agent compares two whole updates of its shapes at
  both thread counts; where they differ, or its screen matmul does, auto turns itself off and
  says so in `SACAgent.fallbacks` (`test/unit/test_sac_phase_threads.py`). The default. At one
  update per env step (the `small` scale, the README's main job) the same plan runs over
  windows of 500 update calls, each timed as the whole lockstep round it is in (the section
  "Update threads at one update per env step"). The main bench's rows (the targets above)
  pin `update_threads: 0`: one update thread, as the in-process learner and SB3 at 1 thread
  beside them.
- **`sac.critic_threads`**: 2 runs the twin critics' passes of the fused update on two
  threads (Q2's on a helper thread; torch releases the GIL inside every op), bit-identical to
  1. Default 1: the gain in the graph is small and varies from run to run (the section "The
  twin critics on two threads in the graph"), and a study's `--jobs 2` puts a second run on
  the core the helper would use. For one run on an otherwise idle machine, try 2.
- **Thin matmuls** (`core/sac/fused._MLP`, from the roofline section's time of each GEMM
  shape alone, `gemm_shapes_ms`): a one-unit output layer as a matrix-vector product and its
  input gradient as a broadcast product, the weight gradient of a first layer narrower than
  its output as `x^T dz` (transposed into `.grad`), the narrow action columns of the critic
  input as a contiguous copy; products of fewer than 16 output rows at one thread (their
  bits would depend on the threads). "GEMMs alone" in the limits table is what is left.
- **Breakdown section** (`bench/breakdown.py`): the update split by network and phase, the
  real node code of one lockstep round split by part, and the graph's measured round minus
  both (executor, DDS transport, wake-ups); `--parts-only` measures the in-process parts of
  any code version (compare two versions measured side by side, on a quiet machine).
- **Not silent**: a fused Adam that is configured but unavailable, or a missing threadpoolctl,
  is logged and listed in `SACAgent.fallbacks` (counted as `fallbacks` in `policy_stats`).
- **Bench hygiene**: ROS domains 10-19 by default (80-89 lay inside the test suite's 20-99),
  the JSON is written after every section, `--merge` joins parallel section runs,
  `bench/study_e2e.py` runs the study scale's command from two source trees interleaved.

## Not reached, and why (read with the tables above)

- **Update / roofline.** On one thread, the matmuls alone, timed with the update's own
  shapes and layouts (column "GEMMs alone"), already take nearly all of the roofline budget
  that the target allows, and the same update code on 8-unit networks (the framework floor:
  Python, dispatch, replay sampling, normalisers, Adam) costs several times the headroom
  left. The table "How far the unmet targets are from this machine's limits" adds to the
  GEMMs only what the arithmetic itself needs (elementwise passes over the activations, the
  optimiser steps): where that alone passes the target, no update that makes them as passes
  of their own over memory reaches it here. The target would need GEMMs faster than this
  CPU's own square-matmul rate, or fewer kernels than the update has GEMMs (elementwise work
  fused into them). The thin GEMMs are laid out as this CPU's BLAS runs them
  fastest (`core/sac/fused._MLP`); what is left of their excess is in the table. A
  `torch.compile` of the update (inductor, CPU) was measured two sessions ago at 0.78-0.89
  of eager autograd, against the fused update's ratio in the table, with about a minute of
  compile: not pursued. The hand-written fused update stays the default and the autograd
  update the reference.
- **Graph / SB3.** The graph's training rate is at the in-process learner's (the graph /
  in-process row), so the remaining gap to SB3 is the learner itself, mostly the update
  above: a 2x needs an update at about half of SB3's cost per step, environment included.
  The last columns of the limits table give graph / SB3 with the update at its target: the
  second target stands or falls with the first. And the baseline of that row is SB3 on one
  torch thread: SB3 at torch's default (one thread per core) uses the second core for its
  update and is faster (the note under the targets table), so against it the graph is
  further from 2x than the row says.
- **Graph residual row.** Wall clock, the graph's round is shorter than the sum of its parts
  timed in one process (negative residual): with one update per step the policy node
  updates while the simulator steps the next state on the other core, so the two overlap.
  The CPU column (all processes summed) is the overhead: executor, DDS, wake-ups.
- **Collection at one slot.** One env per lockstep round pays a DDS round trip (see the
  round-trip table) per MuJoCo step, which SyncVectorEnv does not; at 16 slots the round's
  cost is shared and the target is met.
"""


def _newest(pattern: str, need: str = '') -> 'pathlib.Path | None':
    """The result file matching ``pattern`` whose run started last (its own ``started`` field,
    not the file's mtime, so that a fresh clone renders the same page)."""
    found = []
    for p in BENCH.glob(pattern):
        other = [x for x in ('learning_', 'simulators_', 'study_e2e_', 'update_threads_',
                             'parts_', 'critic_threads_', 'phase_threads_auto_',
                             'phase_threads_', 'round_threads_') if p.name.startswith(x)
                 and not pattern.startswith(x)]
        if other:
            continue
        res = json.loads(p.read_text())
        if not need or need in res:
            found.append((str(res.get('started') or ''), p.name, p))
    return max(found)[2] if found else None


def _f(x: Any, nd: int = 2) -> str:
    return perf._fmt(x, nd)


def _max_load(res: dict[str, Any]) -> float:
    """The highest 1-minute load average around the sections the targets come from: the
    start of a run (or of its parts), the breakdown and every training round, and the end
    of a run without a simulators section. (That section runs last and runs more processes
    than cores by design: K simulators beside the policy. Its own load says nothing of other
    work on the machine during the targets' sections.)"""
    loads = []
    for part in res.get('parts', [res]):
        keys = ('load_start',) if part.get('simulators') else ('load_start', 'load_end')
        sections = [part, part.get('breakdown') or {},
                    *(r for t in (part.get('train') or {}).values() for r in t.get('rounds', []))]
        loads += [x for sec in sections for key in (*keys, 'load_before', 'load_after')
                  for x in (sec.get(key) or [])[:1]]
    return max(loads, default=0.0)


def update_threads(res: dict[str, Any]) -> str:
    """bench/update_threads.py: ms per update at 1 and 2 threads, alone and beside a waker."""
    m, conds = res['machine'], res['conditions']
    twins = any(k.startswith('twins=2 ') for k in conds)  # results since sac.critic_threads
    lines = [f'`bench/update_threads.py` on {m["cpu"]} ({m["cores"]} cores), code '
             f'`{res.get("code_commit", "?")}`, started {res["started"]}, load '
             f'{res.get("load_start")} to {res.get("load_end")}: blocks of {res["block"]} fused '
             f'updates (Hopper dimensions, batch 256, 2x256), medians of {res["rounds"]} '
             'rotated rounds, beside a second process that wakes periodically and computes '
             '(the pattern of the graph\'s other processes: the simulator, executors, DDS).', '',
             '| condition | 1 thread: ms per update (wall) | 2 threads: ms per update (wall) | '
             '2 threads / 1 thread (wall) | CPU-ms per update, 1 / 2 threads |'
             + (' twin critics on 2 threads: ms (wall) | twins / 1 thread (wall) | twins: '
                'CPU-ms |' if twins else ''),
             '|---|---|---|---|---|' + ('---|---|---|' if twins else '')]
    for where in dict.fromkeys(k.split(' ', 1)[1] for k in conds):
        one, two = conds[f'threads=1 {where}'], conds[f'threads=2 {where}']
        row = (f'| {where} | {_f(one["wall_ms_median"])} | {_f(two["wall_ms_median"])} | '
               f'{_f(two["wall_ms_median"] / one["wall_ms_median"])} | '
               f'{_f(one["cpu_ms_median"])} / {_f(two["cpu_ms_median"])} |')
        if twins:
            tw = conds[f'twins=2 {where}']
            row += (f' {_f(tw["wall_ms_median"])} | '
                    f'{_f(tw["wall_ms_median"] / one["wall_ms_median"])} | '
                    f'{_f(tw["cpu_ms_median"])} |')
        lines.append(row)
    lines += ['', 'A parallel region ends with its slowest thread: when the other process takes '
              'the core of one of the two threads, the other thread waits at the barrier, '
              'spinning (its CPU time counts). One thread has no barrier to wait at. So the '
              'second thread\'s gain holds only on a core that nothing else wakes on: in the '
              'update phase of one run, where the simulator idles (the section "Two update '
              'threads in update phases"), but not for two runs on two cores (the study\'s '
              '`--jobs 2`): a fixed `sac.update_threads` above 1 is for one run alone; the '
              'default, -1, chooses per phase (the section "Update threads chosen per phase").']
    if twins:
        lines += ['', 'The twin critics on two threads (`sac.critic_threads: 2`, one torch '
                  'thread) meet 4 times per update and block rather than spin while they wait: '
                  'they cost less CPU than the second OpenMP thread and lose less beside the '
                  'load, but gain less alone (the Python between ops takes turns on the GIL, '
                  'and about a third of the update, the actor and the elementwise steps, stays '
                  'on one thread).']
    return '\n'.join(lines)


def critic_threads(res: dict[str, Any]) -> str:
    """bench/critic_threads.py: the graph at critic_threads 1 and 2, and SB3 at 1 and 2 threads."""
    m, med, r = res['machine'], res['steps_per_s_median'], res['ratios']
    n = {k: len(v) for k, v in res['samples'].items()}
    phase = ' '.join(res['phase_args'])
    lines = [f'`bench/critic_threads.py` on {m["cpu"]} ({m["cores"]} cores), code '
             f'`{res.get("code_commit", "?")}`, started {res["started"]}, load '
             f'{res.get("load_start")} to {res.get("load_end")}; medians of rotated rounds.'
             + (f' Note recorded with the result: {res["code_note"]}.' if res.get('code_note')
                else ''), '',
             '| condition | steps/s (median) | rounds |', '|---|---|---|']
    for k, v in med.items():
        lines.append(f'| {k} | {_f(v, 1)} | {n[k]} |')
    walls = {k: statistics.median(x['wall_s'] for x in v) for k, v in res['samples'].items()
             if k.startswith('phases')}
    lines += ['', f'Rows "graph": {res["rate_env"]} DR, `--scale small` (1 update per env step), '
              f'{_f(res["window_s"], 0)} s windows after learning starts, `update_threads` 0 '
              '(one update thread, as the main bench) unless the row names it; rows "sb3": '
              'Stable-Baselines3 SAC with the same hyperparameters in one process at 1 and 2 '
              'torch threads (2 is torch\'s default on this machine); rows "phases": '
              f'`ued-ros train {phase} --steps {res["phase_steps"]}` (1000 env steps, then 1000 '
              'updates while the simulator idles), wall seconds '
              + ', '.join(f'{_f(v, 1)} ({k})' for k, v in walls.items()) + '.', '',
              '| ratio | value |', '|---|---|']
    names = {'graph_twins_vs_one': 'graph, critic_threads 2 / 1 (1 update per step)',
             'phases_twins_vs_one': 'update phases, critic_threads 2 / 1',
             'sb3_two_vs_one_thread': 'SB3, 2 torch threads / 1',
             'graph_vs_sb3_1thread': 'graph (critic_threads 1) / SB3 at 1 thread',
             'graph_vs_sb3_2threads': 'graph (critic_threads 1) / SB3 at 2 threads',
             'graph_twins_vs_sb3_2threads': 'graph (critic_threads 2) / SB3 at 2 threads',
             'graph_auto_vs_one': 'graph, update_threads -1 (auto) / 0 (1 update per step)',
             'graph_auto_vs_sb3_1thread': 'graph (update_threads -1, auto) / SB3 at 1 thread',
             'graph_auto_vs_sb3_2threads': 'graph (update_threads -1, auto) / SB3 at 2 threads'}
    lines += [f'| {names.get(k, k)} | {_f(v)} |' for k, v in r.items()]
    return '\n'.join(lines)


def phase_threads(res: dict[str, Any]) -> str:
    """bench/phase_threads.py: update phases at each update_threads, one run and two."""
    m, wall, r = res['machine'], res['wall_s_median'], res['wall_ratios']
    rate = {k: statistics.median(x['steps_per_s'] for x in v) for k, v in res['samples'].items()}
    lines = [f'`bench/phase_threads.py` on {m["cpu"]} ({m["cores"]} cores), code '
             f'`{res.get("code_commit", "?")}`, started {res["started"]}, load '
             f'{res.get("load_start")} to {res.get("load_end")}: `ued-ros train '
             f'{" ".join(res["train_args"])} --steps {res["steps"]}` ('
             + ('one update per env step after the first 1000 steps: the README\'s main job, '
                'no update phases' if 'small' in res['train_args'] else
                '1000 env steps, then 1000 updates while the simulator idles')
             + '), medians of '
             f'{res["rounds"]} rotated rounds; "two runs at once" are seeds 0 and 1 started '
             'together, each in its own ROS domain (a sweep\'s `--jobs 2`), timed until both '
             'ended.' + (f' Note recorded with the result: {res["code_note"]}.'
                         if res.get('code_note') else ''), '',
             '| condition | wall s (median) | env steps/s, all runs (median) | rounds |',
             '|---|---|---|---|']
    for k, v in wall.items():
        lines.append(f'| {k} | {_f(v, 1)} | {_f(rate[k], 1)} | {len(res["samples"][k])} |')

    def ratio_name(key: str) -> str:  # one_run_2_vs_0, two_runs_auto_vs_0
        who, rest = key.split('_run_', 1) if key.startswith('one_') else key.split('_runs_', 1)
        t = rest.removesuffix('_vs_0')
        t = '-1 (auto)' if t == 'auto' else t
        return f'{"one run" if who == "one" else "two runs at once"}, update_threads {t} / 0'

    # Per round: each condition against update_threads 0 of the same round (rotated order).
    per_round = {PT.ratio_key(c, t): [
        a['wall_s'] / b['wall_s'] for a, b in zip(res['samples'][PT.condition(t, c)],
                                                  res['samples'][PT.condition(0, c)])]
        for c in (1, 2) for t in res.get('threads') or (0, 2) if t != 0}  # (older: 0, 2)
    lines += ['', '| wall-time ratio | value | per round |', '|---|---|---|']
    lines += [f'| {ratio_name(k)} | {_f(v)} | '
              f'{", ".join(_f(x) for x in per_round.get(k, []))} |' for k, v in r.items()]
    one, two = (rate[k] for k in wall if k.endswith('update_threads=0'))
    best_one = max(v for k, v in rate.items() if k.startswith('one run'))
    lines += ['', f'Env steps per second of all runs together: two runs at once at one thread '
              f'train {_f(two / one)}x as many as one run at one thread and {_f(two / best_one)}x '
              'as many as the faster single-run setting' + (
                  ': for a study (many runs) two runs at once at one thread each use the cores '
                  'best, and more update threads are for one run that should end sooner.'
                  if two > best_one else '.')]
    return '\n'.join(lines)


def targets(res: dict[str, Any], twins: 'dict | None' = None,
            twins_rel: str = '') -> str:
    """Issue 18's table: each headline ratio, its target and whether it is met; with the
    ``bench/critic_threads.py`` result ``twins``, what SB3 at 2 torch threads changes."""
    names = {
        'update_vs_roofline': 'SAC update (batch 256, 2x256) / FLOP roofline (CPU time)',
        'graph_vs_sb3': 'graph training steps/s / Stable-Baselines3 SAC',
        'graph_vs_inprocess': 'graph / the same learner in one process',
        'collect_vs_syncvec': 'collection / SyncVectorEnv (16 slots, random actions)',
        'replay_bytes_vs_sb3': 'replay bytes / SB3',
    }
    lines = ['| figure | wall clock | per CPU-second | target | met (wall / CPU) |',
             '|---|---|---|---|---|']
    for name, label in names.items():
        t, c = res.get('targets', {}).get(name, {}), res.get('targets_cpu', {}).get(name, {})
        met = lambda d: '-' if d.get('met') is None else 'yes' if d['met'] else 'no'  # noqa
        lines.append(f'| {label} | {_f(t.get("value"))} | {_f(c.get("value"))} | '
                     f'{t.get("target", "")} | {met(t)} / {met(c)} |')
    cores = res.get('machine', {}).get('cores') or 1
    if _max_load(res) > cores:
        lines += ['', f'**The wall-clock ratios of this run are not valid comparisons.** The '
                  f'1-minute load average reached {_max_load(res):.0f} on {cores} cores (other '
                  'work on the machine). Under such a load the scheduler gives each runnable '
                  'process about one share, so the graph (four processes) gets several times '
                  'the CPU of Stable-Baselines3 or the in-process learner (one process each) '
                  'and its wall-clock "advantage" is the scheduler\'s, not the code\'s. Read '
                  'the per CPU-second column (all processes of each program summed); its '
                  'figures are affected far less, but cache and memory contention under the '
                  'load still inflate every CPU time.']
    if twins:
        r = twins['ratios']
        auto = (f', {_f(r["graph_auto_vs_sb3_2threads"])} with the default '
                f'`sac.update_threads: -1` (auto; {_f(r["graph_auto_vs_sb3_1thread"])} against '
                'SB3 at 1 thread)' if 'graph_auto_vs_sb3_2threads' in r else '')
        lines += ['', f'The SB3 baseline above runs on 1 torch thread, and the graph on one '
                  f'update thread. At 2 threads (torch\'s '
                  f'default on this {twins["machine"]["cores"]}-core machine) SB3 trains '
                  f'{_f(r["sb3_two_vs_one_thread"])}x as fast, and graph / SB3 is '
                  f'{_f(r["graph_vs_sb3_2threads"])} ({_f(r["graph_twins_vs_sb3_2threads"])} '
                  f'with `sac.critic_threads: 2`{auto}), measured side by side in '
                  f'[{twins_rel}](../{twins_rel}) (section "The twin critics on two threads in '
                  'the graph").']
    return '\n'.join(lines)


def roofline(res: dict[str, Any]) -> str:
    """Update time, roofline, the autograd reference and the warm-up per env."""
    envs = res.get('roofline', {}).get('envs', {})
    if not envs:
        return ''
    lines = ['| env | update ms (CPU) | roofline ms | ratio | autograd ms | fused / autograd | '
             'GEMMs alone ms | framework floor ms | matmul GFLOP/s | first update ms '
             '(fused / autograd) |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for e, r in envs.items():
        first = (f'{_f(r["first_update_ms"], 1)} / {_f(r["first_update_ms_autograd"], 1)}'
                 if 'first_update_ms' in r else '-')
        lines.append(f'| {e} | {_f(r["update_ms"])} | {_f(r["roofline_ms"])} | '
                     f'{_f(r["update_vs_roofline"])} | {_f(r["update_ms_autograd"])} | '
                     f'{_f(r["fused_vs_autograd"])} | {_f(r["gemm_sum_ms"])} | '
                     f'{_f(r["framework_floor_ms"])} | {_f(r["matmul_gflops"], 1)} | {first} |')
    lines += ['', 'Warm-up: the first update of an agent builds the fused buffers and the Adam '
              'states; nothing is traced or compiled (no `torch.compile`), so there is no '
              'compile cost and no cache. The fused update is checked against the autograd '
              'reference by `test/unit/test_sac_fused.py` (one update: gradients and weights '
              'within rtol 1e-4, atol 1e-6; 20 updates in 4 configurations: weights within '
              'rtol 1e-4, atol 1e-5; batches with terminated and truncated rows, every '
              'network).']
    return '\n'.join(lines)


OPTIMISER_PARTS = ('critic Adam step', 'actor Adam step', 'alpha Adam step',
                   'target critics Polyak update')
"""The breakdown's update parts that are optimiser and target steps (memory-bound)."""


def limits(res: dict[str, Any], target: float = 1.15) -> str:
    """How far the two unmet targets are from what this machine's arithmetic allows."""
    envs = res.get('roofline', {}).get('envs', {})
    if not envs:
        return ''
    configs = res.get('breakdown', {}).get('configs', {})
    lines = ['| env | roofline ms | update / roofline | GEMMs alone / roofline | thin GEMMs '
             '(a side < 64): ms alone / at the matmul rate | GEMMs + activation-sized '
             'elementwise + optimiser steps / roofline | graph: round without its update, ms '
             f'| graph steps/s with the update at {target} x roofline | that / SB3 |',
             '|---|---|---|---|---|---|---|---|---|']
    for e, r in envs.items():
        roof = r['roofline_ms']
        thin = '-'
        if r.get('gemm_shapes_ms'):
            rate = r['matmul_gflops'] * 1e6  # FLOP per ms
            rows = [(c * ms, c * 2 * b * m * k * n / rate)
                    for (b, m, k, n, *_), c, ms in r['gemm_shapes_ms'] if min(m, k, n) < 64]
            thin = f'{_f(sum(a for a, _ in rows))} / {_f(sum(b for _, b in rows))}'
        parts = configs.get(f'{e}_x1', {}).get('update', {}).get('parts', {})
        floor = '-'
        if parts and 'breakdown_ms' in r:
            opt = sum(parts[k]['cpu_ms'] for k in OPTIMISER_PARTS if k in parts)
            floor = _f((r['gemm_sum_ms'] + r['breakdown_ms']['activation_sized_elementwise']
                        + opt) / roof)
        rest, proj, vs = [], [], []
        for rd in res.get('train', {}).get(e, {}).get('rounds', []):
            g, sb3 = rd.get('graph', {}), rd.get('sb3', {})
            if g.get('update_ms_last') and g.get('steps_per_s') and sb3.get('steps_per_s'):
                rest.append(1e3 / g['steps_per_s'] - g['update_ms_last'])
                proj.append(1e3 / (rest[-1] + target * roof))
                vs.append(proj[-1] / sb3['steps_per_s'])
        med = (lambda v: _f(statistics.median(v)) if v else '-')  # noqa: E731
        lines.append(f'| {e} | {_f(roof)} | {_f(r["update_vs_roofline"])} | '
                     f'{_f(r["gemm_sum_ms"] / roof)} | {thin} | {floor} | {med(rest)} | '
                     f'{med(proj)} | {med(vs)} |')
    lines += ['', 'Read from the same run. "GEMMs alone" times each matmul of one update alone, '
              'with its own shapes and layouts; "thin" are those with a side under 64 (first '
              'layers, heads, one-unit outputs), which run far below the square-matmul rate. '
              'The next column adds what the arithmetic needs beside them and no Python or '
              'dispatch cost: the activation-sized elementwise ops counted in one update times '
              'the cost of one, and the optimiser and target steps timed in the breakdown. '
              f'Where it exceeds {target}, the update target is out of reach on this CPU in '
              'fp32 (the numeric contract: the autograd reference to float rounding) for any '
              'update that makes its elementwise passes and optimiser steps as passes of their '
              'own over memory, as eager torch does (only kernels fused into the GEMMs, a '
              'BLAS of its own, could go below); under it, what is left is dispatch and '
              'Python. The last columns '
              'take the graph\'s round without its update from each round of the training rows '
              '(1000 / steps/s minus the update\'s median ms in the graph), add an update at '
              f'{target} x roofline, and divide by SB3\'s rate of that round (medians over '
              'rounds): graph / SB3 if the update target were met.']
    return '\n'.join(lines)


def e2e(res: dict[str, Any]) -> str:
    """The study-scale runs: wall time and steps/s, before and after, alone and two at once."""
    m = res['machine']
    lines = [f'Study-scale run (the command `ued-ros sweep --scale study` gives Hopper-v5 DR, '
             f'scaled to {res["steps"]} steps), code before (`{res["before_commit"]}`) and after '
             f'(`{res["after_commit"]}`), interleaved ({res.get("plan", "")} plan) on '
             f'{m["cpu"]} ({m["cores"]} cores), started {res["started"]}. "load" is the '
             '1-minute load average sampled every 5 s while the batch ran (other users of the '
             'machine included).', '',
             '| # | configuration | code | seed | wall s | steps/s | batch CPU s | '
             'steps per CPU-s (batch) | load during (mean) |',
             '|---|---|---|---|---|---|---|---|---|']
    for i, b in enumerate(res['batches'], 1):
        load = b.get('load1_during', {}).get('mean')
        cpu = b.get('batch_cpu_s')
        per_cpu = sum(r['steps'] for r in b['runs']) / cpu if cpu else None
        for r in b['runs']:
            lines.append(f'| {i} | {b["kind"].replace("_", " ")} | {r["label"]} | {r["seed"]} | '
                         f'{_f(r["wall_s"], 0)} | {_f(r["steps_per_s"], 1)} | {_f(cpu, 0)} | '
                         f'{_f(per_cpu, 1)} | '
                         f'{_f(load, 1) if load is not None else b["load_before"]} |')
    lines.append('')
    if res.get('code_note'):
        lines += [f'Note recorded with the result: {res["code_note"]}.', '']
    moved = sorted({f'{r["label"]} `{r["commit"]}`' for b in res['batches'] for r in b['runs']
                    if r.get('commit') and r['commit'] != res[f'{r["label"]}_commit']})
    if moved:
        lines += [f'Runs whose tree had moved on since the start: {", ".join(moved)} '
                  '(the code each run started with).', '']
    for kind, by in res['summary'].items():
        if 'after_vs_before_steps_per_s' in by:
            lines.append(f'- {kind.replace("_", " ")}: after / before mean steps/s '
                         f'{_f(by["after_vs_before_steps_per_s"])} (before '
                         f'{_f(by["before"]["mean_steps_per_s"], 1)}, after '
                         f'{_f(by["after"]["mean_steps_per_s"], 1)}); per CPU-second '
                         f'{_f(by.get("after_vs_before_steps_per_cpu_s"))}')
    walls = [r['wall_s'] for b in res['batches'] for r in b['runs'] if r.get('wall_s')]
    if walls and res['steps'] < 50_000:
        lines += ['', f'**A short run:** {res["steps"]} steps (the issue\'s figure is at 50,000), '
                  'so start-up and evaluations are a larger share of each run, and the driver '
                  f'reads each wall time to within 5 s (of {_f(min(walls), 0)}-'
                  f'{_f(max(walls), 0)} s), so ratios of two runs within about '
                  f'{_f(1000 / min(walls), 0)} % of 1 are not a difference.']
    # A run keeps about one process runnable, so a batch's own load is its number of runs;
    # only load above that is other work on the machine.
    extra = [(b['load1_during']['mean'] - len(b['runs']), b['load1_during']['mean'])
             for b in res['batches'] if (b.get('load1_during') or {}).get('mean') is not None]
    if extra and max(x for x, _ in extra) > 0.5:
        loads = [mean for _, mean in extra]
        lines += ['', f'**A shared machine:** the 1-minute load averaged {_f(min(loads), 1)} to '
                  f'{_f(max(loads), 1)} over the batches, up to {_f(max(x for x, _ in extra), 1)} '
                  'above what the batch\'s own runs make, so batches waited for other work, and '
                  'by different amounts (each batch ran at another time). Its wall-clock and '
                  'steps/s ratios measure that load as much as the code; the per-CPU-second '
                  'ratios are the ones to read, and the comparison needs a rerun on a quiet '
                  'machine.']
    return '\n'.join(lines)


def parts_runs() -> str:
    """A row per ``parts_*.json`` result and env (by start time): its code, load and totals,
    and the largest spread between runs of the same recorded commit, so that the noise is on
    the page beside the table."""
    runs = [(json.loads(q.read_text()), q) for q in BENCH.glob('parts_*.json')]
    rows = ['Every parts result under results/bench/ (ms CPU: the update, instrumented loop; '
            'the node code of one round at 1 and 16 slots, uninstrumented):', '',
            '| file | code | started | load before / after | env | update | round x1 | '
            'round x16 |', '|---|---|---|---|---|---|---|---|']
    groups: dict[tuple[str, str, str], list[float]] = {}
    for r, q in sorted(runs, key=lambda t: str(t[0].get('started'))):
        for env, e in r['envs'].items():
            vals = {'update': e['update'].get('total_cpu_ms'),
                    **{f'round x{n}': (e['step'].get(n) or {}).get('uninstrumented_cpu_ms')
                       for n in ('1', '16')}}
            rows.append(f'| {q.name} | `{str(r.get("commit", "?"))[:7]}` | {r["started"]} | '
                        f'{(r.get("load_before") or ["?"])[0]} / '
                        f'{(r.get("load_after") or ["?"])[0]} | {env} | '
                        f'{_f(vals["update"], 2)} | {_f(vals["round x1"], 3)} | '
                        f'{_f(vals["round x16"], 3)} |')
            for k, v in vals.items():
                if v:
                    groups.setdefault((str(r.get('commit')), env, k), []).append(v)
    spread = [(max(v) / min(v) - 1, g) for g, v in groups.items() if len(v) > 1]
    if spread:
        worst, (commit, env, k) = max(spread)
        rows += ['', f'Runs of the same code differ by up to {worst * 100:.0f} % here ({env}, '
                 f'{k}, code `{commit[:7]}`): a difference between before and after smaller '
                 'than that is not one.']
    return '\n'.join(rows)


def parts_of(res: dict[str, Any]) -> dict[str, Any]:
    """A perf result's breakdown section in the layout of ``breakdown.bench_parts``."""
    if 'envs' in res and 'breakdown' not in res:
        return res
    envs: dict[str, Any] = {}
    for c in res.get('breakdown', {}).get('configs', {}).values():
        e = envs.setdefault(c['env'], {'update': c['update'], 'step': {}})
        e['step'][str(c['num_envs'])] = c['step']
    return {'envs': envs, 'started': res.get('started'), 'load_before':
            res.get('breakdown', {}).get('load_before')}


def render(res: dict[str, Any], path: pathlib.Path, e2e_res: 'dict | None',
           e2e_path: 'pathlib.Path | None', before: 'dict | None',
           before_path: 'pathlib.Path | None',
           threads_path: 'pathlib.Path | None' = None,
           after_path: 'pathlib.Path | None' = None,
           twins_path: 'pathlib.Path | None' = None,
           phases_path: 'pathlib.Path | None' = None,
           auto_path: 'pathlib.Path | None' = None,
           rounds_path: 'pathlib.Path | None' = None) -> str:
    """The page. ``after_path``: a ``--parts-only`` result of the new code to set beside
    ``before`` (measured with it, side by side); without it the after column is ``res``'s
    breakdown section."""
    m = res['machine']

    def rel(p: pathlib.Path) -> pathlib.Path:
        p = p.resolve()
        return p.relative_to(H.REPO) if p.is_relative_to(H.REPO) else p

    shared = _max_load(res) > (m.get('cores') or 1)
    commit = res.get('code_commit')
    out = [INTRO, f'## Targets of issue 18 (one `bench` run: [{rel(path)}](../{rel(path)}))', '',
           f'Measured on {m["cpu"]}, {m["cores"]} cores, torch {m["torch"]}, started '
           f'{res["started"]}, load average at start {res.get("load_start")} and end '
           f'{res.get("load_end")} ('
           + ('the machine was shared with other work' if shared else
              f'the highest 1-minute load around the sections of the targets, {_max_load(res)},'
              ' is below the core count: a quiet machine'
              + ('; the load at the end is the simulators section\'s own K simulators'
                 if res.get('simulators') and (res.get('load_end') or [0])[0] > m['cores']
                 else '')) + '), '
           + (f'code `{commit}`, ' if commit else '') + f'command `{res["command"]}`.'
           + (f' Note recorded with the result: {res["code_note"]}.' if res.get('code_note')
              else ''), '',
           targets(res, json.loads(twins_path.read_text()) if twins_path else None,
                   str(rel(twins_path)) if twins_path else ''), '',
           '### All rows of that run', '',
           perf.table({k: v for k, v in res.items() if k != 'breakdown'}), '',
           '### The update and its roofline', '', roofline(res), '',
           "### How far the unmet targets are from this machine's limits", '', limits(res),
           '']
    if res.get('breakdown'):
        out += ['## Where a training step goes (after)', '',
                'Milliseconds per lockstep round (all slots; the update rows are per round: '
                'one update per env step). "wall" and "CPU" are the two clocks around the '
                'same calls; the last row is the graph measured as it runs.', '',
                BD.table(res['breakdown']), '']
    if before and before.get('breakdown'):
        out += [f'## Where a training step went (before: [{rel(before_path)}]'
                f'(../{rel(before_path)}), started {before["started"]}, load '
                f'{before.get("load_start")})', '', BD.table(before['breakdown']), '']
    elif before and before.get('envs') and (res.get('breakdown') or after_path):
        def which(r: dict[str, Any], path: pathlib.Path) -> str:
            return (f'[{rel(path)}](../{rel(path)}), the code at `{r.get("commit", "?")}`, '
                    f'started {r["started"]}, load {r.get("load_before")} to '
                    f'{r.get("load_after")}')

        after = json.loads(after_path.read_text()) if after_path else parts_of(res)
        out += [f'## The parts before and after (`bench/breakdown.py --parts-only`; before: '
                + which(before, before_path) + '; after: '
                + (which(after, after_path) if after_path else 'the breakdown section above')
                + ')', '',
                'CPU milliseconds of the same instrumented calls (in-process: no graph, so '
                'less of the machine\'s other load is in them than in a graph run; still, '
                'compare differences of a few percent with care).',
                BD.parts_table(after, before), '', parts_runs(), '']
    if e2e_res:
        out += [f'## End to end ([{rel(e2e_path)}](../{rel(e2e_path)}))', '', e2e(e2e_res), '']
        earlier = sorted(((json.loads(q.read_text()), q) for q in BENCH.glob('study_e2e_*.json')
                          if q.resolve() != e2e_path.resolve()),
                         key=lambda t: str(t[0].get('started') or ''))
        if earlier:
            out += ['Other end-to-end results: ' + '; '.join(
                f'[{rel(q)}](../{rel(q)}) ({r["steps"]} steps, {r.get("plan", "")} plan, '
                f'started {r["started"]})' for r, q in earlier) + '.', '']
    def section(title: str, path: 'pathlib.Path | None', body: Any, *after: str) -> list[str]:
        """A section rendered from one result file (none when there is no such file)."""
        if path is None:
            return []
        return [f'## {title} ([{rel(path)}](../{rel(path)}))', '',
                body(json.loads(path.read_text())), '', *after]

    out += section('Two update threads on two cores', threads_path, update_threads)
    out += section('The twin critics on two threads in the graph', twins_path, critic_threads)
    out += section('Two update threads in update phases', phases_path, phase_threads)
    out += section('Update threads chosen per phase: `update_threads: -1`', auto_path,
                   phase_threads, AUTO_NOTE, '')
    out += section('Update threads at one update per env step: `update_threads: -1`',
                   rounds_path, phase_threads, ROUNDS_NOTE, '')
    out += [WHAT]
    return '\n'.join(out)


def main(argv: 'list[str] | None' = None) -> int:
    """Render and write the page."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--perf', default='')
    p.add_argument('--before', default='')
    p.add_argument('--after', default='', help='--parts-only result of the new code')
    p.add_argument('--e2e', default='')
    p.add_argument('--out', default=str(H.REPO / 'docs' / 'PERFORMANCE.md'))
    a = p.parse_args(argv)
    path = pathlib.Path(a.perf) if a.perf else _newest('*.json', 'breakdown')
    if path is None:
        raise SystemExit('no perf result with a breakdown section under results/bench/')
    e2e_path = pathlib.Path(a.e2e) if a.e2e else _newest('study_e2e_*.json')
    before_path = pathlib.Path(a.before) if a.before else _newest('parts_before_*.json')
    res = json.loads(path.read_text())
    page = render(res, path, json.loads(e2e_path.read_text()) if e2e_path else None, e2e_path,
                  json.loads(before_path.read_text()) if before_path else None, before_path,
                  _newest('update_threads_*.json'),
                  pathlib.Path(a.after) if a.after else _newest('parts_after_*.json'),
                  _newest('critic_threads_*.json'), _newest('phase_threads_*.json'),
                  _newest('phase_threads_auto_*.json'), _newest('round_threads_auto_*.json'))
    pathlib.Path(a.out).write_text(page)
    print(f'wrote {a.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
