"""Single-process measurements of the benchmark, each run in its own fresh Python process.

``python bench/_workers.py NAME 'JSON-ARGS'`` runs worker ``NAME`` and prints one line
``RESULT <json>`` at the end. A fresh process per measurement keeps torch's thread pool,
the allocator and the replay memory of one measurement out of the next. Every worker sets one
torch thread (as the graph's nodes do, ``sac.torch_threads: 1``) unless told otherwise.

Workers:
  inprocess   the ued_ros learner (EnvSlots + SACAgent, episode value scores as the policy node
              computes them) in one loop without ROS: training or collection-only steps/s
  sb3         Stable-Baselines3 SAC with the same hyperparameters: training steps/s
  sb3_learn   the same SB3 SAC for a fixed budget, then a deterministic evaluation
  syncvec     gymnasium SyncVectorEnv collection (random or numpy-policy actions): steps/s
  roofline    SAC update time against matmul throughput measured in the same process
  replay      replay bytes of ued_ros and SB3 buffers, by formula and by instantiation
  update_split  one SAC update split by network and phase (bench/breakdown.py)
  node_step   one lockstep round of the real simulator + policy node code, split by part
"""

from __future__ import annotations

import collections
import json
import math
import os
import statistics
import sys
import time
from typing import Any, Callable

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if REPO not in sys.path:
    sys.path.insert(0, REPO)

# SAC hyperparameters shared by every learner of the benchmark (the paper's Table 2 network and
# optimiser, CleanRL's update-every-step schedule as in params/scales/small.yaml).
SAC_HPARAMS = dict(hidden=(256, 256), lr=3e-4, batch_size=256, buffer_size=1_000_000,
                   gamma=0.99, tau=0.005, init_alpha=1.0)


def _torch_setup(threads: int):
    import torch

    torch.set_num_threads(int(threads))
    return torch


def _sync(device: str) -> None:
    if device.startswith('cuda'):
        import torch

        torch.cuda.synchronize()


# ----------------------------------------------------------------------------------- ued_ros
def _sac_config(a: dict[str, Any]):
    from ued_ros.core.sac import SACConfig

    h = SAC_HPARAMS
    return SACConfig(hidden_sizes=tuple(h['hidden']), actor_lr=h['lr'], critic_lr=h['lr'],
                     alpha_lr=h['lr'], batch_size=h['batch_size'],
                     buffer_size=int(a.get('buffer_size', h['buffer_size'])), gamma=h['gamma'],
                     tau=h['tau'], init_alpha=h['init_alpha'],
                     learning_starts=int(a['learning_starts']), update_interval=1,
                     updates_per_interval=int(a.get('updates_per_interval', 1)),
                     torch_threads=int(a.get('threads', 1)), device=a.get('device', 'cpu'),
                     # The bench's learner at its torch threads (0): update_threads -1, the
                     # default, would time and choose them (bench/phase_threads.py measures it).
                     update_threads=int(a.get('update_threads', 0)),
                     seed=int(a.get('seed', 0)))


def inprocess(a: dict[str, Any]) -> dict[str, Any]:
    """The same learner the policy node drives, stepped in one loop without ROS.

    Order per step as in the graph: the step result arrives, the transition is stored, due
    updates run, then the next action is chosen. With ``score_episodes`` (default false, as
    the policy node of a DR run) V(s) of every finished episode's states is computed for the
    PLR scores, as the policy node of a PLR run does. (Results measured with the bench of
    commit 415ab98 or older always computed them: they charge the in-process learner for work
    the DR graph does not do.) The window starts
    once ``skip_updates`` updates ran (training) or ``skip_steps`` steps passed (collection).
    """
    _torch_setup(a.get('threads', 1))
    from ued_ros.core.envs import EnvSlots
    from ued_ros.core.sac import SACAgent
    from ued_ros.core.scores import episode_scores

    n = int(a.get('num_envs', 1))
    slots = EnvSlots(a['env'], n, seed=int(a.get('seed', 0)),
                     max_episode_steps=a.get('max_episode_steps') or None)
    cfg = _sac_config(a)
    agent = SACAgent(slots.obs_dim, slots.action_low, slots.action_high, cfg, num_slots=n)
    training = cfg.updates_per_interval > 0
    # As the policy node: value scores only for teachers that read them (the graph of the
    # benchmark runs DR, whose policy node has score_episodes false).
    score = bool(a.get('score_episodes', False))
    skip_updates = int(a.get('skip_updates', 20))
    skip_steps = int(a.get('skip_steps', 200))
    window_s = float(a['window_s'])
    deadline = time.monotonic() + float(a.get('timeout_s', 600))
    res = slots.reset_all()
    obs = res.obs
    ep_obs: list[list[np.ndarray]] = [[o] for o in obs]
    ep_rew: list[list[float]] = [[] for _ in range(n)]
    steps = updates = 0
    t0 = s0 = u0 = None
    update_s = 0.0
    t_start = time.monotonic()
    while time.monotonic() < deadline:
        actions = agent.act(obs, random=agent.in_warmup).astype(np.float32)
        res = slots.step(actions)
        due = agent.observe(obs, actions, res.reward, res.final_obs, res.terminated,
                            res.truncated | res.fault, learn=res.learn & ~res.fault)
        steps += n
        for i in range(n):
            ep_rew[i].append(float(res.reward[i]))
            if res.episode_start[i] and not score:
                ep_obs[i], ep_rew[i] = [res.obs[i]], []
            elif res.episode_start[i]:
                values = agent.value(np.stack(ep_obs[i]))
                last = 0.0 if res.terminated[i] else float(agent.value(res.final_obs[i][None])[0])
                scale = agent.reward_scale()
                episode_scores(np.asarray(ep_rew[i]) / scale, values, last,
                               bool(res.terminated[i]), gamma=cfg.gamma, lam=0.95)
                ep_obs[i], ep_rew[i] = [res.obs[i]], []
            else:
                ep_obs[i].append(res.obs[i])
        if due:
            tu = time.perf_counter()
            agent.update(due)
            update_s += time.perf_counter() - tu
            updates += due
        obs = res.obs
        started = (updates >= skip_updates) if training else (steps >= skip_steps)
        if t0 is None and started:
            t0, s0, u0, update_s = time.monotonic(), steps, updates, 0.0
            c0 = time.process_time()
        if t0 is not None and time.monotonic() - t0 >= window_s:
            break
    if t0 is None:
        raise RuntimeError(f'inprocess: window never started ({steps} steps, {updates} updates)')
    dt = time.monotonic() - t0
    cpu = time.process_time() - c0
    u = updates - u0
    return {'steps_per_s': (steps - s0) / dt, 'window_s': dt, 'window_steps': steps - s0,
            'cpu_s': cpu, 'steps_per_cpu_s': (steps - s0) / cpu,
            'window_updates': u, 'update_ms': 1e3 * update_s / u if u else None,
            'total_steps': steps, 'startup_to_window_s': t0 - t_start}


# ----------------------------------------------------------------------------------- SB3
def _sb3_model(a: dict[str, Any]):
    """SB3 SAC with :data:`SAC_HPARAMS` on a VecNormalize(obs + reward) DummyVecEnv of a['env']."""
    import gymnasium as gym
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    h = SAC_HPARAMS
    venv = VecNormalize(DummyVecEnv([lambda: gym.make(a['env'])]), norm_obs=True,
                        norm_reward=True, clip_obs=10.0, clip_reward=10.0, gamma=h['gamma'])
    return SAC('MlpPolicy', venv, learning_rate=h['lr'], buffer_size=h['buffer_size'],
               learning_starts=int(a['learning_starts']), batch_size=h['batch_size'],
               tau=h['tau'], gamma=h['gamma'], train_freq=1, gradient_steps=1,
               ent_coef='auto_1.0', target_entropy='auto',
               policy_kwargs=dict(net_arch=list(h['hidden'])), device=a.get('device', 'cpu'),
               seed=int(a.get('seed', 0)), verbose=0)


def sb3(a: dict[str, Any]) -> dict[str, Any]:
    """Stable-Baselines3 SAC, one process, the same hyperparameters as the graph's student.

    Same network (2x256), Adam 3e-4 (actor, critic, alpha), batch 256, replay 1e6, gamma 0.99,
    tau 0.005, automatic entropy (init 1.0, target -act_dim), 1 gradient step per env step after
    ``learning_starts``, observation and reward normalisation (VecNormalize, clip 10), one torch
    thread. The window starts once ``skip_updates`` gradient steps ran.
    """
    torch = _torch_setup(a.get('threads', 1))
    from stable_baselines3.common.callbacks import BaseCallback

    model = _sb3_model(a)
    skip_updates = int(a.get('skip_updates', 20))
    window_s = float(a['window_s'])
    deadline = time.monotonic() + float(a.get('timeout_s', 600))
    mark: dict[str, Any] = {}

    class Window(BaseCallback):
        def _on_step(self) -> bool:
            now = time.monotonic()
            if 't0' not in mark and model._n_updates >= skip_updates:
                mark.update(t0=now, s0=self.num_timesteps, u0=model._n_updates,
                            c0=time.process_time())
            if 't0' in mark and now - mark['t0'] >= window_s:
                mark.update(t1=now, s1=self.num_timesteps, u1=model._n_updates,
                            c1=time.process_time())
                return False
            return now < deadline

    t_start = time.monotonic()
    model.learn(total_timesteps=10**9, callback=Window())
    if 't1' not in mark:
        raise RuntimeError('sb3: window never completed')
    dt = mark['t1'] - mark['t0']
    cpu = mark['c1'] - mark['c0']
    return {'steps_per_s': (mark['s1'] - mark['s0']) / dt, 'window_s': dt, 'cpu_s': cpu,
            'steps_per_cpu_s': (mark['s1'] - mark['s0']) / cpu,
            'window_steps': mark['s1'] - mark['s0'], 'window_updates': mark['u1'] - mark['u0'],
            'startup_to_window_s': mark['t0'] - t_start, 'torch_threads': torch.get_num_threads()}


def sb3_learn(a: dict[str, Any]) -> dict[str, Any]:
    """SB3 SAC (same hyperparameters as :func:`sb3`) for ``steps`` env steps, then evaluation.

    Evaluation: ``eval_episodes`` deterministic episodes on the unmodified env, seeded
    10000 + j like ``ued_ros.core.evaluation.evaluate``, observations normalised with the
    frozen VecNormalize statistics. Steps/s is ``steps`` over the wall time of ``learn``.
    """
    torch = _torch_setup(a.get('threads', 1))
    import gymnasium as gym

    torch.manual_seed(int(a.get('seed', 0)))
    model = _sb3_model(a)
    venv = model.get_vec_normalize_env()
    t = time.monotonic()
    c = time.process_time()
    model.learn(total_timesteps=int(a['steps']))
    seconds, cpu = time.monotonic() - t, time.process_time() - c
    venv.training = False
    env = gym.make(a['env'])
    returns = []
    for j in range(int(a.get('eval_episodes', 10))):
        obs, _ = env.reset(seed=10_000 + j)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(venv.normalize_obs(obs[None]), deterministic=True)
            obs, r, te, tr, _ = env.step(action[0])
            total += float(r)
            done = te or tr
        returns.append(total)
    return {'steps': int(a['steps']), 'seconds': seconds, 'steps_per_s': int(a['steps']) / seconds,
            'cpu_s': cpu, 'eval_mean': float(np.mean(returns)),
            'eval_std': float(np.std(returns)), 'eval_returns': returns}


# ----------------------------------------------------------------------------------- SyncVec
def syncvec(a: dict[str, Any]) -> dict[str, Any]:
    """gymnasium SyncVectorEnv with ``num_envs`` envs: collection steps/s (env steps, all envs).

    ``actions``: 'random' (uniform numpy draws, as the graph's warm-up) or 'policy' (the
    untrained ued_ros numpy actor on normalised observations, as evaluation / no-update
    collection). Autoreset is gymnasium's default (next step).
    """
    _torch_setup(a.get('threads', 1))
    import gymnasium as gym

    n = int(a['num_envs'])
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(a['env']) for _ in range(n)])
    obs, _ = envs.reset(seed=int(a.get('seed', 0)))
    low, high = envs.single_action_space.low, envs.single_action_space.high
    rng = np.random.default_rng(0)
    policy = a.get('actions', 'random') == 'policy'
    agent = None
    if policy:
        from ued_ros.core.sac import SACAgent

        agent = SACAgent(obs.shape[1], low, high, _sac_config(
            {'learning_starts': 0, 'buffer_size': 2 * n}), num_slots=n)
    window_s = float(a['window_s'])
    steps = 0
    t0 = None
    while True:
        if policy:
            actions = agent.act(obs)
        else:
            actions = rng.uniform(low, high, size=(n, low.size)).astype(np.float32)
        obs, *_ = envs.step(actions)
        steps += n
        if t0 is None and steps >= int(a.get('skip_steps', 200)):
            t0, s0, c0 = time.monotonic(), steps, time.process_time()
        if t0 is not None and time.monotonic() - t0 >= window_s:
            break
    dt = time.monotonic() - t0
    cpu = time.process_time() - c0
    envs.close()
    return {'steps_per_s': (steps - s0) / dt, 'window_s': dt, 'window_steps': steps - s0,
            'cpu_s': cpu, 'steps_per_cpu_s': (steps - s0) / cpu}


# ----------------------------------------------------------------------------------- roofline
def update_flops_formula(obs_dim: int, act_dim: int, hidden: tuple[int, ...],
                         batch: int) -> dict[str, int]:
    """Dense-layer FLOPs of one SAC update (2 per multiply-add), counted layer by layer.

    Forward of a Linear(i, o) on B rows: 2 B i o. Its backward: 2 B i o for the weight gradient
    plus 2 B i o for the input gradient where the input needs one (not for a first layer fed by
    data). One update of ``SACAgent.update``:
      target   actor forward on s' (no grad) + 2 target critic forwards on (s', a')
      critic   2 critic forwards on (s, a) + their backward (weight grads; input grads past the
               first layer)
      actor    actor forward on s + 2 critic forwards on (s, pi(s)) + the critic backward for
               the input gradient only (critic weights frozen, first layer included: the action
               is an input) + the actor backward (weight grads; input grads past the first layer)
    Elementwise work (activations, losses, Adam, Polyak) is not counted: it is memory-bound.
    """
    def layers(i: int, o: int) -> list[tuple[int, int]]:
        dims = [i, *hidden, o]
        return list(zip(dims[:-1], dims[1:]))

    q = layers(obs_dim + act_dim, 1)
    pi = layers(obs_dim, 2 * act_dim)  # mean and log-std heads counted as one Linear(h, 2a)
    fwd = lambda ls: sum(2 * batch * i * o for i, o in ls)  # noqa: E731
    wgrad = fwd
    igrad = lambda ls, first: sum(2 * batch * i * o for k, (i, o) in enumerate(ls)  # noqa: E731
                                  if k > 0 or first)
    target = fwd(pi) + 2 * fwd(q)
    critic = 2 * fwd(q) + 2 * (wgrad(q) + igrad(q, False))
    actor = fwd(pi) + 2 * fwd(q) + 2 * igrad(q, True) + wgrad(pi) + igrad(pi, False)
    return {'target': target, 'critic': critic, 'actor': actor,
            'total': target + critic + actor}


class _GemmRecorder:
    """Record the shape (m, k, n) of every dense matmul torch runs (forward and backward).

    Also counts every other aten op, split into metadata-only ops (views, transposes, detach:
    no data touched), large elementwise / reduction ops (an operand of >= 64k elements: one
    hidden activation of the update) and small ops.
    """

    META = {'t', 'detach', 'view', 'squeeze', 'unsqueeze', 'expand', 'slice', 'transpose',
            'as_strided', 'alias', 'lift_fresh', '_record_function_enter_new',
            '_record_function_exit', 'select', 'permute', '_reshape_alias', 'unbind'}

    def __init__(self):
        import torch
        from torch.utils._python_dispatch import TorchDispatchMode

        aten = torch.ops.aten
        calls: collections.Counter = collections.Counter()
        ops: collections.Counter = collections.Counter()
        self.calls, self.ops = calls, ops
        meta = self.META
        # Functional, out= and in-place overloads (the fused update writes with out=).
        mms = (aten.mm.default, aten.mm.out)
        addmms = (aten.addmm.default, aten.addmm.out, aten.addmm_.default)
        bmms = (aten.bmm.default, aten.bmm.out, aten.baddbmm.default, aten.baddbmm.out)
        gemms = mms + addmms + bmms

        class Mode(TorchDispatchMode):
            def __torch_dispatch__(self, func, types, args=(), kwargs=None):
                kwargs = kwargs or {}
                name = func.__name__.split('.')[0]
                tensors = [x for x in args if isinstance(x, torch.Tensor)]
                if func in gemms:
                    ops['gemm'] += 1
                elif name in meta:
                    ops['metadata'] += 1
                elif tensors and max(x.numel() for x in tensors) >= 65536:
                    ops['large_elementwise'] += 1
                else:
                    ops['small'] += 1
                if func in mms or func in addmms:
                    x, w = (args[0], args[1]) if func in mms else (args[1], args[2])
                    calls[(1, x.shape[0], x.shape[1], w.shape[1], _trans(x), _trans(w))] += 1
                elif func in bmms:
                    x, w = (args[0], args[1]) if func in bmms[:2] else (args[1], args[2])
                    calls[(x.shape[0], x.shape[1], x.shape[2], w.shape[2], False, False)] += 1
                return func(*args, **kwargs)

        self.mode = Mode()

    def flops(self) -> int:
        return sum(2 * b * m * k * n * c for (b, m, k, n, _, _), c in self.calls.items())

    @staticmethod
    def operands(key: tuple, device: str) -> tuple[Any, Any]:
        """Fresh operands of a recorded call with the same shapes and memory layouts."""
        import torch

        b, m, k, n, tx, tw = key

        def make(rows: int, cols: int, transposed: bool):
            if transposed:
                return torch.randn(cols, rows, device=device).t()
            return torch.randn(rows, cols, device=device)

        if b > 1:
            return (torch.randn(b, m, k, device=device), torch.randn(b, k, n, device=device))
        return make(m, k, tx), make(k, n, tw)


def _trans(x: Any) -> bool:
    """Whether a 2-d operand is a transposed (column-major) view."""
    return x.dim() == 2 and x.stride(0) == 1 and x.shape[1] > 1


def _filled_agent(obs_dim: int, act_dim: int, a: dict[str, Any], **changes: Any):
    from ued_ros.core.sac import SACAgent

    cfg = _sac_config({**a, 'learning_starts': 0, 'buffer_size': 20_000}).replace(**changes)
    agent = SACAgent(obs_dim, -np.ones(act_dim), np.ones(act_dim), cfg)
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((1, obs_dim))
    for t in range(5000):
        nxt = rng.standard_normal((1, obs_dim))
        end = (t + 1) % 1000 == 0
        agent.observe(obs, rng.uniform(-1, 1, (1, act_dim)), rng.standard_normal(1), nxt,
                      [False], [end])
        obs = nxt
    return agent


def _time_block(fn: Callable[[], Any], reps: int, device: str,
                clock: Callable[[], float] = time.perf_counter) -> float:
    _sync(device)
    t = clock()
    for _ in range(reps):
        fn()
    _sync(device)
    return (clock() - t) / reps


def _first_update(agent: Any, device: str, clock: Callable[[], float]) -> float:
    """Milliseconds of an agent's first update (buffers, optimiser states: the warm-up)."""
    return 1e3 * _time_block(lambda: agent.update(1), 1, device, clock)


def roofline(a: dict[str, Any]) -> dict[str, Any]:
    """SAC update time against the time its FLOPs take at measured matmul throughput.

    Interleaves, ``rounds`` times: a block of ``block`` updates, a block of the square matmul
    (batch x hidden) @ (hidden x hidden) (the update's dominant GEMM shape) and each distinct
    GEMM shape the update really runs. Medians over rounds. FLOPs are counted twice: with
    :func:`update_flops_formula` and by recording every matmul of one real update (they agree).
    """
    torch = _torch_setup(a.get('threads', 1))
    device = a.get('device', 'cpu')
    rounds, block = int(a.get('rounds', 7)), int(a.get('block', 20))
    # On the CPU every block is timed in process CPU seconds: on a shared, oversubscribed
    # machine wall-clock blocks of different lengths are preempted differently (a short matmul
    # block often runs inside one time slice, a second of updates never does), which would
    # bias the ratio. CPU time counts the work only. CUDA blocks are timed wall-clock, synced.
    clock = time.process_time if device == 'cpu' else time.perf_counter
    out = {'device': device, 'threads': torch.get_num_threads(), 'envs': {},
           'clock': 'process_time' if device == 'cpu' else 'perf_counter (synchronized)'}
    h = SAC_HPARAMS
    batch, hidden = h['batch_size'], tuple(h['hidden'])
    for env_name, (obs_dim, act_dim) in a['dims'].items():
        agent = _filled_agent(obs_dim, act_dim, a)
        # Warm-up cost: the first update builds the fused buffers and the optimiser states
        # (there is no compilation step: nothing is traced or compiled, in any process).
        first = _first_update(agent, device, clock)
        agent.update(block)  # warm the allocator
        # The same update code on 8-unit networks and batch 8: no FLOPs to speak of, so its
        # time is the framework floor (Python, dispatch, autograd engine, optimizers, replay).
        floor_agent = _filled_agent(obs_dim, act_dim, a, hidden_sizes=(8, 8), batch_size=8)
        floor_agent.update(block)
        # The autograd reference implementation of the same update, timed alongside.
        ref_agent = _filled_agent(obs_dim, act_dim, a, update_impl='autograd')
        first_ref = _first_update(ref_agent, device, clock)
        ref_agent.update(block)
        rec = _GemmRecorder()
        with rec.mode:
            agent.update(1)
        counted = rec.flops()
        formula = update_flops_formula(obs_dim, act_dim, hidden, batch)
        x = torch.randn(batch, hidden[0], device=device)
        w = torch.randn(hidden[0], hidden[0], device=device)
        shapes = {s: rec.operands(s, device) for s in rec.calls}
        sq_flops = 2 * batch * hidden[0] * hidden[0]
        tiny = torch.ones(4, device=device)
        act = torch.randn(batch, hidden[0], device=device)
        upd, sq, gsum, t_small, t_large, floor = [], [], [], [], [], []
        per_shape: dict[tuple, list[float]] = {s: [] for s in rec.calls}
        upd_wall, upd_ref = [], []
        for _ in range(rounds):
            t_wall = time.perf_counter()
            upd.append(_time_block(lambda: agent.update(block), 1, device, clock) / block)
            upd_wall.append((time.perf_counter() - t_wall) / block)
            upd_ref.append(_time_block(lambda: ref_agent.update(block), 1, device, clock)
                           / block)
            sq.append(_time_block(lambda: torch.mm(x, w), 100, device, clock))
            floor.append(_time_block(lambda: floor_agent.update(block), 1, device, clock)
                         / block)
            t_small.append(_time_block(lambda: tiny * 2.0, 500, device, clock))
            t_large.append(_time_block(lambda: torch.relu(act), 200, device, clock))
            total = 0.0
            for s, c in rec.calls.items():
                p, q = shapes[s]
                mm = torch.bmm if p.dim() == 3 else torch.mm
                t_one = _time_block(lambda: mm(p, q), 20, device, clock)
                per_shape[s].append(t_one)
                total += c * t_one
            gsum.append(total)
        t_upd, t_sq, t_gsum = (statistics.median(v) for v in (upd, sq, gsum))
        t_sm, t_lg = statistics.median(t_small), statistics.median(t_large)
        t_floor = statistics.median(floor)
        # Where the time outside the matmuls goes, estimated from ops counted in one update
        # and the cost of one small op (dispatch floor) and of one activation-sized op.
        est_small = (rec.ops['small'] + rec.ops['metadata']) * t_sm
        est_large = rec.ops['large_elementwise'] * t_lg
        gflops = sq_flops / t_sq / 1e9
        roof = counted / (gflops * 1e9)
        out['envs'][env_name] = {
            'obs_dim': obs_dim, 'act_dim': act_dim, 'batch': batch, 'hidden': list(hidden),
            'flops_formula': formula, 'flops_counted': counted,
            'gemm_calls': sum(rec.calls.values()),
            'gemm_shapes': [[list(k), c] for k, c in sorted(rec.calls.items())],
            # [shape (b, m, k, n, x transposed, w transposed), calls per update, ms of one
            # call alone (median over rounds)]: where "GEMMs alone" exceeds the roofline.
            'gemm_shapes_ms': [[list(k), c, 1e3 * statistics.median(per_shape[k])]
                               for k, c in sorted(rec.calls.items())],
            'update_ms': 1e3 * t_upd, 'update_ms_rounds': [1e3 * v for v in upd],
            'update_wall_ms': 1e3 * statistics.median(upd_wall),
            'update_impl': agent.config.update_impl,
            'first_update_ms': first, 'first_update_ms_autograd': first_ref,
            'update_ms_autograd': 1e3 * statistics.median(upd_ref),
            'fused_vs_autograd': t_upd / statistics.median(upd_ref),
            'matmul_gflops': gflops, 'matmul_gflops_rounds': [sq_flops / v / 1e9 for v in sq],
            'matmul_shape': [batch, hidden[0], hidden[0]],
            'roofline_ms': 1e3 * roof, 'update_vs_roofline': t_upd / roof,
            'update_vs_roofline_rounds': [u / (counted / (sq_flops / s)) for u, s in
                                          zip(upd, sq)],
            'gemm_sum_ms': 1e3 * t_gsum, 'update_vs_gemm_sum': t_upd / t_gsum,
            'non_gemm_ms': 1e3 * (t_upd - t_gsum),
            'update_gflops': counted / t_upd / 1e9,
            'ops_per_update': dict(rec.ops), 'small_op_us': 1e6 * t_sm,
            'activation_op_us': 1e6 * t_lg,
            'framework_floor_ms': 1e3 * t_floor,
            'breakdown_ms': {
                'gemm_isolated': 1e3 * t_gsum,
                'framework_floor': 1e3 * t_floor,
                'activation_sized_elementwise': 1e3 * est_large,
                'rest': 1e3 * (t_upd - t_gsum - t_floor - est_large)},
            'small_ops_dispatch_estimate_ms': 1e3 * est_small}
    return out


# ----------------------------------------------------------------------------------- replay
def replay(a: dict[str, Any]) -> dict[str, Any]:
    """Replay bytes for ``capacity`` transitions: formula and instantiated arrays, both libraries.

    The arrays are allocated with np.zeros (untouched pages are not resident), so building the
    full-size buffers costs no real memory; ``nbytes`` is what a full buffer holds.
    """
    import gymnasium as gym
    from stable_baselines3.common.buffers import ReplayBuffer as SB3Replay

    from ued_ros.core.sac.replay import ReplayBuffer, sb3_replay_bytes

    env = gym.make(a['env'])
    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    cap = int(a['capacity'])
    ours_formula = ReplayBuffer.bytes_for(cap, obs_dim, act_dim)
    ours_built = ReplayBuffer(cap, obs_dim, act_dim).nbytes
    sb3_formula = sb3_replay_bytes(cap, obs_dim, act_dim)
    out = {'env': a['env'], 'obs_dim': obs_dim, 'act_dim': act_dim, 'capacity': cap,
           'obs_dtype': str(env.observation_space.dtype),
           'ours_bytes_formula': ours_formula, 'ours_bytes_instantiated': ours_built,
           'sb3_bytes_formula': sb3_formula}
    for key, optimize in (('sb3_bytes_instantiated', False),
                          ('sb3_optimize_memory_bytes_instantiated', True)):
        buf = SB3Replay(cap, env.observation_space, env.action_space, device='cpu', n_envs=1,
                        optimize_memory_usage=optimize, handle_timeout_termination=not optimize)
        arrays = [v for v in vars(buf).values() if isinstance(v, np.ndarray)]
        out[key] = int(sum(x.nbytes for x in arrays))
        out[key.replace('bytes_instantiated', 'arrays')] = {
            k: [list(v.shape), str(v.dtype)] for k, v in vars(buf).items()
            if isinstance(v, np.ndarray)}
        del buf
    out['ratio'] = ours_built / out['sb3_bytes_instantiated']
    out['ratio_vs_sb3_optimize_memory'] = (ours_built
                                           / out['sb3_optimize_memory_bytes_instantiated'])
    return out


def update_split(a: dict[str, Any]) -> dict[str, Any]:
    """The update split by network and phase (``bench/breakdown.py``)."""
    import breakdown

    return breakdown.update_split(a)


def node_step(a: dict[str, Any]) -> dict[str, Any]:
    """One lockstep round of the real node code split by part (``bench/breakdown.py``)."""
    import breakdown

    return breakdown.node_step(a)


WORKERS = {'inprocess': inprocess, 'sb3': sb3, 'sb3_learn': sb3_learn, 'syncvec': syncvec,
           'roofline': roofline, 'replay': replay, 'update_split': update_split,
           'node_step': node_step}


def main(argv: list[str]) -> int:
    """``_workers.py NAME JSON``: run one worker, print ``RESULT <json>``."""
    name, args = argv[0], json.loads(argv[1])
    result = WORKERS[name](args)
    print('RESULT ' + json.dumps(result, default=float), flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main(sys.argv[1:]))
