"""skinjax: how sensitive each pad of a robot's skin must be (docs/method.md)."""
from skinjax import _portable  # noqa: F401  (XLA:CPU's instruction set, set before JAX starts)
