"""ROS 2 params YAML files (``node_name: ros__parameters: {...}``) read, checked, merged.

Pure Python (PyYAML's event parser, read with rcl_yaml_param_parser's rules, so that every
file rcl accepts reads here with the values a node gets, e.g. the ``!!python/tuple`` lists of
launch_ros's params files). Nested mappings flatten to dotted parameter names
(``sac.batch_size``), as rcl does. Every structural problem raises :class:`ConfigError` naming
the file and the key.
"""

from __future__ import annotations

import math
import os
import re
import sys
from fractions import Fraction
from typing import Any, Mapping

import yaml

from ued_ros.core.errors import ConfigError

__all__ = ['load_params_file', 'parse_value', 'rcl_scalar', 'merge', 'dump_params', 'flatten',
           'NodeParams']

NodeParams = dict[str, dict[str, Any]]
_SCALARS = (bool, int, float, str)


def flatten(tree: Mapping[str, Any], prefix: str = '', where: str = '') -> dict[str, Any]:
    """Flatten nested parameter mappings to dotted names; values must be ROS parameter types."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if not isinstance(key, str) or not key:
            raise ConfigError(f'{where}: parameter names must be non-empty strings, got {key!r}')
        name = f'{prefix}.{key}' if prefix else key
        if isinstance(value, Mapping):
            out.update(flatten(value, name, where))
        elif isinstance(value, list):
            kinds = {type(v) for v in value}
            if not value or not kinds <= set(_SCALARS) or len(kinds - {int, float}) > 1 and \
                    len(kinds) > 1:
                raise ConfigError(
                    f'{where}: key {name!r} must be a non-empty list of one scalar type, '
                    f'got {value!r}')
            out[name] = value
        elif isinstance(value, _SCALARS):
            out[name] = value
        else:
            raise ConfigError(
                f'{where}: key {name!r} has value {value!r}; allowed: bool, int, float, str or '
                'a list of them')
    return out


def load_params_file(path: 'str | os.PathLike[str]') -> NodeParams:
    """Read and check a params file as rcl does; return ``{node_key: {dotted_name: value}}``.

    The rules are rcl_yaml_param_parser's (rcl 9, Jazzy), not PyYAML's: tags are ignored but
    ``!!str`` (so launch_ros's ``!!python/tuple`` lists read as lists), quoted scalars are
    strings, a plain scalar is a bool (``true``, ``yes``, ``on``, ``y`` ... in the spellings rcl
    lists), else an int (C ``strtoll`` base 0: ``0x1f``, ``010`` = 8), else a double (C
    ``strtod``: ``1e-3``, ``.inf``, ``nan``), else a string (``null`` and ``~`` included).
    Lists hold one type (``[1, 2.5]`` and ``[x, y]``, a string and a bool, are refused, as
    rcl does; ``[]`` reads as ``[]``: rcl gives the parameter no value), nested node mappings
    (``ued: policy: ros__parameters:``) name ``ued/policy``, several documents merge, aliases
    are refused. Deliberate differences, errors here: a node key with no ``ros__parameters``
    under it (rcl ignores it silently: a misspelt key would lose every value) and a list in a
    list (rcl reads ``[[1]]`` as ``[1]`` and ``x: [{a: 1}]`` as ``x.a: [1]``, by accident).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ConfigError(f'params file {path!r} does not exist')
    with open(path, 'rb') as f:
        return _RclReader(f.read(), f'params file {path!r}').read_file()


def parse_value(text: str, where: str = 'value') -> Any:
    """A ``-p name:=VALUE`` value as rcl reads it (a scalar or a one-type list)."""
    return _RclReader(text.encode(), where).read_value()


_BOOLS = {**dict.fromkeys(('Y', 'y', 'yes', 'Yes', 'YES', 'true', 'True', 'TRUE', 'on', 'On',
                           'ON'), True),
          **dict.fromkeys(('N', 'n', 'no', 'No', 'NO', 'false', 'False', 'FALSE', 'off', 'Off',
                           'OFF'), False)}
_SPACE = ' \t\n\v\f\r'
_INT = re.compile(r'([+-]?)(?:0[xX]([0-9a-fA-F]+)|(0[0-7]*)|([1-9][0-9]*))')
_FLOAT = re.compile(r'[+-]?(?:(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?'
                    r'|0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)(?:[pP][+-]?[0-9]+)?'
                    r'|(?i:inf(?:inity)?|nan(?:\([0-9A-Za-z_]*\))?))')
_RCL_SPECIAL = {f'{s}{i}': float(f'{s}inf') for s in ('', '+', '-') for i in ('.inf', '.Inf',
                                                                           '.INF')}
_RCL_SPECIAL.update(dict.fromkeys(('.nan', '.NaN', '.NAN'), math.nan))
_STR_TAG = 'tag:yaml.org,2002:str'
_DBL_MIN = sys.float_info.min


def rcl_scalar(value: str, quoted: bool = False, str_tag: bool = False) -> 'bool | int | float | str':
    """The value rcl gives a YAML scalar (rcl_yaml_param_parser ``get_value``).

    ``quoted``: single- or double-quoted (always a string); ``str_tag``: tagged ``!!str``.
    """
    if str_tag or quoted:
        return value
    if value in _BOOLS:
        return _BOOLS[value]
    text = value.lstrip(_SPACE)  # strtoll and strtod skip leading white space
    m = _INT.fullmatch(text)
    if m:
        sign, hexa, octal, dec = m.groups()
        n = int(hexa, 16) if hexa else int(octal, 8) if octal else int(dec)
        n = -n if sign == '-' else n
        if -2**63 <= n < 2**63:
            return n  # outside int64 strtoll sets ERANGE: rcl tries a double
    if value in _RCL_SPECIAL:
        return _RCL_SPECIAL[value]
    if _FLOAT.fullmatch(text):
        body = text.lstrip('+-')
        hexa = body[:2] in ('0x', '0X')
        x = float.fromhex(text) if hexa else float(text)
        if 'n' in body.lower():  # inf, infinity, nan: as written
            return x
        # strtod sets ERANGE on overflow and on an inexact result below DBL_MIN: then rcl
        # keeps the text as a string.
        if not (math.isinf(x) or (abs(x) < _DBL_MIN and Fraction(x) != _exact(text, hexa))):
            return x
    return value


def _exact(text: str, hexa: bool) -> Fraction:
    """The exact rational value of a finite strtod number (decimal or hexadecimal)."""
    if not hexa:
        return Fraction(text if text[-1:] != '.' else text + '0')
    sign = -1 if text[0] == '-' else 1
    mantissa, _, exp = text.lstrip('+-')[2:].partition('p' if 'p' in text else 'P')
    whole, _, frac = mantissa.partition('.')
    value = Fraction(int(whole + frac or '0', 16), 16 ** len(frac))
    return sign * value * Fraction(2) ** int(exp or 0)


class _RclReader:
    """Walk the YAML events of a params file or value the way rcl_yaml_param_parser does."""

    def __init__(self, data: bytes, where: str):
        self.where = where
        loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)
        try:
            self.events = list(yaml.parse(data, Loader=loader))
        except yaml.YAMLError as exc:
            mark = getattr(exc, 'problem_mark', None)
            at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
            raise ConfigError(f'{where} is not valid YAML{at}: '
                              f'{getattr(exc, "problem", exc)}') from None
        self.events = [e for e in self.events if not isinstance(
            e, (yaml.StreamStartEvent, yaml.StreamEndEvent, yaml.DocumentStartEvent,
                yaml.DocumentEndEvent))]
        self.i = 0

    def _next(self):
        event = self.events[self.i]
        self.i += 1
        if isinstance(event, yaml.AliasEvent):
            self._fail(event, 'aliases (*name) are not supported by rcl')
        return event

    def _fail(self, event, text: str):
        mark = getattr(event, 'start_mark', None)
        at = f' (line {mark.line + 1})' if mark is not None else ''
        raise ConfigError(f'{self.where}{at}: {text}')

    def read_file(self) -> NodeParams:
        out: NodeParams = {}
        while self.i < len(self.events):
            event = self._next()
            if not isinstance(event, yaml.MappingStartEvent):
                self._fail(event, 'the top level must map node names to "ros__parameters", got '
                           + ('a list' if isinstance(event, yaml.SequenceStartEvent)
                              else repr(getattr(event, 'value', event))))
            self._nodes([], out)
        return out

    def read_value(self) -> Any:
        if len(self.events) == 1 and isinstance(self.events[0], yaml.ScalarEvent):
            return self._value('the value', self._next())
        if self.events and isinstance(self.events[0], yaml.SequenceStartEvent):
            value = self._value('the value', self._next())
            if self.i == len(self.events):
                return value
        raise ConfigError(f'{self.where}: allowed: a bool, int, double, string or a list of '
                          'one of them')

    def _key(self, event) -> str:
        if not isinstance(event, yaml.ScalarEvent):
            self._fail(event, 'keys must be scalars')
        if event.value == '':
            self._fail(event, 'empty key')
        return event.value

    def _nodes(self, ns: list[str], out: NodeParams) -> None:
        """A mapping of node names (nested names join with '/') down to ros__parameters."""
        found = False
        while not isinstance(self.events[self.i], yaml.MappingEndEvent):
            key_event = self._next()
            key = self._key(key_event)
            value = self._next()
            if key.startswith('ros__parameters'):  # rcl compares the prefix only
                if not ns:
                    self._fail(key_event, 'no node name before "ros__parameters"')
                node = '/'.join(ns)
                where = f'node {node!r}'
                if not _NODE_KEY.fullmatch(node):
                    self._fail(key_event, f'node key {node!r} is not a ROS node name; allowed: '
                               "names and namespaces of letters, digits and '_' (not starting "
                               "with a digit), '*' and '**' wildcards, e.g. /**/policy")
                if not isinstance(value, yaml.MappingStartEvent):
                    self._fail(value, f'{where}: "ros__parameters" must be a mapping, got '
                               f'{getattr(value, "value", "a list")!r}')
                self._params('', out.setdefault(node, {}), where)
                found = True
            elif isinstance(value, yaml.MappingStartEvent):
                self._nodes([*ns, key], out)
                found = True
            else:
                self._fail(value, f'node {"/".join([*ns, key])!r}: expected exactly one key '
                           f'"ros__parameters" (a mapping), got {getattr(value, "value", "a list")!r}')
        self._next()
        if not found and ns:
            self._fail(self.events[self.i - 1], f'node {"/".join(ns)!r}: expected exactly one '
                       'key "ros__parameters", got none (rcl would ignore every value here)')

    def _params(self, prefix: str, out: dict[str, Any], where: str) -> None:
        while True:
            event = self._next()
            if isinstance(event, yaml.MappingEndEvent):
                return
            name = f'{prefix}.{self._key(event)}' if prefix else self._key(event)
            value = self._next()
            if isinstance(value, yaml.MappingStartEvent):
                self._params(name, out, where)
            else:
                out[name] = self._value(f'{where}: key {name!r}', value)

    def _scalar(self, where: str, event) -> Any:
        if not isinstance(event, yaml.ScalarEvent):
            self._fail(event, f'{where}: lists hold scalars only (rcl), got a nested '
                       + ('list' if isinstance(event, yaml.SequenceStartEvent) else 'mapping'))
        quoted = event.style in ("'", '"')
        if event.value == '' and not quoted:
            self._fail(event, f'{where} has no value; allowed: a bool, int, double, string or '
                       "a list of one of them ('' for an empty string)")
        return rcl_scalar(event.value, quoted, event.tag == _STR_TAG)

    def _value(self, where: str, event) -> Any:
        if not isinstance(event, yaml.SequenceStartEvent):
            return self._scalar(where, event)
        items = []
        while not isinstance(self.events[self.i], yaml.SequenceEndEvent):
            items.append(self._scalar(where, self._next()))
        self._next()
        if len({type(v) for v in items}) > 1:
            self._fail(event, f'{where} must be a list of one type (rcl: bool, int, double or '
                       f'string; write 1.0 for a double, quote a string such as \'y\'), got '
                       f'{items!r}')
        return items  # [] as rcl reads it: a parameter given no value (the node's default)


_NODE_KEY = re.compile(r'/?(?:(?:[A-Za-z_][A-Za-z0-9_]*|\*\*?)/)*'
                       r'(?:[A-Za-z_][A-Za-z0-9_]*|\*\*?)')


def merge(*layers: NodeParams) -> NodeParams:
    """Later layers override earlier ones, key by key."""
    out: NodeParams = {}
    for layer in layers:
        for node, params in layer.items():
            out.setdefault(node, {}).update(params)
    return out


def _unflatten(params: Mapping[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for name, value in sorted(params.items()):
        parts = name.split('.')
        d = tree
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = value
    return tree


class _RclDumper(yaml.SafeDumper):
    """Quotes every string that rcl would otherwise read as another type (``y``, ``1e-3``)."""


def _represent_str(dumper: yaml.SafeDumper, value: str):
    if rcl_scalar(value) != value:
        return dumper.represent_scalar('tag:yaml.org,2002:str', value, style="'")
    return dumper.represent_str(value)


_RclDumper.add_representer(str, _represent_str)


def dump_params(params: NodeParams, path: 'str | os.PathLike[str]') -> None:
    """Write ``params`` as a ROS 2 params file that rcl reads back value for value."""
    doc = {node: {'ros__parameters': _unflatten(p)} for node, p in params.items()}
    with open(path, 'w') as f:
        yaml.dump(doc, f, Dumper=_RclDumper, sort_keys=False, default_flow_style=None)
