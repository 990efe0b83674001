"""Physics backends behind one registry. Both run the same ``rollout.step`` (controller, skin,
policies) in JAX; ``common`` holds what they must do alike (sensor reduction, spawn/park).

* ``mujoco`` (``mujoco_c.run``): MuJoCo C physics on all CPU cores through ``mujoco.rollout``;
  the CPU default.
* ``mjx`` (``mjx.run``): everything in one jitted ``lax.scan`` over ticks with ``vmap`` over
  rollouts; swept model fields batched through an ``in_axes`` tree. The GPU default.

Options are per backend, a frozen dataclass each (``OPTIONS``: ``mujoco_c.MujocoOptions``,
``mjx.MjxOptions``), made and checked once in ``run``; one a backend does not take is an error.
Both schedule their slots through one ``scheduler``.
"""
from __future__ import annotations

import dataclasses
import functools
import os

import jax

from skinjax.backends import mjx, mujoco_c
from skinjax.backends.mjx import MjxOptions
from skinjax.backends.mujoco_c import MujocoOptions
from skinjax.backends.result import Result
from skinjax.errors import InputError
from skinjax.rollout import RolloutParams, SimConfig

REGISTRY = {"mujoco": mujoco_c.run, "mjx": mjx.run}
OPTIONS = {"mujoco": MujocoOptions, "mjx": MjxOptions}
CHECKS = OPTIONS  # CHECKS[backend](**given) checks a run's options before it runs (an InputError)


def enable_compile_cache() -> str | None:
    """A persistent JAX compilation cache (the user's cache directory), so a second run of the same
    sweep does not compile again. ``SKINJAX_COMPILE_CACHE=0`` turns it off; ``JAX_COMPILATION_CACHE_DIR``
    (or an already configured cache) wins. Returns the directory in use."""
    if os.environ.get("SKINJAX_COMPILE_CACHE", "1") == "0":
        return None
    current = jax.config.jax_compilation_cache_dir
    ours = not current
    if ours:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        current = os.path.join(base, "skinjax", "jax")
    try:  # an unwritable cache (no HOME, a read-only one) is said once here, not warned at every compile
        import tempfile

        os.makedirs(current, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=current, prefix=".skinjax-write-test.")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        import sys

        print(f"skinjax: note: the JAX compile cache is off ({current}: {e.strerror or e}); every run compiles "
              "again; set XDG_CACHE_HOME or JAX_COMPILATION_CACHE_DIR to a writable directory to keep it",
              file=sys.stderr)
        os.environ["SKINJAX_COMPILE_CACHE"] = "0"  # worker processes inherit it: said once
        if not ours:
            jax.config.update("jax_compilation_cache_dir", None)
        return None
    if ours:
        jax.config.update("jax_compilation_cache_dir", current)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return current


enable_compile_cache()
BACKENDS = tuple(REGISTRY)


def default_backend() -> str:
    return "mjx" if any(d.platform == "gpu" for d in jax.devices()) else "mujoco"


def default_stepping(backend: str, given: dict | None = None) -> str:
    """The stepping a sweep, ``verify`` and ``optimize`` run when none is asked for: ``"adaptive"``
    (docs/method.md §12.1; validated there and 2.4-3x faster) wherever the backend's options with
    ``given`` take it, else ``"uniform"`` (MJX-Warp, a solver cap, lock-step). ``reproduce`` keeps
    uniform: its tables are compared bit for bit with the committed ones."""
    try:
        OPTIONS[backend](**{**(given or {}), "stepping": "adaptive"})
    except InputError as e:
        if e.field == "stepping":
            return "uniform"
        raise
    return "adaptive"


def options(backend: str) -> tuple[str, ...]:
    """The options ``backend`` takes (its options dataclass's fields)."""
    return tuple(f.name for f in dataclasses.fields(OPTIONS[backend]))


def make_options(backend: str, opts: dict) -> MujocoOptions | MjxOptions:
    """``backend``'s options from keywords, checked (``InputError`` for one it does not take or a bad value)."""
    unknown = sorted(set(opts) - set(options(backend)))
    if unknown:
        takes = ", ".join(options(backend))
        raise InputError("backend", f"{backend} takes no option {unknown[0]!r} (it takes {takes})")
    return OPTIONS[backend](**opts)


def run(params: RolloutParams, cfg: SimConfig = SimConfig(), backend: str | None = None, **opts) -> Result:
    """Run a batch of rollouts on ``backend`` (default: MJX with a GPU, else MuJoCo C)."""
    backend = backend or default_backend()
    if backend not in REGISTRY:
        raise InputError("backend", f"unknown {backend!r}; choose one of {', '.join(BACKENDS)}")
    return REGISTRY[backend](params, cfg, make_options(backend, opts))


run_mujoco = functools.partial(run, backend="mujoco")
run_mjx = functools.partial(run, backend="mjx")

__all__ = ["BACKENDS", "OPTIONS", "REGISTRY", "MjxOptions", "MujocoOptions", "Result", "default_backend",
           "make_options", "options", "run", "run_mjx", "run_mujoco"]
