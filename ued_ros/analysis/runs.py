"""Run directories as ``ued-ros train`` writes them: records, provenance, the CSV logs the
figures read, and the JSON/CSV writers the result files share."""

from __future__ import annotations

import csv
import functools
import json
import math
import pathlib
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ued_ros.core import provenance as prov
from ued_ros.core.errors import ConfigError

PROTAGONIST = 'protagonist'


@dataclass(frozen=True)
class RunRecord:
    """One run directory as written by ``ued-ros train``."""

    path: pathlib.Path
    env: str
    algo: str
    seed: int
    steps: int
    scale: str
    num_envs: int
    roles: tuple[str, ...]
    info: dict[str, Any] = field(repr=False)
    """run.json as read."""
    status: 'dict[str, Any] | None' = field(repr=False)
    """status.json as read (None while running or after a kill)."""

    @property
    def name(self) -> str:
        """``<env>_<algo>_s<seed>``."""
        return f'{self.env}_{self.algo}_s{self.seed}'

    @property
    def has_checkpoint(self) -> bool:
        """Whether the protagonist's policy checkpoint exists."""
        return (self.path / 'checkpoints' / f'policy_{self.roles[0]}.pt').is_file()

    @property
    def finished(self) -> bool:
        """status.json says exit code 0 and the checkpoint exists."""
        return bool(self.status) and self.status.get('exit_code') == 0 and self.has_checkpoint

    @property
    def state(self) -> str:
        """'finished', 'failed (exit N)' or 'incomplete'."""
        if self.finished:
            return 'finished'
        if self.status:
            return f'failed (exit {self.status.get("exit_code")})'
        return 'incomplete'

    def policy_param(self, name: str, default: Any = None) -> Any:
        """A policy-node parameter from the run's params.yaml (``default`` if absent)."""
        return _node_param(self.path, 'policy', name, default)

    @property
    def provenance(self) -> 'dict[str, Any] | None':
        """What started the run (run.json ``provenance``); None for runs written before it."""
        p = self.info.get('provenance')
        return p if isinstance(p, dict) else None

    @property
    def commits(self) -> tuple[str, ...]:
        """Commits of the start and of every resume (``<sha>+dirty``, ``'unknown'``), unique."""
        resumes = self.info.get('resume_provenance')
        every = [self.provenance] + (list(resumes) if isinstance(resumes, list) else [])
        return tuple(dict.fromkeys(prov.commit_of(p if isinstance(p, dict) else None)
                                   for p in every))


    @property
    def attempt_starts(self) -> tuple[float, ...]:
        """Epoch seconds at which the run was started and each resume began (run.json
        ``provenance.created`` and ``resume_provenance[*].created``); unreadable ones left out."""
        resumes = self.info.get('resume_provenance')
        every = [self.provenance] + (list(resumes) if isinstance(resumes, list) else [])
        return tuple(t for t in (_epoch((p or {}).get('created') if isinstance(p, dict)
                                        else None) for p in every) if t is not None)

    @property
    def attempts(self) -> int:
        """How many times the run was started (its start and every resume; 1 when unrecorded)."""
        return len(self.attempt_starts) or 1

    @functools.cached_property
    def training_seconds(self) -> 'float | None':
        """Wall seconds the run trained, summed over its attempts (start and resumes).

        status.json ``seconds`` is the last attempt's alone. An attempt that was stopped
        without writing one (killed, or the machine went away) lasted from its start to the
        last record it logged before the next attempt began (the protagonist's episodes.csv and
        eval.csv ``time``): short by the time after that record, at most an episode. None when
        nothing is known (no start time, or a run that has not logged yet).
        """
        starts = sorted(self.attempt_starts)
        last = (self.status or {}).get('seconds')
        if not starts:
            return float(last) if isinstance(last, (int, float)) else None
        times = _logged_times(self.path / 'logs' / self.roles[0])
        total = 0.0
        for i, start in enumerate(starts[:-1]):
            inside = [t for t in times if start <= t < starts[i + 1]]
            total += max(inside) - start if inside else 0.0
        if isinstance(last, (int, float)):
            return total + float(last)
        after = [t for t in times if t >= starts[-1]]
        if after:
            total += max(after) - starts[-1]
        return total if after or total else None


def _epoch(text: Any) -> 'float | None':
    """Epoch seconds of a provenance ``created`` stamp (``%Y-%m-%dT%H:%M:%S%z``); None if not one."""
    import datetime

    try:
        return datetime.datetime.strptime(str(text), '%Y-%m-%dT%H:%M:%S%z').timestamp()
    except ValueError:
        return None


def _logged_times(logs: pathlib.Path) -> list[float]:
    """The ``time`` column of a role's episodes.csv and eval.csv (unparsable cells skipped)."""
    out = []
    for name in ('episodes.csv', 'eval.csv'):
        path = logs / name
        if not path.is_file():
            continue
        with open(path, newline='') as f:
            for row in csv.DictReader(f):
                try:
                    t = float(row.get('time') or 'nan')
                except ValueError:
                    continue
                if math.isfinite(t):
                    out.append(t)
    return out


def provenance_lines(runs: Sequence[RunRecord]) -> tuple[list[str], list[str]]:
    """One line per run (commit, packages, CPU) and the warnings about mixed provenance.

    A warning is given when the runs (which share every table and figure of a report) come
    from more than one commit (a resume from another commit counts), when a commit is unknown
    and when a checkout was dirty.
    """
    lines = []
    for r in runs:
        text = prov.summary(r.provenance)
        if len(r.commits) > 1:
            text += f'; resumed across commits {", ".join(c[:12] for c in r.commits)}'
        lines.append(f'{r.name}: {text}')
    warnings_: list[str] = []
    by_commit: dict[str, list[str]] = {}
    for r in runs:
        for c in r.commits:
            by_commit.setdefault(c.removesuffix('+dirty'), []).append(r.name)
    if len(by_commit) > 1:
        parts = '; '.join(f'{c[:12]}: {", ".join(sorted(set(names)))}'
                          for c, names in sorted(by_commit.items()))
        warnings_.append(f'the runs of these tables come from {len(by_commit)} different '
                         f'commits ({parts}); their scores may not be comparable')
    dirty = sorted({r.name for r in runs if any(c.endswith('+dirty') for c in r.commits)})
    if dirty:
        warnings_.append(f'{len(dirty)} run(s) started from a checkout with uncommitted '
                         f'changes (dirty), so their commit does not pin their code: '
                         f'{", ".join(dirty)}')
    return lines, warnings_


def _node_param(run: pathlib.Path, node: str, name: str, default: Any = None) -> Any:
    path = run / 'params.yaml'
    if not path.is_file():
        return default
    from ued_ros.core.params_files import load_params_file

    for key, values in load_params_file(path).items():
        if key.rstrip('/').endswith(node) and name in values:
            return values[name]
    return default


def _read_json(path: pathlib.Path) -> 'dict[str, Any] | None':
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def load_run(path: 'str | pathlib.Path') -> RunRecord:
    """Read a run directory's run.json and status.json; a malformed run.json raises."""
    p = pathlib.Path(path).resolve()
    info = _read_json(p / 'run.json')
    if info is None:
        raise ConfigError(f'{str(p)!r} is not a run directory (no readable run.json); '
                          "allowed: a directory written by 'ued-ros train'")
    try:
        return RunRecord(path=p, env=str(info['env']), algo=str(info['algo']),
                         seed=int(info['seed']), steps=int(info['steps']),
                         scale=str(info.get('scale', '')), num_envs=int(info.get('num_envs', 1)),
                         roles=tuple(info.get('roles') or (PROTAGONIST,)), info=info,
                         status=_read_json(p / 'status.json'))
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f'{str(p / "run.json")!r} lacks or mangles {exc}; allowed: the '
                          "run.json 'ued-ros train' writes (env, algo, seed, steps, ...)") \
            from None


def find_runs(paths: Iterable['str | pathlib.Path']) -> list[pathlib.Path]:
    """Run directories among ``paths``; a directory that is not a run is searched below."""
    out: list[pathlib.Path] = []
    for raw in paths:
        p = pathlib.Path(raw).resolve()
        if not p.is_dir():
            raise ConfigError(f'{str(p)!r} is not a directory; allowed: run directories or '
                              'directories containing them')
        if (p / 'run.json').is_file():
            found = [p]
        else:
            found = sorted(q.parent for q in p.rglob('run.json'))
        if not found:
            raise ConfigError(f'no run directory (with run.json) in {str(p)!r}')
        out += [q for q in found if q not in out]
    return out


def _read_csv(path: pathlib.Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline='') as f:
        return list(csv.DictReader(f))


def _float(text: 'str | None') -> float:
    try:
        return float(text) if text not in (None, '') else math.nan
    except ValueError:
        return math.nan


def read_eval_curve(run: 'str | pathlib.Path',
                    role: str = PROTAGONIST) -> tuple[np.ndarray, np.ndarray]:
    """(steps, mean_return) of ``logs/<role>/eval.csv``; a repeated step keeps its last row."""
    rows = _read_csv(pathlib.Path(run) / 'logs' / role / 'eval.csv')
    by_step: dict[int, float] = {}
    for r in rows:
        step, value = _float(r.get('step')), _float(r.get('mean_return'))
        if math.isfinite(step) and math.isfinite(value):
            by_step[int(step)] = value
    steps = np.array(sorted(by_step), dtype=np.float64)
    return steps, np.array([by_step[int(s)] for s in steps], dtype=np.float64)


def read_level_trace(run: 'str | pathlib.Path', params: Sequence[str],
                     role: str = PROTAGONIST) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Env step and parameters of every training level (learn = 1) of ``role``.

    Values come from ``logs/teacher_levels.csv`` (its ``ran`` rows: the level each episode
    ran, ``core.level_log``) and steps from ``logs/<role>/episodes.csv`` (joined on the episode
    key: slot, generation, episode index; proposals not yet played are dropped). Without
    teacher_levels.csv the ``level.<param>`` columns of episodes.csv are used.
    """
    run = pathlib.Path(run)
    episodes = _read_csv(run / 'logs' / role / 'episodes.csv')
    # Episode key: slot, generation (restart generation; '' in logs of older runs), index.
    key = lambda r: (r.get('slot'), r.get('generation', ''), r.get('episode_index'))  # noqa
    step_of = {key(r): _float(r.get('step')) for r in episodes}
    proposals = _read_csv(run / 'logs' / 'teacher_levels.csv')
    if proposals and 'role' in proposals[0]:
        mine = [r for r in proposals if r.get('role') == role]
        proposals = mine or proposals
    if proposals and 'status' in proposals[0]:  # the level each episode ran (core.level_log)
        proposals = [r for r in proposals if r.get('status') == 'ran']
    rows: list[tuple[float, dict[str, str]]] = []
    for r in proposals:
        step = step_of.get(key(r), math.nan)
        if math.isfinite(step) and str(r.get('learn', '1')).strip() in ('1', 'True', 'true'):
            rows.append((step, {p: r.get(p, '') for p in params}))
    if not rows:
        for r in episodes:
            if str(r.get('learn', '1')).strip() in ('1', 'True', 'true'):
                rows.append((_float(r.get('step')),
                             {p: r.get(f'level.{p}', '') for p in params}))
    rows.sort(key=lambda t: t[0])
    steps = np.array([s for s, _ in rows], dtype=np.float64)
    return steps, {p: np.array([_float(v[p]) for _, v in rows]) for p in params}


def json_safe(obj: Any) -> Any:
    """``obj`` with non-finite floats as None, paths as str, numpy scalars as Python (JSON)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, pathlib.Path):
        return str(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _write_rows(path: pathlib.Path, rows: Sequence[Mapping[str, Any]],
                fields: Sequence[str]) -> pathlib.Path:
    with open(path, 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=list(fields), extrasaction='ignore')
        w.writeheader()
        w.writerows(rows)
    return path
