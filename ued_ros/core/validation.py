"""Type checks shared by every config ``validate()`` and the level-buffer functions.

One rule for the whole package (it replaces five private copies that disagreed on numpy
scalars):

- :func:`is_int`: a Python ``int`` or a numpy integer scalar (``np.int64(3)``: what indexing an
  id array yields). Never a ``bool`` or ``np.bool_`` (``True`` is not the integer 1 here), never
  a float, not even an integral one (``3.0``), never a string (``'3'``).
- :func:`is_number`: an :func:`is_int` value, a Python ``float`` or a numpy floating scalar.
  Never a bool, a string or a complex number. ``nan`` and ``inf`` *are* numbers: these are type
  checks, and every caller states its range (``0 < x < math.inf``, ``math.isfinite(x)``), which
  rejects them where they are not allowed.

The config ``validate()`` methods (SAC, PPO, the teachers') share one error shape,
:func:`config_error` (``Class.field = value is not allowed; allowed: ...``), and the field
rules every one of them had written out: :func:`check_fields` with :data:`FINITE_POSITIVE`,
:data:`FINITE_NON_NEGATIVE`, :data:`POSITIVE_INT`, :data:`NON_NEGATIVE_INT`,
:func:`int_at_least`, :data:`BOOL` and :data:`SIZES`.
"""

import math
from typing import Any, Callable, Iterable

import numpy as np

from ued_ros.core.errors import ConfigError

__all__ = ['BOOL', 'FINITE_NON_NEGATIVE', 'FINITE_POSITIVE', 'NON_NEGATIVE_INT', 'POSITIVE_INT',
           'SIZES', 'check_fields', 'config_error', 'int_at_least', 'is_int', 'is_number']


def is_int(value: object) -> bool:
    """Return whether ``value`` is an integer: ``int`` or ``np.integer``, never a bool or float."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def is_number(value: object) -> bool:
    """Return whether ``value`` is a real number (int or float, numpy scalars too), not a bool."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, bool))


Rule = tuple[Callable[[Any], bool], str]
"""A field rule: a predicate on the value and the 'allowed: ...' text of its error."""

FINITE_POSITIVE: Rule = (lambda v: is_number(v) and 0 < v < math.inf, 'a finite number > 0')
FINITE_NON_NEGATIVE: Rule = (lambda v: is_number(v) and 0 <= v < math.inf,
                             'a finite number >= 0')
BOOL: Rule = (lambda v: isinstance(v, bool), 'true or false')
SIZES: Rule = (lambda v: isinstance(v, tuple) and bool(v) and all(is_int(h) and h > 0 for h in v),
               'a non-empty list of positive integers')


POSITIVE_INT: Rule = (lambda v: is_int(v) and v > 0, 'an integer > 0')
NON_NEGATIVE_INT: Rule = (lambda v: is_int(v) and v >= 0, 'an integer >= 0')


def int_at_least(low: int) -> Rule:
    """The rule 'an integer >= low'."""
    return (lambda v: is_int(v) and v >= low, f'an integer >= {low}')


def config_error(config: Any, name: str, allowed: str) -> ConfigError:
    """Error naming ``Class.field``, its bad value and what is allowed."""
    return ConfigError(f'{type(config).__name__}.{name} = {getattr(config, name)!r} is not '
                       f'allowed; allowed: {allowed}')


def check_fields(config: Any, rules: Iterable[tuple[Iterable[str], Rule]]) -> None:
    """Raise :func:`config_error` for the first field of ``config`` that breaks its rule;
    ``rules`` pairs field names with a rule, checked in order."""
    for names, (ok, allowed) in rules:
        for name in names:
            if not ok(getattr(config, name)):
                raise config_error(config, name, allowed)
