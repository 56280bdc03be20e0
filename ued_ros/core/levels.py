"""The level schema: the one place that says which physical parameters a level has.

A *level* is a vector of physical parameters of a Gymnasium MuJoCo v5 environment. Everything
else (ROS parameter descriptors, YAML checks, level sampling and mutation, validation, transfer
levels) derives from the :class:`ParamSpec` entries defined here.

Parameters (paper, section 5):

- ``gravity``: magnitude of ``model.opt.gravity`` (m/s^2, acting along -z).
- ``gear_scale``: factor applied to every actuator's default ``model.actuator_gear[:, 0]``
  (dimensionless; the actuators of one robot have different gears, so a scale is the only
  single number that describes "the motor gear ratio" for all of them).
- ``viscosity``: ``model.opt.viscosity`` of the medium (Pa s), Swimmer only.
- ``density``: ``model.opt.density`` of the medium (kg/m^3), Swimmer only. Not in the paper, but
  measured here it is the fluid parameter that actually changes Swimmer-v5 (quadratic drag
  dominates at density 4000; viscosity +-30 % is nearly inert).

Training range: +-30 % of the default (paper). Allowed range: 0.5x to 1.5x of the default, which
contains the transfer levels of Table 3 (gear -45 %, gravity/viscosity +33 %).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from ued_ros.core.errors import LevelError, UnknownNameError

__all__ = [
    'ParamSpec',
    'Level',
    'LevelSpace',
    'KNOWN_ENVS',
    'TRANSFER_LEVELS',
    'level_space',
    'transfer_level',
    'TEACHER_ORIGINS',
    'MANUAL_ORIGIN',
    'ORIGINS',
    'MANUAL_LEVEL_ID_BASE',
]

TRAIN_FRACTION = 0.30
ALLOWED_LOW_FACTOR = 0.5
ALLOWED_HIGH_FACTOR = 1.5

TEACHER_ORIGINS = ('dr', 'new', 'replay', 'edit', 'generator', 'latent', 'fixed')
"""What kind of teacher decision produced a level (``Proposal.origin``, the ``Level`` message)."""
MANUAL_ORIGIN = 'manual'
"""Origin of a level set on a simulator from outside the curriculum (never a teacher's)."""
ORIGINS = TEACHER_ORIGINS + (MANUAL_ORIGIN,)
"""Every origin a level may carry."""
MANUAL_LEVEL_ID_BASE = 2 ** 61
"""Level ids of manual levels start here; teacher level ids stay below it."""


@dataclass(frozen=True)
class ParamSpec:
    """One physical level parameter: name, unit, default and ranges."""

    name: str
    """Parameter name as used in levels, ROS parameters and YAML."""
    unit: str
    """Physical unit (or 'x default' for scale factors)."""
    description: str
    """One-line human description (becomes the ROS parameter description)."""
    default: float
    """Value of the unmodified environment."""
    train_low: float
    """Lower bound of the training box (default - 30 %)."""
    train_high: float
    """Upper bound of the training box (default + 30 %)."""
    allowed_low: float
    """Smallest value the simulator accepts (includes the transfer levels)."""
    allowed_high: float
    """Largest value the simulator accepts (includes the transfer levels)."""

    @classmethod
    def around(cls, name: str, unit: str, description: str, default: float) -> 'ParamSpec':
        """Spec with the paper's +-30 % training range and the 0.5x-1.5x allowed range."""
        default = float(default)
        if default <= 0.0:
            raise LevelError(
                f'parameter {name!r} has default {default}; level parameters must have a '
                'positive default so that relative ranges exist')
        return cls(
            name=name, unit=unit, description=description, default=default,
            train_low=default * (1.0 - TRAIN_FRACTION),
            train_high=default * (1.0 + TRAIN_FRACTION),
            allowed_low=default * ALLOWED_LOW_FACTOR,
            allowed_high=default * ALLOWED_HIGH_FACTOR)

    def check(self, value: float) -> float:
        """Return ``value`` as float or raise :class:`LevelError` naming value and range."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise LevelError(
                f'level parameter {self.name!r} must be a number in '
                f'[{self.allowed_low:g}, {self.allowed_high:g}] {self.unit}; got {value!r}'
            ) from None
        if not np.isfinite(v) or not (self.allowed_low <= v <= self.allowed_high):
            raise LevelError(
                f'level parameter {self.name!r} = {v:g} is outside the allowed range '
                f'[{self.allowed_low:g}, {self.allowed_high:g}] {self.unit} '
                f'(training range [{self.train_low:g}, {self.train_high:g}])')
        return v


def _gravity(default: float = 9.81) -> ParamSpec:
    return ParamSpec.around('gravity', 'm/s^2', 'gravity magnitude (model.opt.gravity, -z)',
                            default)


def _gear() -> ParamSpec:
    return ParamSpec.around('gear_scale', 'x default',
                            'motor gear ratio scale applied to every actuator_gear[:, 0]', 1.0)


def _viscosity(default: float = 0.1) -> ParamSpec:
    return ParamSpec.around('viscosity', 'Pa s', 'fluid viscosity (model.opt.viscosity)',
                            default)


def _density(default: float = 4000.0) -> ParamSpec:
    return ParamSpec.around('density', 'kg/m^3', 'fluid density (model.opt.density)', default)


# env id -> (exposed parameters, parameters a curriculum varies by default)
KNOWN_ENVS: dict[str, tuple[tuple[ParamSpec, ...], tuple[str, ...]]] = {
    'HalfCheetah-v5': ((_gravity(), _gear()), ('gravity', 'gear_scale')),
    'Ant-v5': ((_gravity(), _gear()), ('gravity', 'gear_scale')),
    'Hopper-v5': ((_gravity(), _gear()), ('gravity', 'gear_scale')),
    'Walker2d-v5': ((_gravity(), _gear()), ('gravity', 'gear_scale')),
    'Humanoid-v5': ((_gravity(), _gear()), ('gravity', 'gear_scale')),
    'Swimmer-v5': ((_viscosity(), _density(), _gear()), ('viscosity', 'gear_scale')),
}

# Table 3 of the paper: fractional change of (gravity or viscosity, gear).
TRANSFER_LEVELS: dict[int, tuple[float, float]] = {
    1: (0.0, -0.22),
    2: (0.11, -0.45),
    3: (0.33, -0.45),
}


@dataclass(frozen=True)
class Level:
    """An explicit level: values for every exposed parameter of one environment."""

    env_id: str
    names: tuple[str, ...]
    values: tuple[float, ...]

    def as_dict(self) -> dict[str, float]:
        """Return ``{name: value}``."""
        return dict(zip(self.names, self.values))

    @property
    def vector(self) -> np.ndarray:
        """Values as a float64 array in the order of ``names``."""
        return np.asarray(self.values, dtype=np.float64)

    def __getitem__(self, name: str) -> float:
        """Value of parameter ``name``."""
        try:
            return self.values[self.names.index(name)]
        except ValueError:
            raise UnknownNameError('level parameter', name, self.names) from None


@dataclass(frozen=True)
class LevelSpace:
    """The level parameters of one environment and the subset a curriculum varies."""

    env_id: str
    params: tuple[ParamSpec, ...]
    varied: tuple[str, ...]

    def __post_init__(self) -> None:
        """Check that the varied names are exposed parameters."""
        for name in self.varied:
            if name not in self.names:
                raise UnknownNameError(f'level parameter of {self.env_id}', name, self.names)
        if not self.varied:
            raise LevelError(f'{self.env_id}: a level space needs at least one varied parameter')

    # -- names and arrays -------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        """Names of all exposed parameters, in level-vector order."""
        return tuple(p.name for p in self.params)

    @property
    def dim(self) -> int:
        """Number of varied parameters (dimension of the curriculum's search space)."""
        return len(self.varied)

    @property
    def varied_index(self) -> np.ndarray:
        """Indices of the varied parameters in the full level vector."""
        return np.array([self.names.index(n) for n in self.varied], dtype=np.int64)

    def spec(self, name: str) -> ParamSpec:
        """Return the spec of parameter ``name``."""
        for p in self.params:
            if p.name == name:
                return p
        raise UnknownNameError(f'level parameter of {self.env_id}', name, self.names)

    def _array(self, attr: str) -> np.ndarray:
        return np.array([getattr(p, attr) for p in self.params], dtype=np.float64)

    @property
    def defaults(self) -> np.ndarray:
        """Default values (the unmodified environment), full vector."""
        return self._array('default')

    @property
    def train_low(self) -> np.ndarray:
        """Lower corner of the training box, full vector."""
        return self._array('train_low')

    @property
    def train_high(self) -> np.ndarray:
        """Upper corner of the training box, full vector."""
        return self._array('train_high')

    @property
    def allowed_low(self) -> np.ndarray:
        """Lower corner of the allowed range, full vector."""
        return self._array('allowed_low')

    @property
    def allowed_high(self) -> np.ndarray:
        """Upper corner of the allowed range, full vector."""
        return self._array('allowed_high')

    # -- construction and validation --------------------------------------------------------
    def default_level(self) -> Level:
        """The unmodified environment."""
        return self.make(self.defaults)

    def make(self, values: 'Sequence[float] | np.ndarray | Mapping[str, float]') -> Level:
        """Validated level from a full vector or a (partial) ``{name: value}`` mapping.

        Names missing from a mapping take their default. Raises :class:`LevelError` naming the
        parameter, the value and the allowed range, or the unknown name and the allowed names.
        """
        if isinstance(values, Mapping):
            full = dict(zip(self.names, self.defaults.tolist()))
            for name, value in values.items():
                if name not in full:
                    raise UnknownNameError(f'level parameter of {self.env_id}', name, self.names)
                full[name] = value
            raw = [full[n] for n in self.names]
        else:
            raw = list(np.asarray(values, dtype=object).ravel())
            if len(raw) != len(self.params):
                raise LevelError(
                    f'{self.env_id}: a level has {len(self.params)} values '
                    f'({", ".join(self.names)}); got {len(raw)}')
        checked = tuple(p.check(v) for p, v in zip(self.params, raw))
        return Level(self.env_id, self.names, checked)

    def in_training_box(self, level: Level, atol: float = 1e-9) -> bool:
        """Whether every value lies inside the training box."""
        v = level.vector
        return bool(np.all(v >= self.train_low - atol) and np.all(v <= self.train_high + atol))

    # -- the curriculum's view: varied dims in the unit cube --------------------------------
    def to_unit(self, level: Level) -> np.ndarray:
        """Varied values mapped to [0, 1] over the training box (may exceed it outside)."""
        idx = self.varied_index
        lo, hi = self.train_low[idx], self.train_high[idx]
        return (level.vector[idx] - lo) / (hi - lo)

    def from_unit(self, unit: 'Sequence[float] | np.ndarray') -> Level:
        """Level whose varied values are ``unit`` in [0, 1] (clipped) over the training box."""
        u = np.clip(np.asarray(unit, dtype=np.float64).ravel(), 0.0, 1.0)
        if u.shape != (self.dim,):
            raise LevelError(
                f'{self.env_id}: a unit vector has {self.dim} entries ({", ".join(self.varied)})'
                f'; got shape {u.shape}')
        idx = self.varied_index
        values = self.defaults.copy()
        values[idx] = self.train_low[idx] + u * (self.train_high[idx] - self.train_low[idx])
        return self.make(values)

    def sample(self, rng: np.random.Generator) -> Level:
        """Uniform sample over the training box of the varied parameters (domain randomisation)."""
        return self.from_unit(rng.random(self.dim))

    def perturb(self, level: Level, rng: np.random.Generator, num_edits: int = 1,
                step: float = 0.1) -> Level:
        """Edit ``num_edits`` varied parameters by a uniform step in +-``step`` of the box width.

        The result is clipped to the training box (ACCEL's mutation operator on continuous
        parameters).
        """
        if num_edits < 1:
            raise LevelError(f'num_edits must be >= 1; got {num_edits}')
        u = np.clip(self.to_unit(level), 0.0, 1.0)
        which = rng.choice(self.dim, size=min(num_edits, self.dim), replace=False)
        u[which] += rng.uniform(-step, step, size=which.shape)
        return self.from_unit(np.clip(u, 0.0, 1.0))

    def with_varied(self, varied: Iterable[str]) -> 'LevelSpace':
        """Same parameters, another varied subset."""
        return dataclasses.replace(self, varied=tuple(varied))


def _read_model_defaults(env_id: str) -> tuple[ParamSpec, ...]:
    import gymnasium as gym

    env = gym.make(env_id)
    try:
        model = env.unwrapped.model
    except AttributeError:
        env.close()
        raise UnknownNameError('MuJoCo environment', env_id, sorted(KNOWN_ENVS)) from None
    g = float(np.linalg.norm(model.opt.gravity))
    specs = [_gravity(g), _gear()]
    if model.opt.viscosity > 0:
        specs.append(_viscosity(float(model.opt.viscosity)))
    if model.opt.density > 0:
        specs.append(_density(float(model.opt.density)))
    env.close()
    return tuple(specs)


def level_space(env_id: str, varied: 'Iterable[str] | None' = None) -> LevelSpace:
    """The level space of ``env_id``.

    The six environments of the paper are defined above. Any other Gymnasium MuJoCo
    environment (e.g. ``InvertedPendulum-v5``) gets gravity and gear_scale (plus viscosity and
    density where the model has a medium), with defaults read from its model.
    """
    if env_id in KNOWN_ENVS:
        params, default_varied = KNOWN_ENVS[env_id]
    else:
        import gymnasium as gym

        if env_id not in gym.registry:
            mujoco = sorted(k for k, s in gym.registry.items()
                            if 'mujoco' in str(s.entry_point) and k.endswith('-v5'))
            raise UnknownNameError('environment', env_id, mujoco or sorted(KNOWN_ENVS))
        params = _read_model_defaults(env_id)
        default_varied = ('gravity', 'gear_scale')
    return LevelSpace(env_id, params, tuple(varied) if varied is not None else default_varied)


def transfer_level(space: LevelSpace, k: int, swimmer_fluid: str = 'viscosity') -> Level:
    """Transfer level ``k`` (1-3) of Table 3.

    The first change applies to gravity, or to the fluid parameter ``swimmer_fluid``
    ('viscosity' as the paper, or 'density') where the environment has no effective gravity
    parameter; the second to the gear scale.
    """
    if k not in TRANSFER_LEVELS:
        raise LevelError(f'transfer level must be one of {sorted(TRANSFER_LEVELS)}; got {k!r}')
    first, gear = TRANSFER_LEVELS[k]
    target = 'gravity' if 'gravity' in space.names else swimmer_fluid
    if target not in space.names:
        raise UnknownNameError(f'transfer parameter of {space.env_id}', target, space.names)
    base = space.spec(target).default
    return space.make({target: base * (1.0 + first), 'gear_scale': 1.0 + gear})
