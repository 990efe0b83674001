"""Stage: the task (docs/method.md §2): the System's waypoints as straight TCP lines at a speed
profile, with a dwell at each waypoint (``model.tasks``)."""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from skinjax.model.tasks import PHASE_END_M
from skinjax.rollout.types import Mode, TaskParams, TaskState

if TYPE_CHECKING:
    from skinjax.system import System

MIN_COMMAND_SPEED_M_S = 0.05  # slowest commanded speed: end of a phase, and AVOID
DECEL_GAIN_1_M = 12.5
# Stall guard: the task has stalled when, doing the task, it has not come 1 cm closer to the
# phase's target for 2 s (the slowest command covers 1 cm in 0.2 s). The rollout then ends,
# counted as timed out, instead of creeping at a target it cannot reach.
STALL_PROGRESS_M = 0.01
STALL_TIME_S = 2.0


def _k(phase, seg):
    return jnp.clip(phase, 0, len(seg["vec"]) - 1)


def segment_target(origin_m, phase, seg):
    """End point (3,) of task phase ``phase`` (``seg``: ``System.task_arrays``): a move goes its offset
    from ``origin_m`` (where the previous phase ended, within 7.5 mm), an absolute segment to its point."""
    vec = jnp.asarray(seg["vec"])[_k(phase, seg)]
    if not seg["absolute"].any():  # static: the paper's task has moves only
        return origin_m + vec
    return jnp.where(jnp.asarray(seg["absolute"])[_k(phase, seg)], vec, origin_m + vec)


def segment_line(origin_m, target_m, phase, seg):
    """Unit direction (3,) and length (m) of phase ``phase`` from ``origin_m`` to ``target_m``: a move's
    own (exact for the paper's axis-aligned lines), an absolute segment's from where it starts."""
    k = _k(phase, seg)
    direction, length = jnp.asarray(seg["direction"])[k], jnp.asarray(seg["length_m"])[k]
    if not seg["absolute"].any():
        return direction, length
    d = target_m - origin_m
    n = jnp.linalg.norm(d)
    absolute = jnp.asarray(seg["absolute"])[k]
    return (jnp.where(absolute, d / jnp.maximum(n, 1e-9), direction), jnp.where(absolute, n, length))


def segment_speed_m_s(phase, v_max_m_s, seg):
    """The phase's top speed: its fraction of the rollout's ``v_max_m_s``."""
    return v_max_m_s * jnp.asarray(seg["speed"])[_k(phase, seg)]


def phase_speed_m_s(remaining_m, v_max_m_s):
    """v = max(v_max * min(12.5 d, 1), 0.05) m/s; d the remaining distance along the axis."""
    return jnp.maximum(v_max_m_s * jnp.minimum(DECEL_GAIN_1_M * remaining_m, 1.0), MIN_COMMAND_SPEED_M_S)


def remaining_m(tcp_pos_m, ts: TaskState):
    """Distance (m) left along the current phase's line."""
    return jnp.dot(ts.target_m - tcp_pos_m, ts.direction)


def task_velocity(tcp_pos_m, target_m, direction, v_max_m_s, cross_track_gain_1_s):
    """Cartesian TCP velocity (3,) of the task and the remaining distance (m).

    The command is along the phase's direction; a proportional cross-track term keeps the TCP on the
    phase's line (through its target along its direction) after reactions have pushed it off. The
    authors' task has none (gain 0 in paper-compat, docs/method.md §2).
    """
    to_target = target_m - tcp_pos_m
    remaining = jnp.dot(to_target, direction)
    speed = phase_speed_m_s(remaining, v_max_m_s)
    off_line = to_target - direction * remaining
    return speed * direction + cross_track_gain_1_s * off_line, remaining


class Inputs(NamedTuple):
    tcp_pos_m: jax.Array  # (3,)
    mode: jax.Array  # () Mode after this tick's reaction update


class Events(NamedTuple):
    done: jax.Array  # () bool, the last phase has ended
    v_task_m_s: jax.Array  # (3,) TCP velocity the task asks for
    direction: jax.Array  # (3,) unit axis of the current phase
    progress: jax.Array  # () fraction of the current phase covered
    phase_time_s: jax.Array  # () time since the current phase began
    stalled: jax.Array  # () bool, no progress for STALL_TIME_S while doing the task


def init(tcp_pos_m, system: System) -> TaskState:
    seg = system.task_arrays
    tcp = jnp.asarray(tcp_pos_m, jnp.float32)
    target = segment_target(tcp, 0, seg)
    direction, length = segment_line(tcp, target, 0, seg)
    return TaskState(phase=jnp.asarray(0, jnp.int32), target_m=target, direction=direction, length_m=length,
                     anchor_m=jnp.asarray(length, jnp.float32), stall_s=jnp.asarray(0.0, jnp.float32),
                     phase_time_s=jnp.asarray(0.0, jnp.float32), held_s=jnp.asarray(0.0, jnp.float32))


def update(ts: TaskState, inp: Inputs, params: TaskParams, system: System) -> tuple[TaskState, Events]:
    """Advance to the next phase when the current one has ended and its dwell is over (only while
    doing the task); flag a stall when the task has made no progress for a while (``STALL_TIME_S``).

    Paper-compat (docs/method.md §2): each target is the previous target plus the phase's offset,
    so all are absolute from the start pose as in the authors' main.py, and no cross-track term."""
    cfg, seg = system.cfg, system.task_arrays
    dt = jnp.float32(cfg.dt_s)
    v = system.variant
    n_phases = len(seg["vec"])
    remaining = remaining_m(inp.tcp_pos_m, ts)
    at_end = (inp.mode == Mode.TASK) & (remaining < PHASE_END_M)
    dwell = bool(seg["dwell_s"].any())  # static: the paper's task has none
    if dwell:  # hold still at the waypoint for its dwell, then go on
        held = jnp.where(at_end, ts.held_s + dt, 0.0)
        advance = at_end & (held >= jnp.asarray(seg["dwell_s"])[_k(ts.phase, seg)] - 0.5 * dt)
    else:
        held, advance = ts.held_s, at_end
    phase = ts.phase + advance.astype(jnp.int32)
    origin = ts.target_m if v.targets_from_previous else inp.tcp_pos_m
    target = jnp.where(advance, segment_target(origin, phase, seg), ts.target_m)
    new_dir, new_len = segment_line(origin, target, phase, seg)
    direction = jnp.where(advance, new_dir, ts.direction)
    length = jnp.where(advance, new_len, ts.length_m)
    v_task, remaining = task_velocity(inp.tcp_pos_m, target, direction,
                                      segment_speed_m_s(phase, params.v_max_m_s, seg), v.cross_track_gain_1_s)
    holding = at_end & ~advance if dwell else jnp.asarray(False)
    if dwell:
        v_task = jnp.where(holding, 0.0, v_task)
    done = phase >= n_phases
    # progress is measured from where the task (re)started: a new phase, the end of a reaction, a
    # dwell, or the last 1 cm gained
    restart = (inp.mode != Mode.TASK) | advance | holding | (remaining < ts.anchor_m - STALL_PROGRESS_M)
    anchor = jnp.where(restart, remaining, ts.anchor_m)
    stall_s = jnp.where(restart, 0.0, ts.stall_s + dt)
    phase_time = jnp.where(advance, 0.0, ts.phase_time_s + dt)
    events = Events(done=done, v_task_m_s=v_task, direction=direction, progress=1.0 - remaining / length,
                    phase_time_s=phase_time, stalled=(stall_s >= STALL_TIME_S - 0.5 * cfg.dt_s) & ~done)
    return TaskState(phase=phase, target_m=target, direction=direction, length_m=length, anchor_m=anchor,
                     stall_s=stall_s, phase_time_s=phase_time, held_s=held), events
