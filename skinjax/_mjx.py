"""Lazy, quiet import of MJX (its optional Warp probe prints to stdout, which would corrupt --json)."""
from __future__ import annotations

import contextlib
import functools
import io


@functools.cache
def mjx():
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco import mjx as _mjx
    return _mjx
