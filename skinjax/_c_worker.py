"""A MuJoCo C backend worker process (``mujoco_c.run(..., workers=N)``).

Started as ``python -m skinjax._c_worker ARGS_PATH RESULT_PATH``, not through ``multiprocessing``:
its spawn start method re-runs the caller's ``__main__``, and a sweep script without a
``if __name__ == "__main__"`` guard would then start its sweep again in every worker. Protocol: the
arguments of ``mujoco_c.run`` (params, cfg and its ``MujocoOptions``) are pickled in ARGS_PATH;
stdout carries one line per finished rollout count; the result (``Records``, stage seconds) or the
``InputError`` is pickled to RESULT_PATH (an ``InputError`` exits 2, so the caller stops the other
workers at once). Anything else a library prints goes to stderr. A worker whose caller dies (even
by SIGKILL, which no ``finally`` sees) is killed with it: on Linux by the kernel
(``PR_SET_PDEATHSIG``), elsewhere by a thread that polls the parent pid, which may wait while a
compile holds the GIL. The call's scratch directory, which a killed caller cannot remove, is
removed by its reaper (``_reaper.start_reaper``, started by the caller). The module lives outside
``skinjax.backends`` so that ``-m`` imports nothing heavy before the signal is armed; it is never
imported, only run, so it sits on the top floor beside the CLI (docs/architecture.md).
"""
from __future__ import annotations

import os
import pickle
import signal
import sys
import threading
import time

PARENT_ENV = "SKINJAX_WORKER_PARENT"  # the caller's pid, set by mujoco_c._run_workers


def _die_with_parent() -> None:
    parent = int(os.environ.get(PARENT_ENV) or os.getppid())
    try:
        import ctypes

        PR_SET_PDEATHSIG = 1
        if ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL) != 0:
            raise OSError
    except (OSError, AttributeError):  # not Linux: poll

        def poll() -> None:
            while os.getppid() == parent:
                time.sleep(0.5)
            os._exit(3)

        threading.Thread(target=poll, daemon=True).start()
    if os.getppid() != parent:  # the caller died before the signal was armed
        os._exit(3)


def main() -> int:
    _die_with_parent()
    proto = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)  # stray prints must not enter the protocol
    with open(sys.argv[1], "rb") as f:
        args = pickle.load(f)
    import jax

    jax.config.update("jax_platforms", "cpu")  # a worker must not take a GPU
    from skinjax.backends import mujoco_c
    from skinjax.errors import InputError

    try:
        res = mujoco_c.run(args["params"], args["cfg"], args["options"], progress=lambda n: print(n, file=proto))
        out, rc = (res.state, res.stage_s), 0
    except InputError as e:
        out, rc = e, 2
    with open(sys.argv[2], "wb") as f:
        pickle.dump(out, f)
    return rc


if __name__ == "__main__":
    sys.exit(main())
