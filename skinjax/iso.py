"""ISO/TS 15066 power-and-force limiting: body regions, transient force, energy, levels.

All functions are pure, vectorised (broadcast over any leading shape) and jit-safe.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import pandas as pd

from skinjax.defaults import FORCE_LIMIT_N
from skinjax.errors import InputError

LEVEL_MOST_SENSITIVE, LEVEL_MEDIUM, LEVEL_LEAST_SENSITIVE = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class BodyRegion:
    """One row of ISO/TS 15066 Annex A."""

    name: str
    stiffness_n_m: float
    mass_kg: float
    quasi_static_force_n: float
    transient_allowed: bool = True

    @property
    def transient_force_limit_n(self) -> float:
        """Transient limit = 2 x quasi-static; 0 where no transient contact is allowed."""
        return 2.0 * self.quasi_static_force_n if self.transient_allowed else 0.0


BODY_REGIONS: dict[str, BodyRegion] = {
    r.name: r
    for r in (
        BodyRegion("skull_forehead", 150e3, 4.4, 130.0, transient_allowed=False),
        BodyRegion("face", 75e3, 4.4, 65.0, transient_allowed=False),
        BodyRegion("neck", 50e3, 1.2, 150.0),
        BodyRegion("back_shoulders", 35e3, 40.0, 210.0),
        BodyRegion("chest", 25e3, 40.0, 140.0),
        BodyRegion("abdomen", 10e3, 40.0, 110.0),
        BodyRegion("pelvis", 25e3, 40.0, 180.0),
        BodyRegion("upper_arm_elbow", 30e3, 3.0, 150.0),
        BodyRegion("lower_arm_wrist", 40e3, 2.0, 160.0),
        BodyRegion("hand_fingers", 75e3, 0.6, 140.0),
        BodyRegion("thigh_knee", 50e3, 75.0, 220.0),
        BodyRegion("lower_leg", 60e3, 75.0, 130.0),
    )
}


def body_region(name: str) -> BodyRegion:
    if name not in BODY_REGIONS:
        raise InputError("region", f"unknown body region {name!r}; choose one of {', '.join(BODY_REGIONS)}")
    return BODY_REGIONS[name]


def body_region_table() -> pd.DataFrame:
    """The Annex A table as a DataFrame (k in N/mm as printed in the standard)."""
    return pd.DataFrame(
        [
            dict(region=r.name, k_n_mm=r.stiffness_n_m / 1e3, m_h_kg=r.mass_kg, f_quasi_static_n=r.quasi_static_force_n,
                 f_transient_n=r.transient_force_limit_n)
            for r in BODY_REGIONS.values()
        ]
    )


def reduced_mass_kg(robot_mass_kg, human_mass_kg):
    """mu = 1 / (1/m_R + 1/m_H) (kg); 0 where either mass is 0 (no mass, no force)."""
    prod = robot_mass_kg * human_mass_kg
    tot = robot_mass_kg + human_mass_kg
    return jnp.where(tot > 0, prod / jnp.where(tot > 0, tot, 1.0), 0.0)


def transient_force_n(speed_m_s, robot_mass_kg, human_mass_kg, stiffness_n_m):
    """Peak transient contact force F = |v| sqrt(k) / sqrt(1/m_R + 1/m_H) (N).

    speed_m_s: relative speed (m/s); masses in kg; stiffness_n_m: body-part spring (N/m).
    """
    return jnp.abs(speed_m_s) * jnp.sqrt(stiffness_n_m * reduced_mass_kg(robot_mass_kg, human_mass_kg))


def transfer_energy_j(force_n, stiffness_n_m):
    """Energy stored in the body-part spring at force F: E = F^2 / (2 k) (J)."""
    return force_n**2 / (2.0 * stiffness_n_m)


def max_transient_speed_m_s(force_limit_n, robot_mass_kg, human_mass_kg, stiffness_n_m):
    """Largest relative speed (m/s) that keeps the transient estimate at or below the limit."""
    mu = reduced_mass_kg(robot_mass_kg, human_mass_kg)
    return force_limit_n / jnp.sqrt(stiffness_n_m * jnp.where(mu > 0, mu, jnp.inf))


def force_to_level(force_n, force_limit_n=FORCE_LIMIT_N):
    """Threshold level from a force estimate: F >= F_lim -> 0; F_lim/2 <= F < F_lim -> 1; else 2.

    Non-finite forces give level 0 (fail safe). Returns int32 with the broadcast shape.
    """
    lvl = jnp.where(force_n >= force_limit_n, LEVEL_MOST_SENSITIVE,
                    jnp.where(force_n >= 0.5 * force_limit_n, LEVEL_MEDIUM, LEVEL_LEAST_SENSITIVE))
    return jnp.where(jnp.isfinite(force_n), lvl, LEVEL_MOST_SENSITIVE).astype(jnp.int32)
