"""The policy side of the lockstep: streams, sequence checks, restarts, transitions (pure).

The policy node answers every ``StateBatch`` of every simulator with one ``ActionBatch``. Each
simulator sends one stream per slot group (``pipeline_groups``), keyed by the batch's global
``first_slot``; K simulators serve disjoint slot ranges (``core.simulators.slot_range``).
:class:`PolicyStreams` keeps one :class:`Stream` per key and decides, for each batch, what it
is (:meth:`PolicyStreams.arrive`):

* ``'repeat'``: the seq just answered again (a resend): publish the same action again;
* ``'next'``: the seq after the answered one: it completes one transition per slot
  (:meth:`~PolicyStreams.transitions` assembles them for the replay buffer,
  :meth:`~PolicyStreams.step_episodes` adds them to the episode records and returns the
  episodes that ended);
* ``'first'``: a stream's first batch, or one after a gap (``lost`` seqs) or after its
  simulator restarted (``restarted``: the batch is of another restart generation than the
  stream's, ``StateBatch.generation``, or its seq went back). No transition leads into it;
  :meth:`~PolicyStreams.begin` starts the slots' episode records (partial where the episode
  did not start here).

A restart of simulator k resets every stream of k (each one's next batch is a first batch, not
another restart) and calls ``EpisodeBook.restart`` on k's slots only: its episodes in flight
and unpaired halves are discarded; the other simulators go on. Episode ends are keyed
``(slot, generation, end_seq)``, the same triple as the simulator's ``EpisodeResult`` of
them, so halves of two generations can never pair. What the node does besides
(replay chains, reward-normaliser accumulators, log lines) it does from the :class:`Arrival`.
No rclpy, no torch: ``test/unit/test_lockstep.py`` drives it with plain numbers.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ued_ros.core.episodes import Episode, EpisodeBook
from ued_ros.core.simulators import slot_range

__all__ = ['Arrival', 'Ended', 'PolicyStreams', 'Stream', 'Transitions']


class Stream:
    """Lockstep state of one slot group of one simulator (all its slots unless it pipelines)."""

    __slots__ = ('first', 'sim', 'generation', 'last_seq', 'last_action', 'prev_obs',
                 'prev_act', 'prev_learn')

    def __init__(self, first: int, sim: int = 0) -> None:
        self.first = first
        """Global slot of the group's first row."""
        self.sim = sim
        """Index of the simulator that sends it."""
        self.generation: 'int | None' = None
        """Restart generation of its simulator process (None: no batch yet)."""
        self.last_seq = -1
        """Seq of the batch answered last (-1: none since the start or a restart)."""
        self.last_action = None
        """The answer to ``last_seq`` (republished on a repeat)."""
        self.prev_obs: 'np.ndarray | None' = None
        self.prev_act: 'np.ndarray | None' = None
        self.prev_learn: 'np.ndarray | None' = None


class Arrival(NamedTuple):
    """What a state batch is, from :meth:`PolicyStreams.arrive`."""

    stream: Stream
    kind: str
    """'repeat', 'next' or 'first' (module docstring)."""
    prev_seq: int
    """The stream's ``last_seq`` before this batch."""
    restarted: 'range | None' = None
    """Slots of the simulator whose seq went back (it restarted), else None."""
    dropped: int = 0
    """Episodes in flight discarded by that restart."""
    lost: 'tuple[int, int] | None' = None
    """First and last seq missing before this batch (a gap), else None."""
    prev_generation: 'int | None' = None
    """The stream's generation before this batch (None: its first batch)."""


class Transitions(NamedTuple):
    """One transition per slot of a stream, as ``SACAgent.observe`` takes them."""

    obs: np.ndarray
    act: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    done: np.ndarray
    """Truncated or ended by a fault (the chain ends without a terminal target)."""
    learn: np.ndarray
    """The level's learn flag, False where the step was a fault."""
    slots: np.ndarray


class Ended(NamedTuple):
    """An episode that ended with a batch: its record and what scoring it needs."""

    slot: int
    key: tuple[int, int, int]
    """(slot, generation, end_seq): how the simulator's ``EpisodeResult`` of it is paired."""
    episode: Episode
    final_obs: np.ndarray
    terminated: bool
    fault: bool


class PolicyStreams:
    """Every stream of a policy's simulators, and the records of their episodes in flight."""

    def __init__(self, num_slots: int, simulators: int = 1, keep: int = 256,
                 counters: 'dict | None' = None):
        """``num_slots``: all simulators' slots together (a multiple of ``simulators``).

        ``counters`` (optional, shared with the caller) gets ``lost``, ``repeats`` and
        ``restarts``.
        """
        if simulators < 1 or num_slots < 1 or num_slots % simulators:
            raise ValueError(f'PolicyStreams num_slots = {num_slots!r}, simulators = '
                             f'{simulators!r}; allowed: simulators >= 1 and num_slots a '
                             'multiple of it')
        self.simulators = int(simulators)
        self.slots_per_sim = int(num_slots) // self.simulators
        self.streams: dict[int, Stream] = {}
        self.book = EpisodeBook(num_slots, keep)
        self.counters = counters if counters is not None else {}
        for k in ('lost', 'repeats', 'restarts'):
            self.counters.setdefault(k, 0)

    def fits(self, sim: int, first: int, n: int) -> bool:
        """Whether simulator ``sim`` may send slots ``first .. first + n - 1``."""
        if not 0 <= sim < self.simulators:
            return False
        mine = slot_range(sim, self.slots_per_sim)
        return n >= 1 and first >= mine.start and first + n <= mine.stop

    def arrive(self, sim: int, first: int, seq: int, generation: int = 0) -> Arrival:
        """Classify batch ``seq`` of ``generation`` of the stream at ``first``.

        A restart (another generation, or the seq went back) is applied here.
        """
        st = self.streams.get(first)
        if st is None:
            st = self.streams[first] = Stream(first, sim)
        prev, prev_gen = st.last_seq, st.generation
        if prev_gen is None:
            st.generation = prev_gen = int(generation)
        if int(generation) != prev_gen or (prev >= 0 and seq < prev):
            slots = slot_range(st.sim, self.slots_per_sim)
            self.counters['restarts'] += 1
            # Its episodes in flight were interrupted and its unpaired halves never pair.
            dropped = self.book.restart(slots)
            for other in self.streams.values():
                if other.sim == st.sim:  # each group's next batch is a first one, no restart
                    other.last_seq, other.prev_obs = -1, None
                    other.last_action, other.generation = None, int(generation)
            return Arrival(st, 'first', prev, restarted=slots, dropped=dropped,
                           prev_generation=prev_gen)
        if seq == prev and st.last_action is not None:
            self.counters['repeats'] += 1
            return Arrival(st, 'repeat', prev, prev_generation=prev_gen)
        if prev >= 0 and seq == prev + 1:
            return Arrival(st, 'next', prev, prev_generation=prev_gen)
        if prev < 0:
            return Arrival(st, 'first', prev, prev_generation=prev_gen)
        self.counters['lost'] += seq - prev - 1
        st.prev_obs = None
        return Arrival(st, 'first', prev, lost=(prev + 1, seq - 1), prev_generation=prev_gen)

    def begin(self, st: Stream, obs: np.ndarray, episode_start) -> None:
        """A first batch: start the records of its slots (partial where no episode starts)."""
        start = np.asarray(episode_start, bool)
        for k in range(len(obs)):
            self.book.begin(st.first + k, obs[k], partial=not bool(start[k]))

    def transitions(self, st: Stream, reward, terminated, truncated, fault,
                    final_obs) -> Transitions:
        """The transitions a 'next' batch completes (from the answered batch's obs/actions)."""
        n = len(st.prev_obs)
        fault = np.asarray(fault, bool)
        return Transitions(
            st.prev_obs, st.prev_act, np.asarray(reward, np.float64), final_obs,
            np.asarray(terminated, bool), np.asarray(truncated, bool) | fault,
            st.prev_learn & ~fault, np.arange(st.first, st.first + n))

    def step_episodes(self, st: Stream, seq: int, reward, obs, episode_start, final_obs,
                      terminated, fault) -> list[Ended]:
        """Add a 'next' batch's step to its slots' records; return the episodes that ended.

        ``obs`` are the batch's observations to act on (reset observations where an episode
        ended); the ended episode's key is ``(slot, generation, seq)``: the slot, generation and
        ``end_seq`` of its ``EpisodeResult``.
        """
        out = []
        start = np.asarray(episode_start, bool)
        for k in range(len(obs)):
            slot = st.first + k
            ep = self.book.step(slot, float(reward[k]), obs[k], ended=bool(start[k]))
            if ep is not None:
                key = (slot, int(st.generation or 0), int(seq))
                out.append(Ended(slot, key, ep, final_obs[k], bool(terminated[k]),
                                 bool(fault[k])))
        return out

    def answered(self, st: Stream, seq: int, action, obs: np.ndarray, act: np.ndarray,
                 learn) -> None:
        """Batch ``seq`` was answered with ``action`` (for repeats) after acting on ``obs``."""
        st.last_seq, st.last_action = seq, action
        st.prev_obs, st.prev_act = obs, act
        st.prev_learn = np.asarray(learn, bool)
