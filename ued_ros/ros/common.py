"""Shared pieces of the ued_ros nodes: environment defaults, parameters, conversions, main()."""

from __future__ import annotations

import atexit
import dataclasses
import gc
import math
import os
import sys
import tempfile
import time
import typing
from typing import Any, Callable, Sequence

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy

from ued_ros.core.config_io import field_docs
from ued_ros.core.errors import UedError
from ued_ros.core.levels import (Level, LevelSpace, MANUAL_LEVEL_ID_BASE, MANUAL_ORIGIN,
                                 ORIGINS, TEACHER_ORIGINS)

__all__ = [
    'configure_ros_environment',
    'LOCKSTEP_QOS',
    'EVENT_QOS',
    'EVENT_PUB_QOS',
    'CONTROL_QOS',
    'declare_config',
    'declare_param',
    'declare_empty_array',
    'declare_env_options',
    'declare_level_slots',
    'label_outside_level_sets',
    'validate_level_params',
    'level_to_msg',
    'msg_to_level',
    'now_msg',
    'run_node',
    'spin_nodes',
    'make_executor',
    'RunGuard',
    'declare_run_id',
    'DISCOVERY_SETTLE_S',
    'Connected',
]

# Lockstep topics: reliable, keep the newest few (a lost message is detected by seq).
LOCKSTEP_QOS = QoSProfile(depth=16, reliability=QoSReliabilityPolicy.RELIABLE,
                          history=QoSHistoryPolicy.KEEP_LAST,
                          durability=QoSDurabilityPolicy.VOLATILE)
# Episode results, assignments, events: reliable and deep enough never to drop a burst.
# Subscribers take EVENT_QOS (volatile: a restarted teacher or policy gets only what is new);
# publishers offer EVENT_PUB_QOS, the same with transient-local durability, so that a subscriber
# that asks for it (the recorder) also gets what was published before it matched, up to the
# depth. A volatile subscriber matches a transient-local publisher; the reverse does not match.
EVENT_QOS = QoSProfile(depth=1000, reliability=QoSReliabilityPolicy.RELIABLE,
                       history=QoSHistoryPolicy.KEEP_LAST,
                       durability=QoSDurabilityPolicy.VOLATILE)
EVENT_PUB_QOS = QoSProfile(depth=EVENT_QOS.depth, reliability=EVENT_QOS.reliability,
                           history=EVENT_QOS.history,
                           durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
# Robot I/O (joint_states, odom, effort_controller/commands) of the deploy and robot nodes: the
# ROS default (reliable, depth 10), as ros2_control's joint state broadcaster and forward
# command controller use; a best-effort subscriber matches it.
CONTROL_QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE,
                         history=QoSHistoryPolicy.KEEP_LAST,
                         durability=QoSDurabilityPolicy.VOLATILE)

DISCOVERY_SETTLE_S = 0.3
"""Seconds between one side of a topic seeing the other and counting the link as up.

Endpoint discovery runs both ways: a subscription can see a publisher a moment before that
publisher has matched the subscription, and a volatile topic drops what is published in
between. The nodes wait this long before sending what must not be lost."""


class Connected:
    """Whether a topic's other side has been present for :data:`DISCOVERY_SETTLE_S`.

    ``count`` is the endpoint's ``get_publisher_count`` (a subscription) or
    ``get_subscription_count`` (a publisher). The link counts as up once ``count()`` has been
    non-zero for ``settle`` seconds without a break; a break starts the wait again.
    """

    def __init__(self, count: Callable[[], int], settle: float = DISCOVERY_SETTLE_S):
        self._count, self._settle = count, settle
        self._since: 'float | None' = None

    def up(self, now: 'float | None' = None) -> bool:
        """True once the other side has been there for ``settle`` seconds (monotonic clock)."""
        now = time.monotonic() if now is None else now
        if self._count() == 0:
            self._since = None
            return False
        if self._since is None:
            self._since = now
        return now - self._since >= self._settle


def configure_ros_environment(environ: 'dict[str, str] | os._Environ' = os.environ) -> None:
    """Defaults that keep a ued_ros process on this host and give rclpy a log directory.

    DDS discovery stays on localhost unless the user set ``ROS_AUTOMATIC_DISCOVERY_RANGE``
    (e.g. ``SUBNET`` for multi-host use). rclpy needs ``HOME`` or ``ROS_LOG_DIR``.
    """
    environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    if 'ROS_LOG_DIR' not in environ and 'HOME' not in environ:
        environ['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='ued_ros_log_')
    if 'AMENT_PREFIX_PATH' not in environ and sys.prefix != sys.base_prefix:
        environ['AMENT_PREFIX_PATH'] = sys.prefix


def now_msg(node: Node):
    """Current ROS time as a builtin_interfaces/Time message."""
    return node.get_clock().now().to_msg()


# -- parameters --------------------------------------------------------------------------------

_PARAM_TYPES = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}


def _ros_default(value: Any, tp: Any) -> tuple[Any, int]:
    origin = typing.get_origin(tp)
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if origin in (tuple, list):
        inner = args[0] if args else float
        kind = {int: ParameterType.PARAMETER_INTEGER_ARRAY,
                float: ParameterType.PARAMETER_DOUBLE_ARRAY,
                str: ParameterType.PARAMETER_STRING_ARRAY,
                bool: ParameterType.PARAMETER_BOOL_ARRAY}[inner]
        return list(value), kind
    if origin is typing.Union or type(tp).__name__ == 'UnionType':
        # Optional[X]: ROS has no null; None is encoded as NaN (float) or '' (str) or -1.
        inner = args[0]
        if value is None:
            value = {float: math.nan, str: '', int: -1}[inner]
        return value, _PARAM_TYPES[inner]
    return value, _PARAM_TYPES[tp]


def _from_ros(value: Any, tp: Any) -> Any:
    origin = typing.get_origin(tp)
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if origin is tuple:
        return tuple(value)
    if origin is list:
        return list(value)
    if origin is typing.Union or type(tp).__name__ == 'UnionType':
        inner = args[0]
        if (inner is float and isinstance(value, float) and math.isnan(value)) or \
                (inner is str and value == '') or (inner is int and value == -1):
            return None
        return value
    return value


def declare_param(node: Node, name: str, default: Any, description: str,
                  read_only: bool = True, kind: 'int | None' = None,
                  floats: 'tuple[float, float] | None' = None,
                  ints: 'tuple[int, int] | None' = None) -> Any:
    """Declare one described ROS parameter (read-only unless told) and return its value.

    ``kind`` is a ``ParameterType`` (needed when ``default`` is a type, e.g. an empty string
    array); ``floats`` / ``ints`` are the ``(low, high)`` range ``ros2 param describe`` shows and
    rclpy enforces. Nodes bind it as ``declare = functools.partial(declare_param, self)``.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if kind is not None:
        descriptor.type = kind
    if floats is not None:
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(floats[0]), to_value=float(floats[1]), step=0.0)]
    if ints is not None:
        descriptor.integer_range = [IntegerRange(from_value=int(ints[0]), to_value=int(ints[1]),
                                                 step=1)]
    return node.declare_parameter(name, default, descriptor).value


def declare_empty_array(node: Node, name: str, kind: Parameter.Type, description: str,
                        read_only: bool = True) -> list:
    """Declare an array parameter (``kind``, e.g. ``Parameter.Type.STRING_ARRAY``) whose default
    is the empty list, and return its value (the override, or []).

    rclpy infers ``[]`` as ``byte[]`` and refuses it for a typed descriptor, and a parameter
    declared with a type and no value answers ``ros2 param get`` with "Parameter not set" and a
    whole ``get_parameters`` request (``ros2 param dump``) with nothing. The typed empty value
    is stored once at declaration instead, so every parameter has a value.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only,
                                     type=kind.value)
    value = node.declare_parameter(name, kind, descriptor).value
    if value is None:
        node._parameters[name] = Parameter(name, kind, [])
        return []
    return list(value)


ENV_OPTIONS_DOC = (
    "options of the env's constructor, each NAME=VALUE: the robot model xml_file=PATH (an MJCF "
    'file; relative paths resolve against the current directory) and reward / termination '
    'options such as healthy_z_range=0.2,1.0 or ctrl_cost_weight=0.1 (ued-ros train '
    "--env-option); [] = the env's default model and rules")
"""Description of the ``env_options`` parameter of every node that builds an env."""


def declare_env_options(node: Node, env_id: str, read_only: bool = True,
                        doc: str = ENV_OPTIONS_DOC) -> tuple:
    """Declare the string-array parameter ``env_options`` and return its checked value
    (:func:`ued_ros.core.env_options.parse_env_options`: raises naming the bad option)."""
    from ued_ros.core.env_options import parse_env_options

    items = declare_empty_array(node, 'env_options', Parameter.Type.STRING_ARRAY, doc,
                                read_only=read_only)
    return parse_env_options(env_id, [i for i in items if i]) if env_id else ()


def declare_config(node: Node, prefix: str, config: Any,
                   read_only: 'bool | Sequence[str]' = True) -> Callable[[], Any]:
    """Declare one ROS parameter per field of dataclass ``config`` under ``prefix.``.

    Descriptions come from the field docstrings. ``read_only``: True (default) makes every
    field read-only, as the nodes read their configs once at start-up (a later set is refused
    instead of reported successful and ignored); a sequence names the read-only fields only.
    Returns a function that reads the current parameter values back into a validated
    dataclass (raising :class:`UedError` with the parameter name on a bad value).
    """
    cls = type(config)
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    names = []
    for f in dataclasses.fields(cls):
        default, kind = _ros_default(getattr(config, f.name), hints[f.name])
        fixed = read_only is True or (read_only is not False and f.name in read_only)
        descriptor = ParameterDescriptor(
            description=docs.get(f.name, f.name), type=kind, read_only=fixed,
            additional_constraints=READ_ONLY_NOTE if fixed else '')
        name = f'{prefix}.{f.name}' if prefix else f.name
        node.declare_parameter(name, default, descriptor)
        names.append((name, f.name))

    def read() -> Any:
        values = {}
        for name, field_name in names:
            values[field_name] = _from_ros(node.get_parameter(name).value, hints[field_name])
        new = dataclasses.replace(config, **values)
        if hasattr(new, 'validate'):
            try:
                new.validate()
            except ValueError as exc:
                raise UedError(f'{node.get_fully_qualified_name()}: {exc}') from None
        return new

    return read


READ_ONLY_NOTE = 'read at start-up only: set it with -p or a params file'
"""``additional_constraints`` of a read-only config parameter (shown by ros2 param describe)."""


def slot_param(slot: int, name: str) -> str:
    """ROS parameter name of level parameter ``name`` of env slot ``slot``."""
    return f'env_{slot}.{name}'


def declare_level_slots(node: Node, space: LevelSpace, num_envs: int) -> None:
    """Declare the per-slot level parameters with descriptors derived from the level schema."""
    for i in range(num_envs):
        for p in space.params:
            description = (f'{p.description} for env slot {i} [{p.unit}]; training range '
                           f'[{p.train_low:g}, {p.train_high:g}], applied at the slot\'s '
                           'next reset')
            if p.integer:  # whole values only (action_delay): an integer parameter
                node.declare_parameter(slot_param(i, p.name), int(p.default), ParameterDescriptor(
                    description=description, type=ParameterType.PARAMETER_INTEGER,
                    integer_range=[IntegerRange(from_value=int(p.allowed_low),
                                                to_value=int(p.allowed_high), step=1)]))
                continue
            node.declare_parameter(slot_param(i, p.name), p.default, ParameterDescriptor(
                description=description,
                type=ParameterType.PARAMETER_DOUBLE,
                floating_point_range=[FloatingPointRange(
                    from_value=p.allowed_low, to_value=p.allowed_high, step=0.0)]))
        node.declare_parameter(slot_param(i, 'level_id'), 0, ParameterDescriptor(
            description=(f'level id of the next level of slot {i} (0: unmodified env; '
                         f'teacher ids below {MANUAL_LEVEL_ID_BASE}, manual ids from there)'),
            type=ParameterType.PARAMETER_INTEGER,
            integer_range=[IntegerRange(from_value=0, to_value=2**62, step=1)]))
        node.declare_parameter(slot_param(i, 'episode_index'), -1, ParameterDescriptor(
            description=f'slot {i} episode the pending level is for (-1: any)',
            type=ParameterType.PARAMETER_INTEGER))
        node.declare_parameter(slot_param(i, 'learn'), True, ParameterDescriptor(
            description=f'whether students learn from slot {i}\'s next level',
            type=ParameterType.PARAMETER_BOOL))
        node.declare_parameter(slot_param(i, 'origin'), 'fixed', ParameterDescriptor(
            description=(f'what produced slot {i}\'s next level: one of {", ".join(ORIGINS)}; '
                         'a set without a teacher origin and level_id is labelled manual'),
            type=ParameterType.PARAMETER_STRING))


SLOT_LABELS = ('level_id', 'learn', 'origin', 'episode_index')
"""Per-slot parameters that label a slot's next level (besides its values)."""


def _by_slot(space: LevelSpace, params: Sequence[Parameter]) -> dict[int, dict[str, Parameter]]:
    """The ``env_<i>.<key>`` level parameters of ``params``, grouped by slot i."""
    slots: dict[int, dict[str, Parameter]] = {}
    for p in params:
        head, dot, key = p.name.partition('.')
        if not dot or not head.startswith('env_') or not head[4:].isdigit():
            continue
        if key in space.names or key in SLOT_LABELS:
            slots.setdefault(int(head[4:]), {})[key] = p
    return slots


def label_outside_level_sets(space: LevelSpace, params: Sequence[Parameter],
                             new_id: Callable[[], int]) -> list[Parameter]:
    """Pre-set rule of the simulator: a level set from outside the curriculum is ``manual``.

    The curriculum sets a slot's values together with ``env_<i>.origin`` (a teacher origin) and
    ``env_<i>.level_id`` in one atomic set; that set passes unchanged. Any other set of a slot's
    level (its values, ``learn``, ``episode_index``, or ``origin: manual``) gets
    ``origin: manual``, a fresh ``level_id`` from ``new_id()`` (>= MANUAL_LEVEL_ID_BASE),
    ``episode_index: -1`` (the slot's next reset) and ``learn: true`` unless the set gives
    them, so it is never credited to a teacher's level. A set that gives a level id or a
    teacher origin without the other is left for :func:`validate_level_params` to refuse.
    """
    out = list(params)
    for i, given in sorted(_by_slot(space, params).items()):
        origin = given.get('origin')
        if 'level_id' in given or (origin is not None and origin.value != MANUAL_ORIGIN):
            continue
        added = {'origin': MANUAL_ORIGIN, 'level_id': int(new_id()), 'episode_index': -1,
                 'learn': True}
        out += [Parameter(slot_param(i, k), value=v) for k, v in added.items() if k not in given]
    return out


def validate_level_params(space: LevelSpace, params: Sequence[Parameter]) -> SetParametersResult:
    """On-set check of ``env_<i>.*`` parameters: values against the schema, origin and level id.

    Values must lie in the allowed range, ``origin`` must be one of ``ORIGINS``; a teacher
    origin comes with a teacher level id (below MANUAL_LEVEL_ID_BASE) in the same set, a level
    id only with an origin, and a manual level's id is a manual one. Reasons name the value
    and what is allowed.
    """
    def refuse(reason: str) -> SetParametersResult:
        return SetParametersResult(successful=False, reason=reason)

    for i, given in sorted(_by_slot(space, params).items()):
        for key, p in given.items():
            if key in space.names:
                try:
                    space.spec(key).check(p.value)
                except UedError as exc:
                    return refuse(f'{p.name}: {exc}')
        origin, level_id = given.get('origin'), given.get('level_id')
        if origin is not None and origin.value not in ORIGINS:
            return refuse(f'{origin.name} = {origin.value!r} is not a known origin; allowed: '
                          f'{", ".join(ORIGINS)}')
        manual_ids = f'manual level ids (>= {MANUAL_LEVEL_ID_BASE}) are given by the simulator'
        if origin is not None and origin.value in TEACHER_ORIGINS:
            if level_id is None:
                return refuse(
                    f'{origin.name} = {origin.value!r} is a teacher origin: allowed only with '
                    f'{slot_param(i, "level_id")} in the same atomic set (the curriculum\'s); '
                    f'a level set from outside is labelled {MANUAL_ORIGIN!r} (leave origin '
                    f'out or set it to {MANUAL_ORIGIN!r})')
            if not 0 <= level_id.value < MANUAL_LEVEL_ID_BASE:
                return refuse(f'{level_id.name} = {level_id.value} for origin '
                              f'{origin.value!r}; allowed: teacher level ids 0 to '
                              f'{MANUAL_LEVEL_ID_BASE - 1} ({manual_ids})')
        elif level_id is not None:
            if origin is None:
                return refuse(
                    f'{level_id.name} = {level_id.value} without {slot_param(i, "origin")}: '
                    'a level id is set only together with a teacher origin (by the '
                    f'curriculum); {manual_ids}: leave level_id out')
            if level_id.value < MANUAL_LEVEL_ID_BASE:
                return refuse(f'{level_id.name} = {level_id.value} for a {MANUAL_ORIGIN!r} '
                              f'level; allowed: leave it out ({manual_ids})')
    return SetParametersResult(successful=True)


# -- run isolation -----------------------------------------------------------------------------

class RunGuard:
    """Run id of one node: stamped on what it publishes, checked on what it receives.

    A message whose ``run_id`` differs from this node's (another run's, or a bare node's '') is
    dropped, counted in :attr:`foreign` and logged once per origin run id with the topic, so
    no message of one run is ever consumed by another (``common.declare_run_id``).
    """

    def __init__(self, node: Node, run_id: str) -> None:
        """Guard ``node``'s topics for run ``run_id`` ('' for a bare node)."""
        self.node, self.run_id = node, run_id
        self.foreign = 0
        """Foreign messages dropped so far."""
        self.origins: dict[str, int] = {}
        """Foreign messages per origin run id."""

    def stamp(self, msg: Any) -> Any:
        """Set ``msg.run_id`` to this run's id and return ``msg``."""
        msg.run_id = self.run_id
        return msg

    def publisher(self, pub: Any) -> '_StampingPublisher':
        """``pub`` whose ``publish`` stamps every message with this run's id first."""
        return _StampingPublisher(pub, self)

    def accepts(self, msg: Any, topic: str) -> bool:
        """Whether ``msg`` (received on ``topic``) belongs to this run; count it if not."""
        origin = msg.run_id
        if origin == self.run_id:
            return True
        self.foreign += 1
        if origin not in self.origins:
            from ued_ros.core.algo_graph import FOREIGN_MARK

            self.origins[origin] = 0
            self.node.get_logger().error(
                f'{FOREIGN_MARK} from run {origin!r} on {self.node.resolve_topic_name(topic)} '
                f'dropped: this node belongs to run {self.run_id!r} (another run publishes in '
                'this namespace and domain; every further one from that run is counted in '
                '"foreign")')
        self.origins[origin] += 1
        return False

    def checked(self, callback: Callable[[Any], None], topic: str) -> Callable[[Any], None]:
        """``callback`` for subscription ``topic``, called only with this run's messages."""
        def guarded(msg: Any) -> None:
            if self.accepts(msg, topic):
                callback(msg)

        return guarded


class _StampingPublisher:
    """A publisher that stamps the run id (everything else is the wrapped publisher's)."""

    def __init__(self, pub: Any, guard: RunGuard) -> None:
        self._pub, self._guard = pub, guard

    def publish(self, msg: Any) -> None:
        self._pub.publish(self._guard.stamp(msg))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pub, name)


def declare_run_id(node: Node) -> RunGuard:
    """Declare the read-only ``run_id`` parameter of ``node`` and return its :class:`RunGuard`.

    '' (a bare node) stamps '' and accepts only ''; ``ued-ros train`` gives every node of a
    run the run's id (and the namespace ``/ued/<run_id>``).
    """
    from ued_ros.core.algo_graph import check_run_id

    run_id = declare_param(node, 'run_id', '',
                           'id of the run this node belongs to: stamped on every message it '
                           'publishes; a received message of another run id is dropped and '
                           'counted as foreign ("": a bare node, accepts only "")')
    return RunGuard(node, check_run_id(run_id))


# -- conversions -------------------------------------------------------------------------------

def level_to_msg(level: Level, level_id: int, learn: bool, origin: str):
    """Build a ued_ros_msgs/Level."""
    from ued_ros_msgs.msg import Level as LevelMsg

    return LevelMsg(level_id=int(level_id), env_id=level.env_id, names=list(level.names),
                    values=[float(v) for v in level.values], learn=bool(learn), origin=origin)


def msg_to_level(space: LevelSpace, msg) -> Level:
    """Validated Level from a ued_ros_msgs/Level (missing names take defaults)."""
    return space.make(dict(zip(msg.names, msg.values)))


def as_array(seq: Any, dtype: Any, shape: 'tuple[int, ...] | None' = None) -> np.ndarray:
    """Message sequence (array.array or list) to a numpy array."""
    arr = np.asarray(seq, dtype=dtype)
    return arr.reshape(shape) if shape is not None else arr


# -- executors and main() ----------------------------------------------------------------------

def make_executor(kind: str = 'single'):
    """'single' (SingleThreadedExecutor) or 'events' (rclpy.experimental.EventsExecutor).

    The EventsExecutor is only ever driven by ``spin_once`` here: its ``spin()`` runs no
    callbacks in rclpy 7.1.6.
    """
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    if kind == 'single':
        return SingleThreadedExecutor()
    from ued_ros.core.errors import UnknownNameError

    raise UnknownNameError('executor', kind, ('single', 'events'))


def check_overrides(node: Node, source: str = '') -> None:
    """Raise :class:`ConfigError` for a given parameter (file or ``-p``) the node never declared.

    rclpy silently ignores overrides of undeclared parameters; a typo in a params file would
    otherwise be lost without a word.
    """
    from ued_ros.core.errors import ConfigError

    unknown = sorted(n for n in node._parameter_overrides if not node.has_parameter(n)
                     and n not in ('use_sim_time', 'start_type_description_service'))
    if unknown:
        declared = sorted(node._parameters)
        where = f'{source}: ' if source else ''
        raise ConfigError(
            f'{where}unknown parameter {unknown[0]!r} for node {node.get_fully_qualified_name()}'
            f'; allowed: {", ".join(declared)}')


def _params_files(argv: Sequence[str]) -> str:
    files = [argv[i + 1] for i, a in enumerate(argv[:-1]) if a == '--params-file']
    return 'params file ' + ', '.join(repr(f) for f in files) + ' or -p arguments' if files \
        else '-p arguments'


SHUTDOWN_GRACE_S = 10.0
"""Seconds a node may spend in DDS teardown after it closed its files, before it exits hard."""


def exit_after(seconds: float, code: int) -> None:
    """End the process after ``seconds``, even if the main thread hangs holding the GIL.

    A daemon timer exits with ``code`` when the GIL is free; the hang seen in Fast DDS
    (``destroy_participant`` spinning in ``DomainParticipant::set_listener``) keeps the GIL,
    so ``faulthandler``'s C watchdog thread dumps every thread's traceback to stderr and exits
    with code 1 two seconds later.
    """
    import faulthandler
    import threading

    def hard_exit() -> None:
        sys.stderr.write(f'shutdown took longer than {seconds:g} s (DDS teardown); exiting '
                         f'with code {code}\n')
        sys.stderr.flush()
        os._exit(code)

    timer = threading.Timer(seconds, hard_exit)
    timer.daemon = True
    timer.start()
    faulthandler.dump_traceback_later(seconds + 2.0, exit=True)
    atexit.register(_exit_before_finalization, code)


def _exit_before_finalization(code: int) -> None:
    """The last step of a node process: flush, then ``os._exit(code)``, skipping finalization.

    Every node, the executor and the context were destroyed under :func:`exit_after`'s timer;
    what the interpreter's finalization would still free (module globals holding rclpy
    handles) is where Fast DDS once hung with no Python frame, after the timer thread was
    gone, and faulthandler then ended a bad-input exit (code 2) with code 1.
    """
    import logging

    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def init_ros(argv: Sequence[str], **kwargs) -> 'str | None':
    """``rclpy.init`` after checking every ``--params-file`` of ``argv``; return an error or None.

    rcl rejects a malformed params file with a traceback-worthy RCLError; our own reader names
    the file, the line and the key first. Any other init failure comes back as one line.
    """
    from ued_ros.core.params_files import load_params_file, parse_value

    try:
        for i, a in enumerate(argv[:-1]):
            if a == '--params-file':
                load_params_file(argv[i + 1])
            elif a in ('-p', '--param'):
                name, sep, value = argv[i + 1].partition(':=')
                try:
                    if not sep or not name:
                        raise ValueError('expected NAME:=VALUE')
                    parse_value(value)  # rcl's rules, as the params files
                except ValueError as exc:
                    return (f'{a} {argv[i + 1]!r}: not a valid parameter override '
                            f'({str(exc).splitlines()[0]}); allowed: NAME:=VALUE with a YAML '
                            'value, e.g. -p num_envs:=2 -p varied:="[gravity]"')
        rclpy.init(args=list(argv), **kwargs)
    except UedError as exc:
        return str(exc)
    except Exception as exc:  # noqa: BLE001 - rclpy raises RCLError for bad --ros-args
        return f'bad --ros-args: {str(exc).splitlines()[0]}'
    return None


def run_node(node_factory: Callable[[], Node], args: 'list[str] | None' = None) -> int:
    """The Jazzy main() idiom around a node, spinning with ``spin_once`` until shutdown.

    Returns the process exit code: 0 on a clean stop, 2 on a bad-input error (printed as one
    line naming the bad value), the node's ``exit_code`` when it set ``done``, and 130 when a
    node that has a ``done`` flag (the policy) was stopped from outside before it was done.
    """
    argv = sys.argv if args is None else args
    return spin_nodes(lambda: [node_factory()], argv, _params_files(argv))


def spin_nodes(make_nodes: Callable[[], list[Node]], argv: Sequence[str], overrides_from: str,
               executor_kind: 'str | None' = None,
               main_node: Callable[[list[Node]], Node] = lambda nodes: nodes[0]) -> int:
    """Init rclpy from ``argv``, spin the nodes of ``make_nodes()`` until shutdown, tear down.

    One executor spins them all (``executor_kind``, default the main node's ``executor_kind``
    or 'single') until the main node sets ``done``. ``overrides_from`` names where the
    parameter overrides came from in :func:`check_overrides` errors. Exit codes as
    :func:`run_node`, with the main node's ``done`` and ``exit_code``. Teardown: every node's
    ``close()``, then destroy and shutdown under a hard-exit timer (:func:`exit_after`).
    """
    configure_ros_environment()
    error = init_ros(argv)
    if error is not None:
        print(f'error: {error}', file=sys.stderr)
        return 2
    nodes: list[Node] = []
    main = executor = None
    code = 0
    try:
        nodes = list(make_nodes())
        main = main_node(nodes)
        for node in nodes:
            check_overrides(node, overrides_from)
        executor = make_executor(executor_kind or getattr(main, 'executor_kind', 'single'))
        for node in nodes:
            executor.add_node(node)
        while rclpy.ok() and not getattr(main, 'done', False):
            executor.spin_once(timeout_sec=0.1)
        code = int(getattr(main, 'exit_code', 0)) if getattr(main, 'done', True) else 130
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130 if main is None or not getattr(main, 'done', True) else 0
    except (UedError, ParameterException) as exc:
        print(f'error: {exc}', file=sys.stderr)
        code = 2
    except Exception:  # noqa: BLE001 - a callback racing a SIGTERM publishes on a dead context
        if rclpy.ok():
            code = 1  # a crash: the traceback is printed, and the atexit exit keeps this code
            raise
        code = 130 if main is None or not getattr(main, 'done', True) else 0
    finally:
        for node in nodes:
            closer = getattr(node, 'close', None)
            if closer is not None:
                closer()
        # Checkpoints and bags are closed: Fast DDS may still hang in destroy_node (seen after
        # a signal, with peers dying at the same time). Without a supervisor to SIGKILL us,
        # never linger: exit hard after a bounded wait.
        exit_after(SHUTDOWN_GRACE_S, code)
        for node in nodes:
            node.destroy_node()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        nodes = main = executor = None
        gc.collect()  # a node whose constructor raised is freed now, while the context lives
        context = rclpy.get_default_context()
        rclpy.try_shutdown()
        context.destroy()  # the DDS participant goes now, not in the interpreter's finalization
    return code
