"""Physics backends behind one registry. Both run the same ``rollout.step`` (controller, skin,
policies) in JAX; ``common`` holds what they must do alike (sensor reduction, spawn/park).

* ``mujoco`` (``mujoco_c.run``): MuJoCo C physics on all CPU cores through ``mujoco.rollout``;
  the CPU default.
* ``mjx`` (``mjx.run``): everything in one jitted ``lax.scan`` over ticks with ``vmap`` over
  rollouts; swept model fields batched through an ``in_axes`` tree. The GPU default.

A backend is one ``Backend`` entry (``register``; ``get`` names an unknown one, the one place that
does): its ``run``, its options class (a frozen dataclass: ``mujoco_c.MujocoOptions``,
``mjx.MjxOptions``, made and checked once in ``run``; one a backend does not take is an error), its
chunk and slot defaults, the options that change its physics (a run's hash holds them), its rate
for ``sweep --dry-run`` and the command-line flags of its options (``Flag``: the CLI adds every
registered entry's). Sweeps, paper and the CLI ask the entry, never a backend's name. Both
schedule their slots through one ``scheduler``.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
import pathlib
from collections.abc import Callable

import jax

from skinjax.backends import mjx, mujoco_c
from skinjax.backends.mjx import MjxOptions
from skinjax.backends.mujoco_c import MujocoOptions
from skinjax.backends.result import Result
from skinjax.errors import InputError
from skinjax.rollout import RolloutParams, SimConfig


@dataclasses.dataclass(frozen=True)
class Flag:
    """The command-line flag of one backend option: ``--OPTION`` (its underscores as dashes), default
    None (not given: the backend's own), on each command of ``helps`` with its help there.

    Attributes:
        option: the field of the backend's ``Options`` it sets.
        helps: (command, help) pairs: the commands that take it (``sweep``, ``verify``, ``optimize``).
        type: argparse's ``type`` (None: the text itself).
    """

    option: str
    helps: tuple[tuple[str, str], ...]
    type: Callable[[str], object] | None = None

    @property
    def flag(self) -> str:
        return "--" + self.option.replace("_", "-")

    def help(self, command: str) -> str | None:
        """Its help on ``command``; None: ``command`` does not take it."""
        return dict(self.helps).get(command)


@dataclasses.dataclass(frozen=True)
class Backend:
    """One backend: what a run, a sweep, ``reproduce`` and the CLI need to know of it.

    Attributes:
        name: what ``--backend`` and a run's grid call it.
        run: ``run(params, cfg, options) -> Result``, ``options`` an ``Options`` made and checked.
        Options: its options, a frozen dataclass checked when made (``InputError``).
        sweep_chunk: rows per resumable sweep chunk (``sweep.run``'s default).
        whole_grid: ``reproduce`` and ``study`` run their grid as one chunk (else their CPU chunk).
        frame_options: ``frame_options(n_rows, options, shape_rows) -> dict``: the options a frame
            of ``n_rows`` runs with unless given (``runner.run_frame``: its slots, its devices);
            ``shape_rows`` (None: ``n_rows``): the rows its compiled shapes are sized for (a sweep's
            full chunk), which a backend may pad a shorter frame to.
        physics: ``physics(options, cfg) -> dict``: the given options that change the rollouts'
            numbers, its defaults dropped (giving a default is the same run); a run's hash holds them.
        rate: ``rate() -> float``: physics steps per second on this machine, for ``sweep --dry-run``.
        flags: the command-line flags of its options (``Flag``); one that another entry has too
            (``--stepping``) is the same flag, the first registered entry's.
        default_on: the JAX platform on which a command without ``--backend`` runs it ("gpu" wins
            over "cpu" where a GPU is present; ``default_backend``).
        check_options: ``check_options(given)``: the options a sweep was given (None values dropped),
            checked against this machine before anything is written (``InputError`` naming the
            option; MuJoCo C: ``workers`` at most the cores this process may use); ``Options``
            checks the values themselves.
    """

    name: str
    run: Callable[[RolloutParams, SimConfig, object], Result]
    Options: type
    sweep_chunk: int
    whole_grid: bool
    frame_options: Callable[[int, dict, int | None], dict]
    physics: Callable[[dict, SimConfig], dict]
    rate: Callable[[dict], float]  # physics steps/s for --dry-run with these options (stepping among them)
    flags: tuple[Flag, ...] = ()
    check_options: Callable[[dict], None] = lambda given: None
    default_on: str | None = None  # the JAX platform ("cpu", "gpu") on which it is the default backend


_REGISTRY: dict[str, Backend] = {}


def register(backend: Backend) -> Backend:
    """Add ``backend`` (or replace the one of its name); returns it."""
    _REGISTRY[backend.name] = backend
    return backend


def unregister(name: str) -> None:
    del _REGISTRY[name]


def names() -> tuple[str, ...]:
    return tuple(_REGISTRY)


def get(name: str | None, field: str = "--backend") -> Backend:
    """The entry of ``name`` (None: this machine's default); an unknown one is an ``InputError``."""
    name = name or default_backend()
    if name not in _REGISTRY:
        raise InputError(field, f"unknown {name!r}; choose one of {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def flags(command: str) -> tuple[Flag, ...]:
    """The flags ``command`` takes, of every registered entry, in registry order, each option once
    (the first entry's flag)."""
    out: dict[str, Flag] = {}
    for b in _REGISTRY.values():
        for f in b.flags:
            if f.help(command) is not None:
                out.setdefault(f.option, f)
    return tuple(out.values())


def _physics(names: tuple[str, ...], defaults: Callable[[SimConfig, tuple[str, ...]], dict]):
    """A ``Backend.physics``: the options in ``names`` given, less those equal to ``defaults(cfg)``
    (called only when one of its keys is given: the solver caps compile the model)."""
    def physics(options: dict | None, cfg: SimConfig) -> dict:
        phys = {k: v for k, v in sorted((options or {}).items()) if k in names and v is not None}
        if phys:
            for k, v in defaults(cfg, tuple(phys)).items():
                if phys.get(k) == v:
                    del phys[k]
        return phys
    return physics


def _bench_rate(platform: str, key: str, fallback: float, per_core: bool, gain: tuple[str, str] | None = None,
                options: dict | None = None) -> float:
    """physics steps/s measured by bench/sweep.py (results/bench/sweep.json, scaled to this machine's
    cores where ``per_core``), else ``fallback``; with adaptive stepping in ``options``, times the
    gain over uniform that ``gain`` = (section, key) of the same file measured (1 where it has none)."""
    bench = pathlib.Path(__file__).resolve().parents[2] / "results" / "bench" / "sweep.json"
    cores = os.cpu_count() or 1
    try:
        doc = json.loads(bench.read_text())
    except (OSError, ValueError):
        return fallback
    try:
        row = doc[platform][key]
        rate = float(row["useful_env_steps_per_s"]) * (cores / row.get("nthread", cores) if per_core else 1)
    except (KeyError, ValueError, TypeError):
        rate = fallback
    if gain and (options or {}).get("stepping") == "adaptive":
        try:
            g = doc[gain[0]][gain[1]]
            rate *= max(1.0, float(sorted(g)[len(g) // 2] if isinstance(g, list) else g))  # a list: its runs
        except (KeyError, ValueError, TypeError):
            pass
    return rate


MJX_SWEEP_SLOTS = 32_768  # per device; bench/sweep.py measures this size
# phase-adaptive stepping: its contact pool costs about the same per tick whatever its size (latency-
# bound, docs/method.md §12.1), so it pays to spread it over more slots; a 262,144-row MJX chunk
# (its sweep_chunk) still gives each slot 4 rollouts. Memory is no limit: 16,384 slots peaked at 0.44 GB
ADAPTIVE_SWEEP_SLOTS = 65_536


def jax_device_count() -> int:
    return len(jax.local_devices())


def _mjx_frame_options(n_rows: int, options: dict, shape_rows: int | None = None) -> dict:
    # a quarter of the chunk's rows per slot set: each slot runs ~4 rollouts, so the chunk's end
    # (its slowest rollouts draining) is a small share of its time. A short chunk runs padded to the
    # full chunk's rows (``MjxOptions.table_rows``) on its slots: a run's last chunk compiles nothing new
    pad = (shape_rows or 0) > n_rows
    sized = shape_rows if pad else n_rows
    cap = ADAPTIVE_SWEEP_SLOTS if options.get("stepping") == "adaptive" else MJX_SWEEP_SLOTS
    opts = {"slots": max(1, min(cap, -(-sized // (4 * max(1, jax_device_count())))))}
    if pad:
        opts["table_rows"] = shape_rows
    if options.get("impl") == "warp":
        opts["devices"] = 1  # MJX-Warp runs on one device
    return opts


def _c_frame_options(n_rows: int, options: dict, shape_rows: int | None = None) -> dict:
    # the same quarter: with a slot per row the chunk's few slowest rollouts run alone for most of
    # its ticks (bench/sweep.py's workload: mean task 6 s, slowest 20 s)
    return {"slots": max(1, -(-n_rows // 4))}


def _mjx_defaults(cfg: SimConfig, given: tuple[str, ...]) -> dict:
    """MJX's default physics: MJX-JAX, uniform stepping, the model's solver caps."""
    out = {"impl": "jax", "stepping": "uniform"}
    if "solver_iterations" in given or "ls_iterations" in given:
        from skinjax import system

        opt = system.build(cfg).model.opt  # the run's model, compiled once (``prepare``, the backend)
        out |= {"solver_iterations": opt.iterations, "ls_iterations": opt.ls_iterations}
    return out


STEPPING = Flag("stepping", (
    ("sweep", "adaptive (default: a contact-free 2 ms step while no body part is present; on MJX two slot pools; "
              "docs/method.md §12.1) | uniform (every tick at 0.5 ms; the default where the backend's options "
              "exclude adaptive, e.g. --impl warp). A resume keeps the run's own"),
    ("verify", "adaptive (default) | uniform (docs/method.md §12.1)"),
    ("optimize", "adaptive (default) | uniform (docs/method.md §12.1); a resume keeps the run's own")))
MUJOCO_FLAGS = (
    Flag("workers", (("sweep", "MuJoCo C: worker processes, each with its share of the cores, at most the cores "
                               "(same rows; docs/method.md §11)"),
                     ("optimize", "MuJoCo C: worker processes")), int),
    STEPPING)
MJX_FLAGS = (
    Flag("impl", (("sweep", "MJX: jax (default) | warp (MJX-Warp physics, docs/method.md §11)"),)),
    Flag("solver_iterations", (("sweep", "MJX: Newton iteration cap (default the model's; docs/method.md §12)"),), int),
    Flag("ls_iterations", (("sweep", "MJX: line-search iteration cap"),), int),
    STEPPING)

# rows per resumable sweep chunk; a chunk is one backend call whose slots are a quarter of its rows, and
# MuJoCo C gains from more slots per controller call (examples/speed_region.toml on 2 cores, back
# to back: 211 s in chunks of 256 rows, 160 s in chunks of 1,024; docs/method.md §11)
MUJOCO = register(Backend(
    "mujoco", mujoco_c.run, MujocoOptions, sweep_chunk=1024, whole_grid=False, frame_options=_c_frame_options,
    physics=_physics(("stepping",), lambda cfg, given: {"stepping": "uniform"}),
    rate=lambda options: _bench_rate("cpu", "mujoco_c_backend", 7e4 * (os.cpu_count() or 1), per_core=True,
                                     gain=("cpu_stepping", "adaptive_over_uniform_rollouts_per_s"), options=options),
    flags=MUJOCO_FLAGS, check_options=mujoco_c.check_options, default_on="cpu"))
MJX = register(Backend(
    "mjx", mjx.run, MjxOptions, sweep_chunk=262_144, whole_grid=True, frame_options=_mjx_frame_options,
    physics=_physics(("impl", "solver_iterations", "ls_iterations", "stepping"), _mjx_defaults),
    rate=lambda options: _bench_rate("gpu", "refill_mjx", 2e6, per_core=False,
                                     gain=("gpu_mjx_stepping", "adaptive_over_uniform_sim_s_per_wall_s"),
                                     options=options),
    flags=MJX_FLAGS, default_on="gpu"))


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


def default_backend() -> str:
    """The backend a command without ``--backend`` runs: the entry that is the default on this
    machine's GPU if it has one, else the CPU's (``Backend.default_on``)."""
    platform = "gpu" if any(d.platform == "gpu" for d in jax.devices()) else "cpu"
    return next(b.name for b in _REGISTRY.values() if b.default_on == platform)


def backend_help() -> str:
    """``--backend``'s help: the registered entries, each with the platform it is the default on."""
    return " | ".join(f"{b.name} ({b.default_on.upper()} default)" if b.default_on else b.name
                      for b in _REGISTRY.values())


def default_stepping(backend: str, given: dict | None = None) -> str:
    """The stepping a sweep, ``verify`` and ``optimize`` run when none is asked for: ``"adaptive"``
    (docs/method.md §12.1; validated there and 2.4-3x faster) wherever the backend's options with
    ``given`` take it, else ``"uniform"`` (MJX-Warp, a solver cap, lock-step). ``reproduce`` keeps
    uniform: its tables are compared bit for bit with the committed ones."""
    try:
        get(backend).Options(**{**(given or {}), "stepping": "adaptive"})
    except InputError as e:
        if e.field == "stepping":
            return "uniform"
        raise
    return "adaptive"


def options(backend: str) -> tuple[str, ...]:
    """The options ``backend`` takes (its options dataclass's fields)."""
    return tuple(f.name for f in dataclasses.fields(get(backend).Options))


def make_options(backend: str, opts: dict) -> MujocoOptions | MjxOptions:
    """``backend``'s options from keywords, checked (``InputError`` for one it does not take or a bad value)."""
    unknown = sorted(set(opts) - set(options(backend)))
    if unknown:
        takes = ", ".join(options(backend))
        raise InputError("backend", f"{backend} takes no option {unknown[0]!r} (it takes {takes})")
    return get(backend).Options(**opts)


def run(params: RolloutParams, cfg: SimConfig = SimConfig(), backend: str | None = None, **opts) -> Result:
    """Run a batch of rollouts on ``backend`` (default: MJX with a GPU, else MuJoCo C)."""
    entry = get(backend, "backend")
    return entry.run(params, cfg, make_options(entry.name, opts))


run_mujoco = functools.partial(run, backend="mujoco")
run_mjx = functools.partial(run, backend="mjx")

__all__ = ["Backend", "Flag", "MjxOptions", "MujocoOptions", "Result", "default_backend", "flags", "get",
           "make_options", "names", "options", "register", "run", "run_mjx", "run_mujoco", "unregister"]
