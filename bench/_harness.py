"""Shared machinery of bench/perf.py and bench/learning.py: processes, ROS domains, the graph.

Every ROS process started here runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, a ROS
domain of its own from 10-19, outside the test suite's 20-99 (``BENCH_DOMAIN_BASE`` and
``BENCH_DOMAIN_COUNT`` move and size the range), and ``ROS_LOG_DIR`` in a temporary
directory: no traffic leaves the host.
"""

from __future__ import annotations

import itertools
import json
import os
import pathlib
import platform
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Iterable, Sequence

REPO = pathlib.Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
PY = sys.executable
WORKERS = REPO / 'bench' / '_workers.py'

_BASE = int(os.environ.get('BENCH_DOMAIN_BASE', '10'))
_COUNT = int(os.environ.get('BENCH_DOMAIN_COUNT', '10'))
_DOMAINS = itertools.cycle(range(_BASE, _BASE + _COUNT))


def next_domain() -> int:
    """The next ROS domain id of the benchmark's range (10-19 unless BENCH_DOMAIN_BASE and
    BENCH_DOMAIN_COUNT say otherwise: base .. base + count - 1)."""
    return next(_DOMAINS)


def ros_env(domain: int, log_dir: pathlib.Path) -> dict[str, str]:
    """Environment of a benchmark ROS process: its domain, localhost discovery, a log dir."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_LOG_DIR=str(log_dir), PYTHONUNBUFFERED='1')
    env.pop('ROS_LOCALHOST_ONLY', None)
    if sys.prefix != sys.base_prefix:
        env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return env


def log(msg: str) -> None:
    """Progress line on stderr (the table goes to stdout)."""
    print(f'[{time.strftime("%H:%M:%S")}] {msg}', file=sys.stderr, flush=True)


# ------------------------------------------------------------------------------ machine
def cpu_model() -> str:
    """CPU model name from /proc/cpuinfo (platform.processor() elsewhere)."""
    try:
        for line in pathlib.Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def gpu_name(device: str) -> str | None:
    """Name of the CUDA device, or None for a CPU run."""
    if not device.startswith('cuda'):
        return None
    import torch

    return torch.cuda.get_device_name(torch.device(device))


def host_tag(device: str) -> str:
    """Short file-name tag of this machine kind: cpu model, core count, accelerator."""
    name = cpu_model().lower()
    name = re.sub(r'\(r\)|\(tm\)|cpu|processor|@.*$', ' ', name)
    name = re.sub(r'[^a-z0-9]+', '-', name).strip('-') or 'cpu'
    tag = f'{name}-{os.cpu_count()}c'
    gpu = gpu_name(device)
    if gpu:
        tag += '-' + re.sub(r'[^a-z0-9]+', '-', gpu.lower()).strip('-')
    return tag


def code_commit(tree: pathlib.Path = REPO) -> str:
    """The measured tree's commit: its ``COMMIT`` file (an exported snapshot), else git HEAD
    (``+dirty`` when a tracked file differs from it); ``''`` when neither is there."""
    from ued_ros.core import provenance

    mark = pathlib.Path(tree) / 'COMMIT'
    if mark.is_file():
        return mark.read_text().strip()
    info = provenance.git_info(tree)
    return '' if info['commit'] == provenance.UNKNOWN else provenance.commit_of({'git': info})


def machine_info(device: str) -> dict[str, Any]:
    """What the numbers were measured on (versions included)."""
    import gymnasium
    import mujoco
    import numpy
    import torch

    info: dict[str, Any] = {
        'cpu': cpu_model(), 'cores': os.cpu_count(), 'python': platform.python_version(),
        'torch': torch.__version__, 'numpy': numpy.__version__,
        'gymnasium': gymnasium.__version__, 'mujoco': mujoco.__version__,
        'device': device, 'gpu': gpu_name(device), 'platform': platform.platform()}
    try:
        import stable_baselines3

        info['stable_baselines3'] = stable_baselines3.__version__
    except ImportError:
        info['stable_baselines3'] = None
    try:
        from importlib.metadata import version

        info['rclpy'] = version('ros-jazzy-rclpy')
    except Exception:  # noqa: BLE001 - informative only
        info['rclpy'] = None
    return info


def write_result(res: dict[str, Any], out: str, stem: str) -> pathlib.Path:
    """Write ``res`` as JSON to ``out``, or to ``results/bench/<stem>_<host tag>.json``."""
    path = pathlib.Path(out) if out else (
        REPO / 'results' / 'bench' / f'{stem}_{host_tag("cpu")}.json')
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2) + '\n')
    return path


def train_runs(args: list[str], work: pathlib.Path, copies: int = 1,
               timeout: float = 1800) -> dict[str, Any]:
    """Wall seconds of ``copies`` runs of ``ued-ros train ARGS`` started together.

    Copy ``i`` trains with ``--seed i`` in ``work/copy_<i>/run``, in its own ROS domain and log
    dir (as a sweep's ``--jobs N`` runs do). Raises with the log's tail when a run fails.
    Returns ``wall_s`` (until the last run ended), each run's wall seconds and the commands.
    """
    from ued_ros.core.procs import stop_groups

    procs, cmds, logs = [], [], []
    t = time.monotonic()
    try:
        for i in range(copies):
            d = work / f'copy_{i}'
            (d / 'ros_logs').mkdir(parents=True)
            cmd = [PY, '-m', 'ued_ros.cli.main', 'train', *args, '--seed', str(i),
                   '--run-dir', str(d / 'run')]
            logs.append(d / 'train.log')
            with open(logs[-1], 'w') as fh:
                procs.append(subprocess.Popen(cmd, env=ros_env(next_domain(), d / 'ros_logs'),
                                              stdout=fh, stderr=subprocess.STDOUT, cwd=d,
                                              start_new_session=True))
            cmds.append(' '.join(cmd))
        walls = []
        for p, cmd, log_path in zip(procs, cmds, logs):
            try:
                rc = p.wait(max(1.0, timeout - (time.monotonic() - t)))
            except subprocess.TimeoutExpired:
                raise RuntimeError(f'{cmd} ran past {timeout:.0f} s') from None
            walls.append(time.monotonic() - t)
            if rc != 0:
                raise RuntimeError(f'{cmd} exited {rc}:\n' + log_path.read_text()[-3000:])
    finally:
        # A run past its time, a failed one's partner, an interrupted bench: no node outlives it.
        running = [p for p in procs if p.poll() is None]
        if running:
            stop_groups(running, signal.SIGINT, timeout_s=20.0, kill_timeout_s=10.0)
    return {'wall_s': max(walls), 'run_wall_s': walls, 'commands': cmds}


def result_header(**fields: Any) -> dict[str, Any]:
    """The fields every bench script's result starts with: its command, the machine, the code
    commit, the start time and load; then ``fields``."""
    return {'command': ' '.join([PY, *sys.argv]), 'machine': machine_info('cpu'),
            'code_commit': code_commit(), 'started': time.strftime('%Y-%m-%dT%H:%M:%S%z'),
            'load_start': loadavg(), **fields}


def finish(res: dict[str, Any], out: str, stem: str, heading: tuple[str, str],
           tables: Sequence[tuple[dict[str, Any], str]]) -> int:
    """Close a bench script's result: the load at the end, the JSON (:func:`write_result`),
    then the tables on stdout (``heading``: the two column titles; each table a mapping and
    its values' format) and the path. Returns 0, the script's exit code."""
    res['load_end'] = loadavg()
    path = write_result(res, out, stem)
    width = max([len(heading[0])] + [len(k) for rows, _ in tables for k in rows]) + 2
    print(f'{heading[0]:<{width}} {heading[1]:>18}')
    for rows, fmt in tables:
        for k, v in rows.items():
            print(f'{k:<{width}} {format(v, fmt):>18}')
    print(f'wrote {path}')
    return 0


def loadavg() -> list[float]:
    """1, 5 and 15 minute load averages (how busy the shared machine was)."""
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


# ------------------------------------------------------------------------------ workers
def run_worker(name: str, args: dict[str, Any], timeout: float = 900,
               env: dict[str, str] | None = None) -> dict[str, Any]:
    """Run ``bench/_workers.py NAME`` in a fresh process; return its RESULT json."""
    cmd = [PY, str(WORKERS), name, json.dumps(args)]
    with tempfile.TemporaryDirectory(prefix='ued_bench_') as tmp:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=tmp,
                              env=env)
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith('RESULT '):
            return json.loads(line[7:])
    raise RuntimeError(f'worker {name} failed (exit {proc.returncode}):\n'
                       f'{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}')


# ------------------------------------------------------------------------------ the graph
class GraphRun:
    """One ``ued-ros train`` run (supervisor + simulator, policy, curriculum, teacher processes).

    The benchmark process joins the run's ROS domain with a private rclpy context and records
    every ``/ued/<role>/policy_stats`` message (steps, updates, update time). The run is stopped
    with SIGINT (as a user's Ctrl-C) once ``done(samples)`` says the window is complete.
    """

    RUN_ID = 'bench'
    """Run id of a ``ued-ros train`` run here (its nodes live under ``/ued/bench``)."""
    namespace = f'/ued/{RUN_ID}'
    """Namespace the observer subscribes in (``<role>/policy_stats``)."""

    def __init__(self, env_id: str, *, steps: int = 10**9, num_envs: int = 1,
                 algo: str = 'dr', scale: str = 'small', overrides: Iterable[str] = (),
                 record: bool = False, workdir: pathlib.Path, role: str = 'protagonist'):
        self.env_id, self.steps, self.num_envs = env_id, steps, num_envs
        self.algo, self.scale, self.record, self.role = algo, scale, record, role
        self.overrides = list(overrides)
        self.workdir = pathlib.Path(workdir)
        self.run_dir = self.workdir / 'run'
        self.domain = next_domain()
        self.samples: list[dict[str, float]] = []
        self.returncode: int | None = None

    def command(self) -> list[str]:
        """The ``ued-ros train`` command line of this run."""
        cmd = [PY, '-m', 'ued_ros.cli.main', 'train', '--env', self.env_id, '--algo',
               self.algo, '--steps', str(self.steps), '--num-envs', str(self.num_envs),
               '--scale', self.scale, '--run-dir', str(self.run_dir), '--run-id', self.RUN_ID]
        if not self.record:
            cmd.append('--no-record')
        for o in self.overrides:
            cmd += ['--set', o]
        return cmd

    def commands(self) -> list[list[str]]:
        """The processes to start; the first one's exit ends the run."""
        return [self.command()]

    def run(self, done: Callable[[list[dict[str, float]]], bool],
            timeout_s: float) -> list[dict[str, float]]:
        """Start the graph, collect stats until ``done(samples)`` (or the graph ends), stop it.

        Each sample is the policy_stats message as a dict plus ``t`` (its stamp, seconds).
        """
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from ued_ros_msgs.msg import Metrics

        from ued_ros.core.procs import stop_groups
        from ued_ros.ros.common import EVENT_QOS

        self.workdir.mkdir(parents=True, exist_ok=True)
        logs = self.workdir / 'ros_logs'
        logs.mkdir(exist_ok=True)
        env = ros_env(self.domain, logs)
        self.log_path = self.workdir / 'train.log'
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=self.domain,
                   args=['--ros-args', '--log-level', 'warn'])
        node = rclpy.create_node('bench_observer', namespace=self.namespace, context=ctx,
                                 start_parameter_services=False)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)

        procs: list[subprocess.Popen] = []

        def on_stats(msg) -> None:
            d = dict(zip(msg.names, msg.values))
            d['t'] = msg.stamp.sec + 1e-9 * msg.stamp.nanosec
            d['cpu_s'] = sum(tree_cpu_seconds(p.pid) for p in procs)
            self.samples.append(d)

        node.create_subscription(Metrics, f'{self.role}/policy_stats', on_stats, EVENT_QOS)
        fh = open(self.log_path, 'w')
        for cmd in self.commands():
            procs.append(subprocess.Popen(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT,
                                          cwd=self.workdir, start_new_session=True))
        main = procs[0]
        t0 = time.monotonic()
        try:
            while time.monotonic() - t0 < timeout_s:
                executor.spin_once(timeout_sec=0.1)
                if main.poll() is not None:
                    break
                if self.samples and done(self.samples):
                    break
            else:
                log(f'graph run timed out after {timeout_s:.0f} s')
        finally:
            stop_groups(procs, signal.SIGINT, timeout_s=40.0, kill_timeout_s=10.0)
            self.returncode = main.returncode
            fh.close()
            executor.shutdown()
            node.destroy_node()
            rclpy.shutdown(context=ctx)
        return self.samples

    def tail(self, n: int = 30) -> str:
        """The last lines of the supervisor's and the policy's logs (for error messages)."""
        out = []
        for path in [self.log_path, *sorted((self.run_dir / 'proc').glob('*policy.log'))]:
            if not path.is_file():
                continue
            try:
                out.append(f'--- {path}\n' + ''.join(path.read_text().splitlines(True)[-n:]))
            except OSError:
                pass
        return '\n'.join(out)


class NodesRun(GraphRun):
    """Only a simulator and a policy process in lockstep, no teacher: a fixed default level.

    The simulator starts at once on the unmodified environment (no level ever arrives) and
    repeats it every episode; ``policy_params`` are ``-p`` assignments of the policy node.
    """

    namespace = '/ued'  # bare nodes: no run id

    def __init__(self, env_id: str, *, policy_params: Iterable[str], num_envs: int = 1,
                 seed: int = 0, workdir: pathlib.Path):
        super().__init__(env_id, num_envs=num_envs, workdir=workdir)
        self.seed = seed
        self.policy_params = list(policy_params)

    def commands(self) -> list[list[str]]:
        """Policy (main) and simulator node processes."""
        ns = f'/ued/{self.role}'
        base = ['--ros-args', '-r', f'__ns:={ns}', '-p', f'env:={self.env_id}', '-p',
                f'num_envs:={self.num_envs}']
        policy = [PY, '-m', 'ued_ros.ros.policy_node', *base, '-p', 'stats_period_s:=0.5',
                  '-p', f'sac.seed:={self.seed}']
        for p in self.policy_params:
            policy += ['-p', p]
        sim = [PY, '-m', 'ued_ros.ros.simulator_node', *base, '-p', f'seed:={self.seed}',
               '-p', 'initial_level_timeout_s:=0.0']
        return [policy, sim]

    def command(self) -> list[str]:
        """The policy command (the run's main process)."""
        return self.commands()[0]


def tree_cpu_seconds(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` and all its descendants (Linux /proc)."""
    tick = os.sysconf('SC_CLK_TCK')
    stats: dict[int, tuple[int, float]] = {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            raw = pathlib.Path(f'/proc/{entry}/stat').read_text()
        except OSError:
            continue
        fields = raw[raw.rindex(')') + 2:].split()
        stats[int(entry)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    tree, frontier = {pid}, [pid]
    while frontier:
        parent = frontier.pop()
        for child, (ppid, _) in stats.items():
            if ppid == parent and child not in tree:
                tree.add(child)
                frontier.append(child)
    return sum(stats[p][1] for p in tree if p in stats)


def window(samples: list[dict[str, float]], start: Callable[[dict[str, float]], bool]
           ) -> tuple[dict[str, float], dict[str, float]] | None:
    """First sample meeting ``start`` and the last sample, or None if none met it."""
    first = next((s for s in samples if start(s)), None)
    if first is None or samples[-1] is first:
        return None
    return first, samples[-1]


def window_done(start: Callable[[dict[str, float]], bool], seconds: float
                ) -> Callable[[list[dict[str, float]]], bool]:
    """``done`` predicate: ``seconds`` of stats since the first sample meeting ``start``."""
    def done(samples: list[dict[str, float]]) -> bool:
        w = window(samples, start)
        return w is not None and w[1]['t'] - w[0]['t'] >= seconds

    return done


def rate(samples: list[dict[str, float]], start: Callable[[dict[str, float]], bool]
         ) -> dict[str, float]:
    """Steps/s (and updates/s) between the first sample meeting ``start`` and the last one."""
    w = window(samples, start)
    if w is None:
        raise RuntimeError('the graph never reached the measurement window; samples: '
                           f'{samples[-3:]}')
    a, b = w
    dt = b['t'] - a['t']
    du = b.get('updates', 0.0) - a.get('updates', 0.0)
    upd = [s['train/update_s'] for s in samples if s is not a and a['t'] < s['t'] <= b['t']
           and s.get('train/update_s') is not None]
    cpu = b['cpu_s'] - a['cpu_s']
    return {'steps_per_s': (b['steps'] - a['steps']) / dt, 'updates_per_s': du / dt,
            'cpu_s': cpu, 'steps_per_cpu_s': (b['steps'] - a['steps']) / cpu if cpu else None,
            'window_s': dt, 'window_steps': b['steps'] - a['steps'], 'window_updates': du,
            'update_ms_last': 1e3 * statistics.median(upd) if upd else None}


# ------------------------------------------------------------------------------ statistics
def summary(values: list[float]) -> dict[str, Any]:
    """Median, min, max and relative spread ((max - min) / median) of repeated figures."""
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return {'median': None, 'min': None, 'max': None, 'spread': None, 'n': 0, 'values': []}
    med = statistics.median(vals)
    return {'median': med, 'min': min(vals), 'max': max(vals),
            'spread': (max(vals) - min(vals)) / med if med else None, 'n': len(vals),
            'values': vals}
