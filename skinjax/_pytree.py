"""Typed dataclass pytrees (the MJX / Brax pattern) without extra dependencies."""
from __future__ import annotations

import dataclasses

import jax


def pytree_dataclass(cls=None, *, static: tuple[str, ...] = ()):
    """Frozen dataclass registered as a JAX pytree; fields in ``static`` are treated as metadata."""

    def wrap(c):
        c = dataclasses.dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        return jax.tree_util.register_dataclass(
            c, data_fields=[n for n in names if n not in static], meta_fields=[n for n in names if n in static]
        )

    return wrap(cls) if cls is not None else wrap

