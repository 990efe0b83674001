"""Stage: the AIRSKIN pads (docs/method.md §4): force -> pressure (saturating, pneumatic lag),
a seeded noisy 30 Hz readout, and firing against each pad's threshold.

Pressures are fractions of each pad's range (0 .. 1); the range is given as the contact force
that saturates a pad (``pressure_range_n``). Thresholds are fractions of the range, one per level.

Skin model ``distance`` (``SkinParams.model``, docs/method.md §4.6): the authors' simulated skin,
a pressure from the pad-to-obstacle distance read by their z-score detector. Both models run on
every tick; the parameter picks whose firing the rollout sees.

A robot without a skin detects by its external joint torques instead (``update_joint_torque``,
docs/method.md §15.3); ``SENSINGS`` holds both ``Sensing``s, and the System's (``System.sensing``,
from the robot description) is the one ``rollout.step`` runs.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from skinjax import defaults as D
from skinjax.kinematics import Kinematics
from skinjax.model.robots import SENSING
from skinjax.rollout import joint_torque
from skinjax.rollout.common import crossed
from skinjax.rollout.types import DetectionState, SkinModel, SkinParams, TickSensors, ZScoreState

if TYPE_CHECKING:
    from skinjax.system import System


def compression_fraction(pad_force_n, pressure_range_n):
    """Pad compression as a fraction of its range, saturating at 1. pad_force_n: (P,) N."""
    return jnp.clip(pad_force_n / pressure_range_n, 0.0, 1.0)


def pneumatic_lag(pressure, compression, dt_s, tau_s):
    """First-order lag of the pad's air pressure behind its compression (both fractions)."""
    alpha = 1.0 - jnp.exp(-dt_s / tau_s)
    return pressure + alpha * (compression - pressure)


def readout(pressure, key, noise_std):
    """One readout sample: pressure plus seeded Gaussian noise, clipped to the range."""
    return jnp.clip(pressure + noise_std * jax.random.normal(key, pressure.shape), 0.0, 1.0)


def pad_thresholds(levels, level_fractions):
    """Threshold (fraction of range) of each pad from its level. levels: (P,) int; fractions: (3,)."""
    return level_fractions[jnp.clip(levels, 0, level_fractions.shape[0] - 1)]


def firing(sample, levels, level_fractions):
    """(P,) bool: pads whose latest sample is above their current threshold."""
    return sample > pad_thresholds(levels, level_fractions)


# ----------------------------------------------------------------------------- the authors' skin
def pad_distance_m(pad_pos_m, pad_axis, pad_half_length_m, pad_radius_m, obstacle_pos_m, obstacle_radius_m):
    """(P,) distance from each pad's capsule shell to the obstacle's undeformed sphere (negative:
    the tissue is compressed, as a pad sinks into the authors' static ball), m. Also the spawn's
    clearance from every pad (``human.clear_of_all_pads``)."""
    rel = obstacle_pos_m[None, :] - pad_pos_m
    s = jnp.clip(jnp.sum(rel * pad_axis, axis=-1), -pad_half_length_m, pad_half_length_m)
    return jnp.linalg.norm(rel - s[:, None] * pad_axis, axis=-1) - pad_radius_m - obstacle_radius_m


def distance_pressure(distance_m):
    """The authors' pressure: (0.03 - d) 1e4 on the one closest pad within 3 cm, 0 elsewhere (P,)."""
    near = jnp.argmin(distance_m)
    d = distance_m[near]
    p = jnp.where(d < D.DISTANCE_SKIN_RANGE_M, (D.DISTANCE_SKIN_RANGE_M - d) * D.DISTANCE_SKIN_GAIN_1_M, 0.0)
    return jnp.zeros_like(distance_m).at[near].set(p)


def zscore_init(x) -> ZScoreState:
    """The detector's state after its first sample ``x`` (P,) fills the windows, before that
    sample is processed as their code does."""
    lag = D.ZSCORE_LAG
    x = jnp.asarray(x, jnp.float32)
    no = jnp.zeros(x.shape, bool)
    return ZScoreState(window=jnp.tile(x, (lag, 1)), std_window=jnp.tile(x, (lag, 1)), avg=x,
                       std=jnp.zeros_like(x), old=x, count=jnp.asarray(0, jnp.int32), signals=no,
                       touched=jnp.asarray(False), release_t_s=jnp.asarray(jnp.nan, jnp.float32),
                       pad=jnp.asarray(-1, jnp.int32))


def zscore_sample(zs: ZScoreState, x, thresholds, t_s) -> ZScoreState:
    """One 30 Hz sample ``x`` (P,) through the authors' z-score detector (docs/method.md §4.6).

    A pad signals when x - mean > threshold x std over the window; the mean's window takes the
    previous value instead of a signalling sample (influence 0) and the std's window, one window
    behind, keeps its old value; the std is frozen while a pad signals. A touch is reported after
    2 x lag samples (the warm-up), not within the lockout after a release, for the lowest-index
    signalling pad, and released when no pad signals.
    """
    lag = D.ZSCORE_LAG
    sig = jnp.where(zs.count >= lag, (x - zs.avg) > thresholds * zs.std, zs.signals)
    expired = jnp.isfinite(zs.release_t_s) & (t_s - zs.release_t_s > D.ZSCORE_LOCKOUT_S)
    release_t = jnp.where(expired, jnp.nan, zs.release_t_s)
    anysig = jnp.any(sig)
    report = jnp.isnan(release_t) & (zs.count >= 2 * lag) & ~zs.touched & anysig
    release = ~report & zs.touched & ~anysig
    slot = zs.count % lag
    y_old, s_old = zs.window[slot], zs.std_window[slot]
    inf = D.ZSCORE_INFLUENCE
    window = zs.window.at[slot].set(jnp.where(sig, inf * x + (1.0 - inf) * zs.old, x))
    std_window = zs.std_window.at[slot].set(jnp.where(sig, s_old, y_old))
    return ZScoreState(
        window=window, std_window=std_window, avg=jnp.mean(window, axis=0),
        std=jnp.where(sig, zs.std, jnp.std(std_window, axis=0)), old=y_old, count=zs.count + 1, signals=sig,
        touched=(zs.touched | report) & ~release, release_t_s=jnp.where(release, t_s, release_t),
        pad=jnp.where(report, jnp.argmax(sig), zs.pad).astype(jnp.int32))


def zscore_warm(n_pads: int) -> ZScoreState:
    """The detector after its 2 s warm-up on noise alone, which the authors' ran before the task
    began (their skin node starts before the robot goes to its start pose). The same noise for
    every rollout: the task's own samples replace it within two windows (2 s)."""
    key = jax.random.PRNGKey(D.ZSCORE_WARMUP_SEED)
    noise = jax.random.uniform(key, (2 * D.ZSCORE_LAG, n_pads), jnp.float32, -1.0, 1.0) * D.DISTANCE_SKIN_NOISE
    thr = jnp.full(n_pads, D.ZSCORE_THRESHOLDS[0], jnp.float32)
    t0 = -2 * D.ZSCORE_LAG / D.SKIN_RATE_HZ  # it ends as the task starts
    # warm-up: no touch can be reported (count < 2 lag)
    return jax.lax.fori_loop(0, 2 * D.ZSCORE_LAG, lambda k, zs: zscore_sample(
        zs, noise[k], thr, jnp.float32(t0) + k.astype(jnp.float32) / D.SKIN_RATE_HZ), zscore_init(noise[0]))


# ----------------------------------------------------------------------------- the stage
class Inputs(NamedTuple):
    pad_force_n: jax.Array  # (P,) peak pad force over the tick
    levels: jax.Array  # (P,) current threshold levels
    tick: jax.Array  # () index of this tick (seeds the noise)
    t_s: jax.Array  # () end of this tick
    sample_due: jax.Array  # () bool, a readout period starts in this tick
    pad_distance_m: jax.Array  # (P,) pad shell to the obstacle at the end of this tick (distance model)


class Events(NamedTuple):
    fire: jax.Array  # () bool, some pad is over its threshold
    rising: jax.Array  # () bool, a detection starts now
    pad: jax.Array  # () int lowest-index firing pad (distance model: the one reported), -1 if none


def init(n_pads: int) -> DetectionState:
    z = jnp.zeros(n_pads, jnp.float32)
    return DetectionState(pressure=z, sample=z, firing=jnp.asarray(False), n_detections=jnp.asarray(0, jnp.int32),
                          detected=jnp.asarray(False), first_t_s=jnp.asarray(jnp.nan, jnp.float32),
                          zscore=zscore_warm(n_pads))


def update(ds: DetectionState, inp: Inputs, params: SkinParams, system: System) -> tuple[DetectionState, Events]:
    comp = compression_fraction(inp.pad_force_n, params.pressure_range_n)
    pressure = pneumatic_lag(ds.pressure, comp, jnp.float32(system.dt_s), params.pressure_tau_s)
    key = jax.random.fold_in(jax.random.PRNGKey(params.seed), inp.tick)
    force_sample = readout(pressure, key, params.noise_std)
    k_dist = jax.random.fold_in(key, 1)
    fires_force = firing(jnp.where(inp.sample_due, force_sample, ds.sample), inp.levels, params.level_fractions)
    # the authors' model: a new detector state only on a sample
    x = distance_pressure(inp.pad_distance_m) + D.DISTANCE_SKIN_NOISE * jax.random.uniform(
        k_dist, pressure.shape, jnp.float32, -1.0, 1.0)
    thr = jnp.asarray(D.ZSCORE_THRESHOLDS, jnp.float32)[jnp.clip(inp.levels, 0, len(D.ZSCORE_THRESHOLDS) - 1)]
    zs_new = zscore_sample(ds.zscore, x, thr, inp.t_s)
    zs = jax.tree_util.tree_map(lambda a, b: jnp.where(inp.sample_due, a, b), zs_new, ds.zscore)
    dist = params.model == SkinModel.DISTANCE
    sample = jnp.where(inp.sample_due, jnp.where(dist, x, force_sample), ds.sample)
    fire = jnp.where(dist, zs.touched, jnp.any(fires_force))
    pad = jnp.where(dist, zs.pad, jnp.where(jnp.any(fires_force), jnp.argmax(fires_force), -1))
    rising = fire & ~ds.firing
    return DetectionState(
        pressure=pressure, sample=sample, firing=fire, n_detections=ds.n_detections + rising.astype(jnp.int32),
        detected=ds.detected | rising, first_t_s=jnp.where(rising & ~ds.detected, inp.t_s, ds.first_t_s),
        zscore=zs, torque=ds.torque,
    ), Events(fire=fire, rising=rising, pad=jnp.where(fire, pad, -1).astype(jnp.int32))


# ----------------------------------------------------------------------------- no skin: joint torques
def init_joint_torque(n_pads: int, n_joints: int) -> DetectionState:
    """The detector of a robot without a skin (sensing ``joint_torque``, docs/method.md §15.3)."""
    return dataclasses.replace(init(n_pads), torque=joint_torque.init(n_joints))


def update_joint_torque(ds: DetectionState, tau_ext_nm, sample_due, t_s, link_pad) -> tuple[DetectionState, Events]:
    """Detection from the external joint torques instead of the pads: fires while the latest 30 Hz
    sample shows a change of >= 1 N m (``joint_torque.update``); the detected pad is the pad of the
    isolated link (``link_pad``: (n,) int, -1 for a link without one, e.g. the iiwa's link 1). The
    pads' pressure and samples stay 0."""
    ts = joint_torque.update(ds.torque, tau_ext_nm, sample_due)
    fire = ts.detected
    pad = jnp.where(fire & (ts.link >= 0), jnp.asarray(link_pad, jnp.int32)[jnp.maximum(ts.link, 0)], -1)
    rising = fire & ~ds.firing
    return dataclasses.replace(
        ds, firing=fire, n_detections=ds.n_detections + rising.astype(jnp.int32), detected=ds.detected | rising,
        first_t_s=jnp.where(rising & ~ds.detected, t_s, ds.first_t_s), torque=ts,
    ), Events(fire=fire, rising=rising, pad=pad.astype(jnp.int32))


# ----------------------------------------------------------------------------- the sensing, chosen once
class Tick(NamedTuple):
    """What a sensing reads of one control tick (``Sensing.detect``)."""

    kin: Kinematics  # at the tick's end
    sensors: TickSensors  # reduced over the tick's substeps
    levels: jax.Array  # (P,) current threshold levels
    tick: jax.Array  # () index of this tick (seeds the noise)
    t_prev_s: jax.Array  # () start of this tick
    t_s: jax.Array  # () end of this tick


def _init_skin(n_pads: int, n_joints: int) -> DetectionState:
    return init(n_pads)


def detect_skin(ds: DetectionState, inp: Tick, params: SkinParams, system: System) -> tuple[DetectionState, Events]:
    """The pads (either skin model, ``update``), read at the skin's rate."""
    kin, sens, meta = inp.kin, inp.sensors, system.meta
    dist = pad_distance_m(kin.pad_pos, kin.pad_axis, jnp.asarray(meta.pad_half_length_m, jnp.float32),
                          meta.pad_radius_m, sens.human_pos_m, meta.human_radius_m)
    return update(ds, Inputs(sens.pad_force_max_n, inp.levels, inp.tick, inp.t_s,
                             crossed(inp.t_prev_s, inp.t_s, system.cfg.skin_hz), dist), params, system)


def detect_joint_torque(ds: DetectionState, inp: Tick, params: SkinParams,
                        system: System) -> tuple[DetectionState, Events]:
    """No skin: the external joint torques, polled at 30 Hz (``update_joint_torque``, §15.3)."""
    return update_joint_torque(ds, inp.sensors.tau_ext_nm, crossed(inp.t_prev_s, inp.t_s, D.JOINT_TORQUE_RATE_HZ),
                               inp.t_s, system.meta.link_pad)


class Sensing(NamedTuple):
    """How a robot detects contacts (``System.sensing``, from its description): the stage's state at
    the start, ``init(n_pads, n_joints)``, and one tick's detection, ``detect(ds, Tick, SkinParams,
    system) -> (DetectionState, Events)``; ``joint_torques``: it reads the external joint torques,
    which the backends then reduce each tick (``TickSensors.tau_ext_nm``). ``rollout.step`` and the
    backends read the System's, with no branch of their own. ``padded``: the body part meets a
    compliant pad (the skin's); False: the bare link (no pad compliance in series)."""

    name: str
    init: Callable[[int, int], DetectionState]
    detect: Callable[..., tuple[DetectionState, Events]]
    joint_torques: bool = False
    padded: bool = True


SKIN = Sensing("skin", _init_skin, detect_skin)
JOINT_TORQUE = Sensing("joint_torque", init_joint_torque, detect_joint_torque, joint_torques=True, padded=False)
SENSINGS = {s.name: s for s in (SKIN, JOINT_TORQUE)}  # by ``RobotDescription.sensing`` (robots.SENSING)
assert set(SENSINGS) == set(SENSING), "a robot description's sensing without a detection stage"
