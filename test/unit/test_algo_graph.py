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
    made = _Made()

    def module(name, **attrs):
        mod = types.ModuleType(name)
        mod.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, mod)
        return mod

    class LaunchDescription(list):
        pass

    class DeclareLaunchArgument:
        def __init__(self, name, default_value=None, description=''):
            self.name, self.default_value = name, default_value

    class OpaqueFunction:
        def __init__(self, function):
            self.function = function

    class SetEnvironmentVariable:
        def __init__(self, name, value):
            self.name, self.value = name, value

    class Shutdown:
        def __init__(self, reason=''):
            self.reason = reason

    class Logger:
        def __init__(self):
            self.lines = []

        def info(self, text):
            self.lines.append(('info', text))

        def warning(self, text):
            self.lines.append(('warning', text))

        def error(self, text):
            self.lines.append(('error', text))

    logger = Logger()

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
           OpaqueFunction=OpaqueFunction, SetEnvironmentVariable=SetEnvironmentVariable,
           Shutdown=Shutdown)
    module('launch.logging', get_logger=lambda name='launch': logger)
    module('launch.substitutions', LaunchConfiguration=LaunchConfiguration)
    module('launch_ros')
    module('launch_ros.actions', Node=node)
    module('ament_index_python')
    module('ament_index_python.packages',
           get_package_share_directory=lambda pkg: str(share) if pkg == 'ued_ros' else None)
    made.logger = logger
    return made


class _Made(list):
    logger = None


def _run_launch_file(monkeypatch, launch_file=LAUNCH_FILE, **overrides):
    # The source tree has the installed share/ued_ros layout (params/, launch/).
    made = _stub_launch_modules(monkeypatch, REPO)
    desc = runpy.run_path(str(launch_file))['generate_launch_description']()
    args = {a.name: a.default_value for a in desc if hasattr(a, 'default_value')}
    assert 'roles' not in args  # roles come from the algorithm, never from an argument
    args.update(overrides)
    (opaque,) = [a for a in desc if hasattr(a, 'function')]
    returned = opaque.function(_Context(args))
    assert returned == made
    # Every node has an on_exit handler (respawn or shut down: never silently gone).
    handlers = [n.pop('on_exit') for n in made]
    assert all(callable(h) for h in handlers)
    made.handlers = handlers
    return args, made


@pytest.mark.parametrize('algo', sorted(ROLES))
def test_launch_file_starts_every_role_of_the_algorithm(monkeypatch, tmp_path, algo):
    monkeypatch.chdir(tmp_path)
    args, made = _run_launch_file(monkeypatch, algo=algo)
    roles = ROLES[algo]
    # No run_id given: a fresh one, so two launches never share a namespace.
    rid = made[0]['parameters'][-1]['run_id']
    assert rid.startswith(f'hopper_v5_{algo}_s0_') and len(rid) == len(f'hopper_v5_{algo}_s0_') + 6
    assert _students(made) == sorted((f'/ued/{rid}/{r}', e) for r in roles
                                     for e in ('simulator', 'policy'))
    assert made == launch_nodes(algo, args['env'], str(REPO / 'params'),
                                record=args['record'] == 'true', run_id=rid,
                                run_dir=str(tmp_path / 'runs' / rid))


def test_launch_file_arguments(monkeypatch, tmp_path):
    run = tmp_path / 'r2'
    mine = tmp_path / 'mine.yaml'
    mine.write_text('/**/policy:\n  ros__parameters:\n    sac: {batch_size: 64}\n')
    args, made = _run_launch_file(monkeypatch, algo='paired', env='Ant-v5', record='false',
                                  params_file=str(mine), run_id='r2', run_dir=str(run),
                                  respawns='1')
    assert made == launch_nodes('paired', 'Ant-v5', str(REPO / 'params'),
                                user_files=[str(mine)], record=False, run_id='r2',
                                run_dir=str(run), respawns=1)
    assert {n['namespace'] for n in made} == {'/ued/r2', '/ued/r2/protagonist',
                                              '/ued/r2/antagonist'}
    assert args['algo'] == 'paired'


class _Exit:
    def __init__(self, returncode):
        self.returncode = returncode


class _ExitContext:
    def __init__(self, is_shutdown=False):
        self.is_shutdown = is_shutdown


def _stops(handle, returncode):
    """The error message of an exit that stops the launch with exit code 1.

    The handler raises: launch shuts down on an exception (as on Shutdown) and ``ros2 launch``
    then exits with 1 (launch/launch_service.py ``run_async``), where Shutdown gives 0.
    """
    with pytest.raises(RuntimeError, match=r'\(ros2 launch exits with 1\)$') as err:
        handle(_Exit(returncode), _ExitContext())
    return str(err.value).removesuffix(' (ros2 launch exits with 1)')


def test_launch_supervision_respawns_or_shuts_down(monkeypatch, tmp_path):
    """A node that dies is respawned or ends the launch with one error line: never silent."""
    args, made = _run_launch_file(monkeypatch, algo='paired', run_id='s1',
                                  run_dir=str(tmp_path / 'run'), respawns='2')
    by = {(n['namespace'].rsplit('/', 1)[-1], n['executable']): (n, h)
          for n, h in zip(made, made.handlers)}
    assert {k: n['respawn'] for k, (n, _) in by.items()} == {
        ('protagonist', 'simulator'): True, ('protagonist', 'policy'): True,
        ('antagonist', 'simulator'): True, ('antagonist', 'policy'): True,
        ('s1', 'teacher'): True, ('s1', 'curriculum'): True, ('s1', 'recorder'): False}
    node, handle = by[('s1', 'curriculum')]
    assert node['respawn_max_retries'] == 2 and node['respawn_delay'] > 0
    assert {n['sigterm_timeout'] for n, _ in by.values()} == {'15'}  # launch's 5 s cut shutdowns
    # Killed: respawned twice (a warning each), the third death ends the launch.
    lines = made.logger.lines
    assert handle(_Exit(-9), _ExitContext()) is None
    assert lines[-1][0] == 'warning' and 'respawning in 2 s (1/2)' in lines[-1][1]
    assert handle(_Exit(1), _ExitContext()) is None
    stop = _stops(handle, -9)
    assert 'curriculum in /ued/s1 died 3 times' in stop and lines[-1] == ('error', stop)
    # Bad input: never respawned.
    assert 'teacher in /ued/s1 rejected its input (exit 2' in _stops(by[('s1', 'teacher')][1], 2)
    assert 'recorder in /ued/s1 exited with -15, not respawned' in _stops(
        by[('s1', 'recorder')][1], -15)
    # The protagonist's budget ends the run; the antagonist's policy has none.
    (stop,) = by[('protagonist', 'policy')][1](_Exit(0), _ExitContext())
    assert 'finished (total_steps reached)' in stop.reason
    assert lines[-1] == ('info', stop.reason)  # a run that ends as asked is no error
    assert by[('antagonist', 'policy')][1](_Exit(0), _ExitContext()) is None
    # While the launch stops every node exits: nothing to do.
    assert by[('protagonist', 'simulator')][1](_Exit(-2), _ExitContext(True)) is None
    # Respawned policies and teacher resume from the run directory's checkpoints.
    pol = by[('protagonist', 'policy')][0]['parameters'][-1]
    assert pol['checkpoint_path'] == str(tmp_path / 'run' / 'checkpoints' /
                                         'policy_protagonist.pt') and pol['resume'] is True
    assert by[('s1', 'recorder')][0]['parameters'][-1]['bag_path'] == str(tmp_path / 'run' /
                                                                            'bag')


def test_finished_policy_hung_in_teardown_is_done_not_respawned(tmp_path):
    """A finished policy that hangs in DDS teardown exits with 1 (common.exit_after).

    Its checkpoint at the total_steps rcl gives it says it finished: the launch ends instead of
    respawning it into a finished run (seen under ros2 launch: PAIRED, simulators:=2).
    """
    from ued_ros.core import checkpoint as ckpt
    from ued_ros.core.algo_graph import launch_exit

    user = tmp_path / 'mine.yaml'
    # rcl: the last file setting it for a matching key wins; /other/... does not match.
    user.write_text('/**/policy:\n  ros__parameters:\n    total_steps: 500\n'
                    '/ued/r9/*/policy:\n  ros__parameters:\n    total_steps: 600\n'
                    '/other/**/policy:\n  ros__parameters:\n    total_steps: 7\n')
    nodes = launch_nodes('paired', 'Hopper-v5', PARAMS, user_files=[str(user)], run_id='r9',
                         run_dir=str(tmp_path / 'run'))
    policy = next(n for n in nodes if n['executable'] == 'policy'
                  and n['namespace'] == '/ued/r9/protagonist')
    path = policy['parameters'][-1]['checkpoint_path']
    assert launch_exit(policy, 1, 1)[0] == 'respawn'  # no checkpoint: a crash
    (tmp_path / 'run' / 'checkpoints').mkdir(parents=True)
    ckpt.save(path, {'steps': 599})
    assert launch_exit(policy, 1, 1)[0] == 'respawn'  # short of total_steps: a crash
    ckpt.save(path, {'steps': 600})
    action, message = launch_exit(policy, 1, 1)
    assert action == 'done' and 'its checkpoint is at total_steps 600' in message
    assert launch_exit(policy, 3, 1)[0] == 'stop'  # a numerical fault stays one
    antagonist = next(n for n in nodes if n['namespace'] == '/ued/r9/antagonist'
                      and n['executable'] == 'policy')
    assert launch_exit(antagonist, 1, 1)[0] == 'respawn'  # total_steps 0: never finishes


def test_launch_run_dir_is_new_unless_resumed(tmp_path):
    from ued_ros.core.algo_graph import launch_run_dir
    from ued_ros.core.errors import ConfigError

    run = tmp_path / 'r'
    assert launch_run_dir(str(run), 'x') == str(run)
    (run / 'logs').mkdir(parents=True)
    with pytest.raises(ConfigError, match='already holds a run; allowed: a new directory'):
        launch_run_dir(str(run), 'x')
    assert launch_run_dir(str(run), 'x', resume=True) == str(run)
    (run / 'bag').mkdir()
    nodes = launch_nodes('dr', 'Hopper-v5', PARAMS, run_id='x', run_dir=str(run))
    assert nodes[-1]['parameters'][-1]['bag_path'] == str(run / 'bag_1')
    with pytest.raises(ConfigError, match='respawns:=-1 is not allowed'):
        launch_nodes('dr', 'Hopper-v5', PARAMS, respawns=-1)


DEPLOY_FILE = REPO / 'launch' / 'deploy.launch.py'


def test_deploy_launch_file(monkeypatch, tmp_path):
    from ued_test_helpers import write_policy_checkpoint

    ckpt = str(write_policy_checkpoint(tmp_path / 'policy_protagonist.pt'))
    args, made = _run_launch_file(monkeypatch, DEPLOY_FILE, checkpoint=ckpt)
    assert args['autostart'] == 'true' and args['robot'] == 'false'
    (deploy,) = made
    assert deploy['executable'] == 'deploy' and deploy['remappings'] == []
    assert deploy['parameters'] == [{'checkpoint': ckpt, 'env': '', 'obs_mode': '',
                                     'autostart': True}]
    assert 'deploy node /deploy exited with -9' in _stops(made.handlers[0], -9)  # no respawn
    # The stand-in robot, paused, both remapped, in a namespace; autostart passes through.
    args, made = _run_launch_file(monkeypatch, DEPLOY_FILE, checkpoint=ckpt, robot='true',
                                  robot_paused='true', autostart='false', namespace='/hop1',
                                  joint_states='/hw/joint_states', respawn='true')
    deploy, robot = made
    remaps = [('joint_states', '/hw/joint_states')]
    assert deploy['remappings'] == remaps and robot['remappings'] == remaps
    assert deploy['namespace'] == robot['namespace'] == '/hop1'
    assert deploy['parameters'][-1]['autostart'] is False
    # The checkpoint's env, and the checkpoint itself: the stand-in is its model (xml_file).
    assert robot['parameters'] == [{'checkpoint': ckpt, 'env': 'Hopper-v5', 'obs_mode': 'full',
                                    'level': 'default', 'paused': True}]
    assert made.handlers[0](_Exit(-9), _ExitContext()) is None  # respawn:=true
    assert 'rejected its input' in _stops(made.handlers[0], 2)
    assert 'stand-in robot /hop1/robot exited with 0' in _stops(made.handlers[1], 0)
    from ued_ros.core.errors import ConfigError

    with pytest.raises(ConfigError, match='robot_paused:=true is not allowed without robot'):
        _run_launch_file(monkeypatch, DEPLOY_FILE, checkpoint=ckpt, robot_paused='true')
    with pytest.raises(ConfigError, match="respawn:='maybe' is not allowed; allowed: true"):
        _run_launch_file(monkeypatch, DEPLOY_FILE, checkpoint=ckpt, respawn='maybe')


def test_launch_file_derives_nothing_itself():
    """The launch file reads no registry and builds no role list of its own."""
    tree = ast.parse(LAUNCH_FILE.read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                for a in n.names if n.module == 'ued_ros.core.algo_graph'}
    assert imported == {'launch_nodes', 'launch_exit', 'launch_run_dir', 'make_run_id'}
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


def test_launch_copies_the_users_model_into_the_run_and_points_every_env_node_at_it(tmp_path):
    """A params file giving ``env_options: [xml_file=...]``: the launch copies the model
    (and its include) into ``RUN_DIR/model/`` as ``ued-ros train`` does, and simulator, policy
    and teacher get the copy; a resumed launch keeps the copy and refuses a model whose content
    changed; different values for different nodes are refused naming them."""
    pytest.importorskip('mujoco')
    from ued_ros.core.errors import ConfigError
    from ued_test_helpers import FLOOR, HOPPER2, write_hopper2

    xml = write_hopper2(tmp_path)
    mine = tmp_path / 'mine.yaml'
    body = (f"    env_options: ['xml_file={xml}']\n")
    mine.write_text(''.join(f'/**/{n}:\n  ros__parameters:\n{body}'
                            for n in ('simulator', 'policy', 'teacher')))
    run = tmp_path / 'run'

    def nodes():
        return launch_nodes('dr', 'Hopper-v5', PARAMS, user_files=[str(mine)], record=True,
                            run_id='m1', run_dir=str(run))

    made = nodes()
    copy = run / 'model' / 'hopper2.xml'
    assert copy.read_text() == HOPPER2
    assert (run / 'model' / 'parts' / 'floor.xml').read_text() == FLOOR
    given = {n['executable']: n['parameters'][-1].get('env_options') for n in made}
    assert given == {'simulator': [f'xml_file={copy}'], 'policy': [f'xml_file={copy}'],
                     'teacher': [f'xml_file={copy}'], 'curriculum': None, 'recorder': None}
    assert nodes() == made  # resumed: the copy is kept
    xml.write_text(HOPPER2.replace('gear="150"', 'gear="160"'))
    with pytest.raises(ConfigError, match=r"run directory .*run' holds model hopper2.xml "
                                          r'sha256 \w{12}.*; the params give hopper2.xml'):
        nodes()
    other = tmp_path / 'other.yaml'
    other.write_text(f"/**/simulator:\n  ros__parameters:\n{body}"
                     "/**/policy:\n  ros__parameters:\n    env_options: ['frame_skip=2']\n")
    with pytest.raises(ConfigError, match=r'env_options differ between nodes \(/\*\*/simulator: '
                                          r"\['xml_file=.*'\]; /\*\*/policy: \['frame_skip=2'\]\)"):
        launch_nodes('dr', 'Hopper-v5', PARAMS, user_files=[str(other)], run_id='m2',
                     run_dir=str(tmp_path / 'run2'))
    # Without a run directory (the graph tests' nodes) nothing is copied or changed.
    plain = launch_nodes('dr', 'Hopper-v5', PARAMS, user_files=[str(mine)], run_id='m3')
    assert all('env_options' not in n['parameters'][-1] for n in plain)
