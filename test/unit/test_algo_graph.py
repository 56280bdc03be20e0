"""One graph per algorithm, from the registry: ued-ros train and train.launch.py agree.

The launch file is executed here with small stand-ins for the ``launch`` / ``launch_ros``
packages (no launch wheels exist for a plain venv): it must start the nodes that
``ued_ros.core.algo_graph.launch_nodes`` lists, one simulator + policy per role.
"""

import ast
import os
import pathlib
import runpy
import sys
import types

import pytest

from ued_ros.core.algo_graph import NAMESPACE, algo_graph, launch_nodes
from ued_ros.core.errors import UnknownNameError
from ued_ros.core.teachers import REGISTRY, algorithm_names

REPO = pathlib.Path(__file__).resolve().parents[2]
LAUNCH_FILE = REPO / 'launch' / 'train.launch.py'
PARAMS = REPO / 'params'
ROLES = {
    'dr': ('protagonist',), 'plr': ('protagonist',), 'plr_robust': ('protagonist',),
    'accel': ('protagonist',), 'paired': ('protagonist', 'antagonist'),
    'repaired': ('protagonist', 'antagonist'), 'clutr': ('protagonist', 'antagonist'),
    'sfl': ('protagonist',),
}


def test_the_seven_algorithms_are_the_registry():
    assert set(algorithm_names()) == set(ROLES)


@pytest.mark.parametrize('algo', sorted(ROLES))
def test_algo_graph_roles_and_settings(algo):
    graph = algo_graph(algo)
    assert graph.roles == ROLES[algo]
    assert graph.main_role == 'protagonist'
    assert graph.score_episodes is bool(REGISTRY[algo].needs_value_scores)
    assert graph.namespace() == NAMESPACE == '/ued'
    assert graph.namespace('antagonist') == '/ued/antagonist'
    assert graph.policy_params('protagonist') == {'role': 'protagonist'}
    if 'antagonist' in graph.roles:
        # Only the protagonist's budget ends a run.
        assert graph.policy_params('antagonist') == {'role': 'antagonist', 'total_steps': 0}
    assert graph.algo_file(PARAMS) == str(PARAMS / 'algos' / f'{algo}.yaml')
    for role in graph.roles:
        assert f'{role}/episode' in graph.recorder_topics()


def test_unknown_algorithm_lists_the_allowed_ones():
    with pytest.raises(UnknownNameError, match="unknown algorithm 'pared'; allowed: accel"):
        algo_graph('pared')


def _students(nodes):
    return sorted((n['namespace'], n['executable']) for n in nodes
                  if n['executable'] in ('simulator', 'policy'))


def _last(node):
    return node['parameters'][-1]


@pytest.mark.parametrize('algo', sorted(ROLES))
def test_launch_nodes_one_simulator_and_policy_per_role(algo):
    user = ['/tmp/user.yaml']
    nodes = launch_nodes(algo, 'Walker2d-v5', PARAMS, user_files=user, record=True,
                         run_id='r1')
    ns, rid = '/ued/r1', {'run_id': 'r1'}
    roles = ROLES[algo]
    assert _students(nodes) == sorted((f'{ns}/{r}', e) for r in roles
                                      for e in ('simulator', 'policy'))
    by = {(n['namespace'], n['executable']): n for n in nodes}
    for role in roles:
        sim, pol = by[(f'{ns}/{role}', 'simulator')], by[(f'{ns}/{role}', 'policy')]
        assert _last(sim) == {'env': 'Walker2d-v5', 'role': role, **rid}
        assert _last(pol)['role'] == role and _last(pol)['env'] == 'Walker2d-v5'
        assert ('total_steps' in _last(pol)) is (role != 'protagonist')
        # Registry score setting before the user's file, so a user can still change it.
        scoring = {'score_episodes': bool(REGISTRY[algo].needs_value_scores)}
        assert pol['parameters'].index(scoring) < pol['parameters'].index(user[0])
        assert str(PARAMS / 'algos' / f'{algo}.yaml') in sim['parameters']
    assert _last(by[(ns, 'teacher')]) == {'env': 'Walker2d-v5', 'algo': algo, **rid}
    assert _last(by[(ns, 'curriculum')]) == {'roles': list(roles), **rid}
    assert set(_last(by[(ns, 'recorder')])['topics']) >= {f'{r}/episode' for r in roles}
    assert ('/ued', 'recorder') not in {
        (n['namespace'], n['executable'])
        for n in launch_nodes(algo, 'Hopper-v5', PARAMS, record=False)}
    for n in nodes:
        files = [p for p in n['parameters'] if isinstance(p, str)]
        assert all(os.path.isfile(f) for f in files if f not in user), files


# -- the launch file itself, with stand-ins for launch / launch_ros --------------------------

class _Context:
    def __init__(self, args):
        self.launch_configurations = args


def _stub_launch_modules(monkeypatch, share):
    made = []

    def module(name, **attrs):
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, mod)
        return mod

    class LaunchDescription(list):
        pass

    class DeclareLaunchArgument:
        def __init__(self, name, default_value=''):
            self.name, self.default_value = name, default_value

    class OpaqueFunction:
        def __init__(self, function):
            self.function = function

    class SetEnvironmentVariable:
        def __init__(self, name, value):
            self.name, self.value = name, value

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context.launch_configurations[self.name]

    def node(**kwargs):
        made.append(kwargs)
        return kwargs

    module('launch', LaunchDescription=LaunchDescription)
    module('launch.actions', DeclareLaunchArgument=DeclareLaunchArgument,
           OpaqueFunction=OpaqueFunction, SetEnvironmentVariable=SetEnvironmentVariable)
    module('launch.substitutions', LaunchConfiguration=LaunchConfiguration)
    module('launch_ros')
    module('launch_ros.actions', Node=node)
    module('ament_index_python')
    module('ament_index_python.packages',
           get_package_share_directory=lambda pkg: str(share) if pkg == 'ued_ros' else None)
    return made


def _run_launch_file(monkeypatch, **overrides):
    # The source tree has the installed share/ued_ros layout (params/, launch/).
    made = _stub_launch_modules(monkeypatch, REPO)
    desc = runpy.run_path(str(LAUNCH_FILE))['generate_launch_description']()
    args = {a.name: a.default_value for a in desc if hasattr(a, 'default_value')}
    assert 'roles' not in args  # roles come from the algorithm, never from an argument
    args.update(overrides)
    (opaque,) = [a for a in desc if hasattr(a, 'function')]
    returned = opaque.function(_Context(args))
    assert returned == made
    return args, made


@pytest.mark.parametrize('algo', sorted(ROLES))
def test_launch_file_starts_every_role_of_the_algorithm(monkeypatch, algo):
    args, made = _run_launch_file(monkeypatch, algo=algo)
    roles = ROLES[algo]
    # No run_id given: a fresh one, so two launches never share a namespace.
    rid = made[0]['parameters'][-1]['run_id']
    assert rid.startswith(f'hopper_v5_{algo}_s0_') and len(rid) == len(f'hopper_v5_{algo}_s0_') + 6
    assert _students(made) == sorted((f'/ued/{rid}/{r}', e) for r in roles
                                     for e in ('simulator', 'policy'))
    assert made == launch_nodes(algo, args['env'], str(REPO / 'params'),
                                record=args['record'] == 'true', run_id=rid)


def test_launch_file_arguments(monkeypatch):
    args, made = _run_launch_file(monkeypatch, algo='paired', env='Ant-v5', record='false',
                                  params_file='/tmp/mine.yaml', run_id='r2')
    assert made == launch_nodes('paired', 'Ant-v5', str(REPO / 'params'),
                                user_files=['/tmp/mine.yaml'], record=False, run_id='r2')
    assert {n['namespace'] for n in made} == {'/ued/r2', '/ued/r2/protagonist',
                                              '/ued/r2/antagonist'}
    assert args['algo'] == 'paired'


def test_launch_file_derives_nothing_itself():
    """The launch file reads no registry and builds no role list of its own."""
    tree = ast.parse(LAUNCH_FILE.read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                for a in n.names if n.module == 'ued_ros.core.algo_graph'}
    assert imported == {'launch_nodes'}
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    attrs = {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    assert not {'REGISTRY', 'roles', 'needs_value_scores'} & (names | attrs)


# -- ued-ros train uses the same graph ----------------------------------------------------

@pytest.mark.parametrize('algo', sorted(ROLES))
def test_train_launches_the_same_students(monkeypatch, tmp_path, algo):
    from ued_ros.cli import train

    started = {}

    class FakeProc:
        def __init__(self, name, argv, env, log):
            self.name, self.argv = name, argv

        def start(self):
            started[self.name] = self.argv() if callable(self.argv) else list(self.argv)

    monkeypatch.setattr(train, '_Proc', FakeProc)
    spec = train.RunSpec(algo=algo, run_dir=str(tmp_path))
    roles = train._roles_of(algo)
    assert roles == ROLES[algo]
    train._launch(spec, tmp_path, tmp_path / 'params.yaml', roles, {})
    assert sorted(started) == sorted(
        [f'{r}/{n}' for r in roles for n in ('simulator', 'policy')]
        + ['teacher', 'curriculum', 'recorder'])
    for role in roles:
        argv = started[f'{role}/policy']
        assert argv[argv.index('-r') + 1] == f'__ns:=/ued/{role}'
        assert f'role:={role}' in argv
        assert ('total_steps:=0' in argv) is (role != 'protagonist')
        assert f'role:={role}' in started[f'{role}/simulator']
    params = train.build_params(spec, roles)
    policy = params['/**/policy']
    assert policy['score_episodes'] is bool(REGISTRY[algo].needs_value_scores)
    assert params['/**/curriculum']['roles'] == list(roles)
    assert params['/**/recorder']['topics'] == algo_graph(algo).recorder_topics()


# -- installed data files -------------------------------------------------------------------

def _setup_kwargs(monkeypatch):
    import setuptools

    captured = {}
    monkeypatch.setattr(setuptools, 'setup', lambda **kw: captured.update(kw))
    monkeypatch.chdir(REPO)
    runpy.run_path(str(REPO / 'setup.py'))
    return captured


def test_setup_installs_every_file_under_params_and_launch(monkeypatch):
    installed = {}
    for dest, files in _setup_kwargs(monkeypatch)['data_files']:
        for f in files:
            installed[f] = dest
    tree = sorted(str(p.relative_to(REPO)) for top in ('params', 'launch')
                  for p in (REPO / top).rglob('*')
                  if p.is_file() and '__pycache__' not in p.parts)
    assert 'params/scales/small.yaml' in tree and 'params/algos/paired.yaml' in tree
    for f in tree:
        # Same folders under share/ued_ros as in the source tree (params_dir() reads them).
        assert installed.get(f) == os.path.join('share', 'ued_ros', os.path.dirname(f)), f


# -- run ids and multi-host ------------------------------------------------------------------

def test_run_ids_name_safe_namespaces_and_bad_ids_rejected():
    from ued_ros.core.algo_graph import check_run_id, make_run_id, run_namespace
    from ued_ros.core.errors import ConfigError

    assert make_run_id('Hopper-v5', 'plr_robust', 3, 'a1b2c3') == 'hopper_v5_plr_robust_s3_a1b2c3'
    assert make_run_id('Hopper-v5', 'dr', 0) != make_run_id('Hopper-v5', 'dr', 0)
    assert run_namespace('r1') == '/ued/r1' and run_namespace('') == '/ued'
    assert algo_graph('paired', 'r1').namespace('antagonist') == '/ued/r1/antagonist'
    for bad in ('1abc', 'a-b', 'a/b', 'true', 'x' * 65):
        with pytest.raises(ConfigError, match='allowed: a letter'):
            check_run_id(bad)


def test_train_only_starts_one_side_of_the_graph(monkeypatch, tmp_path):
    from ued_ros.cli import train

    started = {}

    class FakeProc:
        def __init__(self, name, argv, env, log):
            self.name, self.argv = name, argv

        def start(self):
            started[self.name] = self.argv() if callable(self.argv) else list(self.argv)

    monkeypatch.setattr(train, '_Proc', FakeProc)
    roles = train._roles_of('paired')
    for only, names in (('simulators', {'protagonist/simulator', 'antagonist/simulator'}),
                        ('learner', {'protagonist/policy', 'antagonist/policy', 'teacher',
                                     'curriculum', 'recorder'})):
        started.clear()
        spec = train.RunSpec(algo='paired', run_dir=str(tmp_path), run_id='r9', only=only)
        train._launch(spec, tmp_path, tmp_path / 'params.yaml', roles, {})
        assert set(started) == names
        for argv in started.values():
            assert argv[argv.index('-r') + 1].startswith('__ns:=/ued/r9')
