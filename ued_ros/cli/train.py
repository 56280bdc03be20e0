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

The jobs live in their own modules: :mod:`~ued_ros.cli.run_spec` (the spec, node names, exit
codes), :mod:`~ued_ros.cli.train_params` (the parameters), :mod:`~ued_ros.cli.preflight` (every
node built once before anything starts), :mod:`~ued_ros.cli.processes` (one process per node),
:mod:`~ued_ros.cli.supervise` (restarts, progress, status.json), :mod:`~ued_ros.cli.bags` (bag
repair) and :mod:`~ued_ros.cli.stream_health` (what the node logs say about the streams). This
module prepares the run directory, launches the graph and hands it to the supervisor.
"""


from __future__ import annotations

import json
import os
import pathlib
import shlex
import sys

from ued_ros.cli.bags import _free_bag_path, repair_bags
from ued_ros.cli.preflight import preflight
from ued_ros.cli.processes import _node_argv, _Proc, _ros_env, _ros_params
from ued_ros.cli.run_spec import NODES, ONLY, RunSpec, node_key, params_dir
from ued_ros.cli.supervise import _supervise
from ued_ros.cli.train_params import build_params
from ued_ros.core.algo_graph import algo_graph, check_run_id, make_run_id
from ued_ros.core.errors import ConfigError
from ued_ros.core.params_files import NodeParams, dump_params, load_params_file
from ued_ros.core.simulators import check_simulators, shared_remaps, simulator_namespace

# RunSpec, build_params, params_dir, node_key and NODES live in run_spec / train_params and are
# re-exported: ``from ued_ros.cli.train import RunSpec`` keeps working.
__all__ = ['RunSpec', 'build_params', 'train', 'params_dir', 'node_key', 'NODES']


def _roles_of(algo: str) -> tuple[str, ...]:
    return algo_graph(algo).roles


_RESUMED_FROM_RUN_JSON = ('env', 'algo', 'seed', 'num_envs', 'scale', 'steps',
                          'obs_mode', 'simulators', 'env_options',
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
    # messages, whatever the environment (docs/SCALING.md).
    spec.run_id = check_run_id(spec.run_id) or make_run_id(spec.env, spec.algo, spec.seed)
    from ued_ros.core.env_options import parse_env_options

    level_space(spec.env, env_options=parse_env_options(spec.env, spec.env_options))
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
        _check_run_model(spec, run)
    else:
        params = build_params(spec, roles)
    for name in NODES:
        params.setdefault(node_key(name), {})['run_id'] = spec.run_id
    return run, params, roles


def train(spec: RunSpec, out=sys.stdout) -> int:
    """Run the graph until the protagonist reaches ``spec.steps``; return an exit code."""
    import tempfile

    from ued_ros.core import provenance

    run, params, roles = prepare(spec)
    if spec.resume:
        from ued_ros.cli.supervise import finish_trained

        done = finish_trained(spec, run, roles, out)
        if done is not None:
            _count_resume(run)
            return done
    with tempfile.TemporaryDirectory() as tmp:
        probe = pathlib.Path(tmp) / 'params.yaml'
        dump_params(params, probe)
        preflight(params, spec, roles, probe, run)
    # Every input has been checked: from here on the run directory changes.
    for sub in ('logs', 'checkpoints', 'proc', 'ros_logs'):
        (run / sub).mkdir(parents=True, exist_ok=True)
    model = _record_model(spec, run, params)
    params_file = run / 'params.yaml'
    # Every node loads this file: on --resume it carries the new total_steps.
    tmp_params = run / 'params.yaml.tmp'
    dump_params(params, tmp_params)
    os.replace(tmp_params, params_file)
    info = {
        'env': spec.env, 'algo': spec.algo, 'seed': spec.seed, 'steps': spec.steps,
        'num_envs': spec.num_envs, 'simulators': spec.simulators, 'obs_mode': spec.obs_mode,
        'scale': spec.scale,
        'env_options': list(spec.env_options), 'model': model,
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


def _count_resume(run: pathlib.Path) -> None:
    """run.json: one more resume, with its provenance (a resume that had nothing to train)."""
    from ued_ros.core import provenance

    info = json.loads((run / 'run.json').read_text())
    info['resumes'] = int(info.get('resumes', 0)) + 1
    info['resume_provenance'] = [*info.get('resume_provenance', []), provenance.collect()]
    tmp = run / 'run.json.tmp'
    tmp.write_text(json.dumps(info, indent=2))
    os.replace(tmp, run / 'run.json')


def _record_model(spec: RunSpec, run: pathlib.Path, params) -> dict:
    """Copy the user's model into RUN_DIR/model/ (its includes and assets too) and point every
    node's ``env_options`` at the copy: the run, its checkpoints and everything deployed from
    them use that copy. Returns the model record for run.json (the env's default model is
    recorded too, not copied)."""
    from ued_ros.cli.train_params import set_env_options
    from ued_ros.core.env_options import (MODEL_DIR, copy_model, model_record, option_strings,
                                          parse_env_options)

    options = parse_env_options(spec.env, spec.env_options)
    if not spec.resume:
        source = model_record(spec.env, options)
        options = copy_model(spec.env, options, run / MODEL_DIR)
        set_env_options(params, options)
        spec.env_options = option_strings(options)
        record = model_record(spec.env, options)
        if not record['gymnasium_default']:
            record['source'] = source['path']
        return record
    return model_record(spec.env, options)


def _check_run_model(spec: RunSpec, run: pathlib.Path) -> None:
    """--resume: the model in RUN_DIR/model/ must still be the one run.json recorded."""
    from ued_ros.core.env_options import check_same_model, model_record, parse_env_options

    info = json.loads((run / 'run.json').read_text())
    if 'model' not in info:
        return  # a run from before models were recorded: Gymnasium's default model
    here = model_record(spec.env, parse_env_options(spec.env, spec.env_options))
    check_same_model(info['model'], here, f'run {str(run)!r} was trained on',
                     '--resume would now load')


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
        starts = []

        def recorder_argv() -> list[str]:
            # The first recorder takes what the publishers sent before it matched them; a
            # restarted one only what is new (the earlier bag holds the rest).
            starts.append(_free_bag_path(run))
            return _node_argv('recorder_node', graph.namespace(), params_file,
                              ['-p', f'bag_path:={starts[-1]}',
                               '-p', f'catch_up:={str(len(starts) == 1).lower()}'])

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
