"""Writing results: atomic, with the user's umask, and every output path checked before any work.

A result file is written to a temporary file beside it and renamed into place, so a reader (or a
killed run) sees the old file or the new one, never half of one. ``tempfile.mkstemp`` creates its
file mode 0600; the rename would keep that private mode, so the file gets the mode a plain
``open(path, "w")`` would have given it (0666 less the umask) before it is renamed.
"""
from __future__ import annotations

import os
import pathlib
import tempfile
from collections.abc import Callable, Sequence

from skinjax.errors import InputError


def _umask() -> int:
    # reading the umask means setting it; read it once per write (a process may change it)
    old = os.umask(0o022)
    os.umask(old)
    return old


def atomic_write(path: pathlib.Path, write: Callable[[str], object]) -> None:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it into place."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_parquet(df, path: pathlib.Path, metadata: dict[str, str] | None = None) -> None:
    """``metadata``: key-value pairs added to the file's schema (read back from its footer alone)."""
    if not metadata:
        atomic_write(path, lambda tmp: df.to_parquet(tmp, index=False))
        return
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pandas(df, preserve_index=False)
    table = table.replace_schema_metadata({**(table.schema.metadata or {}),
                                           **{k.encode(): v.encode() for k, v in metadata.items()}})
    atomic_write(path, lambda tmp: pq.write_table(table, tmp))


def atomic_write_csv(df, path: pathlib.Path, **kw) -> None:
    atomic_write(path, lambda tmp: df.to_csv(tmp, index=False, **kw))


def atomic_write_text(text: str, path: pathlib.Path) -> None:
    atomic_write(path, lambda tmp: pathlib.Path(tmp).write_text(text))


def atomic_write_bytes(data: bytes, path: pathlib.Path) -> None:
    atomic_write(path, lambda tmp: pathlib.Path(tmp).write_bytes(data))


def _existing_ancestor(p: pathlib.Path) -> pathlib.Path:
    p = p.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_dir(path, field: str) -> pathlib.Path:
    """A directory results can go to, checked without creating anything: it is a directory or can
    be made one (its nearest existing ancestor is a writable directory)."""
    p = pathlib.Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(field, f"{str(p)!r} exists and is not a directory")
    anc = _existing_ancestor(p)
    if not anc.is_dir():
        raise InputError(field, f"{str(anc)!r} is not a directory")
    try:  # a file made and removed: permissions alone miss read-only and virtual file systems (/proc)
        fd, tmp = tempfile.mkstemp(dir=anc, prefix=".skinjax-write-test.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise InputError(field, f"cannot write to {str(anc)!r} ({e.strerror or e})") from None
    return p


def check_file(path, field: str, suffixes: Sequence[str]) -> pathlib.Path:
    """An output file, checked before any work: a known suffix, not a directory (nor named like one),
    in a directory that exists or can be made."""
    text = str(path)
    p = pathlib.Path(text)
    if text.endswith(("/", os.sep)) or p.is_dir():
        raise InputError(field, f"{text!r} is a directory; name a file ({' or '.join(suffixes)})")
    if p.suffix.lower() not in suffixes:
        raise InputError(field, f"write {' or '.join(suffixes)} (got {p.name!r})")
    if p.exists() and not os.access(p, os.W_OK):
        raise InputError(field, f"cannot overwrite {text!r} (permission denied)")
    check_dir(p.parent if str(p.parent) else pathlib.Path("."), field)
    return p
