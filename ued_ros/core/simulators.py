"""K simulator processes per student: names, topics and slot ranges (pure Python, no rclpy).

A student (role) may be served by K simulator processes (``ued-ros train --simulators K``),
each with ``num_envs`` slots of its own. Slots are numbered globally: simulator k owns slots
``k * num_envs .. (k + 1) * num_envs - 1`` (:func:`slot_range`); every message carries global
slots (``StateBatch.first_slot``, ``EpisodeResult.slot``, level requests and assignments) and
``StateBatch.simulator`` / ``EpisodeResult.simulator`` = k. Only a simulator's own level
parameters ``env_<i>.*`` are local (i = global slot - ``k * num_envs``).

Where simulator k lives, relative to its role's namespace (e.g. ``/ued/protagonist``):

* k = 0: there, as with one simulator (``simulator`` node, ``action``, ``sim_stats``);
* k >= 1: in ``sim_<k>/`` (node ``sim_<k>/simulator``, its own ``sim_<k>/action`` and
  ``sim_<k>/sim_stats``), with ``state``, ``sim_episode`` and ``level_request`` remapped to the
  role's shared topics (:func:`shared_remaps`), which the one policy of the role reads.

So each simulator has its own action stream (a policy answers simulator k on
:func:`simulator_topic` ``(k, 'action')``) and its own heartbeat, and the node name stays
``simulator`` so that the params files' ``/**/simulator`` keys apply to every one.
"""

from __future__ import annotations

from ued_ros.core.errors import ConfigError

__all__ = ['MAX_SIMULATORS', 'SHARED_TOPICS', 'check_simulators', 'locate', 'shared_remaps',
           'simulator_namespace', 'simulator_topic', 'slot_range']

MAX_SIMULATORS = 256
"""Largest K accepted (the paper ran 16 processes)."""

SHARED_TOPICS = ('state', 'sim_episode', 'level_request')
"""Topics every simulator of a role publishes on the role's one topic."""


def check_simulators(k: object, what: str = '--simulators') -> int:
    """Return ``k`` as an int if it is a number of simulators (1 to MAX_SIMULATORS), else raise."""
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= MAX_SIMULATORS:
        raise ConfigError(f'{what} {k!r} is not allowed; allowed: an integer from 1 to '
                          f'{MAX_SIMULATORS} (simulator processes per student)')
    return int(k)


def simulator_namespace(index: int) -> str:
    """Sub-namespace of simulator ``index`` under its role's namespace ('' for 0)."""
    return '' if index == 0 else f'sim_{int(index)}'


def simulator_topic(index: int, name: str) -> str:
    """``name`` (a topic or node name) of simulator ``index``, relative to the role namespace."""
    sub = simulator_namespace(index)
    return f'{sub}/{name}' if sub else name


def shared_remaps(role_namespace: str, index: int) -> list[tuple[str, str]]:
    """Remaps of simulator ``index`` onto its role's shared topics (none for 0)."""
    if index == 0:
        return []
    ns = role_namespace.rstrip('/')
    return [(t, f'{ns}/{t}') for t in SHARED_TOPICS]


def slot_range(index: int, num_envs: int) -> range:
    """Global slots of simulator ``index`` when every simulator has ``num_envs`` slots."""
    return range(index * num_envs, (index + 1) * num_envs)


def locate(slot: int, num_envs: int, simulators: int) -> tuple[int, int]:
    """``(simulator index, local slot)`` of global ``slot``; ValueError outside every range."""
    if not 0 <= slot < num_envs * simulators:
        raise ValueError(f'slot {slot} is not allowed; allowed: 0 to '
                         f'{num_envs * simulators - 1} ({simulators} simulator(s) x {num_envs} '
                         'slots)')
    return slot // num_envs, slot % num_envs
