"""Teacher interface and the algorithm registry (pure Python, no rclpy).

A teacher proposes the next level for an env slot and observes scored episode outcomes. The
teacher node only moves messages between ROS topics and these methods.

Roles: single-student algorithms use the role ``'protagonist'`` only; the PAIRED family also
uses ``'antagonist'``. For PAIRED-style teachers every role plays the same sequence of levels on
a slot: the k-th episode of slot i is the same level for every role (except REPAIRED's replays
under its default per-student scores, where each role replays a level of its own buffer).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ued_ros.core.errors import UnknownNameError
from ued_ros.core.levels import Level, LevelSpace, TEACHER_ORIGINS

__all__ = [
    'PROTAGONIST',
    'ANTAGONIST',
    'Proposal',
    'EpisodeOutcome',
    'TeacherEvent',
    'Teacher',
    'REGISTRY',
    'register',
    'make_teacher',
    'algorithm_names',
]

PROTAGONIST = 'protagonist'
ANTAGONIST = 'antagonist'

# Proposal origins (what kind of decision produced a level), defined in the level schema.
ORIGINS = TEACHER_ORIGINS


@dataclass(frozen=True)
class Proposal:
    """A level chosen by the teacher for one episode of one slot."""

    level_id: int
    """Unique id of this level within the run (>= 1; 0 means 'no level yet')."""
    level: Level
    """The level's parameter values."""
    learn: bool
    """Whether students may take gradient updates on this episode's transitions."""
    origin: str
    """Kind of decision: one of ORIGINS (e.g. 'new', 'replay', 'edit')."""
    score: float = float('nan')
    """The teacher's current score for this level (nan if unscored)."""


@dataclass(frozen=True)
class EpisodeOutcome:
    """One finished episode as the teacher sees it (built from an EpisodeResult message)."""

    level_id: int
    """Id of the level that actually ran."""
    level: Level
    """Values of the level that actually ran."""
    role: str
    """Which student played it ('protagonist' or 'antagonist')."""
    slot: int
    """Env slot index in the simulator."""
    episode_return: float
    """Undiscounted sum of environment rewards."""
    length: int
    """Number of steps."""
    terminated: bool
    """Episode ended in a terminal state (not by time limit or fault)."""
    learn: bool = True
    """Whether the student learned from this episode."""
    l1_value_loss: float = float('nan')
    """mean |GAE| over the episode (PLR's score, eq. 5)."""
    positive_value_loss: float = float('nan')
    """mean max(GAE, 0) over the episode."""
    mean_value: float = float('nan')
    """mean V(s_t) over the episode, in return units (for MaxMC)."""
    extras: dict[str, float] = field(default_factory=dict)
    """Any other per-episode statistics."""


@dataclass(frozen=True)
class TeacherEvent:
    """Something the teacher did, published for observability (topics, bags)."""

    kind: str
    """e.g. 'insert', 'reject', 'evict', 'replay', 'new', 'edit', 'generator_update', 'score'."""
    level_id: int = 0
    """Level concerned (0 if none)."""
    value: float = float('nan')
    """A number that goes with the event (score, regret, loss)."""
    detail: str = ''
    """Free text."""


class Teacher(abc.ABC):
    """Base class of every curriculum algorithm."""

    name: ClassVar[str] = ''
    """Registry key (e.g. 'plr_robust')."""
    roles: ClassVar[tuple[str, ...]] = (PROTAGONIST,)
    """Students this algorithm needs."""
    config_cls: ClassVar[type | None] = None
    """Dataclass of this algorithm's hyperparameters (None if it has none)."""
    needs_value_scores: ClassVar[bool] = False
    """Whether observe() uses the students' value scores (GAE L1 / positive value loss, mean
    V); if not, the policy nodes skip computing them (``score_episodes: false``)."""

    def __init__(self, space: LevelSpace, config: Any = None, seed: int = 0):
        """Create the teacher over ``space`` with a typed ``config`` and a seed."""
        if config is None and self.config_cls is not None:
            config = self.config_cls()
        if config is not None and hasattr(config, 'validate'):
            config.validate()
        self.space = space
        self.config = config
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self._next_id = 1
        self.episodes_observed = 0

    def new_level_id(self) -> int:
        """Allocate a fresh level id."""
        i = self._next_id
        self._next_id += 1
        return i

    def skip_level_ids(self, used: int) -> bool:
        """Never allocate an id <= ``used`` (ids handed out before a restart, e.g. in a log).

        Returns whether the next id moved (False where it was past ``used`` already).
        """
        if used < self._next_id:
            return False
        self._next_id = int(used) + 1
        return True

    @abc.abstractmethod
    def propose(self, role: str, slot: int) -> Proposal:
        """Level for the next episode of ``role`` on ``slot``."""

    @abc.abstractmethod
    def observe(self, outcome: EpisodeOutcome) -> list[TeacherEvent]:
        """Take a finished, scored episode; return what the teacher did."""

    def stats(self) -> dict[str, float]:
        """Numbers describing the teacher's state (buffer size, score statistics, ...)."""
        return {'episodes_observed': float(self.episodes_observed)}

    def state_dict(self) -> dict[str, Any]:
        """Checkpointable state: tensors, numpy arrays and plain python values only."""
        return {
            'name': self.name,
            'next_id': self._next_id,
            'episodes_observed': self.episodes_observed,
            'rng': self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output."""
        if state.get('name') != self.name:
            from ued_ros.core.errors import CheckpointError

            raise CheckpointError(
                f'teacher checkpoint is for algorithm {state.get("name")!r}, not {self.name!r}')
        self._next_id = int(state['next_id'])
        self.episodes_observed = int(state['episodes_observed'])
        self.rng.bit_generator.state = state['rng']


REGISTRY: dict[str, type[Teacher]] = {}


def register(cls: type[Teacher]) -> type[Teacher]:
    """Class decorator adding a teacher to :data:`REGISTRY` under ``cls.name``."""
    if not cls.name:
        raise TypeError(f'{cls.__name__} has no registry name')
    if cls.name in REGISTRY and REGISTRY[cls.name] is not cls:
        raise TypeError(f'algorithm name {cls.name!r} registered twice')
    REGISTRY[cls.name] = cls
    return cls


def _load_builtin() -> None:
    # Importing the package registers every built-in algorithm.
    import ued_ros.core.teachers  # noqa: F401


def algorithm_names() -> tuple[str, ...]:
    """Names of all registered algorithms."""
    _load_builtin()
    return tuple(sorted(REGISTRY))


def make_teacher(name: str, space: LevelSpace, config: Any = None, seed: int = 0,
                 config_overrides: 'dict[str, Any] | None' = None) -> Teacher:
    """Instantiate the algorithm ``name``; unknown names list the allowed ones."""
    _load_builtin()
    if name not in REGISTRY:
        raise UnknownNameError('algorithm', name, tuple(REGISTRY))
    cls = REGISTRY[name]
    if config is None and cls.config_cls is not None:
        config = cls.config_cls()
    if config_overrides and config is None:
        from ued_ros.core.errors import ConfigError

        raise ConfigError(
            f'{name} teacher config: algorithm {name!r} has no hyperparameters; got '
            f'{", ".join(sorted(config_overrides))}')
    if config_overrides and config is not None:
        from ued_ros.core.config_io import apply_overrides

        config = apply_overrides(config, config_overrides, source=f'{name} teacher config')
    return cls(space, config, seed)

