"""The user's own robot model: Gymnasium MuJoCo constructor options and the record of the model
a run used (no rclpy).

Gymnasium's MuJoCo v5 envs take their model and their reward / termination rules as keyword
arguments of the env class (``gymnasium.make('Ant-v5', xml_file='my_quadruped.xml',
healthy_z_range=(0.2, 1.0))``). Here they are *env options*:

- :func:`parse_env_options` is the one reader and validator: ``name=value`` texts (the
  ``--env-option`` flag, the ``env_options`` node parameter, a params file) or a mapping become
  an :data:`EnvOptions` value, typed as the env's constructor default (bool, int, float, a tuple
  of floats, a string path). An unknown name lists the constructor's keyword names
  (``inspect.signature``); ``xml_file`` must exist and is made absolute (relative paths resolve
  against the current directory, as a shell user expects: Gymnasium itself would look in its
  own assets folder).
- :data:`EnvOptions` is a sorted tuple of ``(name, value)`` pairs: hashable (it keys caches such
  as :func:`ued_ros.robot.obs_mapping.robot_interface`) and comparable; ``()`` is the env's
  default model and rules, so code that never passes options behaves exactly as before.
- :func:`model_record` says which model that is: its file name, absolute path, the sha256 of the
  main XML and of every file it pulls in (``<include file=...>`` recursively and the ``file=``
  of mesh / texture / height-field / skin assets), and whether it is Gymnasium's own model.
  :func:`copy_model` copies those files into a run directory; :func:`check_same_model` refuses
  a model that differs from the recorded one, naming both by file name and hash.
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import math
import os
import pathlib
import shutil
from typing import Any, Mapping, Sequence

from ued_ros.core.errors import ConfigError, UnknownNameError

__all__ = ['EnvOptions', 'MODEL_DIR', 'NOT_OPTIONS', 'OBS_MODE_OPTIONS', 'check_env_id',
           'check_same_model', 'checkpoint_model', 'copy_model', 'describe_model', 'make_env',
           'model_files', 'model_path', 'model_record', 'option_defaults', 'option_strings',
           'options_kwargs', 'parse_env_options', 'record_of', 'ENV_NODES', 'node_env_options',
           'one_env_options', 'run_model_options']

EnvOptions = tuple
"""A checked set of env options: ``((name, value), ...)`` sorted by name; ``()`` = defaults."""

NOT_OPTIONS = frozenset({'render_mode', 'width', 'height', 'camera_id', 'camera_name',
                         'default_camera_config', 'visual_options', 'max_geom'})
"""Constructor keywords that only concern rendering: not env options (refused by name)."""
OBS_MODE_OPTIONS = frozenset({'include_cfrc_ext_in_observation', 'include_cinert_in_observation',
                              'include_cvel_in_observation',
                              'include_qfrc_actuator_in_observation'})
"""Observation terms that ``obs_mode`` sets (``proprioceptive`` turns them off): refused as
options so that one setting says what the policy observes."""
MODEL_DIR = 'model'
"""Folder of a run directory that holds the copy of the model (:func:`copy_model`)."""
_ASSET_DIRS = {'mesh': 'meshdir', 'hfield': 'meshdir', 'skin': 'meshdir', 'texture': 'texturedir'}


ENV_NODES = ('simulator', 'policy', 'teacher')
"""Nodes of a training graph that build the env (or its level schema) and so take
``env_options``."""


def node_env_options(env_id: str, params: Mapping[str, Mapping[str, Any]]
                     ) -> dict[str, EnvOptions]:
    """The checked ``env_options`` that each key of merged params files (``/**/simulator``,
    ``/**``, ...) gives a node of :data:`ENV_NODES`."""
    given = {}
    for key, values in params.items():
        last = key.rstrip('/').rsplit('/', 1)[-1]
        if 'env_options' in values and (last in ENV_NODES or last in ('*', '**')):
            given[key] = parse_env_options(env_id, [str(v) for v in values['env_options']])
    return given


def one_env_options(given: Mapping[str, EnvOptions], chosen: EnvOptions,
                    first: str = '') -> EnvOptions:
    """``chosen``, when every value of ``given`` (:func:`node_env_options`) is the same;
    otherwise a :class:`ConfigError` naming each node's value (``first``: a text to put before
    them, e.g. the flag that chose)."""
    if any(v != chosen for v in given.values()):
        where = '; '.join(f'{k}: {option_strings(v)}' for k, v in given.items())
        raise ConfigError(f'env_options differ between nodes ({first}{where}); allowed: one '
                          f'value for {", ".join(ENV_NODES)} (--env-option sets them all)')
    return chosen


def check_env_id(env_id: str) -> None:
    """Raise :class:`UnknownNameError` listing Gymnasium's MuJoCo v5 envs for an id that is
    not registered."""
    import gymnasium as gym

    if env_id not in gym.registry:
        mujoco = sorted(k for k, s in gym.registry.items()
                        if 'mujoco' in str(s.entry_point) and k.endswith('-v5'))
        raise UnknownNameError('environment', env_id, mujoco)


def make_env(env_id: str, options: EnvOptions = (), **kwargs: Any):
    """``gymnasium.make(env_id, **kwargs)`` with the env ``options``; a model or option the
    env's code cannot run raises :class:`ConfigError` naming the options (the file)."""
    import gymnasium as gym

    check_env_id(env_id)
    if not options:
        return gym.make(env_id, **kwargs)
    try:
        return gym.make(env_id, **kwargs, **options_kwargs(options))
    except Exception as exc:  # noqa: BLE001 - MuJoCo's compiler and the env's code: any error
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ConfigError(f'{env_id} with env options {dict(options)} does not load '
                          f'({type(exc).__name__}: {reason[:300]}); allowed: an MJCF model and '
                          f'options that {env_id} runs') from None


@functools.lru_cache(maxsize=None)
def _env_class(env_id: str) -> type:
    import gymnasium as gym
    from gymnasium.envs.registration import load_env_creator

    check_env_id(env_id)
    entry = gym.spec(env_id).entry_point
    return load_env_creator(entry) if isinstance(entry, str) else entry


@functools.lru_cache(maxsize=None)
def option_defaults(env_id: str) -> dict[str, Any]:
    """The env's constructor keywords that are env options, with their defaults."""
    params = inspect.signature(_env_class(env_id).__init__).parameters
    out = {}
    for name, p in params.items():
        if name == 'self' or p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL):
            continue
        out[name] = None if p.default is p.empty else p.default
    return out


@functools.lru_cache(maxsize=None)
def _float_options(env_id: str) -> frozenset:
    """Options annotated ``float`` whose default is an int (Ant-v5's forward_reward_weight=1)."""
    params = inspect.signature(_env_class(env_id).__init__).parameters
    return frozenset(n for n, p in params.items()
                     if p.annotation in (float, 'float') and isinstance(p.default, int)
                     and not isinstance(p.default, bool))


@functools.lru_cache(maxsize=None)
def _int_or_str_options(env_id: str) -> frozenset:
    """Options annotated ``int | str`` (Ant-v5's main_body: a body id or name)."""
    import typing

    params = inspect.signature(_env_class(env_id).__init__).parameters
    return frozenset(n for n, p in params.items()
                     if set(typing.get_args(p.annotation)) == {int, str})


def _allowed(env_id: str) -> list[str]:
    return [n for n in option_defaults(env_id) if n not in NOT_OPTIONS | OBS_MODE_OPTIONS]


def _typed(env_id: str, name: str, value: Any, base_dir: 'str | os.PathLike[str] | None'):
    """``value`` (a text, or already typed) as the type of the constructor's default."""
    from ued_ros.core.params_files import rcl_scalar
    from ued_ros.core.validation import is_number

    default = option_defaults(env_id)[name]
    if name in _float_options(env_id):
        default = float(default)
    where = f'env option {name}={value!r} of {env_id}'
    if name == 'xml_file':
        path = pathlib.Path(os.path.expanduser(str(value)))
        if not path.is_absolute():
            path = pathlib.Path(base_dir or os.getcwd()) / path
        if not path.is_file():
            raise ConfigError(f'{where}: no such file {str(path)!r}; allowed: the path of an '
                              'MJCF model file (relative paths resolve against the current '
                              'directory)')
        return str(path.resolve())
    if isinstance(default, bool):
        v = rcl_scalar(value) if isinstance(value, str) else value
        if not isinstance(v, bool):
            raise ConfigError(f'{where}: allowed: true or false')
        return v
    if isinstance(default, (tuple, list)):
        items = [s for s in value.replace('(', '').replace(')', '').replace('[', '').replace(
            ']', '').split(',')] if isinstance(value, str) else list(value)
        try:
            floats = tuple(float(x) for x in items)
        except (TypeError, ValueError):
            floats = ()
        if len(floats) != len(default) or any(math.isnan(x) for x in floats):
            raise ConfigError(f'{where}: allowed: {len(default)} comma-separated numbers (as the '
                              f'default {",".join(f"{float(x):g}" for x in default)})')
        return floats
    if isinstance(default, int):
        try:
            v = int(value, 0) if isinstance(value, str) else value
        except ValueError:
            v = None
        if isinstance(v, int) and not isinstance(v, bool):
            return int(v)
        if name in _int_or_str_options(env_id) and isinstance(value, str) and value:
            return value  # Ant-v5's main_body: a body id or a body name
        allowed = 'an integer or a name' if name in _int_or_str_options(env_id) else 'an integer'
        raise ConfigError(f'{where}: allowed: {allowed} (default {default})')
    if isinstance(default, float):
        try:
            v = float(value) if isinstance(value, str) else value
        except ValueError:
            v = None
        if not is_number(v) or math.isnan(float(v)):
            raise ConfigError(f'{where}: allowed: a number (default {default:g})')
        return float(v)
    if isinstance(default, str):
        return str(value)
    raise ConfigError(f'{where}: the option\'s default {default!r} is not a bool, number, tuple '
                      'of numbers or string; allowed: those options only')


def parse_env_options(env_id: str,
                      items: 'Sequence[str] | Mapping[str, Any] | EnvOptions | None' = None,
                      base_dir: 'str | os.PathLike[str] | None' = None) -> EnvOptions:
    """The checked :data:`EnvOptions` of ``items`` for ``env_id``.

    ``items``: ``name=value`` texts (a tuple like ``0.2,1.0``, a bool ``true``), a mapping of
    names to texts or values, or an :data:`EnvOptions` value. A name given twice, an unknown
    name (the error lists the env's constructor keywords), a rendering or ``obs_mode`` option,
    a value of the wrong type or an ``xml_file`` that does not exist raise :class:`ConfigError`.
    An option given with its default value is kept (it is what the user asked for).
    """
    if not items:
        return ()
    pairs: list[tuple[str, Any]] = []
    if isinstance(items, Mapping):
        pairs = [(str(k), v) for k, v in items.items()]
    else:
        for item in items:
            if isinstance(item, (tuple, list)) and len(item) == 2:
                pairs.append((str(item[0]), item[1]))
                continue
            text = str(item)
            if '=' not in text or not text.split('=', 1)[0].strip():
                raise ConfigError(f'env option {text!r} of {env_id}: allowed: NAME=VALUE, e.g. '
                                  'xml_file=robots/my_robot.xml or healthy_z_range=0.2,1.0')
            name, value = text.split('=', 1)
            pairs.append((name.strip(), value.strip()))
    defaults = option_defaults(env_id)
    out: dict[str, Any] = {}
    for name, value in pairs:
        if name in out:
            raise ConfigError(f'env option {name!r} of {env_id} is given twice; allowed: each '
                              'option once')
        if name in OBS_MODE_OPTIONS and name in defaults:
            raise ConfigError(f'env option {name!r} of {env_id} is set by obs_mode; allowed: '
                              "--obs-mode proprioceptive (leaves it out) or 'full'")
        if name not in defaults or name in NOT_OPTIONS:
            raise UnknownNameError(f'env option of {env_id} (its constructor keywords)', name,
                                   _allowed(env_id))
        out[name] = _typed(env_id, name, value, base_dir)
    return tuple(sorted(out.items()))


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, tuple):
        return ','.join(repr(float(x)) for x in value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def option_strings(options: EnvOptions) -> list[str]:
    """``name=value`` texts of ``options`` (what :func:`parse_env_options` reads back exactly)."""
    return [f'{name}={_text(value)}' for name, value in options]


def options_kwargs(options: EnvOptions) -> dict[str, Any]:
    """``options`` as ``gymnasium.make`` keyword arguments."""
    return dict(options)


def model_path(env_id: str, options: EnvOptions = ()) -> pathlib.Path:
    """The MJCF file the env loads: ``xml_file`` of ``options``, else Gymnasium's default
    resolved as ``MujocoEnv`` does (a bare name lives in gymnasium/envs/mujoco/assets)."""
    xml = dict(options).get('xml_file') or option_defaults(env_id).get('xml_file')
    if not xml:
        raise ConfigError(f'{env_id} takes no xml_file; allowed: a Gymnasium MuJoCo env')
    xml = str(xml)
    if xml.startswith('.') or xml.startswith('/') or xml.startswith('~'):
        return pathlib.Path(os.path.expanduser(xml)).resolve()
    cls_file = pathlib.Path(inspect.getfile(_env_class(env_id)))
    return (cls_file.parent / 'assets' / xml).resolve()


def model_files(xml: 'str | os.PathLike[str]') -> list[pathlib.Path]:
    """The main XML, then every file it pulls in: ``<include file>`` (recursively, relative to
    the including file, else to the main model's folder) and existing mesh / texture /
    height-field / skin ``file=`` assets (relative to the compiler's meshdir / texturedir /
    assetdir)."""
    import xml.etree.ElementTree as ET

    main = pathlib.Path(xml).resolve()
    root_dir = main.parent
    files: list[pathlib.Path] = []
    trees = []

    def visit(path: pathlib.Path) -> None:
        if path in files:
            return
        files.append(path)
        try:
            tree = ET.parse(path)
        except (ET.ParseError, OSError) as exc:
            raise ConfigError(f'model file {str(path)!r} is not readable MJCF ({exc}); '
                              'allowed: an MJCF XML file') from None
        trees.append(tree)
        for inc in tree.iter('include'):
            name = inc.get('file')
            if not name:
                continue
            for base in (path.parent, root_dir):
                if (base / name).is_file():
                    visit((base / name).resolve())
                    break
            else:
                raise ConfigError(f'model {main.name}: include {name!r} of {path.name} not found '
                                  f'(looked in {path.parent} and {root_dir}); allowed: an '
                                  'existing file')

    visit(main)
    dirs = {'meshdir': '', 'texturedir': '', 'assetdir': ''}
    for tree in trees:
        for comp in tree.iter('compiler'):
            for key in dirs:
                if comp.get(key):
                    dirs[key] = comp.get(key)
    for tree in trees:
        for tag, key in _ASSET_DIRS.items():
            for el in tree.iter(tag):
                name = el.get('file')
                if not name:
                    continue
                sub = dirs[key] or dirs['assetdir']
                path = (root_dir / sub / name).resolve()
                if path.is_file() and path not in files:
                    files.append(path)
    return files


def _sha256(path: pathlib.Path) -> str:
    h = hashlib.sha256()
    with open(path, 'rb') as f:
        for block in iter(lambda: f.read(1 << 20), b''):
            h.update(block)
    return h.hexdigest()


def _common_root(files: Sequence[pathlib.Path]) -> pathlib.Path:
    return pathlib.Path(os.path.commonpath([str(f.parent) for f in files]))


def model_record(env_id: str, options: EnvOptions = ()) -> dict[str, Any]:
    """What identifies the model of ``env_id`` under ``options`` (JSON-ready).

    ``name`` (file name), ``path`` (absolute), ``sha256`` (of the main XML, what ``sha256sum``
    prints), ``files`` (each file's path relative to the files' common folder and its sha256:
    the main XML, its includes and assets), ``tree_sha256`` (sha256 of those ``path sha256``
    lines: one value for the whole model) and ``gymnasium_default`` (Gymnasium's own model).
    """
    path = model_path(env_id, options)
    if not path.is_file():
        raise ConfigError(f'model file {str(path)!r} of {env_id} does not exist; allowed: an '
                          'existing MJCF file')
    files = model_files(path)
    root = _common_root(files)
    entries = [{'path': f.relative_to(root).as_posix(), 'sha256': _sha256(f)} for f in files]
    tree = hashlib.sha256(''.join(f'{e["path"]} {e["sha256"]}\n' for e in entries).encode())
    default = model_path(env_id, ()) == path
    return {'name': path.name, 'path': str(path), 'sha256': entries[0]['sha256'],
            'files': entries, 'tree_sha256': tree.hexdigest(), 'gymnasium_default': default}


def describe_model(record: Mapping[str, Any]) -> str:
    """``cheetah.xml sha256 3f2a9c1e0b7d`` (12 hex digits; plus the whole tree's when the model
    has more than one file)."""
    text = f'{record.get("name")} sha256 {str(record.get("sha256"))[:12]}'
    if len(record.get('files') or ()) > 1:
        text += f' (with {len(record["files"]) - 1} included file(s): tree sha256 ' \
                f'{str(record.get("tree_sha256"))[:12]})'
    return text


def _model_copy(env_id: str, options: EnvOptions, dest: 'str | os.PathLike[str]'
                ) -> 'tuple[list[pathlib.Path], pathlib.Path, EnvOptions]':
    """The model's files, their common root, and ``options`` pointing at their copy under
    ``dest`` (the layout kept); nothing is copied."""
    files = model_files(model_path(env_id, options))
    root = _common_root(files)
    copied = pathlib.Path(dest).resolve() / files[0].relative_to(root)
    return files, root, tuple(sorted({**dict(options), 'xml_file': str(copied)}.items()))


def copy_model(env_id: str, options: EnvOptions, dest: 'str | os.PathLike[str]') -> EnvOptions:
    """Copy the model's files into ``dest`` (their layout kept) and return ``options`` with
    ``xml_file`` pointing at the copy. Options without ``xml_file`` (Gymnasium's own model)
    are returned unchanged and nothing is copied."""
    if 'xml_file' not in dict(options):
        return options
    files, root, copied = _model_copy(env_id, options, dest)
    dest = pathlib.Path(dest).resolve()
    for f in files:
        target = dest / f.relative_to(root)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(f, target)
    return copied


def record_of(state: Mapping[str, Any], env_id: str) -> 'tuple[EnvOptions, dict[str, Any] | None]':
    """The env options and model record stored in a checkpoint or run.json ``state``.

    A file from before env options existed has neither: its options are ``()`` (Gymnasium's
    default model) and its record None (nothing to compare).
    """
    options = parse_env_options(env_id, list(state.get('env_options') or ()))
    record = state.get('model')
    return options, (dict(record) if isinstance(record, Mapping) else None)


def check_same_model(trained: 'Mapping[str, Any] | None', here: Mapping[str, Any],
                     trained_what: str, here_what: str) -> None:
    """Raise :class:`ConfigError` when the model ``here`` is not the ``trained`` one.

    Compared by content (``tree_sha256``: the main XML and every included file), never by
    path: a copy of the model is the same model. The message names both, e.g. ``checkpoint
    trained on model my_quadruped.xml sha256 ab12...; this robot node was started with ant.xml
    sha256 cd34...``. ``trained`` None (a file from before models were recorded) only accepts
    Gymnasium's default model.
    """
    if trained is None:
        if here.get('gymnasium_default'):
            return
        raise ConfigError(f'{trained_what} records no model (written before models were '
                          f'recorded: Gymnasium\'s default); {here_what} {describe_model(here)}; '
                          "allowed: the env's default model (no xml_file)")
    if trained.get('tree_sha256') != here.get('tree_sha256'):
        raise ConfigError(f'{trained_what} model {describe_model(trained)}; {here_what} '
                          f'{describe_model(here)} ({here.get("path")}); allowed: the trained '
                          'model (same content)')


def checkpoint_model(state: Mapping[str, Any], path: str, env_id: str,
                     env_options: 'Sequence[str] | None' = None,
                     who: str = 'this node was started with') -> tuple[EnvOptions, dict]:
    """The env options and model record of checkpoint ``state``, checked.

    The options the checkpoint recorded are used; ``env_options`` (texts, None or []: the
    checkpoint's) must load the same model (by content) with the same other options. Either
    way the model file as it is now must hold what the checkpoint recorded. A mismatch raises
    :class:`ConfigError` naming both models by file name and sha256 (``checkpoint ... trained
    on model cheetah.xml sha256 47e3...; this robot node was started with half_cheetah.xml
    sha256 1179...``).
    """
    try:
        options, recorded = record_of(state, env_id)
    except ConfigError as exc:
        raise ConfigError(f'checkpoint {path!r}: its recorded model does not load ({exc})') \
            from None
    given = parse_env_options(env_id, [o for o in (env_options or ()) if o])
    if given:
        check_same_model(recorded, model_record(env_id, given),
                         f'checkpoint {path!r} trained on', who)
        other = {k: v for k, v in given if k != 'xml_file'}
        trained_rules = {k: v for k, v in options if k != 'xml_file'}
        if other != trained_rules:
            raise ConfigError(
                f'checkpoint {path!r} trained with env options {trained_rules or "{}"}; {who} '
                f'{other or "{}"}; allowed: the same options, or env_options [] (the '
                "checkpoint's)")
    now = model_record(env_id, options)
    check_same_model(recorded, now, f'checkpoint {path!r} trained on', 'its model file now holds')
    return options, now


def run_model_options(env_id: str, options: EnvOptions,
                      run_dir: 'str | os.PathLike[str]') -> EnvOptions:
    """``options`` with the user's model (``xml_file``) copied into ``RUN_DIR/model/`` and
    pointing there, as ``ued-ros train`` runs (:func:`copy_model`); a run directory that
    already holds the copy (a resumed run) keeps it, and a model whose content differs from
    the copy is refused naming both. Options without ``xml_file`` are returned unchanged."""
    if 'xml_file' not in dict(options):
        return options
    dest = pathlib.Path(run_dir).resolve() / MODEL_DIR
    here = _model_copy(env_id, options, dest)[2]
    if pathlib.Path(dict(here)['xml_file']).is_file():
        check_same_model(model_record(env_id, here), model_record(env_id, options),
                         f'run directory {str(run_dir)!r} holds', 'the params give')
        return here
    return copy_model(env_id, options, dest)

