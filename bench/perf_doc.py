"""Write docs/PERFORMANCE.md from the benchmark JSON files (no figure is typed by hand).

    .venv/bin/python bench/perf_doc.py [--perf results/bench/X.json] [--e2e ...] [--out ...]

Defaults: the newest ``results/bench/<host>.json`` perf result that has a ``breakdown``
section, the newest ``results/bench/study_e2e_*.json`` and, when given, a ``--before`` perf or
breakdown result of the starting code (its breakdown is printed beside the new one).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from typing import Any

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import _harness as H  # noqa: E402
import breakdown as BD  # noqa: E402
import perf  # noqa: E402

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
.venv/bin/python bench/perf_doc.py             # regenerate this page
```
"""

WHAT = """## What changed for speed (issue 18)

- **numpy BLAS threads follow `sac.torch_threads`** (`core/sac/fused.limit_blas_threads`,
  threadpoolctl). The numpy actor's products on many env slots ran in OpenBLAS's default pool
  (one spinning thread per core) against the simulator process; the parts rows
  "policy: acting" before and after show the difference at 16 slots.
- **One-sample normaliser updates** skip `np.mean`/`np.var` (exact same statistics).
- **`sac.update_threads`**: torch threads for an update phase of several updates (the `cpu`
  and `paper` schedules), for a machine where the simulator's core idles during the phase.
  Default 0 (= `torch_threads`): with two runs per two cores (the study's `--jobs 2`) no core
  idles, and on a shared machine a second thread only adds contention.
- **Breakdown section** (`bench/breakdown.py`): the update split by network and phase, the
  real node code of one lockstep round split by part, and the graph's measured round minus
  both (executor, DDS transport, wake-ups); `--parts-only` measures the in-process parts of
  any code version (the before/after table above).
- **Not silent**: a fused Adam that is configured but unavailable, or a missing threadpoolctl,
  is logged and listed in `SACAgent.fallbacks` (counted as `fallbacks` in `policy_stats`).
- **Bench hygiene**: ROS domains 10-19 by default (80-89 lay inside the test suite's 20-99),
  the JSON is written after every section, `--merge` joins parallel section runs,
  `bench/study_e2e.py` runs the study scale's command from two source trees interleaved.

## Not reached, and why (read with the tables above)

- **Update / roofline.** The matmuls alone, timed with the update's own shapes and layouts,
  already take most of the roofline budget (column "GEMMs alone"), and the same update code
  on 8-unit networks (the framework floor: Python, dispatch, replay sampling, normalisers,
  Adam) costs more than the remaining headroom by itself. Closing the gap needs fewer
  kernels rather than faster ones: e.g. one compiled graph of the whole update with the
  optimiser steps (inductor's C++ backend), which was not built in this change; the
  hand-written fused update stays the default and the autograd update the reference.
- **Graph / in-process, graph / SB3, collection / SyncVectorEnv.** Only the per CPU-second
  ratios say anything on a machine this loaded, and of them only graph / in-process reaches
  its target, and that one is optimistic: the in-process learner of the committed run (bench
  of 415ab98) computed value scores at every episode end, which the DR graph's policy node
  does not (fixed in the bench since; not re-measured). The graph residual row (graph round
  minus the parts timed in one process) is noise under this load: parts timed in-process
  under preemption can exceed the graph's measured round, so it goes negative. None of the
  node hot paths was rewritten here (the policy node's stream logic is being moved into
  `core/lockstep.py` in parallel work).
"""


def _newest(pattern: str, need: str = '') -> 'pathlib.Path | None':
    paths = sorted(BENCH.glob(pattern), key=lambda p: p.stat().st_mtime, reverse=True)
    for p in paths:
        if p.name.startswith(('learning_', 'simulators_', 'study_e2e_')) and \
                not pattern.startswith('study_e2e_'):
            continue
        if not need or need in json.loads(p.read_text()):
            return p
    return None


def _f(x: Any, nd: int = 2) -> str:
    return perf._fmt(x, nd)


def targets(res: dict[str, Any]) -> str:
    """Issue 18's table: each headline ratio, its target and whether it is met."""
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
    loads = [x for part in res.get('parts', [res]) for key in ('load_start', 'load_end')
             for x in (part.get(key) or [])[:1]]
    if loads and max(loads) > cores:
        lines += ['', f'**The wall-clock ratios of this run are not valid comparisons.** The '
                  f'1-minute load average reached {max(loads):.0f} on {cores} cores (other '
                  'work on the machine). Under such a load the scheduler gives each runnable '
                  'process about one share, so the graph (four processes) gets several times '
                  'the CPU of Stable-Baselines3 or the in-process learner (one process each) '
                  'and its wall-clock "advantage" is the scheduler\'s, not the code\'s. Read '
                  'the per CPU-second column (all processes of each program summed); its '
                  'figures are affected far less, but cache and memory contention under the '
                  'load still inflate every CPU time.']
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
    for kind, by in res['summary'].items():
        if 'after_vs_before_steps_per_s' in by:
            lines.append(f'- {kind.replace("_", " ")}: after / before mean steps/s '
                         f'{_f(by["after_vs_before_steps_per_s"])} (before '
                         f'{_f(by["before"]["mean_steps_per_s"], 1)}, after '
                         f'{_f(by["after"]["mean_steps_per_s"], 1)}); per CPU-second '
                         f'{_f(by.get("after_vs_before_steps_per_cpu_s"))}')
    return '\n'.join(lines)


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
           before_path: 'pathlib.Path | None') -> str:
    """The page."""
    m = res['machine']

    def rel(p: pathlib.Path) -> pathlib.Path:
        p = p.resolve()
        return p.relative_to(H.REPO) if p.is_relative_to(H.REPO) else p

    out = [INTRO, f'## Targets of issue 18 (one `bench` run: [{rel(path)}](../{rel(path)}))', '',
           f'Measured on {m["cpu"]}, {m["cores"]} cores, torch {m["torch"]}, started '
           f'{res["started"]}, load average at start {res.get("load_start")} and end '
           f'{res.get("load_end")} (the machine was shared with other work), command '
           f'`{res["command"]}`.', '', targets(res), '', '### All rows of that run', '',
           perf.table(res), '', '### The update and its roofline', '', roofline(res), '']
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
    elif before and before.get('envs') and res.get('breakdown'):
        out += [f'## The parts before and after (before: [{rel(before_path)}]'
                f'(../{rel(before_path)}), the code at `{before.get("commit", "?")}` measured by '
                f'`bench/breakdown.py --parts-only`, started {before["started"]}, load '
                f'{before.get("load_before")} to {before.get("load_after")}; after: the '
                'breakdown section above)', '',
                'CPU milliseconds of the same instrumented calls (in-process: no graph, so '
                'less of the shared machine\'s load is in them than in a graph run; still, '
                'compare differences of a few percent with care).',
                BD.parts_table(parts_of(res), before), '']
    if e2e_res:
        out += [f'## End to end ([{rel(e2e_path)}](../{rel(e2e_path)}))', '', e2e(e2e_res), '']
    out += [WHAT]
    return '\n'.join(out)


def main(argv: 'list[str] | None' = None) -> int:
    """Render and write the page."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--perf', default='')
    p.add_argument('--before', default='')
    p.add_argument('--e2e', default='')
    p.add_argument('--out', default=str(H.REPO / 'docs' / 'PERFORMANCE.md'))
    a = p.parse_args(argv)
    path = pathlib.Path(a.perf) if a.perf else _newest('*.json', 'breakdown')
    if path is None:
        raise SystemExit('no perf result with a breakdown section under results/bench/')
    e2e_path = pathlib.Path(a.e2e) if a.e2e else _newest('study_e2e_*.json')
    before_path = pathlib.Path(a.before) if a.before else None
    res = json.loads(path.read_text())
    page = render(res, path, json.loads(e2e_path.read_text()) if e2e_path else None, e2e_path,
                  json.loads(before_path.read_text()) if before_path else None, before_path)
    pathlib.Path(a.out).write_text(page)
    print(f'wrote {a.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
