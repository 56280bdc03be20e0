"""Sweep backends: turn the run plans of ``ued-ros sweep`` into finished run directories.

The boundary is one call, :func:`make_runner`, which returns a runner for a list of
:class:`~ued_ros.cli.sweep.RunPlan` (each: name, ``ued-ros train`` argv, run directory). The
runner's :meth:`execute` trains, evaluates and checks (``ued-ros check``) every 'todo' plan
and sets its ``status`` ('done', 'failed', 'stopped'), ``seconds``, ``returncode``, ``domain``
and ``note``; the sweep then writes sweep.json and the report the same way for every backend.
``sweep.py`` imports this module, never the other way round. A runner has
``started``, ``load_samples``, :meth:`summary` (one progress line), ``on_summary`` (called
after each: the sweep records its progress in sweep.json) and :meth:`describe` (what
sweep.json records under ``backend``). A Slurm backend would be one more class here.

- ``local`` (default): :class:`LocalRunner`, a pool on this machine, ``--jobs`` runs at a time
  on ROS domains ``--domain-base + slot``.
- ``ray``: each run is one Ray task (``--address auto|HOST:PORT`` of a running cluster) that
  requests the CPUs the run starts (:func:`cpus_per_run`) and runs the same ``ued-ros train``
  command on whichever node Ray picks, then its transfer (and robustness) evaluation there.
  On its node the task holds a ROS domain no other task on that node uses (an ``flock`` on
  ``/tmp/ued_ros_domain_<id>.lock``, :func:`lock_domain`, the scheme the test suite uses) and
  keeps discovery on localhost, so a run stays on one node. The driver runs ``ued-ros check``
  on each run directory under ``--out`` once it is complete there (``--storage none``: after
  it wrote the files sent back, which hold no bag, so the check covers the CSV logs).

Storage (``--storage``, recorded in sweep.json): ``shared`` (default): run directories are
written in place under ``--out``, which every node must see at the same path (NFS and the like).
``none``: a task works in a node-local scratch folder (``--scratch``, default
``$TMPDIR/ued_ros_sweeps``) and sends the run directory back (CSVs, JSON, run.json, params,
logs, transfer/robustness files, final checkpoints; not bags or ROS logs); the driver writes
it under ``--out`` with the scratch paths in run.json / params.yaml rewritten to the final
ones. While it trains, every new checkpoint is also sent to a small ledger actor on the
driver's node, so that a retry on another node can resume it.

Faults (Ray backend). A node lost mid-run: Ray retries the task (``--max-retries``, default 3)
on a live node; the retry finds the run's checkpoints (in the shared run directory, or the
ledger's last snapshot) and continues with ``ued-ros train --resume``; a run already trained
is not trained again. A run that fails for its own reasons (bad parameters: ``ued-ros train``
exits non-zero) is returned as 'failed' with its log tail and not retried (only system
failures are). Ctrl-C on the driver cancels every task (the train process of a running task
gets SIGINT, then SIGKILL). A rerun skips finished runs, as with the local backend.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import hashlib
import io
import json
import math
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tarfile
import threading
import time
from typing import Any, Callable, Sequence

from ued_ros.core.procs import stop_groups

__all__ = ['BACKENDS', 'STORAGE', 'Options', 'make_runner', 'options_from_args', 'cpus_per_run',
           'lock_domain', 'resume_argv', 'pack_run', 'unpack_run', 'require_ray']

BACKENDS = ('local', 'ray')
"""Allowed ``--backend`` values."""
STORAGE = ('shared', 'none')
"""Allowed ``--storage`` values: run dirs written in place under --out, or sent back."""
MAX_DOMAIN_ID = 232
"""Largest ROS_DOMAIN_ID with valid DDS ports (0-101 avoid the Linux ephemeral port range)."""
DOMAIN_SPAN = 64
"""ROS domains a Ray task may take on its node: ``--domain-base`` .. base + 63 (capped)."""
RAY_PIN = 'ray==2.60.0'
"""The Ray version the tests run with (setup.py extra ``ray``)."""
INSTALL_HINT = ("--backend ray needs Ray, which is not installed here; install it with "
                "pip install -e '.[ray]' (or pip install '" + RAY_PIN + "') on every node")
_NOT_SENT_BACK = ('ros_logs',)
"""Run-dir entries a ``--storage none`` task does not send back (plus ``bag*`` folders)."""


@dataclasses.dataclass
class Options:
    """How the sweep's runs are executed (``ued-ros sweep`` options)."""

    backend: str = 'local'
    """'local' (the embedded process pool) or 'ray'."""
    address: str = 'auto'
    """Ray cluster address: 'auto' (the cluster this machine belongs to) or HOST:PORT."""
    storage: str = 'shared'
    """'shared' (run dirs under --out on every node) or 'none' (tasks send results back)."""
    max_retries: int = 3
    """Ray task retries after a system failure (a lost node or worker); not after a failed run."""
    cpus_per_run: int = 0
    """CPUs each Ray task requests (0: what the run starts, :func:`cpus_per_run`)."""
    scratch: str = ''
    """Node-local folder of ``--storage none`` runs ('' = $TMPDIR/ued_ros_sweeps)."""


def options_from_args(args: Any) -> Options:
    """Check the backend options of ``args``; raises ConfigError naming the bad value."""
    from ued_ros.core.errors import ConfigError

    opts = Options(backend=args.backend, address=args.address or 'auto', storage=args.storage,
                   max_retries=args.max_retries, cpus_per_run=args.cpus_per_run,
                   scratch=args.scratch)
    if opts.backend not in BACKENDS:
        raise ConfigError(f'--backend {opts.backend!r}; allowed: {", ".join(BACKENDS)}')
    if opts.storage not in STORAGE:
        raise ConfigError(f'--storage {opts.storage!r}; allowed: {", ".join(STORAGE)}')
    if opts.max_retries < 0 or opts.cpus_per_run < 0:
        raise ConfigError(f'--max-retries {opts.max_retries}, --cpus-per-run '
                          f'{opts.cpus_per_run}; allowed: each >= 0')
    if opts.backend == 'local' and (opts.storage != 'shared' or args.address):
        raise ConfigError(f'--storage {opts.storage} / --address {args.address!r} are Ray '
                          'options; allowed with --backend local: neither')
    if opts.backend == 'ray':
        require_ray()
    return opts


def require_ray() -> Any:
    """Import ray, or raise ConfigError with the one line that says how to install it."""
    from ued_ros.core.errors import ConfigError

    try:
        import ray
    except ImportError:
        raise ConfigError(INSTALL_HINT) from None
    return ray


def cpus_per_run(algo: str, composed: bool) -> int:
    """CPUs a run keeps busy: 1 composed (one process), else a simulator and a policy process
    per student (teacher, curriculum and recorder are light and share them)."""
    from ued_ros.core.algo_graph import algo_graph

    return 1 if composed else 2 * len(algo_graph(algo).roles)


def make_runner(opts: Options, plans: list, scale: Any, out: pathlib.Path, jobs: int,
                domain_base: int, run_timeout: float, stream) -> Any:
    """The runner of ``opts.backend`` for ``plans`` (see the module docstring)."""
    if opts.backend == 'local':
        return LocalRunner(plans, scale, out, jobs, domain_base, run_timeout, stream)
    return RayRunner(opts, plans, scale, out, domain_base, run_timeout, stream)


# --- run-directory helpers of sweep.py and both runners ----------------------------------


def _finished(run_dir: pathlib.Path) -> bool:
    from ued_ros.core.errors import ConfigError
    from ued_ros.analysis.report import load_run

    try:
        return (run_dir / 'run.json').is_file() and load_run(run_dir).finished
    except ConfigError:
        return False


ALGO_CONFIG_PREFIX = 'teacher.algo_config.'


def overrides_for(overrides: Sequence[str], algo: str) -> list[str]:
    """The sweep's ``--set`` overrides that ``algo``'s runs get: a sweep spans algorithms, so a
    ``teacher.algo_config.X=...`` override goes only to the algorithms whose config has field
    X (``--set teacher.algo_config.capacity=500`` sizes the level buffer of those with one),
    as a scale preset's keys do; every other override goes to every run.
    :func:`check_algo_overrides` refuses a key that no algorithm of the sweep has."""
    from ued_ros.cli.train_params import algo_config_fields

    fields = algo_config_fields(algo)
    return [o for o in overrides if not o.startswith(ALGO_CONFIG_PREFIX)
            or o[len(ALGO_CONFIG_PREFIX):].split('=', 1)[0] in fields]


def check_algo_overrides(overrides: Sequence[str], algos: Sequence[str]) -> None:
    """Raise ConfigError for a ``teacher.algo_config.X`` override that no algorithm of
    ``algos`` has (a typo would otherwise reach no run)."""
    from ued_ros.cli.train_params import algo_config_fields
    from ued_ros.core.errors import ConfigError

    known = set().union(*(algo_config_fields(a) for a in algos)) if algos else set()
    for o in overrides:
        if o.startswith(ALGO_CONFIG_PREFIX):
            key = o[len(ALGO_CONFIG_PREFIX):].split('=', 1)[0]
            if key not in known:
                raise ConfigError(
                    f'--set {o!r}: no algorithm of this sweep ({", ".join(algos)}) has '
                    f'algo_config.{key}; allowed: ' + (', '.join(sorted(known)) or 'none (these '
                                                       'algorithms have no algo_config)'))


def _mismatch(run_dir: pathlib.Path, scale: Any, env: str, algo: str, seed: int,
              argv: Sequence[str]) -> list[str]:
    try:
        info = json.loads((run_dir / 'run.json').read_text())
    except (OSError, ValueError):
        return ['run.json unreadable']
    files = [argv[i + 1] for i, a in enumerate(argv) if a == '--params-file']
    want = {'env': env, 'algo': algo, 'seed': seed, 'steps': scale.steps,
            'num_envs': scale.num_envs, 'scale': scale.preset,
            'overrides': overrides_for(scale.overrides, algo), 'params_files': files}
    return [f'{k} is {info.get(k)!r}, requested {v!r}' for k, v in want.items()
            if info.get(k) != v] + _model_mismatch(info, env, [
                argv[i + 1] for i, a in enumerate(argv) if a == '--env-option'])


def _model_mismatch(info: dict, env: str, options: Sequence[str]) -> list[str]:
    """How the env options and model of a run (its run.json ``info``) differ from the
    requested ``options``: the options other than ``xml_file`` by value, the user's own model
    by content (a run holds a copy of it, so paths never match)."""
    from ued_ros.core.env_options import (describe_model, model_record, option_strings,
                                          parse_env_options)
    from ued_ros.core.errors import ConfigError

    def rules(texts: Sequence[str]) -> list[str]:
        return option_strings(parse_env_options(
            env, [t for t in texts if t.split('=', 1)[0].strip() != 'xml_file']))

    try:
        had, asked = rules(info.get('env_options') or ()), rules(options)
        here = model_record(env, parse_env_options(env, list(options)))
    except ConfigError as exc:
        return [f'env options: {exc}']
    out = [f'env_options is {had!r}, requested {asked!r}'] if had != asked else []
    trained = info.get('model')
    if not isinstance(trained, dict) or trained.get('gymnasium_default'):
        # The env's own model (or a run from before models were recorded): the same whatever
        # Gymnasium release ships it, so an upgrade never restarts a study's runs.
        same = bool(here['gymnasium_default'])
    else:
        same = trained.get('tree_sha256') == here['tree_sha256']
    if not same:
        was = describe_model(trained) if isinstance(trained, dict) else "the env's default"
        out.append(f'model is {was}, requested {describe_model(here)}')
    return out


def resume_or_restart(run_dir: pathlib.Path, scale: Any, env: str, algo: str, seed: int,
                      argv: Sequence[str]) -> tuple[list[str], 'int | None', str]:
    """How a run left unfinished in ``run_dir`` goes on (both backends): the ``argv`` to run,
    the checkpoint step it resumes from (None: from step 0) and a note ('' when the
    directory does not exist). It resumes (``ued-ros train --resume``, which keeps the records
    up to the checkpoint) when the directory holds the same configuration (run.json,
    params.yaml); otherwise it is deleted and the note says why the run trains from 0."""
    if not run_dir.exists():
        return list(argv), None, ''
    why_not = ([] if (run_dir / 'params.yaml').is_file() else ['no params.yaml']) + \
        _mismatch(run_dir, scale, env, algo, seed, argv)
    if not why_not:
        step = max(0, _checkpoint_step(run_dir))
        return resume_argv(argv), step, f'resumed from step {step}'
    shutil.rmtree(run_dir)
    return list(argv), None, (f'the earlier attempt\'s run directory was not resumed '
                              f'({"; ".join(why_not)}): trained from step 0')


def _child_env(domain: int, out: pathlib.Path) -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('ROS_LOG_DIR', str(out / 'ros_logs'))
    env['PYTHONUNBUFFERED'] = '1'
    if sys.prefix != sys.base_prefix:
        env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return env


def _last_step(run_dir: pathlib.Path) -> 'int | None':
    path = run_dir / 'logs' / 'protagonist' / 'episodes.csv'
    try:
        with open(path, 'rb') as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - 4096))
            lines = f.read().decode(errors='replace').strip().splitlines()
        return int(lines[-1].split(',', 1)[0]) if len(lines) > 1 else None
    except (OSError, ValueError, IndexError):
        return None


def _loadavg() -> 'list[float] | None':
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _with_check(run_dir: pathlib.Path, ok: bool, text: str) -> tuple[bool, str]:
    """``(ok, text)`` of a trained and evaluated run with ``ued-ros check`` of its records
    added (:func:`ued_ros.cli.check.check_quiet`): not ok if they disagree, its line appended.
    Both runners call it on the run directory the sweep ends with, once it is complete."""
    from ued_ros.cli.check import check_quiet

    checked, more = check_quiet(str(run_dir))
    return ok and checked, '; '.join(t for t in (text, more) if t)


# --- the local runner -----------------------------------------------------------------------


class LocalRunner:
    """Runs the plans on this machine: a thread per job slot, each owning one ROS domain."""

    def __init__(self, plans: list, scale: Any, out: pathlib.Path, jobs: int,
                 domain_base: int, run_timeout: float, stream):
        self.plans, self.scale, self.out = plans, scale, out
        self.jobs, self.domain_base, self.run_timeout = jobs, domain_base, run_timeout
        self.stream = stream
        self.lock = threading.Lock()
        self.stopping = threading.Event()
        self.procs: dict[str, subprocess.Popen] = {}
        self.started = time.time()
        self.load_samples = [_loadavg()]  # at the start, every summary and the end
        self.on_summary: Callable[[], None] = lambda: None  # after every summary line
        self.total = sum(p.status == 'todo' for p in plans)
        self.finished = 0

    def describe(self) -> dict[str, Any]:
        """What sweep.json records under ``backend``."""
        return {'name': 'local', 'storage': 'shared', 'jobs': self.jobs}

    def say(self, text: str) -> None:
        """Print one progress line (threads share the stream)."""
        with self.lock:
            print(text, file=self.stream, flush=True)

    def _train(self, plan: Any, slot: int) -> None:
        plan.domain = self.domain_base + slot
        plan.status = 'running'
        argv, _, plan.note = resume_or_restart(plan.run_dir, self.scale, plan.env, plan.algo,
                                               plan.seed, plan.argv)
        log_dir = self.out / 'logs'
        log_dir.mkdir(parents=True, exist_ok=True)
        t0 = time.time()
        with open(log_dir / f'{plan.name}.train.log', 'a') as log:
            log.write(f'--- {time.strftime("%Y-%m-%dT%H:%M:%S")}: {" ".join(argv[1:])}\n')
            log.flush()
            proc = subprocess.Popen(argv, env=_child_env(plan.domain, self.out),
                                    stdout=log, stderr=subprocess.STDOUT, cwd=self.out,
                                    start_new_session=True)
            with self.lock:
                self.procs[plan.name] = proc
            try:
                deadline = t0 + self.run_timeout if self.run_timeout > 0 else math.inf
                while proc.poll() is None:
                    if self.stopping.is_set() or time.time() > deadline:
                        if time.time() > deadline:
                            plan.note = f'timed out after {self.run_timeout:.0f} s'
                        _stop(proc)
                        break
                    time.sleep(0.5)
                plan.returncode = proc.wait()
            finally:
                with self.lock:
                    self.procs.pop(plan.name, None)
        plan.seconds = time.time() - t0

    def _job(self, plan: Any, slot: int, eval_pool) -> Any:
        from ued_ros.cli.report import evaluate_quiet

        if self.stopping.is_set():
            return plan
        self._train(plan, slot)
        if self.stopping.is_set():
            plan.status = 'stopped'
            plan.note = 'stopped by the user; resumes from its last checkpoint on a rerun'
        elif plan.returncode != 0:
            plan.status = 'failed'
            tail = _tail_lines(self.out / 'logs' / f'{plan.name}.train.log', 1)[:200]
            plan.note = (plan.note + '; ' if plan.note else '') + tail
        else:
            ok, text = eval_pool.submit(evaluate_quiet, str(plan.run_dir), 'protagonist',
                                        self.scale.eval_episodes).result()
            if ok and self.scale.robustness_points:
                from ued_ros.cli.robustness import evaluate_quiet as robustness_quiet

                ok, more = eval_pool.submit(robustness_quiet, str(plan.run_dir), 'protagonist',
                                            self.scale.robustness_points,
                                            self.scale.robustness_episodes).result()
                text += '; ' + more
            ok, text = _with_check(plan.run_dir, ok, text)
            plan.status = 'done' if ok else 'failed'
            plan.note = (plan.note + '; ' if plan.note else '') + text
        with self.lock:
            self.finished += 1
            k = self.finished
        mark = {'done': 'done  ', 'failed': 'FAILED', 'stopped': 'stop  '}.get(plan.status,
                                                                             plan.status)
        self.say(f'[{k:>3}/{self.total}] {mark} {plan.name:<34} {plan.seconds:6.0f} s  '
                 f'domain {plan.domain}  {plan.note}')
        return plan

    def summary(self) -> str:
        """One line: counts, the running runs with their step, an ETA."""
        done = [p for p in self.plans if p.status in ('done', 'failed', 'stopped')]
        running = [p for p in self.plans if p.status == 'running']
        left = sum(p.status == 'todo' for p in self.plans) + len(running)
        elapsed = time.time() - self.started
        eta = ''
        if done and left:
            per = sum(p.seconds for p in done) / len(done)
            eta = f', ETA ~{per * left / self.jobs / 60:.0f} min'
        parts = []
        for p in running:
            step = _last_step(p.run_dir)
            parts.append(f'{p.name} {step if step is not None else "-"}/{self.scale.steps}')
        failed = sum(p.status == 'failed' for p in self.plans)
        return (f'[{elapsed:6.0f} s] {len(done)}/{self.total} finished ({failed} failed), '
                f'{len(running)} running{eta}' + (': ' + ', '.join(parts) if parts else ''))

    def execute(self, summary_period: float) -> None:
        """Run every 'todo' plan, ``jobs`` at a time; a summary line every period."""
        import multiprocessing

        todo = [p for p in self.plans if p.status == 'todo']
        slots = list(range(self.jobs))
        free = threading.Condition()

        def job(plan: Any) -> Any:
            """Take a free job slot (its ROS domain), run the plan, give the slot back."""
            with free:
                while not slots:
                    free.wait()
                slot = slots.pop(0)
            try:
                return self._job(plan, slot, eval_pool)
            finally:
                with free:
                    slots.append(slot)
                    free.notify()

        ctx = multiprocessing.get_context('spawn')
        with concurrent.futures.ProcessPoolExecutor(max(1, self.jobs), mp_context=ctx) \
                as eval_pool, concurrent.futures.ThreadPoolExecutor(self.jobs) as pool:
            futures = [pool.submit(job, p) for p in todo]
            pending = set(futures)
            last = time.time()
            try:
                while pending:
                    _, pending = concurrent.futures.wait(pending, timeout=1.0)
                    if pending and time.time() - last >= summary_period:
                        last = time.time()
                        self.say(self.summary())
                        self.load_samples.append(_loadavg())
                        self.on_summary()
            except KeyboardInterrupt:
                self.stopping.set()
                self.say('interrupted: stopping the running runs (they restart on resume) ...')
                with self.lock:
                    procs = list(self.procs.values())
                for proc in procs:
                    _stop(proc)
                for f in futures:
                    f.cancel()
                concurrent.futures.wait(futures, timeout=60)
                raise
        for f in futures:
            if f.done() and not f.cancelled() and f.exception() is not None:
                raise f.exception()


def _stop(proc: subprocess.Popen) -> None:
    """SIGINT to the run's process group (train shuts its nodes down), then SIGKILL."""
    stop_groups([proc], signal.SIGINT, timeout_s=30.0, kill_timeout_s=5.0)


# --- pieces shared by the task and the driver (pure, unit-tested) ----------------------------


def lock_domain(base: int, span: int = DOMAIN_SPAN, start: int = 0,
                lock_dir: str = '/tmp') -> tuple[int, Any]:
    """A ROS domain in ``base .. base + span - 1`` that no other process on this machine holds,
    and the open lock file that holds it (close it to give the domain back).

    Each domain is an exclusive ``flock`` on ``lock_dir/ued_ros_domain_<id>.lock``; ``start``
    rotates where the search begins. Raises RuntimeError when every domain is held.
    """
    import fcntl

    ids = [d for d in range(base, base + span) if 0 <= d <= MAX_DOMAIN_ID]
    for k in range(len(ids)):
        domain = ids[(start + k) % len(ids)]
        lock = open(os.path.join(lock_dir, f'ued_ros_domain_{domain}.lock'), 'w')
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        return domain, lock
    raise RuntimeError(f'every ROS domain in {ids[0] if ids else base}..'
                       f'{ids[-1] if ids else base} is held by another process on this node')


def resume_argv(argv: Sequence[str]) -> list[str]:
    """``argv`` of a ``ued-ros train`` run as its ``--resume`` (``--set``, ``--params-file``
    and ``--env-option`` dropped: a resumed run keeps its own params.yaml and the options and
    model copy its run.json records)."""
    out: list[str] = []
    skip = False
    for a in argv:
        if skip:
            skip = False
            continue
        if a in ('--set', '--params-file', '--env-option'):
            skip = True
            continue
        out.append(a)
    return out + ['--resume']


def _localize_argv(argv: Sequence[str], run_dir: pathlib.Path, files: dict[str, str],
                   folder: pathlib.Path) -> list[str]:
    """``argv`` with ``--run-dir`` set to ``run_dir`` and each ``--params-file`` written into
    ``folder`` from ``files`` (path on the driver -> text) and pointing there."""
    out = list(argv)
    for i, a in enumerate(out[:-1]):  # noqa: B007 - out[i + 1] is replaced in place
        if a == '--run-dir':
            out[i + 1] = str(run_dir)
        elif a == '--params-file':
            folder.mkdir(parents=True, exist_ok=True)
            key = hashlib.sha1(out[i + 1].encode()).hexdigest()[:8]
            local = folder / f'{key}_{pathlib.Path(out[i + 1]).name}'
            local.write_text(files[out[i + 1]])
            out[i + 1] = str(local)
    return out


def pack_run(run_dir: pathlib.Path) -> bytes:
    """The run directory as a gzipped tar (no bags, no ROS logs, no temporary files). Safe
    while the run writes: a file that is replaced or removed while it is packed is taken as it
    was when opened, or left out (a checkpoint's temporary file)."""
    run_dir = pathlib.Path(run_dir)
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode='w:gz', compresslevel=1) as tar:
        tar.add(str(run_dir), arcname='run', recursive=False)
        for folder, dirs, files in os.walk(run_dir):
            rel = pathlib.Path(folder).relative_to(run_dir)
            if rel == pathlib.Path('.'):
                dirs[:] = [d for d in dirs if d not in _NOT_SENT_BACK and not d.startswith('bag')]
            dirs.sort()
            for d in dirs:
                try:
                    tar.add(os.path.join(folder, d), arcname=str('run' / rel / d),
                            recursive=False)
                except FileNotFoundError:
                    pass
            for f in sorted(files):
                if f.startswith('.tmp-'):
                    continue
                try:
                    with open(os.path.join(folder, f), 'rb') as fh:
                        info = tar.gettarinfo(arcname=str('run' / rel / f), fileobj=fh)
                        tar.addfile(info, fh)
                except FileNotFoundError:
                    pass
    return buf.getvalue()


def unpack_run(data: bytes, run_dir: pathlib.Path, old_path: str,
               more: 'dict[str, str] | None' = None) -> None:
    """Write a :func:`pack_run` archive as ``run_dir`` (replacing it), the paths of the run's
    old location ``old_path`` (and each key of ``more``: old path -> new) in its top-level
    JSON / YAML / text files rewritten (their modification times kept)."""
    run_dir = pathlib.Path(run_dir)
    tmp = run_dir.with_name(run_dir.name + '.unpack')
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(data), mode='r:gz') as tar:
        tar.extractall(tmp, filter='data')
    src = tmp / 'run'
    swap = {k: v for k, v in {old_path: str(run_dir.resolve()), **(more or {})}.items()
            if k and k != v}
    for f in src.iterdir() if swap else ():
        if f.is_file() and f.suffix in ('.json', '.yaml', '.txt'):
            stat = f.stat()
            text = new = f.read_text(errors='surrogateescape')
            for old, to in swap.items():
                new = new.replace(old, to)
            if new != text:
                f.write_text(new, errors='surrogateescape')
                os.utime(f, (stat.st_atime, stat.st_mtime))
    if run_dir.exists():
        shutil.rmtree(run_dir)
    src.rename(run_dir)
    shutil.rmtree(tmp, ignore_errors=True)


def archive_step(data: bytes, role: str = 'protagonist') -> int:
    """Env steps of the policy checkpoint inside a :func:`pack_run` archive (-1: none or
    unreadable)."""
    from ued_ros.core import checkpoint

    try:
        with tarfile.open(fileobj=io.BytesIO(data), mode='r:gz') as tar:
            member = tar.extractfile(f'run/checkpoints/policy_{role}.pt')
            raw = member.read() if member is not None else None
    except (KeyError, tarfile.TarError, OSError):
        return -1
    return checkpoint.policy_steps(raw)


def _checkpoint_step(run_dir: pathlib.Path, role: str = 'protagonist') -> int:
    """Env steps of the run's policy checkpoint (-1: none or unreadable)."""
    from ued_ros.core import checkpoint

    return checkpoint.policy_steps(run_dir / 'checkpoints' / f'policy_{role}.pt')


def _tail_lines(path: pathlib.Path, n: int = 12) -> str:
    try:
        lines = [ln for ln in path.read_text(errors='replace').splitlines() if ln.strip()]
    except OSError:
        return ''
    return '\n'.join(lines[-n:])


# --- the Ray task --------------------------------------------------------------------------


def _node_ip() -> str:
    import ray

    return ray.util.get_node_ip_address()


def run_task(task: dict[str, Any], ledger: Any) -> dict[str, Any]:
    """Train and evaluate one run on this Ray node; return its result (see RayRunner)."""
    import ray

    name = task['name']
    node = _node_ip()
    begun = ray.get(ledger.begin.remote(name, node))
    t0 = time.time()
    domain, lock = lock_domain(task['domain_base'])  # the lowest free one
    result: dict[str, Any] = {'name': name, 'node': node, 'attempt': begun['attempt'],
                              'domain': domain, 'resumed_from': None, 'trained': False,
                              'returncode': None, 'status': 'failed', 'note': '',
                              'started': t0, 'train_s': 0.0, 'eval_s': 0.0}
    try:
        if task['storage'] == 'shared':
            run_dir = pathlib.Path(task['run_dir'])
            log_path = pathlib.Path(task['log'])
            work = run_dir.parent.parent
        else:
            work = pathlib.Path(task['scratch'])
            run_dir = work / 'runs' / name
            log_path = work / 'logs' / f'{name}.train.log'
            shutil.rmtree(run_dir, ignore_errors=True)  # only the ledger's copy counts
            if begun['snapshot'] is not None:
                unpack_run(begun['snapshot'], run_dir, begun['snapshot_path'])
        log_path.parent.mkdir(parents=True, exist_ok=True)
        run_dir.parent.mkdir(parents=True, exist_ok=True)
        argv = [sys.executable, *task['argv'][1:]]
        if task['storage'] == 'none':
            argv = _localize_argv(argv, run_dir, task['params_files'], work / 'params_files')
            result['path_map'] = {b: a for a, b in zip(task['argv'], argv)
                                  if a != b and a in task['params_files']}
        scale = task['scale']
        if begun['stop']:
            result.update(status='stopped', note='cancelled before it started')
        elif _finished(run_dir):
            result['note'] = 'trained by an earlier attempt'
            result['returncode'] = 0
        else:
            # Said in the result: a retry that trains again from step 0 is not silent.
            argv, result['resumed_from'], note = resume_or_restart(
                run_dir, scale, task['env'], task['algo'], task['seed'], argv)
            if result['resumed_from'] is None:
                result['note'] = note
            result['trained'] = True
            t_train = time.time()
            result['returncode'], cancelled = _supervise(
                task, argv, _child_env(domain, work), run_dir, log_path, ledger)
            result['train_s'] = time.time() - t_train
            if cancelled:
                result.update(status='stopped', note='cancelled by the user; resumes on a '
                              f'rerun (ued-ros train exited {result["returncode"]})')
        if result['status'] == 'stopped':
            pass
        elif result['returncode'] == 0:
            from ued_ros.cli.report import evaluate_quiet

            t_eval = time.time()
            ok, text = evaluate_quiet(str(run_dir), 'protagonist', task['eval_episodes'])
            if ok and task['robustness_points']:
                from ued_ros.cli.robustness import evaluate_quiet as robustness_quiet

                ok, more = robustness_quiet(str(run_dir), 'protagonist',
                                            task['robustness_points'],
                                            task['robustness_episodes'])
                text += '; ' + more
            result['eval_s'] = time.time() - t_eval
            result['status'] = 'done' if ok else 'failed'
            result['note'] = '; '.join(t for t in (result['note'], text) if t)
        else:
            result['log_tail'] = _tail_lines(log_path)
            last = result['log_tail'].splitlines()[-1:] or ['']
            result['note'] = f'ued-ros train exited {result["returncode"]}: {last[0][:200]}'
        if task['storage'] == 'none':
            result['files'] = pack_run(run_dir) if run_dir.is_dir() else None
            result['files_path'] = str(run_dir.resolve())
            try:
                result['log'] = log_path.read_bytes()
            except OSError:
                result['log'] = b''
            shutil.rmtree(run_dir, ignore_errors=True)
    finally:
        lock.close()
        result['seconds'] = time.time() - t0
        try:
            ray.get(ledger.end.remote(name, result['status']), timeout=30)
        except Exception:  # noqa: BLE001 - the result itself still goes back
            pass
    return result


def _supervise(task: dict[str, Any], argv: list[str], env: dict[str, str],
               run_dir: pathlib.Path, log_path: pathlib.Path,
               ledger: Any) -> tuple[int, bool]:
    """Run ``ued-ros train``; report its step every second (and, ``--storage none``, each
    new checkpoint) to the ledger; stop it (SIGINT to its group, then SIGKILL) when the
    ledger says the sweep is cancelled, on a KeyboardInterrupt or past ``run_timeout``.
    Return the exit code and whether the run was cancelled."""
    import ray

    from ued_ros.cli.processes import _pdeathsig

    deadline = time.time() + task['run_timeout'] if task['run_timeout'] > 0 else float('inf')
    cancelled = False
    with open(log_path, 'ab') as log:
        log.write(f'--- {time.strftime("%Y-%m-%dT%H:%M:%S")} on {_node_ip()}: '
                  f'{" ".join(argv[1:])}\n'.encode())
        log.flush()
        # Own process group (signalled as one), and SIGTERM when this worker dies with its node.
        proc = subprocess.Popen(argv, env=env, stdout=log, stderr=subprocess.STDOUT,
                                cwd=str(run_dir.parent), start_new_session=True,
                                preexec_fn=_pdeathsig())
        # Snapshots are packed and sent on their own thread, one at a time, so that the
        # step and cancellation polls go on while one is under way (the first one imports
        # torch to read its step: under load that once held the polls for ~55 s).
        sender: 'threading.Thread | None' = None
        sent = {'seen': -1.0}  # the newest checkpoint mtime sent

        def send() -> None:
            sent['seen'] = _send_snapshot(task['name'], run_dir, ledger, sent['seen'])

        try:
            while proc.poll() is None:
                if time.time() > deadline:
                    stop_groups([proc], signal.SIGINT, timeout_s=30.0, kill_timeout_s=5.0)
                    break
                time.sleep(1.0)
                try:
                    cancelled = ray.get(ledger.progress.remote(task['name'],
                                                               _last_step(run_dir)), timeout=10)
                except ray.exceptions.GetTimeoutError:
                    cancelled = False
                if cancelled:
                    stop_groups([proc], signal.SIGINT, timeout_s=30.0, kill_timeout_s=5.0)
                    break
                if task['storage'] == 'none' and (sender is None or not sender.is_alive()):
                    sender = threading.Thread(target=send, daemon=True,
                                              name=f'snapshot-{task["name"]}')
                    sender.start()
        except BaseException:  # cancelled (KeyboardInterrupt) or the worker is shutting down
            stop_groups([proc], signal.SIGINT, timeout_s=20.0, kill_timeout_s=5.0)
            raise
        code = proc.wait()
    if sender is not None:
        sender.join()  # the final snapshot below is the newest: nothing older lands after it
    if task['storage'] == 'none' and code == 0:
        _send_snapshot(task['name'], run_dir, ledger, -1.0, force=True)
    return code, cancelled


def _send_snapshot(name: str, run_dir: pathlib.Path, ledger: Any, seen: float,
                   force: bool = False) -> float:
    """Send the run directory to the ledger when a checkpoint changed since ``seen`` (mtime)."""
    import ray

    ckpts = run_dir / 'checkpoints'
    try:
        newest = max((f.stat().st_mtime for f in ckpts.glob('*.pt')
                      if not f.name.startswith('.tmp-')), default=-1.0)
    except OSError:
        return seen
    if newest <= seen and not force:
        return seen
    if newest < 0 and not force:
        return seen
    try:
        data = pack_run(run_dir)
        # The step of the checkpoint in this archive, not of the file on disk by now.
        ray.get(ledger.put.remote(name, data, str(run_dir.resolve()), archive_step(data)),
                timeout=120)
    except (ray.exceptions.RayError, OSError):
        return seen  # tried again at the next poll; a retry resumes from the last one sent
    return newest


class _Ledger:
    """Ray actor on the driver's node: attempts, placement, step and last snapshot per run."""

    def __init__(self) -> None:
        self.runs: dict[str, dict[str, Any]] = {}
        self.snapshots: dict[str, tuple[bytes, str, int]] = {}
        self.stopping = False

    def begin(self, name: str, node: str) -> dict[str, Any]:
        r = self.runs.setdefault(name, {'attempts': [], 'state': 'todo', 'step': None})
        r['attempts'].append({'node': node, 'started': time.time()})
        r['state'] = 'running'
        snap = self.snapshots.get(name)
        return {'attempt': len(r['attempts']), 'stop': self.stopping,
                'snapshot': snap[0] if snap else None, 'snapshot_path': snap[1] if snap else '',
                'snapshot_step': snap[2] if snap else None}

    def progress(self, name: str, step: 'int | None') -> bool:
        """Record the run's step; return whether the sweep is being cancelled."""
        if name in self.runs:
            self.runs[name]['step'] = step
        return self.stopping

    def stop(self) -> None:
        """Cancel the sweep: running tasks stop their run, tasks yet to start do nothing."""
        self.stopping = True

    def put(self, name: str, data: bytes, path: str, step: int) -> None:
        self.snapshots[name] = (data, path, step)
        if name in self.runs:
            self.runs[name]['saved'] = step

    def end(self, name: str, status: str) -> None:
        if name in self.runs:
            self.runs[name]['state'] = status
        if status == 'done':
            self.snapshots.pop(name, None)

    def state(self) -> dict[str, dict[str, Any]]:
        return self.runs


class RayRunner:
    """Runs the plans as Ray tasks (see the module docstring)."""

    def __init__(self, opts: Options, plans: list, scale: Any, out: pathlib.Path,
                 domain_base: int, run_timeout: float, stream) -> None:
        self.opts, self.plans, self.scale, self.out = opts, plans, scale, out
        self.domain_base, self.run_timeout, self.stream = domain_base, run_timeout, stream
        self.started = time.time()
        self.load_samples = [_loadavg()]
        self.on_summary: Callable[[], None] = lambda: None  # after every summary line
        self.total = sum(p.status == 'todo' for p in plans)
        self.finished = 0
        self.placement: dict[str, dict[str, Any]] = {}
        self.submitted: dict[str, float] = {}
        self.cluster: dict[str, Any] = {}
        self.capacity = 1
        self.ledger = None
        self.key = f'{out.name}_{hashlib.sha1(str(out).encode()).hexdigest()[:8]}'

    def say(self, text: str) -> None:
        """Print one progress line."""
        print(text, file=self.stream, flush=True)

    def describe(self) -> dict[str, Any]:
        """What sweep.json records under ``backend``."""
        return {'name': 'ray', 'address': self.opts.address, 'storage': self.opts.storage,
                'max_retries': self.opts.max_retries, 'cluster': self.cluster,
                'runs': self.placement}

    def _connect(self) -> Any:
        import logging

        ray = require_ray()
        from ued_ros.core.errors import ConfigError

        try:
            ray.init(address=self.opts.address, logging_level=logging.WARNING,
                     log_to_driver=False, configure_logging=True)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(f'--address {self.opts.address!r}: cannot connect to a Ray '
                              f'cluster ({first}); allowed: auto (a cluster this machine '
                              'joined with ray start) or HOST:PORT of a running head') from None
        nodes = [n for n in ray.nodes() if n.get('Alive')]
        self.cluster = {'nodes': [{'ip': n['NodeManagerAddress'],
                                   'cpus': n['Resources'].get('CPU', 0)} for n in nodes],
                        'cpus': sum(n['Resources'].get('CPU', 0) for n in nodes)}
        return ray

    def _cpus(self, plan: Any) -> int:
        return self.opts.cpus_per_run or cpus_per_run(plan.algo, self.scale.composed)

    def _task(self, plan: Any) -> dict[str, Any]:
        scratch = pathlib.Path(self.opts.scratch or pathlib.Path(
            os.environ.get('TMPDIR', '/tmp')) / 'ued_ros_sweeps') / self.key
        return {'name': plan.name, 'env': plan.env, 'algo': plan.algo, 'seed': plan.seed,
                'argv': list(plan.argv), 'run_dir': str(plan.run_dir),
                'log': str(self.out / 'logs' / f'{plan.name}.train.log'),
                'storage': self.opts.storage, 'scratch': str(scratch), 'scale': self.scale,
                'eval_episodes': self.scale.eval_episodes,
                'robustness_points': self.scale.robustness_points,
                'robustness_episodes': self.scale.robustness_episodes,
                'domain_base': self.domain_base, 'run_timeout': self.run_timeout,
                'params_files': {b: pathlib.Path(b).read_text() for a, b in
                                 zip(plan.argv, plan.argv[1:]) if a == '--params-file'}}

    def execute(self, summary_period: float) -> None:
        """Submit every 'todo' plan as a task and collect the results; Ctrl-C cancels."""
        from ued_ros.core.errors import ConfigError

        ray = self._connect()
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        todo = [p for p in self.plans if p.status == 'todo']
        biggest = max((n['cpus'] for n in self.cluster['nodes']), default=0)
        need = max((self._cpus(p) for p in todo), default=1)
        if need > biggest:
            raise ConfigError(f'a run requests {need} CPUs but the largest node of the Ray '
                              f'cluster has {biggest:g}; allowed: --cpus-per-run <= {biggest:g} '
                              'or larger nodes')
        self.capacity = max(1, int(sum(n['cpus'] // need for n in self.cluster['nodes'])))
        self.say(f'ray cluster {self.opts.address}: {len(self.cluster["nodes"])} node(s) ('
                 + ', '.join(f'{n["ip"]} {n["cpus"]:g} CPU' for n in self.cluster['nodes'])
                 + f'); {need} CPU(s) per run, up to {self.capacity} runs at once; storage '
                 f'{self.opts.storage}; up to {self.opts.max_retries} retries after a lost node')
        here = ray.get_runtime_context().get_node_id()
        self.ledger = ray.remote(num_cpus=0)(_Ledger).options(
            scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False)).remote()
        remote = ray.remote(run_task)
        refs = {}
        for p in todo:
            if self.opts.storage == 'none' and (p.run_dir / 'params.yaml').is_file():
                # Left by an interrupted sweep: the task on any node resumes from it.
                ray.get(self.ledger.put.remote(p.name, pack_run(p.run_dir),
                                               str(p.run_dir.resolve()),
                                               _checkpoint_step(p.run_dir)))
            p.status = 'queued'
            self.submitted[p.name] = time.time()
            ref = remote.options(num_cpus=self._cpus(p), max_retries=self.opts.max_retries,
                                 retry_exceptions=False, name=f'ued-ros train {p.name}'
                                 ).remote(self._task(p), self.ledger)
            refs[ref] = p
        pending = list(refs)
        last = time.time()
        # ray.init may have replaced the handlers that turn SIGINT/SIGTERM into Ctrl-C.
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, _raise_interrupt)
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=1.0)
                for ref in ready:
                    self._collect(ray, ref, refs[ref])
                if pending and time.time() - last >= summary_period:
                    last = time.time()
                    self.say(self.summary())
                    self.load_samples.append(_loadavg())
                    self.on_summary()
        except KeyboardInterrupt:
            self.say(f'interrupted: cancelling {len(pending)} Ray task(s) (a rerun resumes '
                     'them) ...')
            self._cancel(ray, pending, refs)
            raise
        finally:
            self._note_attempts(ray)
            ray.shutdown()  # the driver leaves; the cluster stays
            self.ledger = None

    def _cancel(self, ray: Any, pending: list, refs: dict) -> None:
        """Running tasks stop their run (the ledger's flag, seen within a second) and return
        'stopped'; queued ones are cancelled; whatever is left after 60 s is killed."""
        ray.get(self.ledger.stop.remote(), timeout=30)
        state = ray.get(self.ledger.state.remote(), timeout=30)
        for ref in pending:
            if state.get(refs[ref].name, {}).get('state') != 'running':
                ray.cancel(ref, force=False)
        done, rest = ray.wait(pending, num_returns=len(pending), timeout=60.0)
        for ref in done:
            self._collect(ray, ref, refs[ref])
        for ref in rest:
            ray.cancel(ref, force=True)
        for ref in pending:
            p = refs[ref]
            if p.status in ('queued', 'running', 'todo'):
                p.status = 'stopped'
                p.note = 'cancelled by the user; resumes on a rerun'

    def _note_attempts(self, ray: Any) -> None:
        try:
            state = ray.get(self.ledger.state.remote(), timeout=30)
        except Exception:  # noqa: BLE001 - the sweep's results do not depend on it
            return
        for name, r in state.items():
            self.placement.setdefault(name, {})['attempts'] = [
                a['node'] for a in r['attempts']]

    def _collect(self, ray: Any, ref: Any, plan: Any) -> None:
        try:
            res = ray.get(ref)
        except ray.exceptions.TaskCancelledError:
            plan.status, plan.note = 'stopped', 'cancelled; resumes on a rerun'
            return
        except ray.exceptions.RayError as exc:
            last = (str(exc).strip().splitlines() or [type(exc).__name__])[-1][:300]
            plan.status = 'failed'
            if isinstance(exc, ray.exceptions.RayTaskError):  # raised by run_task: no retry
                plan.note = f'the task failed (not retried): {last}'
            else:
                plan.note = (f'Ray gave up after {self.opts.max_retries} retries: '
                             f'{type(exc).__name__}: {last}')
            self._line(plan, '-', None)
            return
        if self.opts.storage == 'none':
            self._write_back(plan, res)
        if res['status'] != 'stopped' and res['returncode'] == 0:  # trained and evaluated
            ok, res['note'] = _with_check(plan.run_dir, res['status'] == 'done', res['note'])
            res['status'] = 'done' if ok else 'failed'
        plan.status = res['status']
        plan.returncode = res['returncode']
        plan.seconds = res['seconds']
        plan.domain = res['domain']
        how = []
        if res['attempt'] > 1:
            how.append(f'attempt {res["attempt"]}')
        if res['resumed_from'] is not None:
            how.append(f'resumed from step {res["resumed_from"]}')
        plan.note = '; '.join(how + [res['note']] if res['note'] else how)
        self.placement[plan.name] = {
            'node': res['node'], 'attempt': res['attempt'], 'resumed_from': res['resumed_from'],
            'trained': res['trained'], 'seconds': res['seconds'], 'domain': res['domain'],
            # Per-task overhead: submit -> the (last) attempt starts on its node (scheduling,
            # worker start, earlier attempts), the task's own time around the train and
            # evaluation processes (domain lock, resume check, packing), and the way back.
            'start_latency_s': res['started'] - self.submitted.get(plan.name, res['started']),
            'train_s': res['train_s'], 'eval_s': res['eval_s'],
            'task_other_s': res['seconds'] - res['train_s'] - res['eval_s'],
            'return_s': time.time() - res['started'] - res['seconds']}
        self._line(plan, res['node'], res.get('log_tail'))

    def _write_back(self, plan: Any, res: dict[str, Any]) -> None:
        logs = self.out / 'logs'
        logs.mkdir(parents=True, exist_ok=True)
        (logs / f'{plan.name}.train.log').write_bytes(res.get('log') or b'')
        if res.get('files'):
            unpack_run(res['files'], plan.run_dir, res['files_path'], res.get('path_map'))

    def _line(self, plan: Any, node: str, tail: 'str | None') -> None:
        self.finished += 1
        mark = {'done': 'done  ', 'failed': 'FAILED', 'stopped': 'stop  '}.get(plan.status,
                                                                             plan.status)
        self.say(f'[{self.finished:>3}/{self.total}] {mark} {plan.name:<34} {plan.seconds:6.0f} '
                 f's  node {node} domain {plan.domain}  {plan.note}')
        if tail:
            self.say('      log tail (' + str(self.out / 'logs' / f'{plan.name}.train.log')
                     + '):\n' + '\n'.join('      | ' + ln for ln in tail.splitlines()))

    def summary(self) -> str:
        """One line: done / running / failed counts, the running runs (node, step), an ETA."""
        state: dict[str, Any] = {}
        if self.ledger is not None:
            import ray

            try:
                state = ray.get(self.ledger.state.remote(), timeout=10)
            except Exception:  # noqa: BLE001 - a summary without placement
                state = {}
        ours = {p.name: p for p in self.plans}
        for name, r in state.items():
            p = ours.get(name)
            if p is not None and p.status == 'queued' and r['state'] == 'running':
                p.status = 'running'
        done = [p for p in self.plans if p.status in ('done', 'failed', 'stopped')]
        running = [n for n, r in state.items() if r['state'] == 'running'
                   and ours.get(n) is not None and ours[n].status in ('queued', 'running')]
        queued = sum(p.status == 'queued' for p in self.plans)
        failed = sum(p.status == 'failed' for p in self.plans)
        elapsed = time.time() - self.started
        eta = ''
        finished_ok = [p for p in done if p.seconds > 0]
        left = len(running) + max(0, queued)
        if finished_ok and left:
            per = sum(p.seconds for p in finished_ok) / len(finished_ok)
            eta = f', ETA ~{per * left / self.capacity / 60:.1f} min'
        parts = []
        for n in running:
            r = state[n]
            step = r.get('step')
            parts.append(f'{n} @{r["attempts"][-1]["node"]} {step if step is not None else "-"}'
                         f'/{self.scale.steps}' + (f' (attempt {len(r["attempts"])})'
                                                   if len(r['attempts']) > 1 else '')
                         + (f' [checkpoint {r["saved"]} at the driver]'
                            if r.get('saved') is not None else ''))
        return (f'[{elapsed:6.0f} s] {len(done) - failed}/{self.total} done, {len(running)} '
                f'running, {max(0, queued)} queued, {failed} failed{eta}'
                + (': ' + ', '.join(parts) if parts else ''))
