"""The reaper of a MuJoCo C ``--workers`` call's scratch directory (``mujoco_c._run_workers``).

A killed caller (even by SIGKILL, which no ``finally`` sees) cannot remove its scratch directory;
its reaper does: a bare ``python -S`` beside the workers that polls its parent, the caller, and
removes the directory once the caller is gone (it ends as soon as the caller removes the directory
itself). Standard library only (floor 0): the C backend imports it, the worker process
(``_c_worker``) does not.
"""
from __future__ import annotations

import sys

# the reaper, run as ``python -S -c REAPER DIR``: nothing imported but the standard library's basics
REAPER = """
import os, shutil, sys, time
d, parent = sys.argv[1], os.getppid()
while os.path.isdir(d) and os.getppid() == parent:
    time.sleep(0.1)
if os.path.isdir(d) and os.path.basename(d).startswith("skinjax-workers-"):
    shutil.rmtree(d, ignore_errors=True)
"""


def start_reaper(scratch: str):
    """A process that removes ``scratch`` once this process is gone, however it ends (a SIGKILL
    included); it ends by itself once ``scratch`` is removed. The caller kills and waits for it after
    removing ``scratch`` (``mujoco_c._run_workers``), so it leaves no zombie."""
    import subprocess

    return subprocess.Popen([sys.executable, "-S", "-c", REAPER, scratch], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
