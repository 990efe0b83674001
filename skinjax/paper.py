"""Reference results of Rustler, Misar & Hoffmann (Humanoids 2024), simulation (SPEC section 7)."""
from __future__ import annotations

POLICY_LABELS = {"uniform": "UNIFORM", "body_parts": "BODY_PARTS", "link_velocity": "LINK_VELOCITY",
                 "effective_mass": "EFFECTIVE_MASS"}
TOTAL_TIME_S = {  # mean total time, (STOP, AVOID)
    "uniform": (10.81, 11.07), "body_parts": (10.74, 10.48), "link_velocity": (9.53, 9.58),
    "effective_mass": (7.78, 7.75),
}
REACTED_PCT = {  # upper / lower / hand, averaged over STOP and AVOID
    "uniform": (100.0, 100.0, 100.0), "body_parts": (100.0, 100.0, 100.0), "link_velocity": (71.67, 100.0, 100.0),
    "effective_mass": (46.6, 60.0, 63.3),
}
LEVEL_SHARE_PCT = {  # level 0 / 1 / 2
    "uniform": (100.0, 0.0, 0.0), "body_parts": (66.6, 33.3, 0.0), "link_velocity": (35.6, 36.6, 27.8),
    "effective_mass": (0.0, 37.7, 62.29),
}
LONGEST_REACTION_TIME_S = 0.29  # LINK_VELOCITY
REACTION_TIME_FORCE_CORRELATION = -0.86
# Estimated force (N) during x / y motion: hand x, hand y, lower x, lower y
ESTIMATED_FORCE_N = {"link_velocity": (277.6, 276.4, 275.8, 292.9), "effective_mass": (82.2, 242.3, 224.6, 209.2)}
REAL_MEASURED_FORCE_N = (74.2, 125.2, 76.8, 80.8)
FORCE_TABLE_SCENARIOS = ("-x:hand", "+y:hand", "-x:lower", "+y:lower")
