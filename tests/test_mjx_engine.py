"""MJX's slot engines' host side (``mjx._run_slots``, ``ChunkCounts``, the adaptive tally) on a fake
engine: no MJX compile, so these run in the fast tier."""
from typing import NamedTuple

import jax
import numpy as np
import pytest
from jax.sharding import Mesh

from skinjax import params as P, rollout
from skinjax.backends import mjx, scheduler
from skinjax.backends.common import ContactFreeStepError


class _FakeCarry(NamedTuple):
    queue: scheduler.Queue
    slot_rows: np.ndarray  # (1,) one slot
    value: np.ndarray  # (1,) its row's record: the row's v_max_m_s


def _stats(contact, free, held, present, unparked, dtype=np.int32) -> mjx.AdaptiveStats:
    """One device's ``AdaptiveStats`` as a chunk gives them: (1,) each."""
    return mjx.AdaptiveStats(contact_slot_ticks=np.array([contact], dtype), free_slot_ticks=np.array([free], dtype),
                             held_slot_ticks=np.array([held], dtype), present_slot_ticks=np.array([present], dtype),
                             unparked_slot_ticks=np.array([unparked], dtype))


def _fake_engine(calls: list, stats_of=lambda i: None) -> mjx.Engine:
    """One slot per device (one device) that finishes its row in one chunk; its record is the row's
    ``v_max_m_s``, so the result in row order is the params' own."""

    def start(table, n_rows):
        rows = table.policy_id.shape[0]
        q = scheduler.new_queue(np.arange(rows), np.asarray(n_rows), rows, {"v": np.zeros(1, np.float32)})
        return _FakeCarry(q, np.full(1, -1, np.int32), np.zeros(1, np.float32))

    def bank(carry):
        q, rows = scheduler.bank(carry.queue, carry.slot_rows, carry.slot_rows >= 0, {"v": carry.value})
        return carry._replace(queue=q, slot_rows=rows)

    def chunk(carry, table, limit):
        calls.append(limit)
        carry = bank(carry)
        q, rows, _ = scheduler.refill(carry.queue, carry.slot_rows)
        value = np.asarray(table.task.v_max_m_s)[np.maximum(rows, 0)].astype(np.float32)
        counts = mjx.ChunkCounts(np.asarray(scheduler.n_finished(q, rows, rows >= 0)).reshape(1), stats_of(len(calls)))
        return _FakeCarry(q, rows, value), counts

    return mjx.Engine(Mesh(np.asarray(jax.local_devices()[:1]), ("d",)), start, chunk, bank)


def _prm():
    return P.to_params(P.grid(policy=["uniform", "effective_mass"], scenario=["+y:hand", "none"], v_max_m_s=[0.5, 1.0]))


def test_one_host_loop_runs_every_row_once_with_one_chunk_queued():
    prm, calls, seen = _prm(), [], []
    B = len(prm.policy_id)
    opts = mjx.MjxOptions(slots=1, chunk_ticks=5, progress=seen.append)
    res = mjx._run_slots(prm, rollout.SimConfig(max_time_s=0.1), opts, lambda key, slots, devices: (
        _fake_engine(calls), None))
    # row order back, one row per chunk; the loop waits for chunk k while chunk k + 1 is queued
    np.testing.assert_array_equal(res.state["v"], np.asarray(prm.task.v_max_m_s, np.float32))
    assert seen == list(range(1, B + 1)) and len(calls) == B + 1
    assert res.stage_s is None and calls[0] == rollout.time_limit(rollout.SimConfig(max_time_s=0.1))


def test_the_adaptive_tally_sums_names_and_checks_the_chunks_stats():
    prm, calls = _prm(), []
    stats = lambda i: _stats(i, 2, 3, 4, 0)
    tally = mjx._AdaptiveTally(n_contact=1, n_free=3)
    res = mjx._run_slots(prm, rollout.SimConfig(max_time_s=0.1), mjx.MjxOptions(slots=1), lambda *_: (
        _fake_engine(calls, stats), tally))
    n = len(prm.policy_id)  # the chunks read: all but the last queued one
    assert res.stage_s == {"full_slot_ticks": n * (n + 1) // 2, "free_slot_ticks": 2 * n, "held_slot_ticks": 3 * n,
                           "present_slot_ticks": 4 * n, "contact_slots": 1, "free_slots": 3}
    bad = lambda i: _stats(0, 0, 0, 0, i == 2)
    with pytest.raises(ContactFreeStepError, match="1 contact-free slot-ticks stepped with the body part not parked"):
        mjx._run_slots(prm, rollout.SimConfig(max_time_s=0.1), mjx.MjxOptions(slots=1), lambda *_: (
            _fake_engine([], bad), mjx._AdaptiveTally(1, 3)))


def test_chunk_counts_sum_each_devices_counts_in_int64():
    big = np.iinfo(np.int32).max
    two = [_stats(big, 2, 0, 1, 0), _stats(big, 3, 0, 1, 0)]  # two devices' (1,) leaves, as (2,) on the host
    stats = mjx.AdaptiveStats(**{k: np.concatenate([getattr(s, k) for s in two]) for k in mjx.AdaptiveStats._fields})
    c = mjx.ChunkCounts(np.array([1, 2], np.int32), stats).summed()
    assert c.finished == 3 and c.stats == mjx.AdaptiveStats(contact_slot_ticks=2 * big, free_slot_ticks=5,
                                                            held_slot_ticks=0, present_slot_ticks=2,
                                                            unparked_slot_ticks=0)
    assert all(type(x) is int for x in c.stats)
    c = mjx.ChunkCounts(np.array([4, 5], np.int32)).summed()  # uniform refill: the finished counts only
    assert c.finished == 9 and c.stats is None


def test_pool_sizes_split_the_slots():
    assert mjx.pool_sizes(64, None) == (4, 60) and mjx.pool_sizes(4, 1) == (1, 3) and mjx.pool_sizes(1, 5) == (1, 1)
