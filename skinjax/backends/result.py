"""What a backend run returns, in a module of its own so neither backend imports the other."""
from __future__ import annotations

import dataclasses
import time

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
        timing: (MJX) where the call's wall time went (``Clock.split``); None where a backend cannot
            split it (MuJoCo C).
    """

    state: Record
    params: RolloutParams
    traces: dict[str, np.ndarray] | None = None
    stage_s: dict[str, float] | None = None
    timing: dict | None = None


# JAX's compile events (jax.monitoring): tracing, lowering and XLA's compile; a persistent-cache hit
# records a hit and no backend compile
COMPILE_EVENTS = ("/jax/core/compile/jaxpr_trace_duration", "/jax/core/compile/jaxpr_to_mlir_module_duration",
                  "/jax/core/compile/backend_compile_duration")
_COMPILES = {"compile_s": 0.0, "compiles": 0, "cache_hits": 0}


def _on_duration(event: str, seconds: float, **_) -> None:
    if event in COMPILE_EVENTS:
        _COMPILES["compile_s"] += seconds
        _COMPILES["compiles"] += event == COMPILE_EVENTS[2]


def _on_event(event: str, **_) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _COMPILES["cache_hits"] += 1


def compile_totals() -> dict:
    """This process's compile seconds, XLA compiles and persistent-cache hits so far (listening from
    the first call on)."""
    if not _COMPILES.get("_listening"):
        import jax

        jax.monitoring.register_event_duration_secs_listener(_on_duration)
        jax.monitoring.register_event_listener(_on_event)
        _COMPILES["_listening"] = True
    return {k: v for k, v in _COMPILES.items() if not k.startswith("_")}


class Clock:
    """One backend call's split (the MJX engines share it): ``host_s`` setting up (models, row
    table, device put), ``compile_s`` (JAX's compile events while it ran: the first call of a
    jitted function for a shape, tracing and lowering included; ``compiles`` the XLA compiles done,
    ``cache_hits`` the executables loaded from the persistent cache instead), ``device_s`` the jitted steps
    waited for (the loop's wall less its compile; on-device banking and refill are in it), and
    ``transfer_s`` the records back to the host. ``started()`` when the stepping starts,
    ``stepped()`` after its last result is ready."""

    def __init__(self):
        self.c0, self.t = compile_totals(), [time.perf_counter()]

    def started(self) -> None:
        self.t.append(time.perf_counter())

    def stepped(self) -> None:
        self.t.append(time.perf_counter())

    def split(self) -> dict:
        end, c1 = time.perf_counter(), compile_totals()
        t0, t1, t2 = self.t[0], self.t[1], self.t[2]
        compile_s = c1["compile_s"] - self.c0["compile_s"]
        hits = c1["cache_hits"] - self.c0["cache_hits"]  # a hit is a backend-compile event too
        return {"compile_s": round(compile_s, 3), "compiles": c1["compiles"] - self.c0["compiles"] - hits,
                "cache_hits": hits,
                "device_s": round(max(t2 - t1 - compile_s, 0.0), 3), "setup_s": round(t1 - t0, 3),
                "transfer_s": round(end - t2, 3)}
