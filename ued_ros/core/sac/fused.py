"""The SAC gradient update with hand-written backward passes into preallocated buffers.

:meth:`SACAgent.update` has two implementations of the same arithmetic, chosen by
``SACConfig.update_impl``:

- ``'autograd'``: the readable reference (modules, losses, ``loss.backward()``);
- ``'fused'`` (this module): the same losses differentiated by hand. Every activation, gradient
  and temporary lives in a buffer allocated once per batch size, every matmul writes with
  ``out=`` (weight gradients straight into ``param.grad``), and the critic pass of the actor
  loss only propagates to the action columns of the first layer. There is no autograd graph,
  no allocation and no per-op bookkeeping. On one CPU thread this cuts the update time by
  about a fifth (``bench/perf.py`` times both side by side: ``fused_vs_autograd``). The ops
  are device-generic torch ops, so it runs wherever the reference runs.

The twin critics' passes are independent of each other (own weights, buffers, gradients), so
each is one job of a :class:`TwinRunner`: with ``SACConfig.critic_threads: 2`` Q2's jobs run on
a helper thread beside Q1's (torch releases the GIL inside every op), four meetings per update;
the results are bit-identical to one thread (``test_sac_fused.py``).

The parameters, optimisers, random streams and draw order are those of the agent, so one update
of either implementation from the same state gives the same weights up to float rounding
(``test/unit/test_sac_fused.py`` checks gradients and weights against the reference).

Maths (per sample; B = batch size; u = tanh(x) the unit action, x = mean + std * eps):

- critic loss ``L_c = mean((Q1 - y)^2) + mean((Q2 - y)^2)``: ``dL_c/dQk = 2 (Qk - y) / B``;
- actor loss ``L_a = mean(alpha log pi - min(Q1, Q2))`` with
  ``log pi = sum_i(-eps_i^2 / 2 - log std_i - log(2 pi) / 2 - log(1 - u_i^2))``:
  ``dL_a/dx = (alpha * 2u - (1 - u^2) dminQ/du) / B`` (``d log(1 - tanh(x)^2)/dx = -2u``),
  ``dL_a/dlog_std = dL_a/dx * std * eps - alpha / B``, then through
  ``log_std = MIN + (MAX - MIN) (tanh(s) + 1) / 2``: ``ds = dlog_std (MAX - MIN) (1 - t^2) / 2``;
- temperature loss ``L_alpha = -mean(log_alpha (log pi + H))``: ``dL/dlog_alpha = -mean(log pi + H)``.

The backward passes are only right for the networks of :mod:`ued_ros.core.sac.networks`
(exactly :class:`Actor` and :class:`TwinQ` built of Linear/ReLU stacks): :class:`FusedUpdate`
checks that at construction and refuses anything else (``update_impl: autograd`` takes any).

Private torch calls: ``torch._fused_adam_`` (the fused Adam kernel),
``torch.ops.aten.threshold_backward`` (ReLU backward) and ``torch._foreach_lerp_`` (target
update) are each wrapped in one function with a public fallback used where this torch lacks
them (a plain ``torch.optim.Adam(fused=False).step()``, ``Tensor.masked_fill_``, a loop of
``Tensor.lerp_``); ``test_sac_fused.py`` removes them and checks the same results.
"""

from __future__ import annotations

import logging
import math
import threading
import weakref
from typing import Any, Callable, Protocol, Sequence

import torch
from torch import nn

from ued_ros.core.errors import ConfigError
from ued_ros.core.sac.networks import LOG_STD_MAX, LOG_STD_MIN, Actor, TwinQ

__all__ = ['FusedUpdate', 'TwinRunner', 'UpdateOwner', 'check_networks', 'has_foreach_lerp',
           'has_fused_adam', 'lerp_all_', 'limit_blas_threads', 'make_adam', 'relu_backward_fn']

_log = logging.getLogger(__name__)

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG2 = math.log(2.0)
_STD_SPAN = 0.5 * (LOG_STD_MAX - LOG_STD_MIN)


# ------------------------------------------------------------- private torch calls, fallbacks
def _private(owner: Any, name: str) -> Any:
    """``owner.name`` where this torch has it (and it is not None), else None."""
    try:
        return getattr(owner, name, None)
    except (AttributeError, RuntimeError):
        return None


def has_fused_adam() -> bool:
    """Whether ``torch._fused_adam_`` (the kernel of ``Adam(fused=True)``) exists."""
    return _private(torch, '_fused_adam_') is not None


def has_foreach_lerp() -> bool:
    """Whether ``torch._foreach_lerp_`` exists."""
    return _private(torch, '_foreach_lerp_') is not None


def make_adam(params: list[torch.Tensor], lr: float, fused: bool,
              notes: 'list[str] | None' = None) -> torch.optim.Adam:
    """Adam, fused where asked and this torch has the kernel; else the public for-loop one.

    A fused Adam that was asked for but cannot be had is never silent: the reason is logged
    (``logging`` warning of this module) and appended to ``notes`` (``SACAgent.fallbacks``,
    which the policy node logs at start and counts in its stats as ``fallbacks``).
    """
    if fused:
        reason = None
        if has_fused_adam():
            try:
                return torch.optim.Adam(params, lr=lr, fused=True)
            except (RuntimeError, ValueError, TypeError) as exc:
                reason = f'torch.optim.Adam(fused=True) failed ({type(exc).__name__}: {exc})'
        else:
            reason = f'this torch ({torch.__version__}) has no torch._fused_adam_ kernel'
        note = (f'fused Adam requested (sac.fused_adam: true) but not used: {reason}; using '
                'the for-each Adam (same arithmetic, slower)')
        if notes is None or note not in notes:
            _log.warning(note)
            if notes is not None:
                notes.append(note)
    # Without the private multi-tensor ops the foreach implementation would fail too.
    return torch.optim.Adam(params, lr=lr, foreach=None if has_foreach_lerp() else False)


def limit_blas_threads(threads: int, notes: 'list[str] | None' = None) -> None:
    """Cap numpy's BLAS thread pool (OpenBLAS) at ``threads``, process wide, as torch's.

    The numpy actor's (n, 256) @ (256, 256) products on 16 env slots take ~45 us on one thread
    and ~1 ms of CPU (4 ms wall) with OpenBLAS's default pool of one thread per core spinning
    against the simulator process. Without ``threadpoolctl`` the pool stays as it is, and
    that is logged and noted in ``notes``.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        note = ('threadpoolctl is not installed: numpy BLAS threads are not capped at '
                f'torch_threads = {threads} (acting on many env slots is slower)')
        if notes is None or note not in notes:
            _log.warning(note)
            if notes is not None:
                notes.append(note)
        return
    threadpool_limits(limits=int(threads), user_api='blas')


def lerp_all_(targets: Sequence[torch.Tensor], sources: Sequence[torch.Tensor],
              weight: float) -> None:
    """``t.lerp_(s, weight)`` for every pair: one ``torch._foreach_lerp_``, else a loop."""
    op = _private(torch, '_foreach_lerp_')
    if op is not None:
        op(targets, sources, weight)
        return
    for t, s in zip(targets, sources, strict=True):
        t.lerp_(s, weight)


def _relu_backward_public(grad: torch.Tensor, out: torch.Tensor) -> None:
    # threshold_backward(grad, out, 0): grad where out > 0, else 0 (a nan output keeps grad).
    grad.masked_fill_(out <= 0.0, 0.0)


def relu_backward_fn() -> Callable[[torch.Tensor, torch.Tensor], None]:
    """``f(grad, out)``: zero ``grad`` in place where the ReLU output ``out`` is 0.

    ``aten.threshold_backward`` (no temporary) where this torch has it, else
    ``Tensor.masked_fill_`` (public; allocates the mask).
    """
    op = _private(torch.ops.aten, 'threshold_backward')
    if op is None:
        return _relu_backward_public
    grad_input = op.grad_input

    def private(grad: torch.Tensor, out: torch.Tensor) -> None:
        grad_input(grad, out, 0.0, grad_input=grad)

    return private


# ------------------------------------------------------------- the twin critics on two threads
class TwinRunner:
    """Run two independent callables, one on the calling thread and one on a helper thread.

    ``threads=1`` runs both on the caller, one after the other (no thread is started). With
    ``threads=2`` the second runs on one helper thread (started on first use, a daemon) while
    the first runs on the caller; :meth:`run` returns when both are done and re-raises the
    helper's exception in the caller. torch releases the GIL inside every op, so the two
    critics' matmuls run on two cores at once; the Python between ops takes turns. Each
    callable must only write tensors the other does not read (the twin critics' own buffers).
    """

    def __init__(self, threads: int):
        if threads not in (1, 2):
            raise ConfigError(f'critic_threads = {threads!r} is not allowed; allowed: 1 or 2')
        self.threads = threads
        self._go = threading.Event()
        self._done = threading.Event()
        self._job: Callable[[], None] | None = None
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._closed = False

    def _loop(self) -> None:
        torch.set_grad_enabled(False)  # grad mode is per thread; the update writes with out=
        while True:
            self._go.wait()
            self._go.clear()
            job, self._job = self._job, None
            if job is None:  # close()
                self._done.set()
                return
            try:
                job()
            except BaseException as exc:  # re-raised on the caller's thread by run()
                self._error = exc
            self._done.set()

    def run(self, mine: Callable[[], None], theirs: Callable[[], None]) -> None:
        """Run ``mine`` here and ``theirs`` on the helper (both here with one thread)."""
        if self.threads == 1 or self._closed:
            mine()
            theirs()
            return
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name='ued-twin-critic',
                                            daemon=True)
            self._thread.start()
        self._error = None
        self._done.clear()
        self._job = theirs
        self._go.set()
        try:
            mine()
        finally:
            self._done.wait()
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def close(self) -> None:
        """Stop the helper thread (later :meth:`run` calls run both on the caller)."""
        self._closed = True
        if self._thread is not None and self._thread.is_alive():
            self._job = None
            self._done.clear()
            self._go.set()
            self._done.wait()
        self._thread = None


# ------------------------------------------------------------- what the backward passes assume
class UpdateOwner(Protocol):
    """What :class:`FusedUpdate` reads from its agent (``SACAgent`` is one).

    A protocol, not an import of the agent module: the agent imports this module, never the
    other way round.
    """

    obs_dim: int
    act_dim: int
    device: torch.device
    config: Any
    actor: nn.Module
    critic: nn.Module
    critic_target: nn.Module
    alpha: float
    log_alpha: torch.Tensor
    update_gen: torch.Generator
    actor_opt: torch.optim.Optimizer
    critic_opt: torch.optim.Optimizer
    alpha_opt: 'torch.optim.Optimizer | None'


def _refuse(where: str, what: str) -> ConfigError:
    return ConfigError(
        f"update_impl 'fused': {where} is {what}; allowed: exactly the networks of "
        'ued_ros.core.sac.networks (Actor, TwinQ: nn.Sequential of nn.Linear with bias and '
        "nn.ReLU, float32), which it differentiates by hand; use update_impl 'autograd' for "
        'any other network')


def _linear(m: Any, where: str, in_dim: int, out_dim: 'int | None' = None) -> nn.Linear:
    if type(m) is not nn.Linear:
        raise _refuse(where, f'{m!r}, not nn.Linear')
    if m.bias is None:
        raise _refuse(where, f'{m!r} without bias')
    if m.in_features != in_dim or (out_dim is not None and m.out_features != out_dim):
        expected = f'in_features={in_dim}' + (f', out_features={out_dim}' if out_dim else '')
        raise _refuse(where, f'{m!r}, expected {expected}')
    if m.weight.dtype != torch.float32 or m.bias.dtype != torch.float32:
        raise _refuse(where, f'{m!r} of dtype {m.weight.dtype}, not torch.float32')
    return m


def _stack(seq: Any, where: str, in_dim: int, out_dim: 'int | None',
           relu_last: bool) -> list[nn.Linear]:
    """The Linears of ``seq`` if it is exactly Linear, ReLU, ..., Linear[, ReLU]; else raise."""
    if type(seq) is not nn.Sequential:
        raise _refuse(where, f'a {type(seq).__name__}, not an nn.Sequential')
    mods = list(seq)
    if not mods or (len(mods) % 2 == 0) != relu_last:
        names = ', '.join(type(m).__name__ for m in mods) or 'no modules'
        end = 'nn.ReLU' if relu_last else 'nn.Linear'
        raise _refuse(where, f'[{names}], not alternating nn.Linear, nn.ReLU ending with {end}')
    layers: list[nn.Linear] = []
    width = in_dim
    for i, m in enumerate(mods):
        if i % 2 == 1:
            if type(m) is not nn.ReLU:
                raise _refuse(f'{where}[{i}]', f'{m!r}, not nn.ReLU')
            continue
        layers.append(_linear(m, f'{where}[{i}]', width))
        width = m.out_features
    if out_dim is not None and width != out_dim:
        raise _refuse(where, f'a stack with {width} outputs, not {out_dim}')
    return layers


def check_networks(agent: UpdateOwner) -> None:
    """Raise :class:`ConfigError` unless the agent's networks are those fused differentiates.

    That is: ``actor`` exactly an :class:`Actor` (Linear/ReLU trunk, Linear mean and log-std
    heads), ``critic`` and ``critic_target`` exactly :class:`TwinQ` of Linear/ReLU stacks with
    one output, all float32 with biases, and the target shaped as the critic.
    """
    od, ad = agent.obs_dim, agent.act_dim
    actor, critic, target = agent.actor, agent.critic, agent.critic_target
    if type(actor) is not Actor:
        raise _refuse('agent.actor', f'a {type(actor).__name__}, not an Actor')
    trunk = _stack(actor.trunk, 'actor.trunk', od, None, relu_last=True)
    hidden = trunk[-1].out_features
    _linear(actor.mean_head, 'actor.mean_head', hidden, ad)
    _linear(actor.log_std_head, 'actor.log_std_head', hidden, ad)
    for name, net in (('critic', critic), ('critic_target', target)):
        if type(net) is not TwinQ:
            raise _refuse(f'agent.{name}', f'a {type(net).__name__}, not a TwinQ')
        for q in ('q1', 'q2'):
            _stack(getattr(net, q), f'{name}.{q}', od + ad, 1, relu_last=False)
    for q in ('q1', 'q2'):
        shapes = [tuple(p.shape) for p in getattr(critic, q).parameters()]
        if shapes != [tuple(p.shape) for p in getattr(target, q).parameters()]:
            raise _refuse(f'critic_target.{q}', f'shaped unlike critic.{q} ({shapes})')


def _linears(seq: nn.Sequential) -> list[nn.Linear]:
    return [m for m in seq if isinstance(m, nn.Linear)]


NARROW = 16
"""Outputs of fewer rows than this (weight gradients of narrow layers) are products whose long
sum (over the batch) a BLAS may split across threads, so that their bits depend on the thread
count (this torch's MKL did at 5-11 rows on 2 threads, on an AMD EPYC): the fused update runs
them :func:`at_one_thread`. A narrow strided column slice is multiplied as a contiguous copy."""


def at_one_thread(op: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
    """``op(*args, **kwargs)`` on one torch thread (restored after): for the narrow products
    and column sums of :data:`NARROW`, whose bits must not depend on the update's threads (one
    such product gains nothing from more threads; switching costs well under a microsecond)."""
    k = torch.get_num_threads()
    if k == 1:
        op(*args, **kwargs)
        return
    torch.set_num_threads(1)
    try:
        op(*args, **kwargs)
    finally:
        torch.set_num_threads(k)


def _call(op: Callable[..., Any], *args: Any, **kwargs: Any) -> None:
    op(*args, **kwargs)


class _MLP:
    """Forward/backward of a Linear-ReLU stack with its activations kept in buffers.

    The thin matmuls are laid out the way this CPU's BLAS runs them fastest (measured per
    shape by ``bench/perf.py``'s roofline section, ``gemm_shapes_ms``): a one-unit output layer
    is a matrix-vector product, its input gradient an outer product by broadcast (one multiply
    per element, as the matmul), the weight gradient of a first layer whose input is narrower
    than its output is computed transposed (``x^T dz``: a wide output) and copied into
    ``.grad``, and the gradient of fewer than :data:`NARROW` input columns multiplies a
    contiguous transposed copy of their weight columns. Same arithmetic up to float rounding.
    ``pin``: run the products with fewer than :data:`NARROW` output rows, and the transposed
    weight gradient, at one thread (:func:`at_one_thread`), so that every product left to the
    update's threads has a batch or a hidden layer of rows. Only where this stack runs on the
    thread that sets the update's threads: a helper thread (``critic_threads: 2``) must not
    set them, and runs the same products as they come.
    """

    def __init__(self, layers: list[nn.Linear], batch: int, relu_last: bool,
                 device: torch.device, input_cols: slice | None = None, pin: bool = True):
        self.layers = layers
        self.narrow = at_one_thread if pin else _call
        self.relu_last = relu_last
        self.relu_backward = relu_backward_fn()
        kw = {'device': device, 'dtype': torch.float32}
        self.out = [torch.empty(batch, m.out_features, **kw) for m in layers]
        # Gradients of the hidden outputs (the last layer's comes in as ``dout``).
        self.grad = [torch.empty(batch, m.out_features, **kw) for m in layers[:-1]]
        first = layers[0]
        # The first layer's weight gradient, transposed (where its input is the narrower).
        self.grad0_t = (torch.empty(first.in_features, first.out_features, **kw)
                        if first.in_features < first.out_features else None)
        self.input_cols = input_cols
        width = 0 if input_cols is None else len(range(first.in_features)[input_cols])
        # The input columns' weights, transposed (where they are narrow).
        self.cols_t = (torch.empty(width, first.out_features, **kw)
                       if 0 < width < NARROW else None)

    def forward(self, x: torch.Tensor, weights: list[nn.Linear] | None = None) -> torch.Tensor:
        """Run ``x`` through the stack (``weights``: other layers of the same shapes)."""
        layers = self.layers if weights is None else weights
        last = len(layers) - 1
        h = x
        for i, m in enumerate(layers):
            z = self.out[i]
            if m.out_features == 1:
                torch.addmv(m.bias, h, m.weight.view(-1), out=z.view(-1))
            else:
                torch.addmm(m.bias, h, m.weight.t(), out=z)
            if i < last or self.relu_last:
                z.clamp_min_(0.0)
            h = z
        return h

    def backward(self, x: torch.Tensor, dout: torch.Tensor, weight_grads: bool,
                 dinput: torch.Tensor | None = None) -> None:
        """Backpropagate ``dout`` (gradient of the last output; overwritten).

        ``weight_grads`` writes every layer's weight and bias gradient into ``.grad``;
        ``dinput`` receives the gradient of the input columns ``input_cols`` (given at
        construction).
        """
        last = len(self.layers) - 1
        dz = dout
        for i in range(last, -1, -1):
            m = self.layers[i]
            if i < last or self.relu_last:
                # ReLU backward in place: zero where the output was clamped to 0.
                self.relu_backward(dz, self.out[i])
            h_prev = self.out[i - 1] if i > 0 else x
            if weight_grads:
                narrow = self.narrow
                if i == 0 and self.grad0_t is not None:
                    # (out x in) = dz^T x runs slowly with a narrow x: x^T dz (in rows), then
                    # transposed
                    narrow(torch.mm, h_prev.t(), dz, out=self.grad0_t)
                    m.weight.grad.copy_(self.grad0_t.t())
                elif m.out_features < NARROW:
                    narrow(torch.mm, dz.t(), h_prev, out=m.weight.grad)
                else:
                    torch.mm(dz.t(), h_prev, out=m.weight.grad)
                torch.sum(dz, 0, out=m.bias.grad)
            if i > 0:
                if m.out_features == 1:  # (B x 1)(1 x H): each element one product
                    torch.mul(dz, m.weight, out=self.grad[i - 1])
                else:
                    torch.mm(dz, m.weight, out=self.grad[i - 1])
                dz = self.grad[i - 1]
            elif dinput is not None:
                if self.input_cols is None:
                    torch.mm(dz, m.weight, out=dinput)
                elif self.cols_t is None:
                    torch.mm(dz, m.weight[:, self.input_cols], out=dinput)
                else:  # a strided slice of narrow columns: multiply a contiguous copy
                    self.cols_t.copy_(m.weight[:, self.input_cols].t())
                    torch.mm(dz, self.cols_t.t(), out=dinput)


class _AdamStep:
    """``optimizer.step()`` of a fused torch Adam without its per-call Python bookkeeping.

    The first call runs the optimiser itself (it creates the state); later calls run the kernel
    it runs (``_fused_adam_``) on lists gathered once, after one increment of the step counts
    (made views into one tensor), reading lr, betas, eps and weight decay from the
    param group every time.
    Optimisers that are not fused (or have options this does not cover), and every optimiser
    where this torch has no ``torch._fused_adam_``, always use ``step()``.
    """

    def __init__(self, opt: torch.optim.Optimizer):
        self.opt = opt
        group = opt.param_groups[0]
        self.direct = (has_fused_adam() and len(opt.param_groups) == 1
                       and bool(group.get('fused'))
                       and not group.get('amsgrad') and not group.get('maximize')
                       and not group.get('capturable') and not group.get('differentiable')
                       and not group.get('decoupled_weight_decay')
                       and not isinstance(group['lr'], torch.Tensor))
        self.lists: tuple[list[torch.Tensor], ...] | None = None
        self.steps: torch.Tensor | None = None  # the step counts, one element per parameter

    def __call__(self) -> None:
        if not self.direct or self.lists is None:
            self.opt.step()
            if self.direct:
                ps = self.opt.param_groups[0]['params']
                st = [self.opt.state[p] for p in ps]
                # The step counts become elements of one tensor (still one 0-d tensor per
                # parameter, as torch keeps them): one increment per step for all of them.
                self.steps = torch.stack([s['step'] for s in st])
                for i, s in enumerate(st):
                    s['step'] = self.steps[i]
                self.lists = (ps, [s['exp_avg'] for s in st], [s['exp_avg_sq'] for s in st],
                              [s['step'] for s in st])
            return
        g = self.opt.param_groups[0]
        params, m, v, steps = self.lists
        self.steps.add_(1)
        torch._fused_adam_(params, [p.grad for p in params], m, v, [], steps, lr=g['lr'],
                           beta1=g['betas'][0], beta2=g['betas'][1],
                           weight_decay=g['weight_decay'], eps=g['eps'], amsgrad=False,
                           maximize=False)


class FusedUpdate:
    """Buffers and hand-written backward passes for one agent at one batch size."""

    def __init__(self, agent: UpdateOwner, batch: int):
        check_networks(agent)
        self.agent = agent
        self.batch = batch
        dev = agent.device
        kw = {'device': dev, 'dtype': torch.float32}
        od, ad = agent.obs_dim, agent.act_dim
        self.obs_dim, self.act_dim = od, ad
        actor = agent.actor
        for p in self._all_params():
            if p.grad is None:
                p.grad = torch.zeros_like(p)
        self.twins = TwinRunner(int(getattr(agent.config, 'critic_threads', 1)))
        weakref.finalize(self, self.twins.close)
        self.trunk = _MLP(_linears(actor.trunk), batch, True, dev)
        q1, q2 = _linears(agent.critic.q1), _linears(agent.critic.q2)
        cols = slice(od, od + ad)  # the action columns of the critic input
        pin = self.twins.threads == 1  # else Q2's passes run on a helper thread
        self.critics = [_MLP(q, batch, False, dev, cols, pin) for q in (q1, q2)]
        self.targets = [_linears(agent.critic_target.q1), _linears(agent.critic_target.q2)]
        self.heads = [actor.mean_head, actor.log_std_head]
        e = lambda *shape: torch.empty(*shape, **kw)  # noqa: E731
        self.x_in = e(batch, od + ad)       # critic input [obs, unit action]
        self.mean, self.s, self.t = e(batch, ad), e(batch, ad), e(batch, ad)
        self.log_std, self.std, self.eps = e(batch, ad), e(batch, ad), e(batch, ad)
        self.x, self.u, self.tmp = e(batch, ad), e(batch, ad), e(batch, ad)
        self.logp_terms, self.logp = e(batch, ad), e(batch)
        self.target, self.tq = e(batch), e(batch)
        self.dq = [e(batch, 1), e(batch, 1)]
        self.du = [e(batch, ad), e(batch, ad)]
        self.dx, self.dls = e(batch, ad), e(batch, ad)
        self.dh = e(batch, actor.mean_head.in_features)
        self.q_sel = torch.empty(batch, dtype=torch.bool, device=dev)
        self.q_sel2 = torch.empty(batch, dtype=torch.bool, device=dev)
        self.zero = torch.zeros((), **kw)
        self.critic_adam = _AdamStep(agent.critic_opt)
        self.actor_adam = _AdamStep(agent.actor_opt)
        self.alpha_adam = _AdamStep(agent.alpha_opt) if agent.alpha_opt is not None else None
        self._loss = [0.0, 0.0]
        self._q_mean = [0.0, 0.0]
        self._q: list[torch.Tensor | None] = [None, None]

    def __deepcopy__(self, memo: dict) -> None:
        """A copied agent rebuilds its buffers (they are a cache bound to this agent)."""
        return None

    def _all_params(self) -> list[torch.Tensor]:
        a = self.agent
        return list(a.actor.parameters()) + list(a.critic.parameters()) + (
            [a.log_alpha] if a.alpha_opt is not None else [])

    # ------------------------------------------------------------------ actor forward
    def _policy(self, obs: torch.Tensor, gen: torch.Generator) -> None:
        """Fill mean, t, log_std, std, eps, x, u and logp for ``obs`` (a sampled action)."""
        h = self.trunk.forward(obs)
        mh, sh = self.heads
        torch.addmm(mh.bias, h, mh.weight.t(), out=self.mean)
        torch.addmm(sh.bias, h, sh.weight.t(), out=self.s)
        torch.tanh(self.s, out=self.t)
        torch.add(self.t, 1.0, out=self.log_std).mul_(_STD_SPAN).add_(LOG_STD_MIN)
        torch.exp(self.log_std, out=self.std)
        torch.randn(self.eps.shape, generator=gen, out=self.eps)
        torch.addcmul(self.mean, self.std, self.eps, out=self.x)
        torch.tanh(self.x, out=self.u)
        # log N(eps) - log std - log(1 - tanh(x)^2), the last as 2 (log 2 - x - softplus(-2x)).
        lt, tmp = self.logp_terms, self.tmp
        torch.mul(self.x, -2.0, out=tmp)
        torch.logaddexp(tmp, self.zero, out=tmp)          # softplus(-2x)
        tmp.add_(self.x).sub_(_LOG2).mul_(2.0)            # -2 (log 2 - x - softplus(-2x))
        torch.mul(self.eps, self.eps, out=lt).mul_(-0.5).sub_(self.log_std).sub_(_HALF_LOG_2PI)
        lt.add_(tmp)
        torch.sum(lt, 1, out=self.logp)

    def _critic_input(self, obs: torch.Tensor, unit_action: torch.Tensor) -> torch.Tensor:
        self.x_in[:, :self.obs_dim].copy_(obs)
        self.x_in[:, self.obs_dim:].copy_(unit_action)
        return self.x_in

    # ------------------------------------------------------------------ critic
    @torch.no_grad()
    def critic_loss(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
                    next_obs: torch.Tensor, terminated: torch.Tensor) -> tuple[float, float]:
        """Critic loss and its gradients (not yet stepped); return (loss, mean of Q1 and Q2).

        Each twin's passes (target forward, forward, backward) are one job of
        :attr:`twins`: Q2's run beside Q1's with ``critic_threads: 2``. The actor's action
        sample for ``obs`` (the actor loss's; its weights do not change before the actor
        step) is drawn beside Q2's passes too, after the next-state sample as before.
        """
        a, cfg = self.agent, self.agent.config
        self._policy(next_obs, a.update_gen)
        x = self._critic_input(next_obs, self.u)
        self.twins.run(lambda: self._target_q(0, x), lambda: self._target_q(1, x))
        torch.minimum(self._q[0], self._q[1], out=self.tq)
        # y = r + gamma (1 - terminated) (min Q' - alpha log pi')
        self.tq.sub_(self.logp, alpha=a.alpha)
        torch.mul(terminated, -cfg.gamma, out=self.target).add_(cfg.gamma)
        self.target.mul_(self.tq).add_(rewards)

        x = self._critic_input(obs, actions)

        def twin0_and_policy() -> None:
            self._critic_grads(0, x)
            self._policy(obs, a.update_gen)  # writes no buffer the twins' jobs read

        self.twins.run(twin0_and_policy, lambda: self._critic_grads(1, x))
        return self._loss[0] + self._loss[1], self._q_mean[0] + self._q_mean[1]

    def _target_q(self, k: int, x: torch.Tensor) -> None:
        self._q[k] = self.critics[k].forward(x, self.targets[k]).view(-1)

    def _critic_grads(self, k: int, x: torch.Tensor) -> None:
        """Twin k: forward, squared error to the target, gradients into its ``.grad``."""
        c, dq = self.critics[k], self.dq[k]
        q = c.forward(x).view(-1)
        d = dq.view(-1)
        torch.sub(q, self.target, out=d)
        self._loss[k] = float(d.dot(d)) / self.batch
        self._q_mean[k] = 0.5 * float(q.mean())
        d.mul_(2.0 / self.batch)
        c.backward(x, dq, weight_grads=True)

    @torch.no_grad()
    def critic_step(self) -> None:
        """Step the critics with the gradients :meth:`critic_loss` computed."""
        self.critic_adam()

    # ------------------------------------------------------------------ actor
    @torch.no_grad()
    def actor_loss(self, obs: torch.Tensor) -> tuple[float, float]:
        """Actor loss of the actions :meth:`critic_loss` sampled for ``obs`` under the stepped
        critics; return (actor loss, mean log pi)."""
        a = self.agent
        x = self._critic_input(obs, self.u)
        self.twins.run(lambda: self._online_q(0, x), lambda: self._online_q(1, x))
        q1, q2 = self._q
        torch.le(q1, q2, out=self.q_sel)
        torch.where(self.q_sel, q1, q2, out=self.tq)
        torch.mul(self.logp, a.alpha, out=self.target).sub_(self.tq)
        return float(self.target.mean()), float(self.logp.mean())

    def _online_q(self, k: int, x: torch.Tensor) -> None:
        self._q[k] = self.critics[k].forward(x).view(-1)

    def _action_grad(self, k: int) -> None:
        """Twin k's share of dL/du: -1/B on the rows where Qk is the minimum (Q1 on ties)."""
        sel = self.q_sel if k == 0 else torch.logical_not(self.q_sel, out=self.q_sel2)
        torch.mul(sel, -1.0 / self.batch, out=self.dq[k].view(-1))
        self.critics[k].backward(self.x_in, self.dq[k], weight_grads=False, dinput=self.du[k])

    @torch.no_grad()
    def actor_step(self, obs: torch.Tensor) -> None:
        """Backpropagate the loss of :meth:`actor_loss` into the actor and step it."""
        a = self.agent
        B = self.batch
        self.twins.run(lambda: self._action_grad(0), lambda: self._action_grad(1))
        du = self.du[0].add_(self.du[1])                              # dL/du
        dx, dls = self.dx, self.dls
        torch.mul(self.u, self.u, out=dx).neg_().add_(1.0).mul_(du)   # (1 - u^2) dL/du
        dx.add_(self.u, alpha=2.0 * a.alpha / B)                      # + alpha/B d log pi/dx
        torch.mul(dx, self.std, out=dls).mul_(self.eps).sub_(a.alpha / B)
        torch.mul(self.t, self.t, out=self.tmp).neg_().add_(1.0).mul_(_STD_SPAN)
        dls.mul_(self.tmp)                                            # dL/ds
        mh, sh = self.heads
        h = self.trunk.out[-1]
        # Narrow products and column sums (act_dim rows): at one thread (:data:`NARROW`).
        at_one_thread(torch.mm, dx.t(), h, out=mh.weight.grad)
        at_one_thread(torch.sum, dx, 0, out=mh.bias.grad)
        at_one_thread(torch.mm, dls.t(), h, out=sh.weight.grad)
        at_one_thread(torch.sum, dls, 0, out=sh.bias.grad)
        torch.mm(dx, mh.weight, out=self.dh)
        self.dh.addmm_(dls, sh.weight)
        self.trunk.backward(obs, self.dh, weight_grads=True)
        self.actor_adam()

    @torch.no_grad()
    def alpha_step(self, grad: float) -> None:
        """Step log alpha with the gradient ``-mean(log pi + H)`` of the temperature loss."""
        self.agent.log_alpha.grad.fill_(grad)
        self.alpha_adam()
