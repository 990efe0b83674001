"""Tasks as data: the TCP's waypoints, each segment with its speed and dwell (docs/method.md §2).

A task is a TOML file (or a ``[task]`` table of a robot description)::

    name = "pick_and_place"
    [[segment]]
    name = "+y"            # names a scenario phase: "+y:hand" (docs/method.md §3)
    move_m = [0.0, 0.60, 0.0]   # a straight line by this offset from where the last segment ended
    [[segment]]
    name = "down"
    to_m = [0.6, 0.2, 0.3]      # or to this point, world frame, m
    speed = 0.5            # fraction of the rollout's v_max_m_s (default 1)
    dwell_s = 0.5          # hold still this long at the end (default 0)
    contacts = false       # no contact scenario in this segment (default true)

The segments run in order from the robot's start pose. A relative move starts where the previous
one ended (within ``PHASE_END_M``), as the paper's task does; ``to_m`` is absolute. The
controller tracks the TCP's position and holds its orientation (``RobotDescription.tcp_orientation``);
a waypoint's orientation is not supported and is refused by name.
"""
from __future__ import annotations

import dataclasses
import math
import pathlib
from collections.abc import Mapping

import numpy as np

from skinjax.errors import InputError

PHASE_END_M = 0.0075  # a phase ends this close to its target (``rollout.task``)

TASKS_DIR = pathlib.Path(__file__).with_name("tasks")
SEGMENT_KEYS = {"name", "move_m", "to_m", "speed", "dwell_s", "contacts"}


def file_key(path: str | pathlib.Path) -> tuple[str, int, int]:
    """A file's version: (resolved path, mtime_ns, size); ``OSError`` where it cannot be stat'ed."""
    p = pathlib.Path(path).resolve()
    st = p.stat()
    return str(p), st.st_mtime_ns, st.st_size


_READ: dict[tuple, object] = {}  # (kind, file_key) -> the file's text or parsed TOML, one version each
_READ_MAX = 64


def _cached(kind: str, path: pathlib.Path, read):
    """``read(path)`` once per version of the file (``file_key``); read again once it changes. A
    file that cannot be stat'ed is read (its error is ``read``'s)."""
    try:
        key = (kind, file_key(path))
    except OSError:
        return read(path)
    if key not in _READ:
        value = read(path)
        try:
            same = key[1] == file_key(path)  # not changed while it was read: else not kept
        except OSError:
            same = False
        if not same:
            return value
        while len(_READ) >= _READ_MAX:
            _READ.pop(next(iter(_READ)))
        _READ[key] = value
    return _READ[key]


def read_text(path: str | pathlib.Path) -> str:
    """A text file (a robot's MJCF), read once per version of it (``file_key``)."""
    return _cached("text", pathlib.Path(path), lambda p: p.read_text())


def load_toml(path: str | pathlib.Path, field: str) -> dict:
    """A TOML file parsed (``_toml.load_path``: its errors named ``field``), read once per version
    of it (``file_key``); each caller gets its own copy."""
    import copy

    from skinjax._toml import load_path

    return copy.deepcopy(_cached("toml", pathlib.Path(path), lambda p: load_path(p, field)))


@dataclasses.dataclass(frozen=True)
class Segment:
    """One straight TCP line.

    Attributes:
      name: the phase's name; scenarios are ``name:part``.
      move_m: (3,) offset from where the previous segment ended, m; None with ``to_m``.
      to_m: (3,) absolute end point, world frame, m; None with ``move_m``.
      speed: fraction of the rollout's ``v_max_m_s``.
      dwell_s: time held at the end before the next segment, s.
      contacts: whether a contact scenario may be placed in this segment.
    """

    name: str
    move_m: tuple[float, float, float] | None = None
    to_m: tuple[float, float, float] | None = None
    speed: float = 1.0
    dwell_s: float = 0.0
    contacts: bool = True

    @property
    def absolute(self) -> bool:
        return self.to_m is not None


@dataclasses.dataclass(frozen=True)
class Task:
    """A sequence of segments (hashable: it is part of ``System``)."""

    name: str
    segments: tuple[Segment, ...]

    @property
    def n_phases(self) -> int:
        return len(self.segments)

    @property
    def scenario_phases(self) -> dict[str, int]:
        """Phase name -> index of the segments a contact may be placed in."""
        return {s.name: i for i, s in enumerate(self.segments) if s.contacts}

    def arrays(self) -> dict[str, np.ndarray]:
        """The segments as float32/bool arrays (static under jit): ``vec`` (K, 3) the move or the end
        point, ``direction`` (K, 3) the unit direction of a move (NaN for an absolute one), ``length_m``
        (K,) a move's length (NaN for an absolute one), ``absolute`` (K,), ``speed`` (K,), ``dwell_s`` (K,)."""
        vec = np.array([s.to_m if s.absolute else s.move_m for s in self.segments], np.float64)
        length = np.linalg.norm(vec, axis=1)
        absolute = np.array([s.absolute for s in self.segments])
        direction = np.where(absolute[:, None], np.nan, vec / np.where(length > 0, length, 1.0)[:, None])
        return dict(vec=vec.astype(np.float32), direction=direction.astype(np.float32),
                    length_m=np.where(absolute, np.nan, length).astype(np.float32), absolute=absolute,
                    speed=np.array([s.speed for s in self.segments], np.float32),
                    dwell_s=np.array([s.dwell_s for s in self.segments], np.float32))

    def nominal_lengths_m(self, start_tcp_m) -> np.ndarray:
        """(K,) each segment's length when every one ends exactly at its target, from ``start_tcp_m``."""
        p = np.asarray(start_tcp_m, float)
        out = []
        for s in self.segments:
            if s.absolute:
                end = np.asarray(s.to_m, float)
                out.append(float(np.linalg.norm(end - p)))
            else:  # the move's own length, not end - start (which rounds)
                end = p + np.asarray(s.move_m, float)
                out.append(float(np.linalg.norm(s.move_m)))
            p = end
        return np.asarray(out)


def _fail(field: str, reason: str):
    raise InputError(field, reason)


def _vec3(field: str, v) -> tuple[float, float, float]:
    if not (isinstance(v, (list, tuple)) and len(v) == 3
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v)):
        _fail(field, f"must be 3 finite numbers, m (got {v!r})")
    return tuple(float(x) for x in v)


def from_mapping(d: Mapping, field: str = "task") -> Task:
    """A task from plain data (a parsed TOML table); a wrong field raises ``InputError`` naming it."""
    if not isinstance(d, Mapping):
        _fail(field, "must be a table with [[segment]] entries")
    unknown = set(d) - {"name", "segment"}
    if unknown:
        _fail(f"{field}.{sorted(unknown)[0]}", "unknown key; a task has name and [[segment]] tables")
    segs = d.get("segment")
    if not isinstance(segs, list) or not segs:
        _fail(f"{field}.segment", "needs at least one [[segment]] table")
    out = []
    for i, s in enumerate(segs):
        f = f"{field}.segment[{i}]"
        if not isinstance(s, Mapping):
            _fail(f, "must be a table")
        if "orientation" in s or "quat" in s or "rpy" in s:
            _fail(f"{f}.orientation", "not supported: the controller tracks the TCP's position and holds "
                  "its orientation (docs/method.md §2)")
        bad = set(s) - SEGMENT_KEYS
        if bad:
            _fail(f"{f}.{sorted(bad)[0]}", f"unknown key; a segment has {', '.join(sorted(SEGMENT_KEYS))}")
        if ("move_m" in s) == ("to_m" in s):
            _fail(f, "needs exactly one of move_m (an offset) or to_m (a point)")
        move = _vec3(f"{f}.move_m", s["move_m"]) if "move_m" in s else None
        to = _vec3(f"{f}.to_m", s["to_m"]) if "to_m" in s else None
        if move is not None and not any(move):
            _fail(f"{f}.move_m", "must not be zero")
        name = s.get("name", f"s{i}")
        if not (isinstance(name, str) and name and ":" not in name and "," not in name):
            _fail(f"{f}.name", f"must be a non-empty name without ':' or ',' (got {name!r})")
        speed, dwell, contacts = s.get("speed", 1.0), s.get("dwell_s", 0.0), s.get("contacts", True)
        if not (isinstance(speed, (int, float)) and not isinstance(speed, bool) and math.isfinite(speed)
                and 0 < speed <= 1):
            _fail(f"{f}.speed", f"must be a fraction of v_max_m_s in (0, 1] (got {speed!r})")
        if not (isinstance(dwell, (int, float)) and not isinstance(dwell, bool) and math.isfinite(dwell)
                and 0 <= dwell <= 60):
            _fail(f"{f}.dwell_s", f"must be in [0, 60] s (got {dwell!r})")
        if not isinstance(contacts, bool):
            _fail(f"{f}.contacts", "must be true or false")
        out.append(Segment(name, move, to, float(speed), float(dwell), contacts))
    names = [s.name for s in out]
    if len(set(names)) != len(names):
        _fail(f"{field}.segment", "two segments have the same name")
    name = d.get("name", "task")
    if not isinstance(name, str):
        _fail(f"{field}.name", "must be a string")
    return Task(name, tuple(out))


def load_file(path: str | pathlib.Path, field: str = "task") -> Task:
    """A task from a TOML file (``from_mapping``), read once per version of the file (``load_toml``)."""
    return from_mapping(load_toml(path, field), field)


def get(task: str | pathlib.Path | Task) -> Task:
    """A task itself, a TOML file, or the name of a built-in task file in ``model/tasks/``."""
    if isinstance(task, Task):
        return task
    path = pathlib.Path(task)
    if path.suffix != ".toml":
        path = TASKS_DIR / f"{task}.toml"
        if not path.is_file():
            built_in = sorted(p.stem for p in TASKS_DIR.glob("*.toml"))
            _fail("task", f"unknown {str(task)!r}; choose one of {', '.join(built_in)} or a FILE.toml")
    return load_file(path)
