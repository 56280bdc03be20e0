"""Safe, atomic checkpoint files.

Checkpoints hold tensors, numpy arrays and plain python values. They are written with
``torch.save`` to a temporary file in the same directory, fsynced, then renamed over the old
file, so a kill during a save leaves the previous checkpoint valid. They are read with
``torch.load(weights_only=True)``: no arbitrary object is ever unpickled. Numpy arrays travel as
tagged tensors.
"""

from __future__ import annotations

import os
import tempfile
from typing import Any

import numpy as np

from ued_ros.core.errors import CheckpointError

__all__ = ['save', 'load', 'policy_steps', 'to_safe', 'from_safe']

_NUMPY_TAG = '__ndarray__'
FORMAT_VERSION = 1


def to_safe(obj: Any) -> Any:
    """Convert numpy arrays/scalars (recursively) to types ``weights_only`` loading accepts."""
    import torch

    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            raise CheckpointError('object arrays cannot be checkpointed safely')
        if obj.dtype == np.uint64:
            obj = obj.astype(np.int64)
        return {_NUMPY_TAG: torch.from_numpy(np.ascontiguousarray(obj).copy())}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: to_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        out = [to_safe(v) for v in obj]
        return out if isinstance(obj, list) else tuple(out)
    return obj


def from_safe(obj: Any) -> Any:
    """Inverse of :func:`to_safe`."""
    if isinstance(obj, dict):
        if set(obj) == {_NUMPY_TAG}:
            return obj[_NUMPY_TAG].numpy()
        return {k: from_safe(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_safe(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(from_safe(v) for v in obj)
    return obj


def save(path: 'str | os.PathLike[str]', state: dict[str, Any]) -> None:
    """Write ``state`` atomically to ``path`` (write a temporary file, fsync, rename)."""
    import torch

    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    payload = {'format_version': FORMAT_VERSION, 'state': to_safe(state)}
    fd, tmp = tempfile.mkstemp(prefix='.tmp-', suffix='.pt', dir=directory)
    try:
        with os.fdopen(fd, 'wb') as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load(path: 'str | os.PathLike[str] | bytes') -> dict[str, Any]:
    """Read a checkpoint written by :func:`save` (a path, or the file's bytes); a corrupt file
    raises CheckpointError."""
    import io

    import torch

    if isinstance(path, (bytes, bytearray)):
        source: Any = io.BytesIO(path)
        path = '<bytes>'
    else:
        path = source = os.fspath(path)
        if not os.path.exists(path):
            raise CheckpointError(f'checkpoint {path!r} does not exist')
    try:
        payload = torch.load(source, map_location='cpu', weights_only=True)
    except Exception as exc:  # noqa: BLE001 - any unpickling failure means corrupt/unsafe
        # torch's message is a paragraph about weights_only; its first line says what failed.
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        if 'weights only load failed' in reason.lower() and 'unsupported' in str(exc).lower():
            reason = next(line.strip() for line in str(exc).splitlines()
                          if 'unsupported' in line.lower())
        raise CheckpointError(f'checkpoint {path!r} is corrupt or unsafe ({reason[:160]}); '
                              'allowed: a file written by ued_ros (torch.save of tensors and '
                              'plain values, read with weights_only=True)') from None
    if not isinstance(payload, dict) or payload.get('format_version') != FORMAT_VERSION:
        raise CheckpointError(
            f'checkpoint {path!r} is not a ued_ros checkpoint (format {FORMAT_VERSION})')
    return from_safe(payload['state'])


def policy_steps(path: 'str | os.PathLike[str] | bytes | None') -> int:
    """Env steps of a policy checkpoint (a path, or the file's bytes); -1 when there is none
    or it is unreadable (a run that has not saved one yet)."""
    if path is None or (not isinstance(path, (bytes, bytearray)) and not os.path.isfile(path)):
        return -1
    try:
        return int(load(path)['steps'])
    except (CheckpointError, KeyError, TypeError, ValueError):
        return -1
