"""Resolved-rate motion control (RRMC) in joint-velocity mode, with the robot's limits.

Used by the task (TCP lines) and by AVOID (a pad point); docs/method.md §2, §6.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def damped_pinv(jac, damping=1e-4):
    """Moore-Penrose pseudo-inverse with a tiny Tikhonov term so singular poses stay finite."""
    jjt = jac @ jac.T
    eye = jnp.eye(jjt.shape[0], dtype=jac.dtype)
    return jac.T @ jnp.linalg.solve(jjt + damping * eye, eye)


def limit_joint_speed(qd, limits_rad_s):
    """Scale the whole command so every joint stays inside its velocity limit (keeps direction)."""
    lim = jnp.asarray(np.asarray(limits_rad_s), qd.dtype)
    scale = jnp.minimum(1.0, jnp.min(lim / jnp.maximum(jnp.abs(qd), 1e-9)))
    return qd * scale


def limit_joint_accel(qd_target, qd_prev, max_accel_rad_s2, dt_s):
    """Rate-limit a joint-velocity command (the robot's acceleration limit), scaling the whole
    change uniformly so a Cartesian direction is kept; keeps the servo inside its torque limits."""
    delta = qd_target - qd_prev
    scale = jnp.minimum(1.0, max_accel_rad_s2 * dt_s / jnp.maximum(jnp.max(jnp.abs(delta)), 1e-9))
    return qd_prev + delta * scale


def rrmc_tcp(tcp_jac, v_lin_m_s, limits_rad_s, hold_orientation=True):
    """qd = pinv(J_tcp) [v; 0]: straight-line TCP motion with zero angular velocity; an arm of fewer
    than 6 joints tracks the position only, qd = pinv(J_p) v (``RobotDescription.tcp_orientation``)."""
    if not hold_orientation:
        return limit_joint_speed(damped_pinv(tcp_jac[:3]) @ v_lin_m_s, limits_rad_s)
    twist = jnp.concatenate([v_lin_m_s, jnp.zeros(3, v_lin_m_s.dtype)])
    return limit_joint_speed(damped_pinv(tcp_jac) @ twist, limits_rad_s)


def rrmc_point(jacp, v_lin_m_s, limits_rad_s):
    """qd = pinv(J_p) v for a point on a link (3 x 6 Jacobian: the pad in AVOID)."""
    return limit_joint_speed(damped_pinv(jacp) @ v_lin_m_s, limits_rad_s)
