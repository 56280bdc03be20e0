"""SACConfig: defaults, validation messages, YAML-friendly types and field docstrings."""

import dataclasses

import pytest

from ued_ros.core.config_io import field_docs, from_mapping
from ued_ros.core.errors import ConfigError
from ued_ros.core.sac import SACConfig


def test_defaults_validate_and_match_paper_schedule():
    cfg = SACConfig().validate()
    assert cfg.hidden_sizes == (256, 256)
    assert (cfg.update_interval, cfg.updates_per_interval) == (16000, 16000)
    assert cfg.target_entropy is None


def test_every_field_has_a_one_line_docstring():
    docs = field_docs(SACConfig)
    names = [f.name for f in dataclasses.fields(SACConfig)]
    assert sorted(docs) == sorted(names)
    assert all(docs[n] and '\n' not in docs[n] for n in names)


@pytest.mark.parametrize('field, value, allowed', [
    ('batch_size', 0, '> 0'),
    ('tau', 0.0, '(0, 1]'),
    ('tau', 1.5, '(0, 1]'),
    ('gamma', 1.0, '[0, 1)'),
    ('update_interval', 0, '> 0'),
    ('updates_per_interval', -1, '>= 0'),
    ('learning_starts', -5, '>= 0'),
    ('actor_lr', -1e-3, '> 0'),
    ('init_alpha', 0.0, '> 0'),
    ('hidden_sizes', (), 'positive integers'),
    ('hidden_sizes', (256, 0), 'positive integers'),
    ('buffer_size', 1, '>= 2'),
    ('value_samples', 0, '> 0'),
    ('target_entropy', float('nan'), 'finite'),
    ('device', 'tpu', 'cuda'),
    ('value_score_td', 'entropy', 'soft, plain'),
])
def test_validate_names_field_value_and_allowed(field, value, allowed):
    cfg = dataclasses.replace(SACConfig(), **{field: value})
    with pytest.raises(ConfigError) as info:
        cfg.validate()
    msg = str(info.value)
    assert field in msg and repr(value) in msg and allowed in msg
    assert isinstance(info.value, ValueError)


def test_list_hidden_sizes_and_mapping_from_yaml():
    assert SACConfig(hidden_sizes=[64, 32]).hidden_sizes == (64, 32)
    cfg = from_mapping(SACConfig, {'hidden_sizes': [128, 128], 'tau': 0.01,
                                   'target_entropy': -3, 'update_interval': 1})
    assert cfg.hidden_sizes == (128, 128) and cfg.tau == 0.01 and cfg.target_entropy == -3.0
    with pytest.raises(ConfigError, match='batch_size'):
        from_mapping(SACConfig, {'batch_size': 0})


def test_replace_validates():
    assert SACConfig().replace(batch_size=32).batch_size == 32
    with pytest.raises(ConfigError, match='gamma'):
        SACConfig().replace(gamma=-0.1)
