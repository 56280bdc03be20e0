"""What made a run: git commit and dirty flag, package versions, host CPU (pure, no rclpy).

:func:`collect` returns one JSON-ready dict; ``ued-ros train`` stores it in ``run.json`` (key
``provenance``), ``ued-ros sweep`` / ``ued-ros report`` copy it per run into ``manifest.json``
and print it. Everything that cannot be determined says so (``'unknown'`` plus the reason)
instead of failing: provenance must never stop a run.
"""

from __future__ import annotations

import importlib.metadata
import os
import pathlib
import platform
import subprocess
import sys
import time
from typing import Any, Iterable, Mapping

__all__ = ['PACKAGES', 'UNKNOWN', 'collect', 'git_info', 'package_versions', 'host_info',
           'source_root', 'commit_of', 'summary']

PACKAGES: tuple[str, ...] = ('ued_ros', 'torch', 'mujoco', 'gymnasium', 'rclpy', 'numpy',
                             'rosbags')
"""Distributions whose versions every run records."""

UNKNOWN = 'unknown'
"""Value of a field that could not be determined (a reason is stored next to it)."""

_GIT_TIMEOUT_S = 10.0


def source_root() -> pathlib.Path:
    """The directory holding the ``ued_ros`` package (a git checkout's root, in development)."""
    return pathlib.Path(__file__).resolve().parents[2]


def _git(repo: pathlib.Path, *args: str) -> str:
    """Stdout of ``git -C repo args`` (stripped); raises OSError / CalledProcessError."""
    done = subprocess.run(['git', '-C', str(repo), *args], capture_output=True, text=True,
                          timeout=_GIT_TIMEOUT_S, check=True)
    return done.stdout.strip()


def git_info(repo: 'str | pathlib.Path | None' = None) -> dict[str, Any]:
    """Commit, dirty flag and branch of the checkout at ``repo`` (default :func:`source_root`).

    ``dirty`` is true when a tracked file differs from the commit (``git status --porcelain
    --untracked-files=no``: run directories and other untracked files do not count). Where
    ``repo`` is not the top of a git checkout (an installed package, no git), ``commit`` and
    ``dirty`` are ``'unknown'`` and ``error`` says why.
    """
    root = pathlib.Path(repo) if repo is not None else source_root()
    try:
        top = pathlib.Path(_git(root, 'rev-parse', '--show-toplevel')).resolve()
        if top != root.resolve():
            # e.g. a package installed into a venv that happens to live inside some checkout
            raise ValueError(f'{str(root)!r} is not the top of a git checkout (that is '
                             f'{str(top)!r})')
        commit = _git(root, 'rev-parse', 'HEAD')
        dirty = bool(_git(root, 'status', '--porcelain', '--untracked-files=no'))
        branch = _git(root, 'rev-parse', '--abbrev-ref', 'HEAD')
    except subprocess.CalledProcessError as exc:
        why = (exc.stderr or '').strip().splitlines()
        return {'repo': str(root), 'commit': UNKNOWN, 'dirty': UNKNOWN,
                'error': why[0] if why else f'git exited with {exc.returncode}'}
    except (OSError, ValueError, subprocess.TimeoutExpired) as exc:
        return {'repo': str(root), 'commit': UNKNOWN, 'dirty': UNKNOWN,
                'error': f'{type(exc).__name__}: {exc}'}
    return {'repo': str(root), 'commit': commit, 'dirty': dirty, 'branch': branch}


def package_versions(names: Iterable[str] = PACKAGES) -> dict[str, str]:
    """Installed version of each distribution in ``names`` (``'not installed'`` if absent).

    Read from the distribution metadata (nothing is imported). A package on the path without
    metadata (e.g. rclpy from a sourced ROS install) is ``'unknown (no distribution
    metadata)'``.
    """
    import importlib.util

    out = {}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            try:
                found = importlib.util.find_spec(name) is not None
            except (ImportError, ValueError):
                found = False
            out[name] = f'{UNKNOWN} (no distribution metadata)' if found else 'not installed'
    return out


def _cpu_model() -> str:
    try:
        with open('/proc/cpuinfo') as f:
            for line in f:
                key, _, value = line.partition(':')
                if key.strip() in ('model name', 'Hardware', 'Processor') and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or UNKNOWN


def host_info() -> dict[str, Any]:
    """Host name, CPU model, logical CPU count, OS and Python of this process."""
    return {'hostname': platform.node() or UNKNOWN, 'cpu': _cpu_model(),
            'cpu_count': os.cpu_count() or 0, 'machine': platform.machine(),
            'os': platform.platform(), 'python': sys.version.split()[0]}


def collect(repo: 'str | pathlib.Path | None' = None) -> dict[str, Any]:
    """Everything that made a run: ``{'created', 'git', 'packages', 'host'}``."""
    return {'created': time.strftime('%Y-%m-%dT%H:%M:%S%z'), 'git': git_info(repo),
            'packages': package_versions(), 'host': host_info()}


def commit_of(provenance: 'Mapping[str, Any] | None') -> str:
    """The commit of a provenance dict, ``'<commit>+dirty'`` when dirty; else ``'unknown'``."""
    git = (provenance or {}).get('git') or {}
    commit = git.get('commit') or UNKNOWN
    if commit == UNKNOWN:
        return UNKNOWN
    return f'{commit}+dirty' if git.get('dirty') is True else str(commit)


def summary(provenance: 'Mapping[str, Any] | None') -> str:
    """One line: short commit (dirty), package versions and CPU; says so when absent."""
    if not provenance:
        return 'no provenance recorded'
    git = provenance.get('git') or {}
    commit = str(git.get('commit') or UNKNOWN)
    text = 'commit unknown' if commit == UNKNOWN else f'commit {commit[:12]}'
    if git.get('dirty') is True:
        text += ' (dirty)'
    pkgs = provenance.get('packages') or {}
    text += ''.join(f', {k} {v}' for k, v in pkgs.items() if k != 'ued_ros')
    host = provenance.get('host') or {}
    if host.get('cpu'):
        text += f'; {host["cpu"]} x{host.get("cpu_count", "?")}'
    return text
