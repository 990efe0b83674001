"""What a backend run returns, in a module of its own so neither backend imports the other."""
from __future__ import annotations

import dataclasses

import numpy as np

from skinjax.rollout import Record, RolloutParams


@dataclasses.dataclass
class Result:
    """Per-rollout ``rollout.Record``s in row order (numpy) plus optional per-tick traces.

    Attributes:
        state: the ``Record``s, each leaf (B, ...).
        params: the rows run.
        traces: ``rollout.TRACE_FIELDS``, each (B, ticks, ...); None unless asked for.
        stage_s: (MuJoCo C only) wall seconds per stage summed over the slot groups (physics, post,
            refill) and the group ticks run.
    """

    state: Record
    params: RolloutParams
    traces: dict[str, np.ndarray] | None = None
    stage_s: dict[str, float] | None = None
