"""The package layout of docs/ARCHITECTURE.md holds: imports run one way, no import circles.

Read from the source with ast (module-level and function-level imports alike, as a circle made
of lazy imports is still a circle of the design; only imports under ``if TYPE_CHECKING:`` are
left out, as they never run). ``python /work/shared/tools/import_circles.py . ued_ros`` (where
that tool is) lists the same circles, counting the type-checking imports too.
"""

from __future__ import annotations

import ast
import graphlib
import pathlib

import pytest

PKG = pathlib.Path(__file__).resolve().parents[2] / 'ued_ros'

ALLOWED = {
    'core': set(),
    'bag': {'core'},
    'robot': {'core'},
    'analysis': {'core', 'bag'},  # analysis.check reads a run's bag
    'ros': {'core', 'robot', 'bag'},
    'cli': {'core', 'robot', 'bag', 'analysis', 'ros'},
}
"""Which top-level packages of ued_ros each may import (docs/ARCHITECTURE.md, "Layers")."""


def _modules() -> dict[str, pathlib.Path]:
    out = {}
    for path in PKG.rglob('*.py'):
        parts = ('ued_ros', *path.relative_to(PKG).with_suffix('').parts)
        if parts[-1] == '__init__':
            parts = parts[:-1]
        out['.'.join(parts)] = path
    return out


def _imports(name: str, path: pathlib.Path, modules: dict[str, pathlib.Path]) -> set[str]:
    """The ued_ros modules ``name`` imports (the longest module prefix of each import)."""
    found = set()
    tree = ast.parse(path.read_text(encoding='utf-8'))
    typing_only = {id(n) for block in ast.walk(tree) if isinstance(block, ast.If)
                   and 'TYPE_CHECKING' in ast.unparse(block.test) for n in ast.walk(block)}
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                pkg = name.split('.') if path.name == '__init__.py' else name.split('.')[:-1]
                pkg = pkg[:len(pkg) - (node.level - 1)]
                base = '.'.join(pkg + ([base] if base else []))
            targets = [base, *(f'{base}.{a.name}' for a in node.names)]
        else:
            continue
        for t in targets:
            while t and t not in modules:
                t = t.rpartition('.')[0]
            if t and t != name:
                found.add(t)
    if path.name == '__init__.py':  # a package importing its own children is no circle
        found = {m for m in found if not m.startswith(name + '.')}
    return found


@pytest.fixture(scope='module')
def graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(m, p, modules) for m, p in modules.items()}


def _package(module: str) -> str:
    parts = module.split('.')
    return parts[1] if len(parts) > 1 else ''


def test_imports_run_one_way(graph):
    assert {_package(m) for m in graph} - {''} == set(ALLOWED), 'a package is missing from ALLOWED'
    wrong = sorted(f'{m} imports {d}' for m, deps in graph.items() for d in deps
                   if _package(m) and _package(d) != _package(m)
                   and _package(d) not in ALLOWED[_package(m)])
    assert not wrong, 'imports against the layers of docs/ARCHITECTURE.md:\n' + '\n'.join(wrong)


KNOWN_CIRCLES: tuple[tuple[str, str], ...] = (
    ('ued_ros.cli.sweep', 'ued_ros.cli.sweep_backend'),
)
"""Circles known and not yet cut, each to be removed here when it is: cli.sweep <->
cli.sweep_backend came with the Ray backend (issue 23; sweep_backend imports _Sweep and helpers
from sweep, which imports sweep_backend); cut it by moving those into a module both import."""


def test_no_import_circles(graph):
    graph = {m: set(deps) for m, deps in graph.items()}
    for a, b in KNOWN_CIRCLES:
        assert b in graph[a] and a in graph[b], \
            f'{a} <-> {b} is no longer a circle: remove it from KNOWN_CIRCLES'
        graph[a].discard(b)
        graph[b].discard(a)
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as exc:
        pytest.fail(f'import circle: {" -> ".join(exc.args[1])}')


def test_the_checks_see_a_circle_and_a_wrong_arrow():
    """The two checks above can fail: a made-up graph with a circle and a core -> cli arrow."""
    bad = {'ued_ros.core.a': {'ued_ros.cli.b'}, 'ued_ros.cli.b': {'ued_ros.core.a'}}
    with pytest.raises(graphlib.CycleError):
        tuple(graphlib.TopologicalSorter(bad).static_order())
    assert 'cli' not in ALLOWED[_package('ued_ros.core.a')]
