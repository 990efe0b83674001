"""The same floats from a CPU run on every x86-64 machine with AVX2 (docs/method.md §11.1).

XLA:CPU compiles for the host: on an AVX-512 machine it picks other instructions and kernels than
on an AVX2 one, and runs matrix products through kernels chosen at run time (YNNPACK) and split
over as many threads as there are cores. Each changes float32 results in the last bits, and a
contact simulation turns last bits into 0.5 % of peak force. Measured with ``bench/repro_probe.py``
on an AMD EPYC (AVX2) and an Intel Xeon (AVX-512, AMX), same library versions: with these flags
the paper's peak forces, reaction and task times are bit-identical on both, and the policies'
force and mass estimates differ by at most 4e-7 relative (a few float32 ulps); without them 90 %
of peak forces differ. They affect XLA:CPU only (not a GPU, not MuJoCo C) and must be in
``XLA_FLAGS`` before JAX starts its CPU backend, so they are set on import.
``SKINJAX_PORTABLE_CPU=0`` keeps the host's own code; flags already in ``XLA_FLAGS`` win.
"""
from __future__ import annotations

import os
import platform

FLAGS = {
    "--xla_cpu_max_isa": "AVX2",  # no AVX-512 code where the host has it
    "--xla_cpu_experimental_ynn_fusion_type": "",  # dots by XLA's own kernels, not run-time-dispatched YNNPACK
    "--xla_cpu_multi_thread_eigen": "false",  # a product's sums in one order, whatever the core count
}


def apply(environ=os.environ) -> str:
    """Add ``FLAGS`` to ``XLA_FLAGS`` (those not already given) on x86-64; returns the flags."""
    flags = environ.get("XLA_FLAGS", "")
    if environ.get("SKINJAX_PORTABLE_CPU", "1") == "0" or platform.machine().lower() not in ("x86_64", "amd64"):
        return flags
    given = {f.split("=", 1)[0] for f in flags.split()}
    add = [f"{k}={v}" for k, v in FLAGS.items() if k not in given]
    if add:
        flags = " ".join([flags, *add]).strip()
        environ["XLA_FLAGS"] = flags
    return flags


apply()
