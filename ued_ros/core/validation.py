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
"""

import numpy as np

__all__ = ['is_int', 'is_number']


def is_int(value: object) -> bool:
    """Return whether ``value`` is an integer: ``int`` or ``np.integer``, never a bool or float."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def is_number(value: object) -> bool:
    """Return whether ``value`` is a real number (int or float, numpy scalars too), not a bool."""
    return (isinstance(value, (int, float, np.integer, np.floating))
            and not isinstance(value, bool))
