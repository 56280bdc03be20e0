"""ROS params files: read by rcl's rules; the shipped ones load; malformed ones name the key.

Expected values come from rcl_yaml_param_parser's rules (rcl 9, src/parse.c ``get_value``:
``!!str`` tag or quotes -> string; the bool spellings it lists; ``strtoll(.., 0)``; its
``.inf``/``.nan`` list, then ``strtod``; else a string), worked out by hand; with rclpy
installed the same files also go through the real rcl parser.
"""

import math
import pathlib

import pytest

from ued_ros.core.errors import ConfigError
from ued_ros.core.params_files import dump_params, load_params_file, merge, parse_value

PARAMS = pathlib.Path(__file__).resolve().parents[2] / 'params'


@pytest.mark.parametrize('path', sorted(PARAMS.rglob('*.yaml')), ids=lambda p: p.name)
def test_shipped_params_files_load(path):
    params = load_params_file(path)
    assert params and all(k.startswith('/**/') for k in params)


def test_round_trip(tmp_path):
    p = {'/**/policy': {'sac.batch_size': 64, 'sac.hidden_sizes': [32, 32], 'env': 'Hopper-v5'}}
    dump_params(p, tmp_path / 'x.yaml')
    assert load_params_file(tmp_path / 'x.yaml') == p
    assert merge(p, {'/**/policy': {'env': 'Ant-v5'}})['/**/policy']['env'] == 'Ant-v5'


BAD_FILES = [
    ('a: [1, 2\n', 'not valid YAML at line'),
    ('- 1\n- 2\n', 'top level must map node names'),
    ('policy:\n  parameters: {}\n', 'expected exactly one key "ros__parameters"'),
    ('policy:\n  ros__parameters: 3\n', 'must be a mapping'),
    ('policy:\n  ros__parameters:\n    x: {a: }\n', "key 'x.a' has no value"),
    ('policy:\n  ros__parameters:\n    x: [1, 2.5]\n', "key 'x' must be a list of one type"),
    ('policy:\n  ros__parameters:\n    x: [a, y]\n', "key 'x' must be a list of one type"),
    ('policy:\n  ros__parameters:\n    x: &a 1\n    z: *a\n', 'aliases'),
    ('policy:\n  ros__parameters:\n    x: [[1]]\n', 'lists hold scalars only'),
    ('policy x:\n  ros__parameters:\n    x: 1\n', 'is not a ROS node name'),
]


@pytest.mark.parametrize('text, match', BAD_FILES)
def test_malformed_files_name_file_and_key(tmp_path, text, match):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        load_params_file(path)
    assert 'bad.yaml' in str(info.value)


def test_missing_file():
    with pytest.raises(ConfigError, match='does not exist'):
        load_params_file('/nonexistent/x.yaml')


@pytest.mark.parametrize('path', sorted((PARAMS / 'algos').glob('*.yaml')), ids=lambda p: p.stem)
def test_algorithm_files_fill_their_config(path):
    from ued_ros.core.config_io import from_mapping
    from ued_ros.core.teachers.base import REGISTRY, algorithm_names

    algorithm_names()
    teacher = load_params_file(path)['/**/teacher']
    algo = teacher['algo']
    assert algo == path.stem and algo in REGISTRY
    cfg = {k.split('.', 1)[1]: v for k, v in teacher.items() if k.startswith('algo_config.')}
    cls = REGISTRY[algo].config_cls
    if cls is None:
        assert not cfg
    else:
        built = from_mapping(cls, cfg, source=str(path))
        assert all(getattr(built, k) == (tuple(v) if isinstance(v, list) else v)
                   for k, v in cfg.items())


def test_scale_presets_only_set_known_fields():
    """Every algo_config key of a scale preset is a field of at least one algorithm."""
    import dataclasses

    from ued_ros.core.teachers.base import REGISTRY, algorithm_names

    algorithm_names()
    fields = {f.name for c in REGISTRY.values() if c.config_cls
              for f in dataclasses.fields(c.config_cls)}
    for path in (PARAMS / 'scales').glob('*.yaml'):
        for k in load_params_file(path).get('/**/teacher', {}):
            assert k.split('.', 1)[1] in fields, (path.name, k)


def test_scale_preset_overrides_algorithm_paper_values(tmp_path):
    from ued_ros.cli.train import RunSpec, build_params, node_key

    spec = RunSpec(algo='repaired', scale='smoke', run_dir=str(tmp_path / 'r'))
    teacher = build_params(spec, ('protagonist', 'antagonist'))[node_key('teacher')]
    smoke = load_params_file(PARAMS / 'scales' / 'smoke.yaml')[node_key('teacher')]
    assert teacher['algo_config.capacity'] == smoke['algo_config.capacity']
    assert teacher['algo_config.min_fill_ratio'] == smoke['algo_config.min_fill_ratio']
    assert teacher['algo_config.regret'] == 'paired'  # from params/algos/repaired.yaml
    dr = build_params(RunSpec(algo='dr', scale='smoke', run_dir=str(tmp_path / 'd')),
                      ('protagonist',))[node_key('teacher')]
    assert not any(k.startswith('algo_config.') for k in dr)


def test_policy_scores_episodes_only_for_value_scored_algorithms(tmp_path):
    from ued_ros.cli.train import RunSpec, build_params, node_key
    from ued_ros.core.teachers import REGISTRY

    assert {n for n, cls in REGISTRY.items() if cls.needs_value_scores} == {
        'plr', 'plr_robust', 'accel', 'repaired'}
    for algo, cls in REGISTRY.items():
        spec = RunSpec(algo=algo, scale='smoke', run_dir=str(tmp_path / algo))
        policy = build_params(spec, cls.roles)[node_key('policy')]
        assert policy['score_episodes'] is cls.needs_value_scores, algo
    spec = RunSpec(algo='dr', scale='smoke', run_dir=str(tmp_path / 'on'),
                   overrides=['policy.score_episodes=true'])
    assert build_params(spec, ('protagonist',))[node_key('policy')]['score_episodes'] is True


def test_unscored_warmup_is_refused_where_the_warmup_is_made_of_replays(tmp_path):
    """PLR⊥ / ACCEL with policy.score_warmup_episodes false need unscored_new_levels lowest
    (their warm-up is made of replays; nothing unscored would be stored)."""
    from ued_ros.cli.train import RunSpec, build_params, node_key

    off = 'policy.score_warmup_episodes=false'
    for algo in ('plr_robust', 'accel'):
        spec = RunSpec(algo=algo, scale='smoke', run_dir=str(tmp_path / algo), overrides=[off])
        with pytest.raises(ConfigError, match=f"with --algo {algo} and teacher.algo_config"
                           r"\.unscored_new_levels = 'ignore'.*allowed: true, or "
                           'unscored_new_levels = lowest'):
            build_params(spec, ('protagonist',))
        spec = RunSpec(algo=algo, scale='smoke', run_dir=str(tmp_path / f'{algo}_lowest'),
                       overrides=[off, 'teacher.algo_config.unscored_new_levels=lowest'])
        params = build_params(spec, ('protagonist',))
        assert params[node_key('policy')]['score_warmup_episodes'] is False
    for algo in ('plr', 'dr'):  # learns on new levels / scores nothing
        spec = RunSpec(algo=algo, scale='smoke', run_dir=str(tmp_path / algo), overrides=[off])
        assert build_params(spec, ('protagonist',))[node_key('policy')][
            'score_warmup_episodes'] is False


# value as written in a params file -> what rcl gives the node (by hand, from get_value)
RCL_VALUES = [
    ('5', 5), ('+5', 5), ('010', 8), ('0x1F', 31), ('-0x10', -16), ('08', 8.0),
    ('99999999999999999999', 1e20), ('1e-5', 1e-5), ('3e-4', 3e-4), ('1.0e5', 1e5),
    ('.5', 0.5), ('5.', 5.0), ('-.inf', -math.inf), ('+.Inf', math.inf), ('Infinity', math.inf),
    ('0x1p3', 8.0), ('1e400', '1e400'), ('1e-310', '1e-310'), ('0x1p-1030', 2.0 ** -1030),
    ('1_000', '1_000'), ('null', 'null'), ('~', '~'), ('y', True), ('Off', False),
    ('yes', True), ('"5"', '5'), ("'true'", 'true'), ('!!str 5', '5'), ('!!int "5"', '5'),
    ('!!float 5', 5), ('!!binary aGVsbG8=', 'aGVsbG8='), ('|\n      12', '12\n'),
    ('!!python/tuple [a, b]', ['a', 'b']), ('!!python/tuple\n    - a\n    - b', ['a', 'b']),
    ('[y, n]', [True, False]), ('[1, 2]', [1, 2]), ('[1.0, 2.5]', [1.0, 2.5]), ('[]', []),
    ('Hopper-v5', 'Hopper-v5'), ('a: b', None),
]


def _file(tmp_path, text, name='p.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize('text, value', [v for v in RCL_VALUES if v[1] is not None],
                         ids=[v[0] for v in RCL_VALUES if v[1] is not None])
def test_values_read_as_rcl_reads_them(tmp_path, text, value):
    got = load_params_file(_file(tmp_path, f'/**:\n  ros__parameters:\n    a: {text}\n'))
    assert got == {'/**': {'a': value}}
    assert type(got['/**']['a']) is type(value)
    if not isinstance(value, list):
        assert parse_value(text.replace('\n    ', '\n') + '\n') == value


def test_nested_node_names_documents_and_dotted_names(tmp_path):
    text = ('ued:\n  r1:\n    curriculum:\n      ros__parameters:\n        sac: {lr: 1e-3}\n'
            '---\n/**/policy:\n  ros__parameters:\n    env: Ant-v5\n')
    assert load_params_file(_file(tmp_path, text)) == {
        'ued/r1/curriculum': {'sac.lr': 1e-3}, '/**/policy': {'env': 'Ant-v5'}}


def test_dump_quotes_strings_rcl_would_read_as_other_types(tmp_path):
    params = {'/**/x': {k: k for k in ('y', 'no', '1e-3', '08', '0x1F', 'nan', 'null')}}
    params['/**/x'].update(lst=['on', 'plain'], f=3e-4, inf=math.inf, i=7, b=False, e='')
    dump_params(params, tmp_path / 'd.yaml')
    assert load_params_file(tmp_path / 'd.yaml') == params


def _graph_nodes(tmp_path):
    from ued_ros.core.algo_graph import launch_nodes

    return launch_nodes('paired', 'Hopper-v5', PARAMS, run_id='r1', simulators=2,
                        run_dir=str(tmp_path / 'run'))


def _launch_ros_file(tmp_path, params):
    """A params file as launch_ros (jazzy) writes a Node's dict parameters (emulated: no
    launch_ros needed; :func:`test_emulation_is_launch_ros` checks it against the real one)."""
    import yaml
    from ued_test_helpers import launch_ros_evaluate

    path = tmp_path / 'launch_params_x'
    with open(path, 'w') as h:  # launch_ros/actions/node.py _create_params_file_from_dict
        yaml.dump({'/**': {'ros__parameters': launch_ros_evaluate(params)}}, h,
                  default_flow_style=False)
    return path


def test_emulation_is_launch_ros(tmp_path):
    """The emulated launch_ros file is byte for byte what the real launch_ros writes.

    launch_ros runs in a child process: importing launch installs its logger class for every
    logger created afterwards (launch.logging), which hid later tests' records from caplog.
    """
    import importlib.util
    import pickle
    import subprocess
    import sys

    if importlib.util.find_spec('launch_ros') is None:
        pytest.skip('launch_ros (ros2/launch_ros, jazzy) is not installed: no PyPI wheel; '
                    'docs/LAUNCH.md says how to build it')
    child = ('import pickle, sys; sys.path.insert(0, sys.argv[1]); '
             'from ued_test_helpers import launch_ros_params_args; '
             'inline = pickle.load(open(sys.argv[2], "rb")); '
             'argv, source = launch_ros_params_args([inline], sys.argv[3]); '
             'print(source); print(argv[1])')
    here = str(pathlib.Path(__file__).resolve().parents[1])
    for k, node in enumerate(_graph_nodes(tmp_path)):
        inline = node['parameters'][-1]
        (tmp_path / str(k)).mkdir()
        blob = tmp_path / f'{k}.pickle'
        blob.write_bytes(pickle.dumps(inline))
        out = subprocess.run([sys.executable, '-c', child, here, str(blob), str(tmp_path / str(k))],
                             capture_output=True, text=True, timeout=120, check=True)
        source, written = out.stdout.split()[-2:]
        assert source == 'launch_ros'
        assert pathlib.Path(written).read_text() == _launch_ros_file(tmp_path, inline).read_text()


def test_launch_ros_params_files_read(tmp_path):
    """Every graph node's inline parameters, as launch_ros writes them, read with their values."""
    for node in _graph_nodes(tmp_path):
        inline = node['parameters'][-1]
        path = _launch_ros_file(tmp_path, inline)
        text = path.read_text()
        if 'roles' in inline:
            assert 'roles: !!python/tuple\n' in text  # what broke the curriculum (issue 25)
        assert load_params_file(path) == {'/**': inline}


def _rcl_read(path):
    """The parameter overrides real rcl gives a node for params file ``path`` (or its error)."""
    rclpy = pytest.importorskip('rclpy')
    from rclpy.context import Context

    ctx = Context()
    try:
        rclpy.init(args=['--ros-args', '--params-file', str(path)], context=ctx)
    except Exception as exc:  # noqa: BLE001 - RCLError: rcl refused the file
        return exc
    try:
        node = rclpy.create_node('probe', context=ctx)
        values = {name: (None if p.value is None else
                         list(p.value) if not isinstance(p.value, (str, bool, int, float))
                         else p.value) for name, p in node._parameter_overrides.items()}
        node.destroy_node()
        return values
    finally:
        rclpy.shutdown(context=ctx)


def test_real_rcl_agrees(tmp_path):
    """The same files through the real rcl parser (rclpy): same values, same refusals."""
    for k, (text, value) in enumerate(RCL_VALUES):
        path = _file(tmp_path, f'/**:\n  ros__parameters:\n    a: {text}\n', f'v{k}.yaml')
        rcl = _rcl_read(path)
        if value is None:
            assert isinstance(rcl, Exception), (text, rcl)
            with pytest.raises(ConfigError):
                load_params_file(path)
            continue
        if value == []:
            assert rcl == {'a': None}  # rcl: a parameter with no value
        else:
            assert rcl == {'a': value}, text
            assert type(rcl['a']) is type(value), text
    for k, (text, _) in enumerate(BAD_FILES):
        if 'no value' in _ or 'ROS node name' in _:
            continue
        path = _file(tmp_path, text.replace('policy', '/**'), f'b{k}.yaml')
        rcl = _rcl_read(path)
        # Refused here on purpose, though rcl takes them: it drops the values silently, or
        # reads a nested list as its inner one by an accident of its state machine.
        if 'parameters: {}' in text:
            assert rcl == {}
        elif '[[1]]' in text:
            assert rcl == {'x': [1]}
        else:
            assert isinstance(rcl, Exception), text
        with pytest.raises(ConfigError):
            load_params_file(path)
    for k, node in enumerate(_graph_nodes(tmp_path)):
        path = _launch_ros_file(tmp_path, node['parameters'][-1])
        assert _rcl_read(path) == load_params_file(path)['/**'], node['executable']
