"""The node graph an algorithm needs, derived from the teacher registry (pure Python).

One source for ``ued-ros train`` (``ued_ros/cli/train.py``) and ``launch/train.launch.py``:
which students (roles) run, where every node lives, and the per-algorithm and per-role
parameters that the params files do not carry.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from typing import Any

__all__ = ['NAMESPACE', 'AlgoGraph', 'algo_graph', 'launch_nodes', 'make_run_id',
           'check_run_id', 'run_namespace', 'FOREIGN_MARK', 'LAUNCH_EXITS', 'LAUNCH_ACTIONS', 'launch_exit',
           'launch_run_dir']

NAMESPACE = '/ued'
"""Root namespace: a run's nodes live under ``/ued/<run_id>`` (:func:`run_namespace`)."""

FOREIGN_MARK = 'foreign message'
"""Start of the line a node logs once per origin run id (``common.RunGuard``; the supervisor
looks for it in the node logs)."""

_RUN_ID = re.compile(r'[A-Za-z][A-Za-z0-9_]{0,63}')


def check_run_id(run_id: str) -> str:
    """Return ``run_id`` if it is a valid run id ('' = none), else raise ConfigError.

    A run id is one ROS name token: a letter, then up to 63 letters, digits or underscores.
    """
    if run_id == '' or (isinstance(run_id, str) and _RUN_ID.fullmatch(run_id)
                        and run_id.lower() not in ('true', 'false', 'yes', 'no', 'on', 'off',
                                                   'null', 'none')):
        return run_id
    from ued_ros.core.errors import ConfigError

    raise ConfigError(f'run id {run_id!r} is not allowed; allowed: a letter, then up to 63 '
                      'letters, digits or underscores (one ROS name token, e.g. '
                      'hopper_v5_dr_s0_3fa2c1), not a YAML boolean or null')


def make_run_id(env: str, algo: str, seed: int, token: 'str | None' = None) -> str:
    """A fresh run id ``<env>_<algo>_s<seed>_<6 hex>``, e.g. ``hopper_v5_dr_s0_3fa2c1``."""
    token = token if token is not None else os.urandom(3).hex()
    base = re.sub(r'[^a-z0-9]+', '_', f'{env}_{algo}'.lower()).strip('_') or 'run'
    if not base[0].isalpha():
        base = f'r{base}'
    return check_run_id(f'{base[:40]}_s{int(seed)}_{token}'.replace('-', 'm'))


def run_namespace(run_id: str = '') -> str:
    """The namespace of run ``run_id``: ``/ued/<run_id>`` (``/ued`` for '' = no run id)."""
    return f'{NAMESPACE}/{check_run_id(run_id)}' if run_id else NAMESPACE

NODE_FILES = ('simulator', 'policy', 'curriculum', 'teacher', 'recorder')
"""Per-node params files under ``params/`` (``<node>.yaml``), loaded in this order."""


@dataclass(frozen=True)
class AlgoGraph:
    """What an algorithm needs of the graph (see :func:`algo_graph`)."""

    algo: str
    """Registry name of the algorithm."""
    roles: tuple[str, ...]
    """Students, one simulator + policy each; the first is the one whose budget ends a run."""
    score_episodes: bool
    """Whether the policies compute value scores (the teacher's ``needs_value_scores``)."""
    run_id: str = ''
    """The run's id: its nodes live under :func:`run_namespace` and stamp and check it."""
    learns_on_new_levels: bool = True
    """Whether the students learn on newly generated levels (False: PLR⊥, ACCEL, whose
    gradient data are replays only, so their warm-up is made of replayed levels)."""

    @property
    def main_role(self) -> str:
        """The student whose ``total_steps`` ends the run (the protagonist)."""
        return self.roles[0]

    def namespace(self, role: str | None = None) -> str:
        """The namespace of ``role``'s simulator and policy (None: of the shared nodes).

        ``/ued/<run_id>/<role>`` and ``/ued/<run_id>``; without a run id ``/ued/<role>`` and
        ``/ued``.
        """
        ns = run_namespace(self.run_id)
        return ns if role is None else f'{ns}/{role}'

    def algo_file(self, params_dir: str | os.PathLike) -> str | None:
        """``params/algos/<algo>.yaml`` (the paper's values for the algorithm) if it exists."""
        path = os.path.join(os.fspath(params_dir), 'algos', f'{self.algo}.yaml')
        return path if os.path.isfile(path) else None

    def policy_params(self, role: str) -> dict[str, Any]:
        """Parameters of ``role``'s policy that depend on the role.

        Only the main role's budget ends the run: the others get ``total_steps: 0`` (no
        budget) and play for as long as the main one does.
        """
        return {'role': role, **({} if role == self.main_role else {'total_steps': 0})}

    def simulator_params(self, role: str) -> dict[str, Any]:
        """Parameters of ``role``'s simulator that depend on the role."""
        return {'role': role}

    def recorder_topics(self, simulators: int = 1) -> list[str]:
        """Topics the recorder bags (relative to :data:`NAMESPACE`).

        With K ``simulators`` per role, also the ``sim_stats`` of simulators 1..K-1.
        """
        from ued_ros.core.simulators import simulator_topic

        return (['level_assignment', 'teacher_events', 'teacher_state', 'curriculum_events']
                + [f'{r}/{t}' for r in self.roles
                   for t in ('episode', 'policy_stats', 'sim_stats')]
                + [f'{r}/{simulator_topic(k, "sim_stats")}' for r in self.roles
                   for k in range(1, simulators)])


def algo_graph(algo: str, run_id: str = '') -> AlgoGraph:
    """The graph of registry algorithm ``algo`` for run ``run_id`` (unknown: lists the allowed)."""
    from ued_ros.core.teachers.base import REGISTRY, algorithm_names

    names = algorithm_names()
    if algo not in REGISTRY:
        from ued_ros.core.errors import UnknownNameError

        raise UnknownNameError('algorithm', algo, names)
    cls = REGISTRY[algo]
    return AlgoGraph(algo=algo, roles=tuple(cls.roles),
                     score_episodes=bool(cls.needs_value_scores), run_id=check_run_id(run_id),
                     learns_on_new_levels=bool(getattr(cls, 'train_on_new', True)))


def launch_nodes(algo: str, env: str, params_dir: str | os.PathLike,
                 user_files: 'list[str] | tuple[str, ...]' = (),
                 record: bool = True, run_id: 'str | None' = None, simulators: int = 1,
                 num_envs: 'int | None' = None, run_dir: 'str | os.PathLike | None' = None,
                 respawns: int = 3) -> list[dict[str, Any]]:
    """Keyword arguments of every ``launch_ros.actions.Node`` that ``train.launch.py`` starts.

    One simulator and one policy per role of ``algo`` (under ``/ued/<role>``), then the
    teacher, the curriculum (with the roles) and, if ``record``, the recorder (under
    ``/ued``). Parameters: the node params files, the algorithm's overlay, the policies'
    ``score_episodes`` from the registry, ``user_files`` (after those, so a user can change
    anything) and last the values the graph itself fixes (env, role, algo, roles, run_id).
    Every node lives under ``/ued/<run_id>`` and stamps and checks ``run_id`` (None: a fresh
    one, :func:`make_run_id`; '': none, the nodes under ``/ued``).

    ``simulators`` K > 1 starts K simulators per role (``ued_ros.core.simulators``: simulator
    k >= 1 under ``<role>/sim_<k>`` with the shared topics remapped), ``num_envs`` slots each
    (default 1); the policy then gets K x num_envs slots and the curriculum the mapping. With
    one simulator and no ``num_envs`` the params files decide the slots, as before.

    ``run_dir`` (:func:`launch_run_dir`): the run directory of ``ued-ros train``'s layout
    (``logs/<role>/episodes.csv``, ``logs/teacher_*.csv``, ``checkpoints/*.pt``, ``bag``),
    so that a respawned policy or teacher resumes from its checkpoint. Supervision
    (``respawn``, ``respawn_delay``, ``respawn_max_retries`` = ``respawns``; the launch file
    acts on exits with :func:`launch_exit`): every node but the recorder respawns.
    """
    from ued_ros.core.simulators import check_simulators, shared_remaps, simulator_namespace

    check_simulators(simulators, 'simulators:=')
    sized = simulators > 1 or num_envs is not None
    n = 1 if num_envs is None else int(num_envs)
    if n < 1:
        from ued_ros.core.errors import ConfigError

        raise ConfigError(f'num_envs:={n} is not allowed; allowed: an integer >= 1')
    sim_size = {'num_envs': n} if sized else {}
    policy_size = {'num_envs': simulators * n, 'simulators': simulators} if sized else {}
    curriculum_size = {'simulators': simulators, 'num_envs': n} if sized else {}
    if run_id is None:
        run_id = make_run_id(env, algo, 0)
    graph = algo_graph(algo, run_id)
    rid = {'run_id': graph.run_id}
    pdir = os.fspath(params_dir)
    files = [os.path.join(pdir, f'{n}.yaml') for n in NODE_FILES]
    overlay = graph.algo_file(pdir)
    if overlay is not None:
        files.append(overlay)
    user = list(user_files)
    scoring = {'score_episodes': graph.score_episodes}
    # The user's own model (env_options xml_file in their params file) is copied into the run
    # directory and every env node pointed at the copy, as ued-ros train does.
    model = {} if run_dir is None else launch_model(env, user, run_dir)

    def run_files(kind: str, role: str = '') -> dict[str, Any]:
        """Where ued-ros train puts a node's logs, checkpoints and bag in its run directory."""
        if run_dir is None:
            return {}
        run = os.fspath(run_dir)
        if kind == 'recorder':  # a resumed run: the first free bag, bag_<k>
            bags = (os.path.join(run, f'bag_{k}' if k else 'bag') for k in range(10**6))
            return {'bag_path': next(b for b in bags if not os.path.exists(b)
                                     and not os.path.exists(b + '.repairing'))}
        name = f'policy_{role}' if role else kind
        return {'checkpoint_path': os.path.join(run, 'checkpoints', f'{name}.pt'),
                'log_dir': os.path.join(run, 'logs', *([role] if role else [])),
                'resume': True}

    nodes: list[dict[str, Any]] = []
    for role in graph.roles:
        ns = graph.namespace(role)
        for k in range(simulators):
            sub = simulator_namespace(k)
            index = {'simulator_index': k} if simulators > 1 else {}
            sim = {'package': 'ued_ros', 'executable': 'simulator',
                   'namespace': f'{ns}/{sub}' if sub else ns,
                   'parameters': [*files, *user, {'env': env, **rid, **index, **sim_size,
                                                  **graph.simulator_params(role), **model}]}
            if k:
                sim['remappings'] = shared_remaps(ns, k)
            nodes.append(sim)
        nodes.append({'package': 'ued_ros', 'executable': 'policy', 'namespace': ns,
                      'parameters': [*files, scoring, *user,
                                     {'env': env, **rid, **graph.policy_params(role),
                                      **policy_size, **run_files('policy', role), **model}]})
    ns = graph.namespace()
    nodes.append({'package': 'ued_ros', 'executable': 'teacher', 'namespace': ns,
                  'parameters': [*files, *user, {'env': env, 'algo': algo, **rid,
                                                 **run_files('teacher'), **model}]})
    nodes.append({'package': 'ued_ros', 'executable': 'curriculum', 'namespace': ns,
                  'parameters': [*files, *user, {'roles': list(graph.roles), **rid,
                                                 **curriculum_size}]})
    if record:
        nodes.append({'package': 'ued_ros', 'executable': 'recorder', 'namespace': ns,
                      'parameters': [*files, *user,
                                     {'topics': graph.recorder_topics(simulators), **rid,
                                      **run_files('recorder')}]})
    if respawns < 0:
        from ued_ros.core.errors import ConfigError

        raise ConfigError(f'respawns:={respawns} is not allowed; allowed: an integer >= 0')
    for node in nodes:
        again = node['executable'] in LAUNCH_RESPAWNS and respawns > 0
        node.update(respawn=again, respawn_delay=LAUNCH_RESPAWN_DELAY_S,
                    respawn_max_retries=respawns if again else 0,
                    sigterm_timeout=f'{LAUNCH_SIGTERM_TIMEOUT_S:g}')
    return nodes


LAUNCH_RESPAWN_DELAY_S = 2.0
"""Seconds before launch_ros respawns a node: a fatal exit (:data:`LAUNCH_EXITS`) shuts the
launch down within them, so a node that rejects its input is never respawned."""

LAUNCH_SIGTERM_TIMEOUT_S = 15.0
"""Seconds launch waits after SIGINT before SIGTERM (its default 5 s cut the teacher's final
checkpoint short under load); ``ued-ros train`` waits 10 s, and a node itself exits hard
:data:`ued_ros.ros.common.SHUTDOWN_GRACE_S` after closing its files."""

LAUNCH_RESPAWNS = {
    'simulator': 'starts new episodes; the policy discards the interrupted ones',
    'policy': 'resumes from its last checkpoint',
    'teacher': 'resumes from its last checkpoint',
    'curriculum': 'assignments in flight are lost (levels repeat once)',
}
"""What a respawned node of ``train.launch.py`` does (the recorder is not respawned: see
:func:`launch_exit`)."""

LAUNCH_EXITS = {2: 'rejected its input', 3: 'hit a numerical fault (its last good checkpoint '
                                           'is kept)',
                5: 'lost its simulator stream (a checkpoint was saved)'}
"""Exit codes that end a launch (as they end ``ued-ros train``): a respawn would repeat them."""


LAUNCH_ACTIONS = ('done', 'stop', 'respawn')
"""What :func:`launch_exit` tells ``train.launch.py`` to do about a node's exit."""


def launch_model(env: str, user_files: 'list[str] | tuple[str, ...]',
                 run_dir: 'str | os.PathLike') -> dict[str, Any]:
    """``{'env_options': [...]}`` for the env nodes of a launch whose params files give the
    user's own model (``env_options: [xml_file=...]``): the model copied into
    ``RUN_DIR/model/`` and the options pointing there (a resumed run keeps its copy and
    refuses a model of other content); ``{}`` without an own model. Different ``env_options``
    for different nodes are refused naming them, as ``ued-ros train`` does."""
    from ued_ros.core.env_options import (node_env_options, one_env_options, option_strings,
                                          run_model_options)
    from ued_ros.core.params_files import load_params_file, merge

    given = node_env_options(env, merge(*[load_params_file(f) for f in user_files]))
    options = one_env_options(given, next(iter(given.values()), ()))
    if 'xml_file' not in dict(options):
        return {}
    return {'env_options': option_strings(run_model_options(env, options, run_dir))}


def launch_run_dir(run_dir: str, run_id: str, resume: bool = False) -> str:
    """The absolute run directory of a launch: ``run_dir`` or ``runs/<run_id>`` ('' given).

    Refuses a directory that already holds files unless ``resume`` (its checkpoints would be
    loaded: a reused ``run_id`` must never continue another run silently).
    """
    from ued_ros.core.errors import ConfigError

    path = os.path.abspath(run_dir or os.path.join('runs', check_run_id(run_id) or 'run'))
    if os.path.isfile(path):
        raise ConfigError(f'run_dir:={path!r} is a file; allowed: a directory')
    if not resume and os.path.isdir(path) and os.listdir(path):
        raise ConfigError(f'run_dir:={path!r} already holds a run; allowed: a new directory '
                          '(another run_id:= or run_dir:=), or resume:=true to continue it')
    return path


def launch_exit(node: dict[str, Any], returncode: int, exits: int) -> tuple[str, str]:
    """What ``train.launch.py`` does when ``node`` (a :func:`launch_nodes` entry) exits.

    ``exits``: how many times it has exited so far, this one included. Returns (action,
    message), action one of :data:`LAUNCH_ACTIONS`: ``'done'`` when the protagonist's policy
    finished (code 0: its ``total_steps`` reached; the launch stops, logged as info);
    ``'stop'`` (logged as an error) for a fatal code (:data:`LAUNCH_EXITS`), a node that is
    not respawned (the recorder: a second bag would start from a gap, and its unfinished bag
    needs ``ued-ros`` to repair it) or one out of respawns; ``'respawn'`` (a warning) for anything else: launch_ros respawns it
    after :data:`LAUNCH_RESPAWN_DELAY_S`.
    """
    last = node['parameters'][-1]
    kind = node['executable']
    label = f'{last["role"]}/{kind}' if 'role' in last else kind
    where = f'{label} in {node["namespace"]}'
    main = kind == 'policy' and 'total_steps' not in last  # AlgoGraph.policy_params
    if main and returncode == 0:
        return 'done', f'{where} finished (total_steps reached); stopping the launch'
    if main and returncode not in LAUNCH_EXITS:
        total, steps = _launch_param(node, 'total_steps'), _checkpoint_steps(last)
        if isinstance(total, int) and 0 < total <= steps:
            return 'done', (f'{where} finished (its checkpoint is at total_steps {total}) but '
                            f'exited with {returncode} (a hang in DDS teardown ends with 1); '
                            'stopping the launch')
    if returncode in LAUNCH_EXITS:
        return 'stop', (f'{where} {LAUNCH_EXITS[returncode]} (exit {returncode}; its log is '
                        'above); stopping the launch: respawning it would do the same again')
    if not node.get('respawn'):
        why = (' (no recorder means no bag for the rest of the run; ued-ros train restarts it '
               'into a new bag)' if kind == 'recorder' else '')
        return 'stop', (f'{where} exited with {returncode}, not respawned{why}; stopping the '
                        'launch')
    if exits > node['respawn_max_retries']:
        return 'stop', (f'{where} died {exits} times (last exit {returncode}); giving up: '
                        'stopping the launch')
    return 'respawn', (f'{where} exited with {returncode}; respawning in '
                       f'{node["respawn_delay"]:g} s ({exits}/{node["respawn_max_retries"]}): '
                       f'{LAUNCH_RESPAWNS[kind]}')


def _launch_param(node: dict[str, Any], name: str) -> Any:
    """The value of parameter ``name`` that ``node`` (a :func:`launch_nodes` entry) gets.

    As rcl resolves it: the node's params files and dicts in order, the last one that sets it
    for a key matching the node's fully qualified name (``/**``, ``*`` wildcards) wins.
    """
    from ued_ros.core.params_files import load_params_file

    fqn = f'{node["namespace"].rstrip("/")}/{node.get("name", node["executable"])}'
    value = None
    for layer in node['parameters']:
        if isinstance(layer, dict):
            value = layer.get(name, value)
            continue
        for key, params in load_params_file(layer).items():
            if name in params and _key_matches(key, fqn):
                value = params[name]
    return value


def _key_matches(key: str, fqn: str) -> bool:
    """Whether params-file node key ``key`` applies to node ``fqn`` (rcl's wildcards)."""
    pattern = ''
    for part in key.strip('/').split('/'):
        pattern += (r'(?:/[^/]+)*' if part == '**' else r'/[^/]+' if part == '*'
                    else '/' + re.escape(part))
    return re.fullmatch(pattern, fqn) is not None


def _checkpoint_steps(inline: dict[str, Any]) -> int:
    """Env steps of the policy checkpoint at ``inline['checkpoint_path']`` (-1: none)."""
    from ued_ros.core import checkpoint

    return checkpoint.policy_steps(inline.get('checkpoint_path') or None)
    try:
        return int(ckpt.load(path)['steps'])
    except (UedError, KeyError, TypeError, ValueError):
        return -1
