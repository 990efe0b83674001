"""Writing results: atomic, with the user's umask, checksummed, and every output path checked before any work.

A result file is written to a temporary file beside it and renamed into place, so a reader (or a
killed run) sees the old file or the new one, never half of one. ``tempfile.mkstemp`` creates its
file mode 0600; the rename would keep that private mode, so the file gets the mode a plain
``open(path, "w")`` would have given it (0666 less the umask) before it is renamed. A temporary
file's name says whose it is (``.NAME.PID@HOST.XXXXXXXX.tmp``): one a killed writer left is removed
by the next reader or resume (``remove_stale_temps``), one a live writer holds never is.

A parquet file is written with page checksums (a CRC per data page, verified on read) and with a
digest of its rows in its key-value metadata (``ROWS_KEY``, ``rows_digest``): ``read_parquet``
refuses a file whose pages or rows are not what was written (``Damaged``), so a changed byte can
never change an answer unseen (docs/method.md §16.3).
"""
from __future__ import annotations

import errno
import hashlib
import os
import pathlib
import re
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Sequence

from skinjax.errors import InputError

ROWS_KEY = "skinjax_rows_sha256"  # a parquet file's metadata: the digest of its rows (``rows_digest``)


class Damaged(Exception):
    """A file whose bytes no longer hold what was written (a page checksum or the rows' digest fails)."""


def _umask() -> int:
    # reading the umask means setting it; read it once per write (a process may change it)
    old = os.umask(0o022)
    os.umask(old)
    return old


def host() -> str:
    """This machine's name as a temporary file or lock names it (letters, digits and dashes)."""
    return re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname())[:63] or "host"


def owner_tag() -> str:
    """``PID@HOST``: whose a temporary file or scratch directory is (``pid_alive``)."""
    return f"{os.getpid()}@{host()}"


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (another user's counts: it may not be signalled)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_OWNED = re.compile(r"\.(?P<pid>\d+)@(?P<host>[A-Za-z0-9-]+)\.[^.]+\.tmp$")
LEGACY_TEMP_AGE_S = 3600  # a temporary file of an older skinjax (no owner in its name): removed when this old


def stale(name: str, mtime: float | None = None) -> bool:
    """Whether a temporary file or scratch directory named ``name`` was left by a writer now gone:
    its owner (``owner_tag``) is a process of this machine that no longer runs. One of another
    machine (a shared file system) is never stale here; one of an older skinjax, without an owner,
    is once it is ``LEGACY_TEMP_AGE_S`` old."""
    m = _OWNED.search(name) or re.search(r"-(?P<pid>\d+)@(?P<host>[A-Za-z0-9-]+)-", name)
    if m is None:
        return mtime is not None and time.time() - mtime > LEGACY_TEMP_AGE_S
    return m["host"] == host() and not pid_alive(int(m["pid"]))


def remove_stale_temps(*dirs: pathlib.Path) -> list[pathlib.Path]:
    """Remove the temporary files (``.*.tmp``) that killed writers left in ``dirs`` (``stale``);
    returns those removed."""
    gone = []
    for d in dirs:
        d = pathlib.Path(d)
        if not d.is_dir():
            continue
        for p in sorted(d.glob(".*.tmp")):
            try:
                if p.is_file() and stale(p.name, p.stat().st_mtime):
                    p.unlink()
                    gone.append(p)
            except OSError:  # gone meanwhile, or not ours to remove: left as it is
                pass
    return gone


def _named(e: OSError, path: pathlib.Path) -> OSError:
    """``e`` naming the result file it failed on (pyarrow's and matplotlib's errors name none, or
    the temporary file): a full disk is reported as that file's failure."""
    if e.filename is not None and not str(e.filename).endswith(".tmp"):
        return e
    reason = e.strerror or " ".join(str(e).split()) or type(e).__name__
    if e.errno is None and "No space left on device" in reason:
        code, reason = errno.ENOSPC, os.strerror(errno.ENOSPC)
    else:
        code = e.errno
    return OSError(code, reason, str(path))


def atomic_write(path: pathlib.Path, write: Callable[[str], object], exclusive: bool = False) -> None:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it into place.
    ``exclusive``: only if ``path`` does not exist yet (``FileExistsError`` otherwise, checked and
    created in one step: two writers racing to create it cannot both succeed). An ``OSError``
    (a full disk) names ``path``. A figure: ``atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))``
    (the temporary file's suffix is ``.tmp``: name the format)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.{owner_tag()}.", suffix=".tmp")
    os.close(fd)
    try:
        try:
            write(tmp)
            os.chmod(tmp, 0o666 & ~_umask())
            if exclusive:
                _link_or_fail(tmp, path)
            else:
                os.replace(tmp, path)
        except FileExistsError:
            raise
        except OSError as e:
            raise _named(e, path) from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _link_or_fail(tmp: str, path: pathlib.Path) -> None:
    try:
        os.link(tmp, path)  # fails if path exists: the check and the creation are one step
    except FileExistsError:
        raise
    except OSError as e:  # a file system without hard links: the next best, a check then a rename
        if e.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
            raise
        if path.exists():
            raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), str(path)) from None
        os.replace(tmp, path)


def _column_bytes(col):
    """Canonical bytes of one column: its kind, its nulls and its values as buffers (zero-copy where
    the values are fixed-width and have no nulls). What was written and what is read back give the
    same bytes, whatever their chunking or buffer padding."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.compute as pc

    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if pa.types.is_dictionary(arr.type):
        arr = arr.dictionary_decode()
    t = arr.type
    nulls = b"" if arr.null_count == 0 else np.packbits(arr.is_null().to_numpy(zero_copy_only=False)).tobytes()
    if pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_binary(t) or pa.types.is_large_binary(t):
        kind = "text" if pa.types.is_string(t) or pa.types.is_large_string(t) else "bytes"
        arr = pc.fill_null(arr.cast(pa.large_binary()), b"") if arr.null_count else arr.cast(pa.large_binary())
        if len(arr) == 0:
            return kind, nulls, []
        offs = np.frombuffer(arr.buffers()[1], dtype=np.int64, count=len(arr) + 1, offset=8 * arr.offset)
        data = arr.buffers()[2]
        body = memoryview(data)[offs[0]:offs[-1]] if data is not None else b""
        return kind, nulls, [memoryview(offs - offs[0] if offs[0] else offs).cast("B"), body]
    if pa.types.is_boolean(t):
        return str(t), nulls, [arr.fill_null(False).to_numpy(zero_copy_only=False).tobytes()]
    if pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_temporal(t):
        if arr.null_count:
            arr = pc.fill_null(arr, pa.scalar(0).cast(t))
        w = t.bit_width // 8
        return str(t), nulls, [memoryview(arr.buffers()[1])[w * arr.offset:w * (arr.offset + len(arr))]]
    return str(t), nulls, [repr(arr.to_pylist()).encode()]


def _put(h, b) -> None:
    h.update(len(b).to_bytes(8, "little"))
    h.update(b)


def _column_sha(kind: str, nulls: bytes, values: list) -> bytes:
    """One column's sha256 (run in a thread: hashlib lets go of the GIL on large buffers)."""
    h = hashlib.sha256()
    _put(h, kind.encode())
    _put(h, nulls)
    for v in values:
        _put(h, v)
    return h.digest()


_POOL = []  # one thread pool, made on first use, hashing columns side by side


def _digest(n_rows: int, metadata: dict | None, columns) -> str:
    """sha256 over the row count, the pandas metadata and, per column in order, its name and the
    sha256 of its bytes (``_column_bytes``), the columns hashed on up to 4 threads, 8 in flight."""
    import collections
    from concurrent.futures import ThreadPoolExecutor

    if not _POOL:
        _POOL.append(ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1), thread_name_prefix="skinjax-digest"))
    h = hashlib.sha256(b"skinjax rows v2\0")
    _put(h, str(n_rows).encode())
    _put(h, (metadata or {}).get(b"pandas", b""))
    pending = collections.deque()

    def drain(n: int) -> None:
        while len(pending) > n:
            name, fut = pending.popleft()
            _put(h, name.encode())
            h.update(fut.result())

    for name, col in columns:
        pending.append((name, _POOL[0].submit(_column_sha, *_column_bytes(col))))
        drain(8)  # a few columns' bytes held at a time, not the table's again
    drain(0)
    return h.hexdigest()


def rows_digest(table) -> str:
    """sha256 of a table's rows: its row count, each column's name, kind, nulls and values, and the
    pandas metadata that rebuilds its frame (index, dtypes). A file's digest (``ROWS_KEY``) is of the
    table written; ``read_parquet`` compares it with the table read."""
    return _digest(table.num_rows, table.schema.metadata, zip(table.column_names, table.columns))


def parquet_table(df, metadata: dict[str, str] | None = None):
    """A frame (or an arrow table) as the table ``atomic_write_parquet`` writes: its metadata plus
    ``metadata`` and the digest of its rows (``ROWS_KEY``)."""
    import pyarrow as pa

    table = df if isinstance(df, pa.Table) else pa.Table.from_pandas(df, preserve_index=False)
    meta = {k: v for k, v in (table.schema.metadata or {}).items() if k != ROWS_KEY.encode()}
    meta.update({k.encode(): v.encode() for k, v in (metadata or {}).items()})
    table = table.replace_schema_metadata(meta)
    return table.replace_schema_metadata({**meta, ROWS_KEY.encode(): rows_digest(table).encode()})


def atomic_write_parquet(df, path: pathlib.Path, metadata: dict[str, str] | None = None,
                         exclusive: bool = False) -> None:
    """A frame (or an arrow table) as parquet with page checksums and the digest of its rows
    (``parquet_table``), atomically. ``metadata``: key-value pairs added to the file's schema (read
    back from its footer alone). ``exclusive``: see ``atomic_write``."""
    import pyarrow.parquet as pq

    table = parquet_table(df, metadata)
    atomic_write(path, lambda tmp: pq.write_table(table, tmp, write_page_checksum=True), exclusive=exclusive)


def read_parquet_table(path, columns: list[str] | None = None):
    """A parquet file as an arrow table, every page's checksum verified (where it was written with
    them) and, reading all its columns, its rows against their digest (where it has one): ``Damaged``
    where either fails. A file without a digest (another writer, an older skinjax) is read as it is."""
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path, columns=columns, page_checksum_verification=True)
    except OSError as e:
        if "checksum" in str(e).lower() or "crc" in str(e).lower():
            raise Damaged(f"a page checksum fails: {' '.join(str(e).split())}") from None
        raise
    want = (table.schema.metadata or {}).get(ROWS_KEY.encode())
    if columns is None and want is not None:
        meta = {k: v for k, v in table.schema.metadata.items() if k != ROWS_KEY.encode()}
        if rows_digest(table.replace_schema_metadata(meta)) != want.decode(errors="replace"):
            raise Damaged("its rows do not match the digest they were written with")
    return table


def read_parquet(path, columns: list[str] | None = None):
    """``read_parquet_table`` as a pandas frame (what ``pandas.read_parquet`` gives)."""
    return read_parquet_table(path, columns).to_pandas()


def verify_parquet(path) -> bool:
    """Read a whole parquet file through, a column at a time (its memory one column's), every page's
    checksum and its rows' digest verified as ``read_parquet_table`` does: True where it has a digest
    (it matched), False where it has none (only its page checksums, if any, were checked). A damaged
    file raises (``Damaged``, or pyarrow's error for one that cannot be read)."""
    import pyarrow.parquet as pq

    f = pq.ParquetFile(path, page_checksum_verification=True)
    meta = f.schema_arrow.metadata or {}
    names = f.schema_arrow.names

    def columns():
        for name in names:
            try:
                t = f.read(columns=[name])
            except OSError as e:
                if "checksum" in str(e).lower() or "crc" in str(e).lower():
                    raise Damaged(f"a page checksum fails: {' '.join(str(e).split())}") from None
                raise
            yield name, t.column(0)

    if ROWS_KEY.encode() not in meta:
        for _ in columns():
            pass
        return False
    if _digest(f.metadata.num_rows, meta, columns()) != meta[ROWS_KEY.encode()].decode(errors="replace"):
        raise Damaged("its rows do not match the digest they were written with")
    return True


def scratch_dir(prefix: str) -> str:
    """A private directory in the temporary directory, named by its owner (``PREFIX-PID@HOST-XXXX``),
    after removing those of ``prefix`` that owners now gone left (``stale``; a process killed by a
    signal cleans up nothing)."""
    base = tempfile.gettempdir()
    try:
        for p in pathlib.Path(base).glob(f"{prefix}-*"):
            if p.is_dir() and stale(p.name):
                shutil.rmtree(p, ignore_errors=True)
    except OSError:
        pass
    return tempfile.mkdtemp(prefix=f"{prefix}-{owner_tag()}-", dir=base)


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
