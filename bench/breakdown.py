"""Where one training step's wall and CPU time go: the update per network, and the graph's step.

    .venv/bin/python bench/perf.py --only breakdown [--quick]     # or: ued-ros bench ...

Two parts, each measured in a fresh process, for HalfCheetah-v5 and Humanoid-v5 at 1 and 16
env slots:

* ``update``: one SAC gradient update (batch 256, 2x256, ``update_impl`` as configured) split
  into replay sampling, the normalisers, the forward and backward pass of every network
  (actor, target critics, critics), the three Adam steps, the Polyak update and the numpy actor
  copy, timed with wall and CPU clocks around the real calls (exclusive times: a nested call
  is not counted twice);
* ``step``: one lockstep round of the real node code, a :class:`SimulatorNode` and a
  :class:`PolicyNode` built in this process and called directly (``_on_action`` ->
  ``_on_state`` -> ...) with publishers that keep the message instead of sending it: MuJoCo
  (``mj_step``), the env wrappers around it, message conversion both ways (state and action,
  building and reading), DDS serialisation of both messages (``rclpy.serialization``, what
  ``publish`` and ``take`` run), acting, replay insertion, normalisers, the policy's per-slot
  episode bookkeeping and the rest of each callback;
* the graph itself (``ued-ros train`` processes, DR teacher, one update per env step) at the
  same configurations: its measured wall and CPU time per lockstep round minus the parts above
  is the executor, DDS transport (wake-ups, shared memory, discovery traffic) and
  inter-process scheduling overhead: ``graph residual``.

Per round means per lockstep round of all slots (one StateBatch, one ActionBatch); the update
rows are per gradient update (one per env step: 16 per round at 16 slots).
"""

from __future__ import annotations

import collections
import pathlib
import time
from typing import Any, Callable

import _harness as H

ENVS = ('HalfCheetah-v5', 'Humanoid-v5')
SLOTS = (1, 16)


# ------------------------------------------------------------------------------ timing
class Timer:
    """Exclusive wall and CPU seconds per label of wrapped calls (nested calls subtracted)."""

    def __init__(self) -> None:
        self.wall: collections.Counter = collections.Counter()
        self.cpu: collections.Counter = collections.Counter()
        self.calls: collections.Counter = collections.Counter()
        self._stack: list[list[float]] = []  # per open call: [child wall, child cpu]

    def wrap(self, fn: Callable, label: 'str | Callable[..., str]') -> Callable:
        """``fn`` timed under ``label`` (or ``label(*args, **kwargs)``)."""
        wall, cpu = time.perf_counter, time.process_time
        stack = self._stack

        def timed(*args, **kwargs):
            name = label(*args, **kwargs) if callable(label) else label
            stack.append([0.0, 0.0])
            w0, c0 = wall(), cpu()
            try:
                return fn(*args, **kwargs)
            finally:
                dw, dc = wall() - w0, cpu() - c0
                child = stack.pop()
                self.wall[name] += dw - child[0]
                self.cpu[name] += dc - child[1]
                self.calls[name] += 1
                if stack:
                    stack[-1][0] += dw
                    stack[-1][1] += dc

        return timed

    def patch(self, owner: Any, name: str, label: 'str | Callable[..., str]') -> None:
        """Replace ``owner.name`` with its timed version."""
        setattr(owner, name, self.wrap(getattr(owner, name), label))

    def reset(self) -> None:
        """Forget what was timed so far (after a warm-up)."""
        self.wall.clear()
        self.cpu.clear()
        self.calls.clear()

    def table(self, per: int) -> dict[str, dict[str, float]]:
        """``{label: {wall_ms, cpu_ms, calls}}`` per ``per`` units (rounds or updates)."""
        return {k: {'wall_ms': 1e3 * self.wall[k] / per, 'cpu_ms': 1e3 * self.cpu[k] / per,
                    'calls': self.calls[k] / per} for k in self.wall}


# ------------------------------------------------------------------------------ update split
def instrument_update(agent: Any, timer: Timer) -> None:
    """Time the parts of ``agent.update`` (fused or autograd) under readable labels."""
    import ued_ros.core.sac.agent as agent_mod

    timer.patch(agent.replay, 'sample', 'replay sampling')
    timer.patch(agent, '_prepare', 'normalisers (obs, reward) + unit actions')
    timer.patch(agent.numpy_actor, 'sync', 'numpy actor copy')
    polyak = agent_mod.lerp_all_
    agent_mod.lerp_all_ = timer.wrap(polyak, 'target critics Polyak update')
    timer.patch(agent, 'update', 'other (losses as floats, loop, Python)')
    if agent.config.update_impl != 'fused':
        timer.patch(agent, '_autograd_update', 'autograd update (forward + backward + Adam)')
        for name, opt in (('critic', agent.critic_opt), ('actor', agent.actor_opt),
                          ('alpha', agent.alpha_opt)):
            if opt is not None:
                timer.patch(opt, 'step', f'{name} Adam step')
        return
    if agent.config.critic_threads != 1:
        # The timer's call stack is one thread's: the twins' jobs must run on the caller.
        raise ValueError(f'instrument_update: critic_threads = {agent.config.critic_threads}; '
                         'allowed: 1 (the breakdown times one thread)')
    agent.update(1)  # builds the fused buffers, which are instrumented below
    f = agent._fused
    phase = {'now': '', 'samples': 0}

    def in_phase(name: str, fn: Callable) -> Callable:
        def run(*args, **kwargs):
            phase.update(now=name, samples=0)
            return fn(*args, **kwargs)

        return run

    def policy_label(*args: Any) -> str:
        # critic_loss samples twice: the target's s' first, then the actor loss's s.
        phase['samples'] += 1
        return ('actor forward (target, s\')' if phase['samples'] == 1
                else 'actor forward (s)')

    for name in ('critic_loss', 'critic_step', 'actor_loss', 'actor_step'):
        setattr(f, name, in_phase(name, getattr(f, name)))
    timer.patch(f, '_policy', policy_label)
    for c in f.critics:
        c.forward = timer.wrap(c.forward, lambda x, weights=None: (
            'target critics forward' if weights is not None else
            'critics forward (critic loss)' if phase['now'] == 'critic_loss' else
            'critics forward (actor loss)'))
        c.backward = timer.wrap(c.backward, lambda *a, weight_grads, **k: (
            'critics backward (weights)' if weight_grads else
            'critics backward (action input, actor loss)'))
    timer.patch(f.trunk, 'backward', 'actor backward (trunk)')
    timer.patch(f, 'critic_adam', 'critic Adam step')
    timer.patch(f, 'actor_adam', 'actor Adam step')
    if f.alpha_adam is not None:
        timer.patch(f, 'alpha_adam', 'alpha Adam step')
    for name, label in (('critic_loss', 'critic loss elementwise (target, MSE)'),
                        ('critic_step', 'critic step rest'),
                        ('actor_loss', 'actor loss elementwise (min Q, log pi)'),
                        ('actor_step', 'actor backward (heads, tanh, log std)')):
        timer.patch(f, name, label)


def update_split(a: dict[str, Any]) -> dict[str, Any]:
    """Worker: the update of a filled agent (batch 256, 2x256) split by :class:`Timer`."""
    import _workers as W

    W._torch_setup(a.get('threads', 1))
    obs_dim, act_dim = a['dims']
    agent = W._filled_agent(obs_dim, act_dim, a, **a.get('config', {}))
    timer = Timer()
    instrument_update(agent, timer)
    agent.update(10)
    timer.reset()
    n = int(a.get('updates', 60))
    w0, c0 = time.perf_counter(), time.process_time()
    agent.update(n)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    parts = timer.table(n)
    return {'update_impl': agent.config.update_impl, 'updates': n,
            'total_wall_ms': 1e3 * wall / n, 'total_cpu_ms': 1e3 * cpu / n, 'parts': parts}


# ------------------------------------------------------------------------------ node step split
class _Keep:
    """A publisher that stamps the run id and keeps the message (the node code is unchanged)."""

    def __init__(self, guard: Any) -> None:
        self.guard, self.msg = guard, None

    def publish(self, msg: Any) -> None:
        self.msg = self.guard.stamp(msg)

    def get_subscription_count(self) -> int:
        return 1


def node_step(a: dict[str, Any]) -> dict[str, Any]:
    """Worker: lockstep rounds of the real simulator and policy node code, in this process.

    The policy acts with its (untrained) policy and runs no updates (those are
    :func:`update_split`); episodes end and reset as in training (levels: the default one).
    """
    import _workers as W

    W._torch_setup(a.get('threads', 1))
    import mujoco
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.serialization import deserialize_message, serialize_message
    from ued_ros_msgs.msg import ActionBatch, StateBatch

    import ued_ros.ros.policy_node as pn
    from ued_ros.ros.policy_node import PolicyNode
    from ued_ros.ros.simulator_node import SimulatorNode

    env_id, n = a['env'], int(a['num_envs'])
    rounds = int(a.get('rounds', 300))
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(a['domain']),
               args=['--ros-args', '--log-level', 'warn'])
    common = dict(context=ctx, namespace='/ued/protagonist', start_parameter_services=False)
    sim = SimulatorNode(**common, parameter_overrides=[
        Parameter('env', value=env_id), Parameter('num_envs', value=n),
        Parameter('initial_level_timeout_s', value=1e9)])
    pol = PolicyNode(**common, parameter_overrides=[
        Parameter('env', value=env_id), Parameter('num_envs', value=n),
        Parameter('score_episodes', value=False), Parameter('eval_interval', value=0),
        Parameter('checkpoint_every', value=10**9), Parameter('sac.learning_starts', value=0),
        Parameter('sac.updates_per_interval', value=0),
        Parameter('sac.buffer_size', value=200_000)])
    try:
        state_out, action_out = _Keep(sim.run), _Keep(pol.run)
        sim.state_pub = state_out
        pol.action_pub = pol.action_pubs[0] = action_out
        t = Timer()
        t.patch(pol, '_on_state', 'policy: state callback, rest (Python)')
        t.patch(pol, '_transitions', 'policy: transitions, rest (Python)')
        pn.as_array = t.wrap(pn.as_array, 'policy: state message -> arrays')
        t.patch(pol.agent, 'act', 'policy: acting (numpy actor)')
        t.patch(pol.agent, 'act_with_log_prob', 'policy: acting (numpy actor)')
        t.patch(pol.agent, 'observe', 'policy: observe, rest')
        t.patch(pol.agent.replay, 'add_batch', 'policy: replay insertion')
        t.patch(pol.agent.obs_norm, 'update', 'policy: normalisers')
        t.patch(pol.agent.reward_norm, 'update', 'policy: normalisers')
        t.patch(pol.book, 'step', 'policy: episode bookkeeping (per slot)')
        t.patch(pol, '_after_step', 'policy: schedule checks')
        t.patch(pol, '_ActionBatch', 'policy: action -> message')
        t.patch(sim, '_on_action', 'simulator: action callback, rest (Python)')
        t.patch(sim.slots, 'step', 'simulator: env wrappers (gymnasium, levels, EnvSlots)')
        mj_step = mujoco.mj_step
        mujoco.mj_step = t.wrap(mj_step, 'simulator: MuJoCo mj_step')
        t.patch(sim, '_publish_state', 'simulator: state -> message')
        t.patch(sim, '_publish_episode', 'simulator: episode results, level requests')
        t.patch(sim, '_request_level', 'simulator: episode results, level requests')
        ser = t.wrap(serialize_message, 'DDS serialisation (both messages, both ends)')
        de = t.wrap(deserialize_message, 'DDS serialisation (both messages, both ends)')
        sim._start()

        def one_round() -> None:
            state = deserialize_message(serialize_message(state_out.msg), StateBatch)
            pol._on_state(state)
            action = deserialize_message(serialize_message(action_out.msg), ActionBatch)
            sim._on_action(action)

        def timed_round() -> None:
            state = de(ser(state_out.msg), StateBatch)
            pol._on_state(state)
            action = de(ser(action_out.msg), ActionBatch)
            sim._on_action(action)

        for _ in range(30):
            one_round()
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(rounds):
            one_round()
        plain = (time.perf_counter() - w0) / rounds, (time.process_time() - c0) / rounds
        t.reset()
        for _ in range(rounds):
            timed_round()
        mujoco.mj_step = mj_step
        return {'env': env_id, 'num_envs': n, 'rounds': rounds, 'parts': t.table(rounds),
                'uninstrumented_wall_ms': 1e3 * plain[0], 'uninstrumented_cpu_ms': 1e3 * plain[1]}
    finally:
        sim.close()
        pol.close()
        sim.destroy_node()
        pol.destroy_node()
        rclpy.shutdown(context=ctx)


# ------------------------------------------------------------------------------ perf section
def _graph_round(env_id: str, n: int, s: dict[str, Any], device: str, executor: str,
                 tmp: pathlib.Path, overrides: Callable[[str, str], list[str]]
                 ) -> dict[str, Any]:
    run = H.GraphRun(env_id, num_envs=n, workdir=tmp / f'bd_{env_id}_{n}_{time.monotonic_ns()}',
                     overrides=overrides(device, executor) + [
                         f'policy.sac.learning_starts={s["learning_starts"]}'])
    run.run(H.window_done(lambda x: x.get('updates', 0) >= s['skip_updates'], s['window_s']),
            timeout_s=s['window_s'] + 300)
    try:
        return H.rate(run.samples, lambda x: x.get('updates', 0) >= s['skip_updates'])
    except RuntimeError as exc:
        raise RuntimeError(f'{exc}\n{run.tail()}') from None


def settings(quick: bool) -> dict[str, Any]:
    """Rounds and windows of the section."""
    return {'rounds': 150 if quick else 400, 'updates': 30 if quick else 80,
            'window_s': 10.0 if quick else 20.0, 'learning_starts': 1000, 'skip_updates': 20,
            'envs': list(ENVS), 'slots': list(SLOTS)}


def bench_breakdown(s: dict[str, Any], device: str, executor: str, tmp: pathlib.Path,
                    overrides: Callable[[str, str], list[str]],
                    dims: dict[str, tuple[int, int]]) -> dict[str, Any]:
    """The section: update split, node step split and graph residual per env and slot count.

    ``overrides(device, executor)``: the ``--set`` overrides of a graph run (perf.py's);
    ``dims``: (obs_dim, act_dim) per env.
    """
    out: dict[str, Any] = {'settings': s, 'load_before': H.loadavg(), 'configs': {}}
    for env_id in s['envs']:
        H.log(f'breakdown {env_id}: update split')
        upd = H.run_worker('update_split', {'dims': dims[env_id], 'device': device,
                                            'updates': s['updates'], 'learning_starts': 0})
        for n in s['slots']:
            H.log(f'breakdown {env_id} x{n}: node step split, then the graph')
            step = H.run_worker('node_step', {'env': env_id, 'num_envs': n,
                                              'rounds': s['rounds'], 'device': device,
                                              'domain': H.next_domain()})
            graph = _graph_round(env_id, n, s, device, executor, tmp, overrides)
            out['configs'][f'{env_id}_x{n}'] = compose(env_id, n, upd, step, graph)
    out['load_after'] = H.loadavg()
    return out


def compose(env_id: str, n: int, upd: dict[str, Any], step: dict[str, Any],
            graph: dict[str, Any]) -> dict[str, Any]:
    """One configuration's rows (ms per lockstep round): parts, update, graph residual."""
    rows: dict[str, dict[str, float]] = {}
    for k, v in step['parts'].items():
        rows[k] = {'wall_ms': v['wall_ms'], 'cpu_ms': v['cpu_ms']}
    ups = graph['updates_per_s'] / graph['steps_per_s'] * n if graph['steps_per_s'] else n
    for k, v in upd['parts'].items():
        rows[f'update: {k}'] = {'wall_ms': v['wall_ms'] * ups, 'cpu_ms': v['cpu_ms'] * ups}
    rounds_per_s = graph['steps_per_s'] / n
    g_wall = 1e3 / rounds_per_s
    g_cpu = 1e3 * graph['cpu_s'] / (graph['window_steps'] / n) if graph.get('cpu_s') else None
    parts_wall = sum(r['wall_ms'] for r in rows.values())
    parts_cpu = sum(r['cpu_ms'] for r in rows.values())
    rows['graph residual: executor, DDS transport, wake-ups, other processes'] = {
        'wall_ms': g_wall - parts_wall, 'cpu_ms': (g_cpu - parts_cpu) if g_cpu else None}
    return {'env': env_id, 'num_envs': n, 'updates_per_round': ups,
            'graph_round_wall_ms': g_wall, 'graph_round_cpu_ms': g_cpu,
            'graph_steps_per_s': graph['steps_per_s'], 'parts_wall_ms': parts_wall,
            'parts_cpu_ms': parts_cpu, 'update_total_cpu_ms': upd['total_cpu_ms'],
            'update_total_wall_ms': upd['total_wall_ms'], 'update_impl': upd['update_impl'],
            'node_step_uninstrumented_cpu_ms': step['uninstrumented_cpu_ms'],
            'rows': rows, 'update': upd, 'step': step, 'graph': graph}


def table(res: dict[str, Any]) -> str:
    """Markdown: one column pair (wall, CPU ms per lockstep round) per configuration."""
    cfgs = res.get('configs', {})
    if not cfgs:
        return ''
    keys: list[str] = []
    for c in cfgs.values():
        keys += [k for k in c['rows'] if k not in keys]
    head = '| ms per lockstep round | ' + ' | '.join(
        f'{c["env"].split("-")[0]} x{c["num_envs"]} wall | CPU' for c in cfgs.values()) + ' |'
    lines = [head, '|---|' + '---|---|' * len(cfgs)]

    def f(x: 'float | None') -> str:
        return '-' if x is None else f'{x:.3f}'

    for k in keys:
        cells = []
        for c in cfgs.values():
            r = c['rows'].get(k)
            cells += [f(r['wall_ms']), f(r['cpu_ms'])] if r else ['-', '-']
        lines.append(f'| {k} | ' + ' | '.join(cells) + ' |')
    lines.append('| **graph, measured (steps/s)** | ' + ' | '.join(
        f'**{f(c["graph_round_wall_ms"])}** ({c["graph_steps_per_s"]:.1f}) | '
        f'**{f(c["graph_round_cpu_ms"])}**' for c in cfgs.values()) + ' |')
    return '\n'.join(lines)


# ------------------------------------------------------------------------------ parts only
def bench_parts(s: dict[str, Any], device: str, dims: dict[str, tuple[int, int]]
                ) -> dict[str, Any]:
    """The in-process parts only (update split, node step split; no graph runs).

    CPU-time figures of the code itself, for comparing two versions of the code (run this file
    from each source tree) with less of the shared machine's load in them than a graph run.
    """
    out: dict[str, Any] = {'settings': s, 'load_before': H.loadavg(), 'machine':
                           H.machine_info(device), 'started': time.strftime('%Y-%m-%dT%H:%M:%S%z'),
                           'envs': {}}
    for env_id in s['envs']:
        H.log(f'parts {env_id}: update split')
        e = out['envs'][env_id] = {'update': H.run_worker('update_split', {
            'dims': dims[env_id], 'device': device, 'updates': s['updates'],
            'learning_starts': 0}), 'step': {}}
        for n in s['slots']:
            H.log(f'parts {env_id} x{n}: node step split')
            e['step'][str(n)] = H.run_worker('node_step', {
                'env': env_id, 'num_envs': n, 'rounds': s['rounds'], 'device': device,
                'domain': H.next_domain()})
    out['load_after'] = H.loadavg()
    return out


def parts_table(after: dict[str, Any], before: dict[str, Any]) -> str:
    """Markdown: CPU ms of every part, before and after, per env and slot count."""
    lines = []
    for env_id, a in after['envs'].items():
        b = before['envs'].get(env_id)
        if b is None:
            continue
        cols = [('update', None)] + [('step', n) for n in a['step']]
        for kind, n in cols:
            pa = a[kind]['parts'] if n is None else a[kind][n]['parts']
            pb = b[kind]['parts'] if n is None else b[kind].get(n, {}).get('parts', {})
            what = ('one SAC update (ms CPU per update)' if n is None else
                    f'one lockstep round of the node code, {n} slot(s) (ms CPU per round)')
            lines += ['', f'**{env_id}, {what}**', '', '| part | before | after |',
                      '|---|---|---|']
            for k in list(dict.fromkeys([*pb, *pa])):
                f = lambda d: f'{d[k]["cpu_ms"]:.3f}' if k in d else '-'  # noqa: E731
                lines.append(f'| {k} | {f(pb)} | {f(pa)} |')
            ta = a[kind]['total_cpu_ms'] if n is None else a[kind][n]['uninstrumented_cpu_ms']
            tb = (b[kind]['total_cpu_ms'] if n is None else
                  b[kind].get(n, {}).get('uninstrumented_cpu_ms'))
            how = 'instrumented loop' if n is None else 'uninstrumented'
            lines.append(f'| **total** ({how}) | **{tb:.3f}** | **{ta:.3f}** |'
                         if tb is not None else '')
    return '\n'.join(lines)


def main(argv: 'list[str] | None' = None) -> int:
    """``python bench/breakdown.py --parts-only --out X.json [--quick]``."""
    import argparse
    import json
    import sys

    p = argparse.ArgumentParser(description='in-process parts of the breakdown, one version')
    p.add_argument('--parts-only', action='store_true', required=True)
    p.add_argument('--quick', action='store_true')
    p.add_argument('--device', default='cpu')
    p.add_argument('--out', required=True)
    a = p.parse_args(argv)
    import perf

    res = bench_parts(settings(a.quick), a.device, perf.ENV_DIMS)
    res['command'] = ' '.join([sys.executable, *sys.argv])
    res['commit'] = H.code_commit()
    pathlib.Path(a.out).write_text(json.dumps(res, indent=2, default=float) + '\n')
    H.log(f'wrote {a.out}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
