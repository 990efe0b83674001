"""The paper's simulation results, as long (tidy) frames keyed by policy name.

Rustler, Misar & Hoffmann, "Adaptive Electronic Skin Sensitivity for Safe Human-Robot
Interaction", Humanoids 2024; 10 repetitions per scenario unless noted:

* ``TOTAL_TIME``: Table II, mean total time per policy and reaction.
* ``REACTED``: Table III, contacts the robot reacted to, per body part (STOP and AVOID together).
* ``LEVEL_SHARE``: Table IV, threshold level of the hit pad at impact.
* ``ESTIMATED_FORCE`` and ``REAL_MEASURED_FORCE``: Table V, each policy's force estimate during
  x / y motion of the hand and lower arm, and the force measured on the real robot (that table
  comes from the real-robot session, 5 repetitions).
* ``LONGEST_REACTION_TIME_S``, ``REACTION_TIME_FORCE_CORRELATION``: Fig. 4, reaction times.

Fig. 5 (AVOID distance) gives no values, only the ordering UNIFORM largest, EFFECTIVE_MASS smallest.
"""
from __future__ import annotations

import pandas as pd

POLICY_LABELS = {"uniform": "UNIFORM", "body_parts": "BODY_PARTS", "link_velocity": "LINK_VELOCITY",
                 "effective_mass": "EFFECTIVE_MASS"}

TOTAL_TIME = pd.DataFrame([
    ("uniform", "stop", 10.81), ("uniform", "avoid", 11.07),
    ("body_parts", "stop", 10.74), ("body_parts", "avoid", 10.48),
    ("link_velocity", "stop", 9.53), ("link_velocity", "avoid", 9.58),
    ("effective_mass", "stop", 7.78), ("effective_mass", "avoid", 7.75),
], columns=["policy", "reaction", "paper_mean_s"])

REACTED = pd.DataFrame([
    ("uniform", "upper_arm", 100.0), ("uniform", "lower_arm", 100.0), ("uniform", "hand", 100.0),
    ("body_parts", "upper_arm", 100.0), ("body_parts", "lower_arm", 100.0), ("body_parts", "hand", 100.0),
    ("link_velocity", "upper_arm", 71.67), ("link_velocity", "lower_arm", 100.0), ("link_velocity", "hand", 100.0),
    ("effective_mass", "upper_arm", 46.6), ("effective_mass", "lower_arm", 60.0), ("effective_mass", "hand", 63.3),
], columns=["policy", "body_part", "paper_pct"])

LEVEL_SHARE = pd.DataFrame([
    ("uniform", 0, 100.0), ("uniform", 1, 0.0), ("uniform", 2, 0.0),
    ("body_parts", 0, 66.6), ("body_parts", 1, 33.3), ("body_parts", 2, 0.0),
    ("link_velocity", 0, 35.6), ("link_velocity", 1, 36.6), ("link_velocity", 2, 27.8),
    ("effective_mass", 0, 0.0), ("effective_mass", 1, 37.7), ("effective_mass", 2, 62.29),
], columns=["policy", "level", "paper_pct"])

ESTIMATED_FORCE = pd.DataFrame([
    ("link_velocity", "hand_x", "-x:hand", 277.6), ("link_velocity", "hand_y", "+y:hand", 276.4),
    ("link_velocity", "lower_x", "-x:lower", 275.8), ("link_velocity", "lower_y", "+y:lower", 292.9),
    ("effective_mass", "hand_x", "-x:hand", 82.2), ("effective_mass", "hand_y", "+y:hand", 242.3),
    ("effective_mass", "lower_x", "-x:lower", 224.6), ("effective_mass", "lower_y", "+y:lower", 209.2),
], columns=["policy", "case", "scenario", "paper_estimate_n"])

REAL_MEASURED_FORCE = pd.DataFrame([
    ("hand_x", "-x:hand", 74.2), ("hand_y", "+y:hand", 125.2),
    ("lower_x", "-x:lower", 76.8), ("lower_y", "+y:lower", 80.8),
], columns=["case", "scenario", "paper_real_measured_n"])

LONGEST_REACTION_TIME_S = 0.29  # under LINK_VELOCITY
REACTION_TIME_FORCE_CORRELATION = -0.86  # reaction time vs the policy's estimated force
