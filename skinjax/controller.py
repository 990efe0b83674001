"""Task and reaction controllers: resolved-rate motion control (RRMC) in joint-velocity mode."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# The pick-and-place task in ur_description's base_link frame: (axis, signed distance m).
TASK_SEGMENTS = ((1, 0.60), (2, -0.35), (2, 0.35), (0, -0.75))
PHASE_NAMES = ("+y", "-z", "+z", "-x")
PHASE_END_M = 0.0075
MIN_SPEED_M_S = 0.05
DECEL_GAIN_1_M = 12.5
CROSS_TRACK_GAIN_1_S = 5.0
VELOCITY_LIMIT_RAD_S = np.array([2.094, 2.094, 3.142, 3.142, 3.142, 3.142])


def segment_target(start_tcp_m, phase):
    """End point (3,) of task phase ``phase`` started at ``start_tcp_m``: each phase moves a fixed
    distance along its axis from wherever the previous phase ended (within 7.5 mm)."""
    seg = jnp.asarray(TASK_SEGMENTS, jnp.float32)
    k = jnp.clip(phase, 0, len(TASK_SEGMENTS) - 1)
    axis = seg[k, 0].astype(jnp.int32)
    return start_tcp_m + jnp.zeros(3, start_tcp_m.dtype).at[axis].set(seg[k, 1])


def phase_speed_m_s(remaining_m, v_max_m_s):
    """v = max(v_max * min(12.5 d, 1), 0.05) m/s; d the remaining distance along the axis."""
    return jnp.maximum(v_max_m_s * jnp.minimum(DECEL_GAIN_1_M * remaining_m, 1.0), MIN_SPEED_M_S)


def damped_pinv(jac, damping=1e-4):
    """Moore-Penrose pseudo-inverse with a tiny Tikhonov term so singular poses stay finite."""
    jjt = jac @ jac.T
    return jac.T @ jnp.linalg.solve(jjt + damping * jnp.eye(jjt.shape[0], dtype=jac.dtype), jnp.eye(jjt.shape[0], dtype=jac.dtype))


def limit_joint_speed(qd):
    """Scale the whole command so every joint stays inside its velocity limit (keeps direction)."""
    lim = jnp.asarray(VELOCITY_LIMIT_RAD_S, qd.dtype)
    scale = jnp.minimum(1.0, jnp.min(lim / jnp.maximum(jnp.abs(qd), 1e-9)))
    return qd * scale


def limit_joint_accel(qd_target, qd_prev, max_accel_rad_s2, dt_s):
    """Rate-limit a joint-velocity command (the robot's acceleration limit), scaling the whole
    change uniformly so a Cartesian direction is kept; keeps the servo inside its torque limits."""
    delta = qd_target - qd_prev
    scale = jnp.minimum(1.0, max_accel_rad_s2 * dt_s / jnp.maximum(jnp.max(jnp.abs(delta)), 1e-9))
    return qd_prev + delta * scale


def task_velocity(tcp_pos_m, phase, target_m, v_max_m_s):
    """Cartesian TCP velocity (3,) of the task, the remaining distance (m) and the phase axis (3,).

    The command is along the phase axis; a proportional cross-track term keeps the TCP on the
    phase's line (through its target along its axis) after reactions have pushed it off.
    """
    seg = jnp.asarray(TASK_SEGMENTS, jnp.float32)
    k = jnp.clip(phase, 0, len(TASK_SEGMENTS) - 1)
    axis = seg[k, 0].astype(jnp.int32)
    sign = jnp.sign(seg[k, 1])
    direction = jnp.zeros(3, tcp_pos_m.dtype).at[axis].set(sign)
    to_target = target_m - tcp_pos_m
    remaining = jnp.dot(to_target, direction)
    speed = phase_speed_m_s(remaining, v_max_m_s)
    off_line = to_target - direction * remaining
    return speed * direction + CROSS_TRACK_GAIN_1_S * off_line, remaining, direction


def rrmc_tcp(tcp_jac, v_lin_m_s):
    """qd = pinv(J_tcp) [v; 0]: straight-line TCP motion with zero angular velocity."""
    twist = jnp.concatenate([v_lin_m_s, jnp.zeros(3, v_lin_m_s.dtype)])
    return limit_joint_speed(damped_pinv(tcp_jac) @ twist)


def rrmc_point(jacp, v_lin_m_s):
    """qd = pinv(J_p) v for a point on a link (3 x 6 Jacobian: the pad in AVOID)."""
    return limit_joint_speed(damped_pinv(jacp) @ v_lin_m_s)
