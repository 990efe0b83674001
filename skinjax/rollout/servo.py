"""The joint servo's position hold in a stop (docs/method.md §6, "The joint servo").

The MJCF's velocity actuators (kv per joint, ``model/build.py``) track the joint-velocity command.
On its own a velocity servo yields to a sustained external torque tau at tau / kv rad/s and never
comes back: a clamped body part back-drives the wrist through a whole stop. A UR's protective
stop (Category 2: power kept) holds the arm where it stopped. So while the robot is STOPPED the
command sent is u = qd_ff + kp (q_ref - q): q_ref integrates the rate-limited command qd_ff (the
stop's ramp down, then the standstill), and kp (``SimConfig.servo_kp_1_s``) pulls the joints onto
it, a stiffness kv kp with no drift. Outside a stop u = qd_ff, the velocity servo as before: the
task and the approach to a contact are unchanged. The error is bounded where kv kp e reaches the
joint's torque limit, beyond which the actuator saturates anyway (anti-windup). kp = 0 is the
velocity servo alone (paper-compat: the authors' robot).
"""
from __future__ import annotations

import jax.numpy as jnp

from skinjax.rollout.types import ServoState


def init(q) -> ServoState:
    """At rest on the start pose: the reference is the joints' angles."""
    q = jnp.asarray(q, jnp.float32)
    return ServoState(q_ref=q, qd_ff=jnp.zeros_like(q))


def max_error_rad(kv_nms_rad, effort_limit_nm, kp_1_s):
    """(n,) the tracking error at which kv kp e is the torque limit; inf without the outer loop."""
    kv = jnp.asarray(kv_nms_rad, jnp.float32)
    kp = jnp.float32(kp_1_s)
    return jnp.where(kp > 0, jnp.asarray(effort_limit_nm, jnp.float32) / jnp.maximum(kv * kp, 1e-12), jnp.inf)


def update(ss: ServoState, q, qd_ff, hold, kp_1_s, max_error, dt_s) -> tuple[ServoState, jnp.ndarray]:
    """The servo command for the next tick from the joints' angles ``q`` at this tick's end and the
    feed-forward ``qd_ff``; the outer loop acts while ``hold`` (a stop). Returns the state (the
    reference at the next tick's end) and the command."""
    err = jnp.where(hold, jnp.clip(ss.q_ref - q, -max_error, max_error), 0.0)
    u = qd_ff + jnp.float32(kp_1_s) * err
    return ServoState(q_ref=q + err + qd_ff * jnp.float32(dt_s), qd_ff=qd_ff), u
