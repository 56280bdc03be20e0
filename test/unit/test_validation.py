"""The one pair of type checks every config validator uses (ued_ros.core.validation)."""

import math

import numpy as np
import pytest

from ued_ros.core.errors import ConfigError
from ued_ros.core.sac import SACConfig
from ued_ros.core.teachers import level_buffer as lb
from ued_ros.core.validation import is_int, is_number

INTS = [0, 3, -7, 2**70, np.int64(3), np.int32(-1), np.uint8(5)]
FLOATS = [3.0, -0.5, np.float64(3.0), np.float32(0.25), math.nan, math.inf, -math.inf,
          np.float64('nan')]
NEVER = [True, False, np.bool_(True), '3', '3.0', b'3', None, 3 + 0j, [3], (3,),
         np.array(3), np.array([3.0])]


@pytest.mark.parametrize('value', INTS, ids=repr)
def test_integers_are_ints_and_numbers(value):
    assert is_int(value)
    assert is_number(value)


@pytest.mark.parametrize('value', FLOATS, ids=repr)
def test_floats_are_numbers_but_never_ints_even_when_integral(value):
    assert not is_int(value)
    assert is_number(value)


@pytest.mark.parametrize('value', NEVER, ids=repr)
def test_bools_strings_complex_and_arrays_are_neither(value):
    assert not is_int(value)
    assert not is_number(value)


def test_nan_and_inf_pass_the_type_check_and_the_callers_range_rejects_them():
    for value in (math.nan, math.inf):
        with pytest.raises(ConfigError, match='tau'):
            SACConfig(tau=value).validate()
        with pytest.raises(ConfigError, match='temperature'):
            lb.LevelBufferConfig(temperature=value).validate()


def test_configs_and_buffer_use_the_same_rule():
    assert SACConfig(batch_size=np.int64(8)).validate().batch_size == 8
    with pytest.raises(ConfigError, match='batch_size'):
        SACConfig(batch_size=8.0).validate()
    with pytest.raises(ConfigError, match='batch_size'):
        SACConfig(batch_size=True).validate()
    with pytest.raises(ValueError, match='n_params'):
        lb.init(lb.LevelBufferConfig(), True)
    assert lb.init(lb.LevelBufferConfig(), np.int64(2)).n_params == 2
