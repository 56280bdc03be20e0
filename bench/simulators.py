"""K simulator processes per student: collection and training steps/s for K = 1, 2, 4.

    .venv/bin/python bench/perf.py --only simulators [--quick]     # or: ued-ros bench ...

One ``ued-ros train --simulators K --num-envs N`` graph per configuration (simulator k serves
N slots of its own, the one policy all K x N), measured side by side and in rotated order
(K = 1 2 4, then 2 4 1, ...) so that a shared machine's load hits every K alike:

* collection: random warm-up actions, no gradient updates (env steps/s over all slots);
* training: one gradient update per env step after ``learning_starts`` (as ``perf.py``'s
  training rows);
* the per-step cost of a stream: two more collection runs with K = 1 at 1 and N slots. CPU
  seconds (all processes) per lockstep round are ``a + b * slots``: ``a`` is what one stream
  costs per step whatever its slots (message conversion, DDS both ways, the policy's state
  handling and act call, the simulator's callback), ``b`` what each slot adds (MuJoCo step,
  per-slot bookkeeping and network rows).
"""

from __future__ import annotations

import pathlib
import time
from typing import Any

import _harness as H

ENV = 'HalfCheetah-v5'


class KGraphRun(H.GraphRun):
    """A ``ued-ros train`` graph with ``simulators`` simulator processes per student."""

    def __init__(self, env_id: str, *, simulators: int, **kwargs: Any) -> None:
        super().__init__(env_id, **kwargs)
        self.simulators = simulators

    def command(self) -> list[str]:
        """``ued-ros train ... --simulators K``."""
        return super().command() + ['--simulators', str(self.simulators)]


def settings(quick: bool, repeats: int = 0) -> dict[str, Any]:
    """Window lengths and configurations (``--quick``: one round, short windows)."""
    return {'ks': [1, 2, 4], 'slots': 4, 'repeats': repeats or (1 if quick else 2),
            'collect_window_s': 8.0 if quick else 15.0,
            'train_window_s': 10.0 if quick else 25.0,
            'learning_starts': 1000, 'skip_updates': 20}


def _overrides(device: str, executor: str) -> list[str]:
    return ['policy.eval_interval=0', 'policy.checkpoint_every=1000000000',
            'policy.stats_period_s=0.5', f'policy.sac.device={device}',
            *(f'{n}.executor={executor}' for n in ('simulator', 'policy'))]


def _one(kind: str, k: int, slots: int, s: dict[str, Any], device: str, executor: str,
         tmp: pathlib.Path, env_id: str) -> dict[str, Any]:
    """Rates of one graph: ``kind`` collect (no updates) or train (one update per step)."""
    if kind == 'collect':
        extra = [f'policy.sac.learning_starts={10**9}']
        start, window = (lambda x: x.get('steps', 0) >= 200 * k * slots), s['collect_window_s']
    else:
        extra = [f'policy.sac.learning_starts={s["learning_starts"]}']
        start, window = (lambda x: x.get('updates', 0) >= s['skip_updates']), s['train_window_s']
    run = KGraphRun(env_id, simulators=k, num_envs=slots,
                    workdir=tmp / f'k{k}_{kind}_{slots}_{time.monotonic_ns()}',
                    overrides=_overrides(device, executor) + extra)
    run.run(H.window_done(start, window), timeout_s=window + 240)
    try:
        out = H.rate(run.samples, start)
    except RuntimeError as exc:
        raise RuntimeError(f'{exc}\n{run.tail()}') from None
    total = k * slots
    out.update(simulators=k, slots_per_simulator=slots, slots=total,
               # One lockstep round of one stream = `slots` env steps.
               cpu_ms_per_round=(1e3 * out['cpu_s'] / (out['window_steps'] / slots)
                                 if out['window_steps'] else None))
    return out


def bench_simulators(s: dict[str, Any], device: str, executor: str, tmp: pathlib.Path,
                     env_id: str = ENV) -> dict[str, Any]:
    """Collection and training steps/s for every K of ``s['ks']``, rotated order per round."""
    rounds = []
    n = s['slots']
    for r in range(s['repeats']):
        shift = r % len(s['ks'])
        ks = s['ks'][shift:] + s['ks'][:shift]
        configs = ([('collect', k, n) for k in ks] + [('collect', 1, 1)]
                   + [('train', k, n) for k in ks])
        row: dict[str, Any] = {'load_before': H.loadavg()}
        for kind, k, slots in configs:
            H.log(f'simulators {env_id} round {r + 1}/{s["repeats"]}: {kind} K={k} x {slots} '
                  'slots')
            row[f'{kind}_k{k}_n{slots}'] = res = _one(kind, k, slots, s, device, executor, tmp,
                                                      env_id)
            H.log(f'  {res["steps_per_s"]:.0f} env steps/s, {res["steps_per_cpu_s"] or 0:.0f} '
                  f'per CPU-s, {res["cpu_ms_per_round"] or 0:.2f} CPU-ms per stream step')
        c1 = row['collect_k1_n1']['cpu_ms_per_round']
        cn = row[f'collect_k1_n{n}']['cpu_ms_per_round']
        if c1 and cn and n > 1:
            per_slot = (cn - c1) / (n - 1)
            row['stream_cpu_ms_per_step'] = c1 - per_slot
            row['slot_cpu_ms_per_step'] = per_slot
        row['load_after'] = H.loadavg()
        rounds.append(row)
    out: dict[str, Any] = {'env': env_id, 'slots_per_simulator': n, 'ks': s['ks'],
                           'rounds': rounds}
    for kind in ('collect', 'train'):
        for k in s['ks']:
            key = f'{kind}_k{k}_n{n}'
            out[f'{key}_steps_per_s'] = H.summary([x[key]['steps_per_s'] for x in rounds])
            out[f'{key}_steps_per_cpu_s'] = H.summary([x[key]['steps_per_cpu_s']
                                                       for x in rounds])
            base = [x[f'{kind}_k1_n{n}']['steps_per_s'] for x in rounds]
            out[f'{key}_vs_k1'] = H.summary([x[key]['steps_per_s'] / b
                                             for x, b in zip(rounds, base)])
    for key in ('stream_cpu_ms_per_step', 'slot_cpu_ms_per_step'):
        out[key] = H.summary([x.get(key) for x in rounds])
    return out


def table(res: dict[str, Any]) -> str:
    """Markdown table: steps/s per K (median [min-max] over rounds), speed-up over K = 1."""
    def rng(summ: dict[str, Any], nd: int = 0) -> str:
        if not summ or summ.get('median') is None:
            return '-'
        m = f'{summ["median"]:.{nd}f}'
        return m if summ['n'] == 1 else f'{m} [{summ["min"]:.{nd}f}-{summ["max"]:.{nd}f}]'

    n = res['slots_per_simulator']
    lines = [f'| {res["env"]}, {n} slots per simulator | K | slots | env steps/s | vs K = 1 | '
             'steps per CPU-s |', '|---|---|---|---|---|---|']
    for kind, what in (('collect', 'collection (no updates)'),
                       ('train', 'training (1 update / step)')):
        for k in res['ks']:
            key = f'{kind}_k{k}_n{n}'
            lines.append(f'| {what} | {k} | {k * n} | {rng(res[f"{key}_steps_per_s"])} | '
                         f'{rng(res[f"{key}_vs_k1"], 2)} | '
                         f'{rng(res[f"{key}_steps_per_cpu_s"])} |')
    out = '\n'.join(lines)
    if res['stream_cpu_ms_per_step'].get('n'):
        out += (f'\n\nper-step cost of a stream (CPU of all processes per lockstep round, '
                f'K = 1 at 1 and {n} slots): {rng(res["stream_cpu_ms_per_step"], 3)} ms + '
                f'{rng(res["slot_cpu_ms_per_step"], 3)} ms per slot')
    return out
