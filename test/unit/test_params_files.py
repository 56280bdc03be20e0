"""ROS params files: the shipped ones load; malformed ones name the file and key."""

import pathlib

import pytest

from ued_ros.core.errors import ConfigError
from ued_ros.core.params_files import dump_params, load_params_file, merge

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


@pytest.mark.parametrize('text, match', [
    ('a: [1, 2\n', 'not valid YAML at line'),
    ('- 1\n- 2\n', 'top level must map node names'),
    ('policy:\n  parameters: {}\n', 'expected exactly one key "ros__parameters"'),
    ('policy:\n  ros__parameters: 3\n', 'must be a mapping'),
    ('policy:\n  ros__parameters:\n    x: {a: null}\n', "key 'x.a' has value None"),
    ('policy:\n  ros__parameters:\n    x: []\n', "key 'x' must be a non-empty list"),
])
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
