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

Sim-to-real parameters (every env, beside the paper's; a curriculum varies them only when its
``varied`` names them, e.g. the preset ``sim2real``). What differs between a simulator and a
robot: contact friction, link masses, joint damping, actuator strength (``gear_scale``),
control latency and sensor noise.

- ``friction_scale``: factor on every geom's sliding friction ``model.geom_friction[:, 0]``
  (MuJoCo takes the larger of the two geoms' coefficients for a contact, so the contact
  friction scales by the same factor). Left out where the model has no contacts (Swimmer-v5,
  InvertedPendulum-v5: every geom pair has ``contype & conaffinity == 0``).
- ``mass_scale``: factor on every body's ``model.body_mass`` and ``model.body_inertia`` (a
  uniformly denser robot of the same shape), followed by ``mj_setConst`` so that the derived
  constants (subtree masses, inverse weights) follow. Joint armature (a rotor inertia, not a
  link's) is not scaled.
- ``damping_scale``: factor on every dof's ``model.dof_damping``. Dofs with nominal damping 0
  (the free or sliding root joints) stay undamped; an env whose every dof is undamped
  (Swimmer-v5) does not have the parameter.
- ``action_delay``: whole control periods (env steps, ``dt = frame_skip x timestep``) between
  the policy's action and its application: the action applied at step t is the one given at
  step t - d, the env's zero action before the episode's first d steps. An *integer*
  parameter (:attr:`ParamSpec.integer`): training range 0..2, allowed 0..4 periods.
- ``obs_noise_std``: std of Gaussian noise added to every entry of the observation the
  policy sees, *absolute*, in that entry's own unit (m, rad, m/s, rad/s): the unit the
  robot's joint sensors report in, so the ``robot`` node adds the same noise to its joint
  states. Never added to the physics. Training range 0..0.05, allowed 0..0.2.
- ``action_noise_std``: std of Gaussian noise added to the applied action (absolute, in the
  env's action units, after the delay; the result is clipped to the action bounds). Training
  range 0..0.1, allowed 0..0.3.

Delay and noise are applied by :class:`ued_ros.core.sim2real.SignalChain`, the one
implementation that :class:`ued_ros.core.envs.LevelEnv` uses in the lockstep simulator, the
evaluation and the ``robot`` stand-in alike. Physical parameters are applied at reset from
the defaults captured at construction, never cumulatively (:mod:`ued_ros.core.envs`).

Unit cube. A continuous parameter maps its training range linearly onto [0, 1]. An integer
parameter with n values in its training range splits [0, 1] into n equal bins, one per value
(``floor(u n)``), and a value maps to its bin's centre: uniform unit samples give every value
the same probability, and every continuous output (PPO generator, VAE decoder) lands on the
integer grid through :meth:`ParamSpec.from_unit`, the one place that rounds.
"""

from __future__ import annotations

import dataclasses
import functools
import math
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
    'SIM2REAL_PARAMS',
    'SIM2REAL_LEVELS',
    'VARY_PRESETS',
    'INTEGER_PARAMS',
    'level_space',
    'resolve_varied',
    'transfer_level',
    'sim2real_level',
    'typed_value',
    'TEACHER_ORIGINS',
    'MANUAL_ORIGIN',
    'ORIGINS',
    'MANUAL_LEVEL_ID_BASE',
]

TRAIN_FRACTION = 0.30
ALLOWED_LOW_FACTOR = 0.5
ALLOWED_HIGH_FACTOR = 1.5

TEACHER_ORIGINS = ('dr', 'new', 'replay', 'edit', 'generator', 'latent', 'fixed', 'scoring')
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
    integer: bool = False
    """Whether only whole values are allowed (``action_delay``: control periods)."""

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

    @classmethod
    def absolute(cls, name: str, unit: str, description: str, default: float,
                 train: tuple[float, float], allowed: tuple[float, float],
                 integer: bool = False) -> 'ParamSpec':
        """Spec with absolute ranges (a default of 0 allowed: no delay, no noise).

        ``allowed`` must contain ``train``, which must contain ``default``; an integer spec
        needs whole bounds and a training range of at least two values.
        """
        lo, hi = (float(x) for x in train)
        alo, ahi = (float(x) for x in allowed)
        default = float(default)
        if not (alo <= lo <= default <= hi <= ahi) or not lo < hi:
            raise LevelError(
                f'parameter {name!r}: need allowed low <= train low <= default <= train high '
                f'<= allowed high and train low < train high; got allowed [{alo:g}, {ahi:g}], '
                f'train [{lo:g}, {hi:g}], default {default:g}')
        if integer and not all(float(x).is_integer() for x in (lo, hi, alo, ahi, default)):
            raise LevelError(f'integer parameter {name!r} needs whole bounds and default; got '
                             f'allowed [{alo:g}, {ahi:g}], train [{lo:g}, {hi:g}], default '
                             f'{default:g}')
        return cls(name=name, unit=unit, description=description, default=default,
                   train_low=lo, train_high=hi, allowed_low=alo, allowed_high=ahi,
                   integer=bool(integer))

    def _allowed_text(self) -> str:
        kind = 'an integer' if self.integer else 'a number'
        return f'{kind} in [{self.allowed_low:g}, {self.allowed_high:g}] {self.unit}'

    def check(self, value: float) -> float:
        """Return ``value`` as float or raise :class:`LevelError` naming value and range.

        An integer parameter accepts only whole values (``2``, ``2.0``), returned as float.
        """
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise LevelError(
                f'level parameter {self.name!r} must be {self._allowed_text()}; got {value!r}'
            ) from None
        if not np.isfinite(v) or not (self.allowed_low <= v <= self.allowed_high):
            raise LevelError(
                f'level parameter {self.name!r} = {v:g} is outside the allowed range '
                f'[{self.allowed_low:g}, {self.allowed_high:g}] {self.unit} '
                f'(training range [{self.train_low:g}, {self.train_high:g}])')
        if self.integer and not v.is_integer():
            raise LevelError(f'level parameter {self.name!r} = {v:g} is not whole; allowed: '
                             f'{self._allowed_text()}')
        return v

    @property
    def num_values(self) -> int:
        """Values in the training range of an integer parameter (0 for a continuous one)."""
        return int(round(self.train_high - self.train_low)) + 1 if self.integer else 0

    def to_unit(self, value: 'float | np.ndarray') -> 'float | np.ndarray':
        """Unit-cube coordinate of ``value`` (linear; an integer: its bin's centre)."""
        if self.integer:
            return (np.asarray(value, np.float64) - self.train_low + 0.5) / self.num_values
        return (np.asarray(value, np.float64) - self.train_low) / (
            self.train_high - self.train_low)

    def from_unit(self, unit: 'float | np.ndarray') -> 'float | np.ndarray':
        """Value at unit coordinate ``unit`` in [0, 1] (an integer: the value of its bin).

        The one place where continuous outputs are rounded onto an integer grid.
        """
        u = np.asarray(unit, np.float64)
        if self.integer:
            n = self.num_values
            return self.train_low + np.minimum(np.floor(u * n), n - 1)
        return self.train_low + u * (self.train_high - self.train_low)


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


def _friction() -> ParamSpec:
    return ParamSpec.around('friction_scale', 'x default',
                            'sliding friction scale applied to every geom_friction[:, 0]', 1.0)


def _mass() -> ParamSpec:
    return ParamSpec.around('mass_scale', 'x default',
                            'mass scale applied to every body_mass and body_inertia', 1.0)


def _damping() -> ParamSpec:
    return ParamSpec.around('damping_scale', 'x default',
                            'joint damping scale applied to every dof_damping (0 stays 0)', 1.0)


def _delay() -> ParamSpec:
    return ParamSpec.absolute(
        'action_delay', 'control periods',
        'control periods between a policy action and its application (integer)', 0,
        train=(0, 2), allowed=(0, 4), integer=True)


def _obs_noise() -> ParamSpec:
    return ParamSpec.absolute(
        'obs_noise_std', 'observation units',
        'std of absolute Gaussian noise on every observation entry the policy sees', 0.0,
        train=(0.0, 0.05), allowed=(0.0, 0.2))


def _action_noise() -> ParamSpec:
    return ParamSpec.absolute(
        'action_noise_std', 'action units',
        'std of absolute Gaussian noise on the applied action (clipped to the bounds)', 0.0,
        train=(0.0, 0.1), allowed=(0.0, 0.3))


def _sim2real(contacts: bool = True, damped: bool = True) -> tuple[ParamSpec, ...]:
    """The sim-to-real parameters of an env (friction only with contacts, damping if damped)."""
    return ((_friction(),) if contacts else ()) + (_mass(),) + \
        ((_damping(),) if damped else ()) + (_delay(), _obs_noise(), _action_noise())


SIM2REAL_PARAMS = tuple(p.name for p in _sim2real())
"""Names of the sim-to-real parameters (appended after the paper's in every level vector)."""
INTEGER_PARAMS = frozenset(p.name for p in _sim2real() if p.integer)
"""Level parameters that take whole values only (their ROS parameters are integers)."""


def typed_value(name: str, value: float) -> 'float | int':
    """``value`` of level parameter ``name`` as its parameter type: int for integer ones."""
    return int(round(float(value))) if name in INTEGER_PARAMS else float(value)


_PAPER = ((_gravity(), _gear()), ('gravity', 'gear_scale'))

# env id -> (exposed parameters, parameters a curriculum varies by default)
KNOWN_ENVS: dict[str, tuple[tuple[ParamSpec, ...], tuple[str, ...]]] = {
    'HalfCheetah-v5': (_PAPER[0] + _sim2real(), _PAPER[1]),
    'Ant-v5': (_PAPER[0] + _sim2real(), _PAPER[1]),
    'Hopper-v5': (_PAPER[0] + _sim2real(), _PAPER[1]),
    'Walker2d-v5': (_PAPER[0] + _sim2real(), _PAPER[1]),
    'Humanoid-v5': (_PAPER[0] + _sim2real(), _PAPER[1]),
    # Swimmer-v5: no contacts (every geom has contype 0) and no joint damping.
    'Swimmer-v5': ((_viscosity(), _density(), _gear()) + _sim2real(False, False),
                   ('viscosity', 'gear_scale')),
}

VARY_PRESETS: dict[str, tuple[str, ...]] = {
    'sim2real': ('gear_scale', 'friction_scale', 'mass_scale', 'action_delay', 'obs_noise_std'),
    'sim2real_physics': ('gear_scale', 'friction_scale', 'mass_scale', 'damping_scale'),
    'sim2real_signal': ('action_delay', 'obs_noise_std', 'action_noise_std'),
}
"""Named sets of varied parameters (``varied: [sim2real]``, ``ued-ros train --vary sim2real``);
a preset's names an env does not have are left out (Swimmer: no friction). ``paper`` is the
env's default (gravity and gear; Swimmer viscosity and gear)."""

# Sim-to-real test levels: value per parameter (scale factors as factors, delay in periods,
# noise std absolute); parameters an env does not have are left out (Swimmer: friction).
SIM2REAL_LEVELS: dict[int, dict[str, float]] = {
    1: {'action_delay': 1, 'obs_noise_std': 0.01, 'friction_scale': 0.7},
    2: {'action_delay': 2, 'obs_noise_std': 0.02, 'friction_scale': 0.7, 'mass_scale': 1.2},
    3: {'action_delay': 3, 'obs_noise_std': 0.05, 'friction_scale': 0.7, 'mass_scale': 1.2,
        'gear_scale': 0.78},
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
    env_options: tuple = ()
    """The env options (:mod:`ued_ros.core.env_options`: the model ``xml_file``, reward and
    termination options) of the model this space was read from; () = the env's defaults.
    Every env built for this space (:class:`ued_ros.core.envs.LevelEnv`) is built with them."""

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
            legacy = len([p for p in self.params if p.name not in SIM2REAL_PARAMS])
            if len(raw) == legacy < len(self.params):
                # A vector stored before the sim-to-real parameters existed (a checkpoint):
                # they come last in every level vector, so they take their defaults.
                raw += [p.default for p in self.params[legacy:]]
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
    @property
    def float_names(self) -> tuple[str, ...]:
        """Names of the continuous (not :attr:`ParamSpec.integer`) parameters."""
        return tuple(p.name for p in self.params if not p.integer)

    def to_unit(self, level: Level) -> np.ndarray:
        """Varied values mapped to [0, 1] over the training box (may exceed it outside).

        Integer parameters map to the centre of their value's bin (:meth:`ParamSpec.to_unit`).
        """
        v = level.vector
        return np.array([self.spec(n).to_unit(v[i])
                         for n, i in zip(self.varied, self.varied_index)], dtype=np.float64)

    def from_unit(self, unit: 'Sequence[float] | np.ndarray') -> Level:
        """Level whose varied values are ``unit`` in [0, 1] (clipped) over the training box."""
        u = np.clip(np.asarray(unit, dtype=np.float64).ravel(), 0.0, 1.0)
        if u.shape != (self.dim,):
            raise LevelError(
                f'{self.env_id}: a unit vector has {self.dim} entries ({", ".join(self.varied)})'
                f'; got shape {u.shape}')
        values = self.defaults.copy()
        for k, (name, i) in enumerate(zip(self.varied, self.varied_index)):
            values[i] = self.spec(name).from_unit(u[k])
        return self.make(values)

    def sample(self, rng: np.random.Generator) -> Level:
        """Uniform sample over the training box of the varied parameters (domain randomisation)."""
        return self.from_unit(rng.random(self.dim))

    def perturb(self, level: Level, rng: np.random.Generator, num_edits: int = 1,
                step: float = 0.1) -> Level:
        """Edit ``num_edits`` varied parameters by a uniform step in +-``step`` of the box width.

        The result is clipped to the training box (ACCEL's mutation operator on continuous
        parameters). An integer parameter moves on its grid instead: by one value, down where
        the step's draw is negative, else up; towards the inside where that would leave the
        training range (so an edit always changes it).
        """
        if num_edits < 1:
            raise LevelError(f'num_edits must be >= 1; got {num_edits}')
        u = np.clip(self.to_unit(level), 0.0, 1.0)
        which = rng.choice(self.dim, size=min(num_edits, self.dim), replace=False)
        steps = rng.uniform(-step, step, size=which.shape)
        u[which] += steps
        child = self.from_unit(np.clip(u, 0.0, 1.0))
        moved = {}
        for k, d in zip(which, steps):
            spec = self.spec(self.varied[k])
            if spec.integer:
                v = float(np.clip(level[spec.name], spec.train_low, spec.train_high))
                new = v - 1.0 if d < 0 else v + 1.0
                if not spec.train_low <= new <= spec.train_high:
                    new = v + 1.0 if d < 0 else v - 1.0
                moved[spec.name] = float(np.clip(new, spec.train_low, spec.train_high))
        return self.make({**child.as_dict(), **moved}) if moved else child

    def with_varied(self, varied: Iterable[str]) -> 'LevelSpace':
        """Same parameters, another varied subset."""
        return dataclasses.replace(self, varied=tuple(varied))


def _read_model_defaults(env_id: str, env_options: tuple = (),
                         gravity: bool = True) -> tuple[ParamSpec, ...]:
    """Level parameters of the model ``env_id`` loads under ``env_options``: gravity (unless
    ``gravity`` is False) and the fluid defaults read from ``model.opt``, friction where the
    model has contacts, damping where a dof is damped."""
    from ued_ros.core.env_options import make_env

    env = make_env(env_id, env_options)
    try:
        model = env.unwrapped.model
    except AttributeError:
        env.close()
        raise UnknownNameError('MuJoCo environment', env_id, sorted(KNOWN_ENVS)) from None
    g = float(np.linalg.norm(model.opt.gravity))
    fluid = ([_viscosity(float(model.opt.viscosity))] if model.opt.viscosity > 0 else []) + \
        ([_density(float(model.opt.density))] if model.opt.density > 0 else [])
    # The paper envs' layouts: gravity, gear_scale (then a medium); Swimmer's medium first.
    specs = [_gravity(g), _gear()] + fluid if gravity and g > 0 else fluid + [_gear()]
    contype, conaffinity = model.geom_contype, model.geom_conaffinity
    contacts = bool(((contype[:, None] & conaffinity[None, :]) != 0).any()) or model.npair > 0
    damped = bool((model.dof_damping > 0).any())
    env.close()
    return tuple(specs) + _sim2real(contacts, damped)


@functools.lru_cache(maxsize=64)
def _model_space(env_id: str, env_options: tuple) -> tuple[tuple[ParamSpec, ...],
                                                            tuple[str, ...]]:
    """Parameters and default varied names of ``env_id`` with ``env_options`` (read once).

    A paper env keeps its parameter layout (Swimmer: no gravity) and its varied defaults, with
    the defaults of the loaded model; a varied default the model lacks (a fluid parameter of a
    model without a medium) falls back to gravity and gear_scale.
    """
    known = KNOWN_ENVS.get(env_id)
    gravity = known is None or any(p.name == 'gravity' for p in known[0])
    params = _read_model_defaults(env_id, env_options, gravity)
    names = {p.name for p in params}
    varied = known[1] if known else ('gravity', 'gear_scale')
    if not all(n in names for n in varied):
        varied = tuple(n for n in ('gravity', 'viscosity', 'gear_scale') if n in names)[:2]
    return params, varied


def resolve_varied(names: Iterable[str], params: Sequence[ParamSpec],
                   default: Sequence[str]) -> tuple[str, ...]:
    """Expand preset names (:data:`VARY_PRESETS`, ``paper``) in ``names``; keep the order.

    A preset contributes the names the env has; a plain name is kept as given (the level
    space refuses an unknown one, listing the allowed names and presets).
    """
    have = {p.name for p in params}
    out: list[str] = []
    for name in names:
        name = str(name).strip()
        if name == 'paper':
            expanded = tuple(default)
        elif name in VARY_PRESETS:
            expanded = tuple(n for n in VARY_PRESETS[name] if n in have)
        else:
            expanded = (name,)
        out += [n for n in expanded if n not in out]
    return tuple(out)


def level_space(env_id: str, varied: 'Iterable[str] | None' = None,
                env_options: 'tuple | None' = None) -> LevelSpace:
    """The level space of ``env_id`` (with ``env_options``: of the model they load).

    The six environments of the paper are defined above. Any other Gymnasium MuJoCo
    environment (e.g. ``InvertedPendulum-v5``) gets gravity and gear_scale (plus viscosity and
    density where the model has a medium), with defaults read from its model, and the
    sim-to-real parameters (friction only where the model has contacts, damping only where a
    dof is damped). ``varied`` may name presets (:data:`VARY_PRESETS`, ``paper``).

    ``env_options`` (:func:`ued_ros.core.env_options.parse_env_options`; e.g. the user's own
    ``xml_file``): every default is read from the model they load (gravity from
    ``model.opt.gravity``, Swimmer's viscosity and density, friction and damping present or
    not); the scale factors are relative to that model's own gears, frictions, masses and
    damping (:class:`ued_ros.core.envs.LevelEnv` captures them).
    """
    env_options = tuple(env_options or ())
    if any(name == 'xml_file' for name, _ in env_options):
        # Another model: its defaults. (Reward, termination and frame_skip options leave
        # model.opt and the physics parameters as they are: the env's own schema below.)
        from ued_ros.core.env_options import check_env_id

        check_env_id(env_id)
        params, default_varied = _model_space(env_id, env_options)
    elif env_id in KNOWN_ENVS:
        params, default_varied = KNOWN_ENVS[env_id]
    else:
        from ued_ros.core.env_options import check_env_id

        check_env_id(env_id)  # an unknown id: the error lists the MuJoCo envs
        params = _read_model_defaults(env_id)
        default_varied = ('gravity', 'gear_scale')
    if varied is None:
        return LevelSpace(env_id, params, default_varied, env_options)
    names = resolve_varied(varied, params, default_varied)
    have = {p.name for p in params}
    for name in names:
        if name not in have:
            raise UnknownNameError(
                f'level parameter or preset of {env_id}', name,
                [p.name for p in params] + ['paper', *VARY_PRESETS])
    return LevelSpace(env_id, params, names, env_options)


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


def sim2real_level(space: LevelSpace, k: int) -> Level:
    """Sim-to-real test level ``k`` (1-3) of :data:`SIM2REAL_LEVELS`.

    1: delay 1 period, observation noise 0.01, friction -30 %; 2: delay 2, noise 0.02, friction
    -30 %, mass +20 %; 3: delay 3 (outside the training range 0..2), noise 0.05, friction
    -30 %, mass +20 %, gear -22 %. Parameters the env does not have are left out.
    """
    if k not in SIM2REAL_LEVELS:
        raise LevelError(f'sim-to-real level must be one of {sorted(SIM2REAL_LEVELS)}; '
                         f'got {k!r}')
    return space.make({n: v for n, v in SIM2REAL_LEVELS[k].items() if n in space.names})
