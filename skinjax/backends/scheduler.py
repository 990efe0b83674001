"""The slot scheduler both backends share (docs/method.md §11): a queue of rows longest first, a
table of slots, and per cycle the done slots' ``Record``s banked into the output rows and the free
slots refilled with the next rows (the auto-reset pattern of Brax's AutoResetWrapper / EnvPool).

The logic is written once over an array namespace (``xp=np`` on the host, ``xp=jnp`` inside jit,
as ``common.reduce_sensors``): MJX runs it on the device, per device queue, inside its jitted
chunk; the MuJoCo C backend on the host through ``HostQueue``, which its slot groups share. A
backend supplies only what it owns: the done flags and records of its slots, and, given the
refilled slots (``take``), their physics / controller reset and the advance of all slots K ticks.
"""
from __future__ import annotations

import threading
from collections.abc import Callable
from typing import NamedTuple

import jax
import numpy as np

from skinjax.rollout import Record


def longest_first(v_max_m_s, n: int) -> np.ndarray:
    """Row order longest first (task length ~ 1 / TCP speed): the slowest rollouts start at once and
    the short ones fill the slots at the end, so the last slots drain quickly (LPT scheduling)."""
    v = np.asarray(v_max_m_s, np.float64).reshape(-1)
    return np.argsort(-1.0 / np.maximum(np.broadcast_to(v, (n,)), 1e-6), kind="stable")


def row_positions(order: np.ndarray, B: int) -> np.ndarray:
    """(B,) the position in ``order`` of each row id 0..B-1 (ids >= B pad ``order``): a table laid
    out in ``order`` back in row order."""
    return np.argsort(np.where(order < B, order, np.iinfo(np.int64).max), kind="stable")[:B]


class Queue(NamedTuple):
    """A queue of rows and the records banked from it (numpy or JAX arrays; a pytree, so MJX
    carries it through jit and shards it by device).

    Attributes:
        order: (n,) int32, the output row at each queue position (the next one handed out first).
        n_rows: (1,) int32, the positions handed out at all (those past it pad the queue).
        next_pos: (1,) int32, the next position to hand out.
        out: ``Record`` with leaves (n_out, ...), the banked records by output row.
        banked: (n_out,) bool, the output rows banked.
    """

    order: np.ndarray
    n_rows: np.ndarray
    next_pos: np.ndarray
    out: Record
    banked: np.ndarray


def new_queue(order, n_rows, n_out: int, record: Record, xp=np) -> Queue:
    """An empty queue over ``order`` (its first ``n_rows`` positions) into ``n_out`` output rows,
    laid out as ``record`` (leaves (S, ...): a slot table's records)."""
    out = jax.tree_util.tree_map(lambda x: xp.zeros((n_out,) + x.shape[1:], x.dtype), record)
    return Queue(xp.asarray(order, xp.int32), xp.asarray(n_rows, xp.int32).reshape(1), xp.zeros(1, xp.int32), out,
                 xp.zeros(n_out, bool))


def _put(o, idx, r, xp):
    """``o[idx] = r`` with indices out of range dropped: in place on numpy (the host banks into one
    buffer), functional in JAX."""
    if xp is np:
        keep = idx < o.shape[0]
        o[idx[keep]] = r[keep]
        return o
    return o.at[idx].set(r, mode="drop")


def finished(slot_row, done):
    """(S,) the slots whose rollout is done and not yet banked."""
    return done & (slot_row >= 0)


def bank(q: Queue, slot_row, done, record: Record, xp=np) -> tuple[Queue, np.ndarray]:
    """The done slots' ``record`` rows into their output rows; those slots freed (-1)."""
    fin = finished(slot_row, done)
    idx = xp.where(fin, slot_row, q.banked.shape[0])  # out of range: dropped
    out = jax.tree_util.tree_map(lambda o, r: _put(o, idx, r, xp), q.out, record)
    return q._replace(out=out, banked=_put(q.banked, idx, fin, xp)), xp.where(fin, -1, slot_row)


def refill(q: Queue, slot_row, xp=np) -> tuple[Queue, np.ndarray, np.ndarray]:
    """The free slots, in slot order, take the next rows of the queue while it lasts. Returns the
    queue, the slots' rows and ``take`` (S,) bool: the slots refilled, which the backend resets."""
    free = slot_row < 0
    cand = q.next_pos + xp.cumsum(free, dtype=xp.int32) - 1
    take = free & (cand < q.n_rows)
    row = q.order[xp.clip(cand, 0, q.order.shape[0] - 1)]
    return q._replace(next_pos=q.next_pos + take.sum(dtype=xp.int32)), xp.where(take, row, slot_row), take


def n_finished(q: Queue, slot_row, done, xp=np):
    """Rows finished: banked, or done in a slot and banked at the next cycle."""
    return q.banked.sum(dtype=xp.int32) + finished(slot_row, done).sum(dtype=xp.int32)


def unfinished(banked, B: int, table: np.ndarray | None = None) -> np.ndarray:
    """The caller's row ids not banked; ``table``: the caller's row id of each output row (ids >= B
    pad it), None when the output rows are the row ids."""
    ids = np.flatnonzero(~np.asarray(banked))
    if table is not None:
        ids = np.asarray(table)[ids]
    return np.sort(ids[ids < B])


def in_row_order(out: Record, B: int, table: np.ndarray | None = None) -> Record:
    """The banked records (numpy) in the caller's row order (``table`` as in ``unfinished``)."""
    pick = slice(0, B) if table is None else row_positions(table, B)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[pick], out)


class EngineStalled(RuntimeError):
    """A slot engine had rows left and none finished for longer than any rollout can last: a bug in
    the engine (every rollout ends by its time limit), raised with the rows it left unfinished."""

    def __init__(self, rows, ticks: int):
        self.rows = np.asarray(rows, np.int64)
        shown = ", ".join(map(str, self.rows[:10])) + (" ..." if self.rows.size > 10 else "")
        super().__init__(f"the slot engine made no progress for {ticks} ticks; {self.rows.size} rows not finished: "
                         f"{shown}")


class ProgressGuard:
    """Ticks run since a row last finished. A slot engine that runs longer than ``n_ticks`` (the time
    limit, after which every rollout is done) plus ``slack_ticks`` with rows left and none finishing
    is stuck: ``update`` raises ``EngineStalled`` instead of letting it spin.

    Attributes:
        limit: the ticks without a row finished that are allowed.
        done: the finished count last seen (-1 before the first update).
        since: ticks run since ``done`` last grew.
    """

    def __init__(self, n_ticks: int, slack_ticks: int = 1):
        self.limit, self.done, self.since = n_ticks + slack_ticks, -1, 0

    def update(self, n_done: int, ticks: int, unfinished: Callable[[], np.ndarray]) -> None:
        """After ``ticks`` more ticks with ``n_done`` rows finished; ``unfinished()`` names the rest."""
        if n_done > self.done:
            self.done, self.since = n_done, 0
            return
        self.since += ticks
        if self.since > self.limit:
            raise EngineStalled(unfinished(), self.since)


class HostQueue:
    """A ``Queue`` (numpy) that several slot sets stepped by host threads share: each cycle banks a
    set's done slots and refills its free ones under one lock.

    Attributes:
        q: the queue; its output rows are the caller's row ids.
        B: the caller's rows.
        n_done: rows banked so far.
        progress: called with ``n_done`` (under the lock) whenever rows are banked; None: not.
        lock: guards ``q``, ``n_done`` and ``progress``.
    """

    def __init__(self, order: np.ndarray, B: int, record: Record, progress: Callable[[int], None] | None = None):
        self.q = new_queue(order, len(order), B, record)
        self.B, self.n_done, self.progress = B, 0, progress
        self.lock = threading.Lock()

    def cycle(self, slot_row: np.ndarray, done: np.ndarray,
              record: Callable[[], Record]) -> tuple[np.ndarray, np.ndarray]:
        """Bank the done slots (``record()`` their records, read only when one is) and refill the
        free ones; returns the slots' rows and the slots refilled."""
        with self.lock:
            fin = finished(slot_row, done)
            if fin.any():
                self.q, slot_row = bank(self.q, slot_row, done, record())
                self.n_done += int(fin.sum())
                if self.progress is not None:
                    self.progress(self.n_done)
            self.q, slot_row, take = refill(self.q, slot_row)
        return slot_row, take

    def unfinished(self) -> np.ndarray:
        return unfinished(self.q.banked, self.B)

    def result(self, ticks: int) -> Record:
        """The records in row order; ``EngineStalled`` if the slots ran dry with rows never banked."""
        if not self.q.banked.all():
            raise EngineStalled(self.unfinished(), ticks)
        return self.q.out
