"""The node graph an algorithm needs, derived from the teacher registry (pure Python).

One source for ``ued-ros train`` (``ued_ros/cli/train.py``) and ``launch/train.launch.py``:
which students (roles) run, where every node lives, and the per-algorithm and per-role
parameters that the params files do not carry.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

__all__ = ['NAMESPACE', 'AlgoGraph', 'algo_graph', 'launch_nodes']

NAMESPACE = '/ued'
"""Namespace of the teacher, curriculum and recorder; students live under ``/ued/<role>``."""

NODE_FILES = ('simulator', 'policy', 'curriculum', 'teacher', 'recorder')
"""Per-node params files under ``params/`` (``<node>.yaml``), loaded in this order."""


@dataclass(frozen=True)
class AlgoGraph:
    """What an algorithm needs of the graph (see :func:`algo_graph`)."""

    algo: str
    """Registry name of the algorithm."""
    roles: tuple[str, ...]
    """Students, one simulator + policy each; the first is the one whose budget ends a run."""
    score_episodes: bool
    """Whether the policies compute value scores (the teacher's ``needs_value_scores``)."""

    @property
    def main_role(self) -> str:
        """The student whose ``total_steps`` ends the run (the protagonist)."""
        return self.roles[0]

    def namespace(self, role: str | None = None) -> str:
        """``/ued/<role>`` for a student's nodes, ``/ued`` for the shared ones (role None)."""
        return NAMESPACE if role is None else f'{NAMESPACE}/{role}'

    def algo_file(self, params_dir: str | os.PathLike) -> str | None:
        """``params/algos/<algo>.yaml`` (the paper's values for the algorithm) if it exists."""
        path = os.path.join(os.fspath(params_dir), 'algos', f'{self.algo}.yaml')
        return path if os.path.isfile(path) else None

    def policy_params(self, role: str) -> dict[str, Any]:
        """Parameters of ``role``'s policy that depend on the role.

        Only the main role's budget ends the run: the others get ``total_steps: 0`` (no
        budget) and play for as long as the main one does.
        """
        return {'role': role, **({} if role == self.main_role else {'total_steps': 0})}

    def simulator_params(self, role: str) -> dict[str, Any]:
        """Parameters of ``role``'s simulator that depend on the role."""
        return {'role': role}

    def recorder_topics(self) -> list[str]:
        """Topics the recorder bags (relative to :data:`NAMESPACE`)."""
        return (['level_assignment', 'teacher_events', 'teacher_state', 'curriculum_events']
                + [f'{r}/{t}' for r in self.roles
                   for t in ('episode', 'policy_stats', 'sim_stats')])


def algo_graph(algo: str) -> AlgoGraph:
    """The graph of registry algorithm ``algo``; an unknown name lists the allowed ones."""
    from ued_ros.core.teachers.base import REGISTRY, algorithm_names

    names = algorithm_names()
    if algo not in REGISTRY:
        from ued_ros.core.errors import UnknownNameError

        raise UnknownNameError('algorithm', algo, names)
    cls = REGISTRY[algo]
    return AlgoGraph(algo=algo, roles=tuple(cls.roles),
                     score_episodes=bool(cls.needs_value_scores))


def launch_nodes(algo: str, env: str, params_dir: str | os.PathLike,
                 user_files: 'list[str] | tuple[str, ...]' = (),
                 record: bool = True) -> list[dict[str, Any]]:
    """Keyword arguments of every ``launch_ros.actions.Node`` that ``train.launch.py`` starts.

    One simulator and one policy per role of ``algo`` (under ``/ued/<role>``), then the
    teacher, the curriculum (with the roles) and, if ``record``, the recorder (under
    ``/ued``). Parameters: the node params files, the algorithm's overlay, the policies'
    ``score_episodes`` from the registry, ``user_files`` (after those, so a user can change
    anything) and last the values the graph itself fixes (env, role, algo, roles).
    """
    graph = algo_graph(algo)
    pdir = os.fspath(params_dir)
    files = [os.path.join(pdir, f'{n}.yaml') for n in NODE_FILES]
    overlay = graph.algo_file(pdir)
    if overlay is not None:
        files.append(overlay)
    user = list(user_files)
    scoring = {'score_episodes': graph.score_episodes}
    nodes: list[dict[str, Any]] = []
    for role in graph.roles:
        ns = graph.namespace(role)
        nodes.append({'package': 'ued_ros', 'executable': 'simulator', 'namespace': ns,
                      'parameters': [*files, *user,
                                     {'env': env, **graph.simulator_params(role)}]})
        nodes.append({'package': 'ued_ros', 'executable': 'policy', 'namespace': ns,
                      'parameters': [*files, scoring, *user,
                                     {'env': env, **graph.policy_params(role)}]})
    ns = graph.namespace()
    nodes.append({'package': 'ued_ros', 'executable': 'teacher', 'namespace': ns,
                  'parameters': [*files, *user, {'env': env, 'algo': algo}]})
    nodes.append({'package': 'ued_ros', 'executable': 'curriculum', 'namespace': ns,
                  'parameters': [*files, *user, {'roles': list(graph.roles)}]})
    if record:
        nodes.append({'package': 'ued_ros', 'executable': 'recorder', 'namespace': ns,
                      'parameters': [*files, *user, {'topics': graph.recorder_topics()}]})
    return nodes
