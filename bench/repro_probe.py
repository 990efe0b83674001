"""Which layer makes two CPUs give different floats: hashes of each layer's output on fixed inputs.

Run it on two machines and compare the JSON (``python bench/repro_probe.py OUT.json``): a layer
whose hash differs is a source of cross-machine differences of ``skinjax reproduce``
(docs/method.md §11.1). Layers: the C library's libm (through ``math``), numpy's ufuncs, XLA:CPU in
float32 and float64 (elementwise, dot products, a solve), MuJoCo C stepping the UR10e, and one
skinjax rollout on the C backend.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import struct
import sys


def h(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()[:16]


def main(out: str, xla_only: bool = False) -> None:
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    x = np.linspace(-7.0, 7.0, 100_003)
    res = {}
    res["libm"] = h(b"".join(struct.pack("<3d", math.sin(v), math.exp(v / 3), math.atan2(v, 1.3)) for v in x))
    res["numpy_f64"] = h(np.concatenate([np.sin(x), np.exp(x / 3), np.arctan2(x, 1.3), np.sqrt(np.abs(x))]).tobytes())
    x32 = x.astype(np.float32)
    res["numpy_f32"] = h(np.concatenate([np.sin(x32), np.exp(x32 / 3), np.sqrt(np.abs(x32))]).tobytes())

    layers = {
        "elementwise": lambda a, m: jnp.concatenate([jnp.sin(a), jnp.exp(a / 3), jnp.tanh(a), jnp.arctan2(a, 1.3),
                                                     jnp.sqrt(jnp.abs(a))]),
        "dot": lambda a, m: (m @ m.T).ravel(),
        "batched_dot": lambda a, m: jnp.einsum("bij,bjk->bik", m.reshape(100, 6, 6), m.reshape(100, 6, 6)).ravel(),
        "solve": lambda a, m: jnp.linalg.solve(m[:, :6] @ m[:, :6].T + 6 * jnp.eye(6), m[:, 6:12]).ravel(),
        "reduce": lambda a, m: jnp.sum(a.reshape(-1, 1) * a[:1000], axis=0),
    }
    rng = np.random.default_rng(0)
    m = rng.standard_normal((6, 600))
    with jax.default_device(jax.devices("cpu")[0]):
        for name, f in layers.items():
            res[f"xla_f32_{name}"] = h(np.asarray(jax.jit(f)(x32, m.astype(np.float32))).tobytes())
            with jax.enable_x64(True):
                res[f"xla_f64_{name}"] = h(np.asarray(jax.jit(f)(x, m)).tobytes())

    if xla_only:  # the quick form: the XLA layers alone
        print(json.dumps(res))
        return
    from skinjax import params as P, system
    from skinjax.rollout import SimConfig

    s = system.build(SimConfig())
    mm, d = s.model, mujoco.MjData(s.model)
    d.qpos[s.meta.joint_qpos_adr] = s.robot.start_pose_rad
    qs = []
    for i in range(4000):
        d.ctrl[: s.robot.n_joints] = 0.3 * np.sin(0.01 * i + np.arange(s.robot.n_joints))
        mujoco.mj_step(mm, d)
        qs.append(d.qpos.copy())
    res["mujoco_step"] = h(np.stack(qs).tobytes())

    from skinjax import backends

    df = P.grid(policy="effective_mass", reaction="stop", scenario="-x:lower", rep=[0, 1])
    r = backends.run_mujoco(P.to_params(df, SimConfig()), SimConfig())
    import skinjax.rollout as R

    rows = R.results(r.state, P.to_params(df, SimConfig()))
    res["rollout_c"] = h(b"".join(np.asarray(rows[k]).astype(np.float64).tobytes() for k in sorted(rows)))
    res["peak_force_n"] = [float(v) for v in np.asarray(rows["peak_force_n"])]
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?")
    res["machine"] = dict(cpu=cpu, python=sys.version.split()[0], glibc=" ".join(platform.libc_ver()),
                          jax=jax.__version__, numpy=np.__version__, mujoco=mujoco.__version__,
                          xla_flags=os.environ.get("XLA_FLAGS", ""),
                          npy_disabled=os.environ.get("NPY_DISABLE_CPU_FEATURES", ""))
    with open(out, "w") as f:
        json.dump(res, f, indent=1)
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "repro_probe.json", "--xla-only" in sys.argv)
