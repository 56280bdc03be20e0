"""``ued-ros train``: start the node graph for one run, supervise it, write the run directory.

The graph is simulator + policy per student role, teacher, curriculum and recorder, each a
separate process by default (``--composed``: all nodes in one process). The run directory
holds the resolved parameters (``params.yaml``, loaded by every node with ``--params-file``),
the command line, per-node logs, CSV metrics, checkpoints and the bag.

Supervision (see docs/RELIABILITY.md). A node that dies is restarted, up to ``--max-restarts``
times each: the policy and the teacher resume from their checkpoints, a simulator starts its
episodes afresh (the policy discards the interrupted ones), a recorder gets a new bag and its
unfinished one is repaired. Exit code 2 (bad input) or 3 (numerical fault) of any node ends the
run with that code and its log tail. Nodes die with the supervisor (``PR_SET_PDEATHSIG``), so a
killed ``ued-ros train`` leaves no orphans. ``--resume`` continues a run directory: every input
is checked (run.json, params.yaml, each checkpoint against env, role, algorithm and network
shapes) before anything on disk changes.
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Any

from ued_ros.core.algo_graph import FOREIGN_MARK, algo_graph, check_run_id, make_run_id
from ued_ros.core.errors import ConfigError, UedError
from ued_ros.core.params_files import NodeParams, dump_params, load_params_file, merge
from ued_ros.core.procs import stop_groups
from ued_ros.core.simulators import check_simulators, shared_remaps, simulator_namespace

__all__ = ['RunSpec', 'build_params', 'train', 'params_dir', 'node_key', 'NODES']

NODES = ('simulator', 'policy', 'curriculum', 'teacher', 'recorder')


def params_dir() -> pathlib.Path:
    """The params/ folder: the source checkout's, else the installed share/ued_ros/params."""
    here = pathlib.Path(__file__).resolve().parents[2] / 'params'
    if here.is_dir():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return pathlib.Path(get_package_share_directory('ued_ros')) / 'params'
    except Exception:  # noqa: BLE001 - fall through to the prefix guess
        return pathlib.Path(sys.prefix) / 'share' / 'ued_ros' / 'params'


def node_key(name: str) -> str:
    """Params-file key matching node ``name`` in any namespace."""
    return f'/**/{name}'


@dataclass
class RunSpec:
    """Everything that defines one training run."""

    env: str = 'Hopper-v5'
    """Gymnasium MuJoCo v5 environment id."""
    algo: str = 'dr'
    """Curriculum algorithm (registry name)."""
    steps: int = 20000
    """Env steps of the protagonist over all slots."""
    seed: int = 0
    """Seed of every node (slot i of a simulator uses seed + i)."""
    num_envs: int = 1
    """Env slots per simulator."""
    simulators: int = 1
    """Simulator processes per student (K): the policy learns from K x num_envs slots."""
    obs_mode: str = 'full'
    """Observation: 'full' (Gymnasium default) or 'proprioceptive' (deployable Ant/Humanoid)."""
    scale: str = 'small'
    """Preset of params/scales/<scale>.yaml applied before user files."""
    run_dir: str = ''
    """Run directory ('' = runs/<env>_<algo>_s<seed>)."""
    params_files: list[str] = field(default_factory=list)
    """User params files applied after the presets."""
    overrides: list[str] = field(default_factory=list)
    """node.param=value overrides applied last."""
    record: bool = True
    """Record the teacher and episode topics to a bag."""
    composed: bool = False
    """All nodes in one process instead of one process per node."""
    resume: bool = False
    """Continue an existing run directory from its checkpoints."""
    max_restarts: int = 3
    """Restarts per node before the run is given up."""
    sources: dict = field(default_factory=dict, repr=False)
    """(node, parameter) -> where the user set it (filled by :func:`build_params`)."""
    progress_period_s: float = 5.0
    """Seconds between progress lines."""
    run_id: str = ''
    """Run id ('' = a fresh ``<env>_<algo>_s<seed>_<6 hex>``; --resume keeps the run's)."""
    only: str = 'all'
    """Nodes started here: ``all``, ``simulators`` or ``learner`` (the rest; multi-host)."""


EXIT_BAD_INPUT = 2
"""Exit code of a node (or ``ued-ros``) that rejected its input."""
EXIT_NUMERICAL = 3
"""Exit code of a policy that hit a NaN/Inf loss or action (its last good checkpoint is kept)."""
EXIT_DISTURBED = 4
"""Exit code of a run whose streams were disturbed: foreign messages (another run in its
namespace), lost states, or simulator restarts that this supervisor did not cause."""
ONLY = ('all', 'simulators', 'learner')
"""Allowed ``--only`` values: every node, the simulators, or policy/teacher/curriculum/recorder."""
EXIT_STREAM_LOST = 5
"""Exit code of a policy that got no state for ``give_up_after_s`` (checkpoint saved)."""
FATAL = {EXIT_BAD_INPUT: 'rejected its input', EXIT_NUMERICAL: 'hit a numerical fault',
         EXIT_STREAM_LOST: 'lost its simulator stream (link or host gone; a checkpoint was '
                           'saved: continue with --resume)'}


def _parse_override(text: str) -> tuple[str, str, Any]:
    import yaml

    if '=' not in text or '.' not in text.split('=', 1)[0]:
        raise ConfigError(f'override {text!r} must look like node.param=value '
                          f'(node: one of {", ".join(NODES)})')
    lhs, rhs = text.split('=', 1)
    node, param = lhs.split('.', 1)
    if node not in NODES:
        raise ConfigError(f'override {text!r}: unknown node {node!r}; allowed: '
                          f'{", ".join(NODES)}')
    return node, param, yaml.safe_load(rhs)


def build_params(spec: RunSpec, roles: tuple[str, ...]) -> NodeParams:
    """Merge node defaults, the scale preset, the algorithm overlay, user files and flags."""
    pdir = params_dir()
    layers = [load_params_file(pdir / f'{n}.yaml') for n in NODES]
    scale_file = pdir / 'scales' / f'{spec.scale}.yaml'
    if not scale_file.is_file():
        scales = sorted(p.stem for p in (pdir / 'scales').glob('*.yaml'))
        from ued_ros.core.errors import UnknownNameError

        raise UnknownNameError('scale', spec.scale, scales)
    # Order: node defaults, the algorithm's paper values, the scale preset, user files, flags.
    algo_file = pdir / 'algos' / f'{spec.algo}.yaml'
    if algo_file.is_file():
        layers.append(load_params_file(algo_file))
    # Value scores cost the policy a forward pass over every finished episode: only the
    # algorithms that read them get them (user files and --set can still turn them on).
    graph = algo_graph(spec.algo)
    layers.append({node_key('policy'): {'score_episodes': graph.score_episodes}})
    layers.append(_only_algo_fields(load_params_file(scale_file), spec.algo))
    layers += [_user_file(spec, p) for p in spec.params_files]
    params = merge(*layers)
    run = pathlib.Path(spec.run_dir).resolve()
    common = {'env': spec.env, 'seed': spec.seed}
    flags: NodeParams = {
        node_key('simulator'): {**common, 'num_envs': spec.num_envs, 'obs_mode': spec.obs_mode},
        node_key('policy'): {'env': spec.env, 'num_envs': spec.num_envs * spec.simulators,
                             'simulators': spec.simulators, 'total_steps': spec.steps,
                             'obs_mode': spec.obs_mode,
                             'sac.seed': spec.seed, 'log_dir': str(run / 'logs'),
                             'resume': True},
        node_key('teacher'): {**common, 'algo': spec.algo,
                              'checkpoint_path': str(run / 'checkpoints' / 'teacher.pt'),
                              'log_dir': str(run / 'logs'), 'resume': True},
        node_key('curriculum'): {'roles': list(roles), 'simulators': spec.simulators,
                                 'num_envs': spec.num_envs},
        node_key('recorder'): {'bag_path': str(run / 'bag'),
                               'topics': graph.recorder_topics(spec.simulators)},
    }
    params = merge(params, flags)
    for text in spec.overrides:
        node, param, value = _parse_override(text)
        params.setdefault(node_key(node), {})[param] = value
        spec.sources[(node, param)] = f'--set {text!r}'
    from ued_ros.core.levels import level_space

    return _floats_where_floats(params, merge(*layers[:len(NODES)]),
                                level_space(spec.env).float_names)


def _floats_where_floats(params: NodeParams, defaults: NodeParams,
                         level_names: 'tuple[str, ...] | list[str]') -> NodeParams:
    """``gravity=12`` is YAML int 12: make it 12.0 where the parameter is a double.

    Doubles are the level parameters ``env_<i>.<name>`` and every key whose default is a float.
    """
    import re

    for node, values in params.items():
        for key, value in values.items():
            level = re.fullmatch(r'env_\d+\.(\w+)', key)
            is_double = (level is not None and level.group(1) in level_names) or \
                isinstance(defaults.get(node, {}).get(key), float)
            if is_double and isinstance(value, int) and not isinstance(value, bool):
                values[key] = float(value)
    return params


def _user_file(spec: RunSpec, path: str) -> NodeParams:
    """Load a user params file; every node key must match a ued_ros node; note the sources."""
    layer = load_params_file(path)
    for key, values in layer.items():
        last = key.rstrip('/').rsplit('/', 1)[-1]
        if last not in NODES and last not in ('*', '**'):
            raise ConfigError(
                f'params file {str(path)!r}: node key {key!r} matches no ued_ros node; allowed: '
                f'{", ".join(node_key(n) for n in NODES)} (or /ued[/<role>]/<node>)')
        for param in values:
            for node in (NODES if last in ('*', '**') else (last,)):
                spec.sources[(node, param)] = f'params file {str(path)!r}'
    return layer


def _only_algo_fields(layer: NodeParams, algo: str) -> NodeParams:
    """Keep a preset's ``algo_config.*`` teacher keys only where ``algo`` has that field.

    Scale presets set buffer sizes, PPO rollouts and VAE steps for every algorithm at once; a
    user's own params file is not filtered (an unknown key there is an error).
    """
    import dataclasses

    from ued_ros.core.teachers.base import REGISTRY, algorithm_names

    algorithm_names()
    cls = REGISTRY.get(algo)
    fields = {f.name for f in dataclasses.fields(cls.config_cls)} \
        if cls is not None and cls.config_cls is not None else set()
    out: NodeParams = {}
    for node, params in layer.items():
        out[node] = {k: v for k, v in params.items()
                     if not (node == node_key('teacher') and k.startswith('algo_config.')
                             and k.split('.', 1)[1] not in fields)}
    return out


def _pdeathsig():
    """A preexec_fn making the child get SIGTERM when the supervisor dies (Linux), or None."""
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1

    def preexec() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGTERM))

    return preexec


class _Proc:
    """One supervised node process (``argv`` may be a function, called at every start).

    Created stopped: :meth:`start` starts it (``_start_here``).
    """

    def __init__(self, name: str, argv: 'list[str] | Any', env: dict[str, str],
                 log: pathlib.Path):
        self.name, self.argv, self.env, self.log = name, argv, env, log
        self.restarts = 0
        self.exits: list[int] = []
        self.popen: subprocess.Popen | None = None
        self.fh = None
        self.started_argv: list[str] = []

    def start(self) -> None:
        if self.fh is not None:
            self.fh.close()
        self.fh = open(self.log, 'a')
        self.started_argv = self.argv() if callable(self.argv) else list(self.argv)
        # cwd: the proc/ folder (MuJoCo writes MUJOCO_LOG.TXT into the working directory).
        self.popen = subprocess.Popen(self.started_argv, env=self.env, stdout=self.fh,
                                      stderr=subprocess.STDOUT, start_new_session=True,
                                      preexec_fn=_pdeathsig(), cwd=self.log.parent)

    def poll(self) -> 'int | None':
        return self.popen.poll() if self.popen else 0

    def stop(self, sig: int = signal.SIGINT) -> None:
        if self.popen and self.popen.poll() is None:
            try:
                self.popen.send_signal(sig)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float) -> 'int | None':
        if not self.popen:
            return 0
        try:
            return self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def tail(self, n: int = 5) -> str:
        try:
            return ''.join(self.log.read_text().splitlines(True)[-n:])
        except OSError:
            return ''


def _ros_params(values: dict[str, Any]) -> list[str]:
    """``-p name:=value`` arguments for ``values``."""
    return [a for k, v in values.items() for a in ('-p', f'{k}:={v}')]


def _node_argv(module: str, ns: str, params_file: pathlib.Path, extra: list[str]) -> list[str]:
    return [sys.executable, '-m', f'ued_ros.ros.{module}', '--ros-args', '-r', f'__ns:={ns}',
            '--params-file', str(params_file), *extra]


def _ros_env(run: pathlib.Path) -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env['ROS_LOG_DIR'] = str(run / 'ros_logs')
    env.setdefault('PYTHONUNBUFFERED', '1')
    if sys.prefix != sys.base_prefix:
        env.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    return env


def preflight(params: NodeParams, spec: RunSpec, roles: tuple[str, ...],
              params_file: pathlib.Path, run: 'pathlib.Path | None' = None) -> None:
    """Construct every node once in this process to reject bad input before anything starts.

    With ``spec.resume`` also load every checkpoint of ``run`` into the probe nodes (env, role,
    algorithm and network shapes must match) and check that ``--steps`` lies beyond the
    policy's step.
    """
    import rclpy
    from rclpy.parameter import Parameter

    from ued_ros.ros.common import check_overrides, configure_ros_environment
    from ued_ros.ros.curriculum_node import CurriculumNode
    from ued_ros.ros.policy_node import PolicyNode
    from ued_ros.ros.recorder_node import RecorderNode
    from ued_ros.ros.simulator_node import SimulatorNode
    from ued_ros.ros.teacher_node import TeacherNode

    configure_ros_environment()
    ctx = rclpy.Context()
    # A private domain and no discovery beyond this host: the probe nodes talk to nobody.
    rclpy.init(args=['--ros-args', '--log-level', 'warn', '--params-file', str(params_file)],
               context=ctx)
    classes = {'simulator': SimulatorNode, 'policy': PolicyNode,
               'curriculum': CurriculumNode, 'teacher': TeacherNode}
    if spec.record:
        classes['recorder'] = RecorderNode
    try:
        for name, cls in classes.items():
            graph = algo_graph(spec.algo, spec.run_id)
            kwargs: dict[str, Any] = {'context': ctx, 'namespace': graph.namespace(),
                                      'start_parameter_services': False}
            if name in ('simulator', 'policy'):
                kwargs['namespace'] = graph.namespace(roles[0])
            if name == 'recorder':
                kwargs['parameter_overrides'] = [Parameter('bag_path', value='')]
            if name == 'policy':
                kwargs['parameter_overrides'] = [Parameter('log_dir', value=''),
                                                 Parameter('resume', value=False)]
            if name == 'teacher':
                kwargs['parameter_overrides'] = [Parameter('checkpoint_path', value=''),
                                                 Parameter('log_dir', value='')]
            try:
                node = cls(**kwargs)  # the recorder opens its bag lazily: nothing is written
            except (UedError, rclpy.exceptions.ParameterException) as exc:
                raise ConfigError(f'{name}: {exc}') from None
            try:
                unknown = sorted(n for n in node._parameter_overrides
                                 if not node.has_parameter(n))
                where = next((spec.sources[(name, n)] for n in unknown
                              if (name, n) in spec.sources), f'params for {name}')
                check_overrides(node, where)
                if spec.resume and run is not None:
                    _check_resume(name, node, spec, roles, run, params)
            finally:
                closer = getattr(node, 'close', None)
                if closer is not None and name != 'teacher':
                    closer()
                node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)


def _check_resume(name: str, node: Any, spec: RunSpec, roles: tuple[str, ...],
                  run: pathlib.Path, params: NodeParams) -> None:
    """Verify the checkpoints a resumed ``name`` node will load (raises ConfigError)."""
    if name == 'policy':
        for role in roles:
            path = run / 'checkpoints' / f'policy_{role}.pt'
            if not path.exists():
                continue
            state = node.verify_checkpoint(str(path), node.agent, role=role)
            if role == roles[0] and int(state['steps']) >= spec.steps:
                raise ConfigError(
                    f'--resume: {str(path)!r} is already at step {int(state["steps"])}; '
                    f'allowed: --steps larger than that (got {spec.steps})')
    elif name == 'teacher':
        path = params.get(node_key('teacher'), {}).get('checkpoint_path', '')
        if path and os.path.exists(path):
            node.verify_checkpoint(path)


def _roles_of(algo: str) -> tuple[str, ...]:
    return algo_graph(algo).roles


_RESUMED_FROM_RUN_JSON = ('env', 'algo', 'seed', 'num_envs', 'scale', 'steps',
                          'obs_mode', 'simulators',
                          'run_id', 'only')


def _resume_spec(spec: RunSpec, run: pathlib.Path) -> None:
    """Take env, algo, seed, num_envs, scale (and steps, unless given) from ``run.json``.

    A flag given with a value other than its default and other than the run's is an error
    (the CLI cannot tell a default from a flag given with the default value).
    """
    try:
        info = json.loads((run / 'run.json').read_text())
        if not isinstance(info, dict):
            raise ValueError('not a JSON object')
    except (OSError, ValueError) as exc:
        raise ConfigError(f'--resume: {str(run / "run.json")!r} is missing or unreadable '
                          f'({exc}); allowed: a run directory written by ued-ros train') from None
    defaults = RunSpec()
    for key in _RESUMED_FROM_RUN_JSON:
        given, default, saved = getattr(spec, key), getattr(defaults, key), info.get(key)
        if key == 'simulators' and saved is None:
            saved = 1  # a run from before --simulators: one simulator per student
        if saved is None:
            continue
        if key == 'steps':
            if given == default:
                spec.steps = int(saved)
            continue
        if given != default and given != saved:
            raise ConfigError(
                f'--resume: --{key.replace("_", "-")} {given!r} differs from the run being '
                f'resumed ({saved!r} in run.json); allowed: {saved!r} or leave it out')
        setattr(spec, key, saved)
    if spec.params_files or spec.overrides:
        raise ConfigError('--resume continues a run with its own params.yaml; --params-file '
                          'and --set are not allowed with it (edit RUN_DIR/params.yaml instead)')


def prepare(spec: RunSpec) -> tuple[pathlib.Path, NodeParams, tuple[str, ...]]:
    """Check the spec, resolve the run dir and parameters; nothing is written on error."""
    from ued_ros.core.levels import level_space

    if not spec.run_dir:
        spec.run_dir = str(pathlib.Path('runs') / f'{spec.env}_{spec.algo}_s{spec.seed}')
    run = pathlib.Path(spec.run_dir).resolve()
    if run.exists() and not spec.resume:
        raise ConfigError(f'run directory {str(run)!r} already exists; pass --resume to '
                          'continue it or choose another --run-dir')
    if spec.resume and not (run / 'params.yaml').is_file():
        raise ConfigError(f'--resume: {str(run)!r} is not a run directory (no params.yaml)')
    if spec.resume:
        _resume_spec(spec, run)
    if spec.only not in ONLY:
        raise ConfigError(f'--only {spec.only!r} is not allowed; allowed: {", ".join(ONLY)}')
    if spec.composed and spec.only != 'all':
        raise ConfigError(f'--composed runs every node in one process; --only {spec.only!r} '
                          'is not allowed with it (allowed: leave --only out)')
    # Every run has its own id and namespace (/ued/<run_id>): runs never consume each other's
    # messages, whatever the environment (README "Scaling out").
    spec.run_id = check_run_id(spec.run_id) or make_run_id(spec.env, spec.algo, spec.seed)
    level_space(spec.env)
    from ued_ros.core.obs_rules import gym_kwargs

    gym_kwargs(spec.env, spec.obs_mode)  # an unknown mode, or one the env has no rule for
    roles = _roles_of(spec.algo)
    if spec.steps < 1:
        raise ConfigError(f'--steps must be >= 1; got {spec.steps}')
    if spec.num_envs < 1:
        raise ConfigError(f'--num-envs must be >= 1; got {spec.num_envs}')
    check_simulators(spec.simulators)
    if spec.composed and spec.simulators > 1:
        raise ConfigError(f'--composed runs every node in one process; --simulators '
                          f'{spec.simulators} is not allowed with it (allowed: 1, or leave '
                          '--composed out)')
    if spec.max_restarts < 0:
        raise ConfigError(f'--max-restarts must be >= 0; got {spec.max_restarts}')
    if spec.resume:
        params = load_params_file(run / 'params.yaml')
        params.setdefault(node_key('policy'), {})['total_steps'] = spec.steps
    else:
        params = build_params(spec, roles)
    for name in NODES:
        params.setdefault(node_key(name), {})['run_id'] = spec.run_id
    return run, params, roles


def repair_bags(run: pathlib.Path, out=None) -> list:
    """Repair every unfinished bag of ``run`` (its recorder was killed); return the reports."""
    from ued_ros.bag import bag_dirs, is_unfinished, repair_bag

    reports = []
    for bag in bag_dirs(run):
        if is_unfinished(bag):
            try:
                r = repair_bag(bag)
            except Exception as exc:  # noqa: BLE001 - a bad bag must not stop the run
                if out is not None:
                    print(f'bag {bag}: repair failed: {exc}', file=out)
                continue
            reports.append(r)
            if out is not None:
                print(f'bag {bag}: unfinished (recorder killed); repaired, {r.messages} '
                      'messages kept', file=out, flush=True)
    return reports


def train(spec: RunSpec, out=sys.stdout) -> int:
    """Run the graph until the protagonist reaches ``spec.steps``; return an exit code."""
    import tempfile

    from ued_ros.core import provenance

    run, params, roles = prepare(spec)
    with tempfile.TemporaryDirectory() as tmp:
        probe = pathlib.Path(tmp) / 'params.yaml'
        dump_params(params, probe)
        preflight(params, spec, roles, probe, run)
    # Every input has been checked: from here on the run directory changes.
    for sub in ('logs', 'checkpoints', 'proc', 'ros_logs'):
        (run / sub).mkdir(parents=True, exist_ok=True)
    params_file = run / 'params.yaml'
    # Every node loads this file: on --resume it carries the new total_steps.
    tmp_params = run / 'params.yaml.tmp'
    dump_params(params, tmp_params)
    os.replace(tmp_params, params_file)
    info = {
        'env': spec.env, 'algo': spec.algo, 'seed': spec.seed, 'steps': spec.steps,
        'num_envs': spec.num_envs, 'simulators': spec.simulators, 'obs_mode': spec.obs_mode,
        'scale': spec.scale,
        'roles': list(roles), 'run_id': spec.run_id, 'only': spec.only,
        'composed': spec.composed, 'params_files': spec.params_files,
        'overrides': spec.overrides, 'provenance': provenance.collect(), 'params': params}
    if spec.resume:
        old = json.loads((run / 'run.json').read_text())
        # The run keeps the provenance it started with; each resume adds its own.
        info = {**old, 'steps': spec.steps, 'resumes': int(old.get('resumes', 0)) + 1,
                'run_id': spec.run_id,
                'params': params,
                'resume_provenance': [*old.get('resume_provenance', []), info['provenance']]}
        repair_bags(run, out)
    tmp_json = run / 'run.json.tmp'
    tmp_json.write_text(json.dumps(info, indent=2))
    os.replace(tmp_json, run / 'run.json')
    with open(run / 'command.txt', 'a') as f:
        f.write(' '.join(shlex.quote(a) for a in sys.argv) + '\n')
    env = _ros_env(run)
    procs = _launch(spec, run, params_file, roles, env)
    where = _where(run, roles, env, spec)
    print(where, file=out, flush=True)
    code = _supervise(spec, run, procs, roles, out)
    print(where, file=out, flush=True)
    return code


def _where(run: pathlib.Path, roles: tuple[str, ...], env: dict[str, str],
           spec: RunSpec) -> str:
    """The run directory, run id, the ROS graph's namespace, domain and discovery range."""
    graph = algo_graph(spec.algo, spec.run_id)
    domain = env.get('ROS_DOMAIN_ID') or '0 (default)'
    students = ', '.join(graph.namespace(r) for r in roles)
    nodes = '' if spec.only == 'all' else f' (this host: {spec.only})'
    return (f'run directory {run}; run id {spec.run_id}{nodes}; ROS namespace '
            f'{graph.namespace()} (students {students}), ROS_DOMAIN_ID {domain}, '
            f'ROS_AUTOMATIC_DISCOVERY_RANGE {env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "")}; '
            f'topics: ROS_DOMAIN_ID={env.get("ROS_DOMAIN_ID", "0")} ros2 topic echo '
            f'{graph.namespace(roles[0])}/episode (all: ros2 topic list | grep '
            f'{graph.namespace()}/)')


def _free_bag_path(run: pathlib.Path) -> pathlib.Path:
    """``run/bag``, else the first free ``run/bag_<k>`` (a restarted or resumed recorder)."""
    bag = run / 'bag'
    k = 1
    while bag.exists() or bag.with_name(bag.name + '.repairing').exists():
        bag = run / f'bag_{k}'
        k += 1
    return bag


def _launch(spec: RunSpec, run: pathlib.Path, params_file: pathlib.Path,
            roles: tuple[str, ...], env: dict[str, str]) -> dict[str, _Proc]:
    procs: dict[str, _Proc] = {}
    logs = run / 'proc'
    graph = algo_graph(spec.algo, spec.run_id)
    if spec.composed:
        def composed_argv() -> list[str]:
            return [sys.executable, '-m', 'ued_ros.ros.composed', '--roles', ','.join(roles),
                    '--run-dir', str(run), '--namespace', graph.namespace()] + (
                ['--record', '--bag-path', str(_free_bag_path(run))] if spec.record else []) + [
                '--ros-args', '--params-file', str(params_file)]

        procs['composed'] = _Proc('composed', composed_argv, env, logs / 'composed.log')
        return _start_here(procs, spec.only)
    for role in roles:
        ns = graph.namespace(role)
        ckpt = run / 'checkpoints' / f'policy_{role}.pt'
        # K simulators (--simulators): k >= 1 live in <ns>/sim_<k>, their shared topics
        # remapped to the role's (ued_ros.core.simulators); each restarts with its own argv.
        for k in range(spec.simulators):
            name = f'{role}/simulator' + (f'_{k}' if spec.simulators > 1 else '')
            sub = simulator_namespace(k)
            extra = _ros_params({**graph.simulator_params(role), 'simulator_index': k}) + [
                a for src, dst in shared_remaps(ns, k) for a in ('-r', f'{src}:={dst}')]
            procs[name] = _Proc(
                name, _node_argv('simulator_node', f'{ns}/{sub}' if sub else ns, params_file,
                                 extra), env, logs / f'{name.replace("/", "_")}.log')
        # Only the protagonist's budget ends the run: the antagonist plays as long as the
        # protagonist does (AlgoGraph.policy_params).
        procs[f'{role}/policy'] = _Proc(
            f'{role}/policy', _node_argv('policy_node', ns, params_file,
                                         _ros_params({**graph.policy_params(role),
                                                      'checkpoint_path': ckpt,
                                                      'log_dir': run / 'logs' / role})), env,
            logs / f'{role}_policy.log')
    for name, module in (('teacher', 'teacher_node'), ('curriculum', 'curriculum_node')):
        procs[name] = _Proc(name, _node_argv(module, graph.namespace(), params_file, []), env,
                            logs / f'{name}.log')
    if spec.record:
        def recorder_argv() -> list[str]:
            return _node_argv('recorder_node', graph.namespace(), params_file,
                              ['-p', f'bag_path:={_free_bag_path(run)}'])

        procs['recorder'] = _Proc('recorder', recorder_argv, env, logs / 'recorder.log')
    return _start_here(procs, spec.only)


def _start_here(procs: dict[str, _Proc], only: str) -> dict[str, _Proc]:
    """Start the processes of ``procs`` this host runs (``--only``) and return them.

    ``simulators``: every simulator; ``learner``: everything else (policies, teacher,
    curriculum, recorder); ``all``: every node.
    """
    here = {k: p for k, p in procs.items()
            if only == 'all' or k.rsplit('/', 1)[-1].startswith('simulator') == (
                only == 'simulators')}
    for p in here.values():
        p.start()
    return here


def _progress_line(run: pathlib.Path, roles: tuple[str, ...], t0: float,
                   final: bool = False) -> str:
    """One line per role: step, steps/s, mean return of the last 10 episodes, level.

    ``final``: the step is the policy checkpoint's (the run's final step count) where that is
    past the last finished episode's.
    """
    import csv

    parts = []
    for role in roles:
        path = run / 'logs' / role / 'episodes.csv'
        rows = []
        if path.is_file():
            with open(path) as f:
                rows = list(csv.DictReader(f))[-10:]
        if rows:
            step = int(rows[-1]['step'])
            if final:
                step = max(step, _checkpoint_steps(run, role))
            ret = sum(float(r['return']) for r in rows) / len(rows)
            lv = {k[6:]: float(v) for k, v in rows[-1].items() if k.startswith('level.')}
            level = ' '.join(f'{k}={v:.3g}' for k, v in lv.items())
            parts.append(f'{role}: step {step} ({step / max(time.time() - t0, 1e-9):.0f}/s) '
                         f'return(10) {ret:.1f} level[{rows[-1]["origin"]}] {level}')
        elif final and _checkpoint_steps(run, role) >= 0:
            parts.append(f'{role}: step {_checkpoint_steps(run, role)} (no episode finished)')
        else:
            parts.append(f'{role}: starting')
    return f'[{time.time() - t0:6.0f}s] ' + ' | '.join(parts)


def _supervise(spec: RunSpec, run: pathlib.Path, procs: dict[str, _Proc],
               roles: tuple[str, ...], out) -> int:
    t0 = time.time()
    last = 0.0
    main = 'composed' if spec.composed else f'{roles[0]}/policy'
    if main not in procs:  # --only simulators: they serve the learner host until stopped
        procs[main] = _Elsewhere(main)
    health = StreamHealth(run / 'proc')
    code = 0
    stop = {'flag': False}

    def on_signal(signum, frame):
        stop['flag'] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stop['flag']:
            time.sleep(0.2)
            rc = procs[main].poll()
            if rc not in (None, 0) and rc not in FATAL and \
                    _reached_total(run, roles[0], spec.steps):
                procs[main].exits.append(rc)
                print(f'{main} finished (its checkpoint is at --steps {spec.steps}) but exited '
                      f'with {rc} (a hang in DDS teardown ends with 1)', file=out)
                break
            failed = _restart_dead(procs, main, spec, run, out)
            if failed is not None:
                code = failed
                break
            if procs[main].poll() == 0:
                procs[main].exits.append(0)
                print(f'{main} finished', file=out)
                break
            if time.time() - last > spec.progress_period_s:
                last = time.time()
                print(_progress_line(run, roles, t0), file=out, flush=True)
                health.scan(out)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        by_popen = {p.popen: p for p in procs.values() if p.popen is not None}
        stop_groups(by_popen, signal.SIGINT, timeout_s=10.0, kill_timeout_s=5.0,
                    on_kill=lambda popen: print(f'{by_popen[popen].name} did not stop within '
                                                '10 s of SIGINT; sending SIGKILL', file=out))
        for p in procs.values():
            if p.fh is not None:
                p.fh.close()
    procs = {k: p for k, p in procs.items() if not isinstance(p, _Elsewhere)}
    repair_bags(run, out)
    print(_progress_line(run, roles, t0, final=True), file=out)
    health.scan(out)
    streams = health.summary(procs, judge_restarts=spec.only == 'all')
    # A simulator host's normal end is a stop (when the learner host is done): exit 0.
    user_stop = stop['flag'] and spec.only != 'simulators'
    if code == 0 and not user_stop and not streams['clean']:
        code = EXIT_DISTURBED
        print(f'streams disturbed ({health.describe(streams)}): exit code {code}, status.json '
              'state "disturbed" (docs/RELIABILITY.md, exit codes)', file=out)
    code = 130 if user_stop and code == 0 else code
    status = {
        'exit_code': code, 'seconds': time.time() - t0,
        'state': _state(code), 'run_id': spec.run_id, 'only': spec.only,
        'stopped_by_user': stop['flag'], 'streams': streams,
        'restarts': {k: p.restarts for k, p in procs.items()},
        'exits': {k: p.exits for k, p in procs.items()}}
    tmp = run / 'status.json.tmp'
    tmp.write_text(json.dumps(status, indent=2))
    os.replace(tmp, run / 'status.json')
    return status['exit_code']


class _Elsewhere:
    """The main policy of a ``--only simulators`` host: it runs on the learner host."""

    popen = fh = None
    restarts = 0

    def __init__(self, name: str) -> None:
        self.name, self.exits = name, []

    def poll(self) -> None:
        return None


def _state(code: int) -> str:
    """``status.json`` state: finished (clean), disturbed, stopped (by the user) or failed."""
    if code == 0:
        return 'finished'
    if code == EXIT_DISTURBED:
        return 'disturbed'
    return 'stopped' if code == 130 else 'failed'


class StreamHealth:
    """What the node logs of a run say about its streams (read incrementally).

    Counted: the lines a node logs once per foreign run id (:data:`FOREIGN_MARK`), the states
    the policies logged as lost (``lost states A..B``) and the simulator restarts they saw
    (``state seq went back``), per log file.
    """

    LOST = re.compile(r'lost states (\d+)\.\.(\d+)')
    RESTART = 'state seq went back'

    def __init__(self, logs: pathlib.Path) -> None:
        """Watch what this supervisor's nodes add to the ``*.log`` files of ``logs``."""
        self.logs = logs
        # Logs are appended across restarts and resumes: only this invocation's lines count.
        self.offsets: dict[pathlib.Path, int] = {p: p.stat().st_size for p in logs.glob('*.log')}
        self.foreign: list[str] = []
        self.lost = 0
        self.restarts_seen = 0
        self._warned = False

    def scan(self, out=None) -> None:
        """Read what the logs gained since the last scan; warn once when disturbed."""
        for path in sorted(self.logs.glob('*.log')):
            try:
                with open(path, 'rb') as f:
                    f.seek(self.offsets.get(path, 0))
                    data = f.read()
            except OSError:
                continue
            end = data.rfind(b'\n') + 1  # a line still being written is read next time
            self.offsets[path] = self.offsets.get(path, 0) + end
            for line in data[:end].decode('utf-8', 'replace').splitlines():
                if FOREIGN_MARK in line:
                    self.foreign.append(f'{path.stem}: {line.strip()}')
                for a, b in self.LOST.findall(line):
                    self.lost += int(b) - int(a) + 1
                self.restarts_seen += self.RESTART in line
        if out is not None and not self._warned and (self.foreign or self.lost):
            self._warned = True
            print(f'warning: streams disturbed: {self.describe(self.summary({}, False))}',
                  file=out, flush=True)

    def summary(self, procs: dict, judge_restarts: bool) -> dict:
        """Counts for ``status.json``, and whether the streams are ``clean``.

        Not clean: foreign messages, lost states, or (``judge_restarts``: this supervisor runs
        the simulators) more simulator restarts seen by the policies than this supervisor made.
        """
        made = sum(p.restarts for k, p in procs.items() if 'simulator' in k.rsplit('/', 1)[-1])
        unexplained = max(self.restarts_seen - made, 0) if judge_restarts else 0
        return {'clean': not (self.foreign or self.lost or unexplained),
                'foreign_origins': len(self.foreign), 'foreign': self.foreign[:20],
                'lost_states': self.lost, 'simulator_restarts_seen': self.restarts_seen,
                'simulator_restarts_made': made, 'unexplained_restarts': unexplained}

    @staticmethod
    def describe(s: dict) -> str:
        """One line of the counts of :meth:`summary`."""
        return (f'{s["foreign_origins"]} foreign origin(s), {s["lost_states"]} lost states, '
                f'{s.get("unexplained_restarts", 0)} simulator restarts not made by the '
                f'supervisor' + (f'; first: {s["foreign"][0]}' if s['foreign'] else ''))


def _reached_total(run: pathlib.Path, role: str, steps: int) -> bool:
    """Whether the policy checkpoint of ``role`` is at ``steps`` or beyond."""
    return _checkpoint_steps(run, role) >= steps


def _checkpoint_steps(run: pathlib.Path, role: str) -> int:
    """Env steps of ``role``'s policy checkpoint (-1 if there is none or it is unreadable)."""
    from ued_ros.core import checkpoint as ckpt

    try:
        return int(ckpt.load(run / 'checkpoints' / f'policy_{role}.pt')['steps'])
    except (UedError, KeyError, TypeError, ValueError):
        return -1


def _restart_dead(procs: dict[str, _Proc], main: str, spec: RunSpec, run: pathlib.Path,
                  out) -> 'int | None':
    """Restart crashed nodes (policy and teacher resume from checkpoints).

    Returns None while the run goes on, else the run's exit code: the node's own code for 2 (bad
    input) and 3 (numerical fault), 1 when a node died more than ``max_restarts`` times. The
    main policy exiting 0 has finished and is not restarted.
    """
    for name, p in procs.items():
        rc = p.poll()
        if rc is None or (name == main and rc == 0):
            continue  # running, or finished (_supervise ends the run)
        p.exits.append(rc)
        if rc in FATAL:
            print(f'{name} {FATAL[rc]} (exit {rc}); stopping the run:\n{p.tail()}', file=out)
            return rc
        if p.restarts >= spec.max_restarts:
            print(f'{name} died {p.restarts + 1} times (last exit {rc}); giving up:\n'
                  f'{p.tail()}', file=out)
            return 1
        p.restarts += 1
        how = {'policy': 'resumes from its last checkpoint',
               'teacher': 'resumes from its last checkpoint',
               'simulator': 'starts new episodes; the interrupted ones are discarded',
               'recorder': 'writes a new bag; the unfinished one is repaired',
               'curriculum': 'assignments in flight are lost (levels repeat once)',
               'composed': 'resumes from the last checkpoints'}.get(
                   name.split('/')[-1].split('_')[0], '')  # simulator_<k>: a simulator
        print(f'{name} exited with {rc}; restarting ({p.restarts}/{spec.max_restarts})'
              + (f': {how}' if how else ''), file=out, flush=True)
        if name == 'recorder':
            repair_bags(run, out)
        p.start()
    return None
