import os
import pathlib

import pytest

# One persistent compilation cache for the whole suite keeps repeated jit compiles cheap.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(pathlib.Path(__file__).resolve().parents[1] / ".jax_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")

import numpy as np


@pytest.fixture(scope="session")
def model():
    from skinjax.model import load_model

    return load_model()


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(1234)
