"""Shared helpers for the benchmarks: device description and merged, atomic JSON output."""
from __future__ import annotations

import datetime
import json
import os
import pathlib
import platform
import subprocess

import jax

RESULTS = pathlib.Path(__file__).resolve().parents[1] / "results" / "bench"


def device_info() -> dict:
    dev = jax.devices()[0]
    info = {"platform": dev.platform, "device": getattr(dev, "device_kind", str(dev)), "cpu": cpu_model(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__, "python": platform.python_version(), "date": datetime.date.today().isoformat()}
    try:
        import mujoco

        info["mujoco"] = mujoco.__version__
    except ImportError:
        pass
    if dev.platform == "gpu":
        try:
            query = ["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"]
            info["nvidia_smi"] = subprocess.run(query, capture_output=True, text=True, timeout=20).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            pass
    return info


def cpu_model() -> str:
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def write_section(path: pathlib.Path, section: str, payload: dict) -> pathlib.Path:
    """Update one section (e.g. 'cpu' or 'gpu') of a JSON file, atomically."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = json.loads(path.read_text()) if path.exists() else {}
    data[section] = payload
    from skinjax.files import atomic_write_text

    atomic_write_text(json.dumps(data, indent=1, default=float), path)
    return path


def peak_gpu_bytes() -> int | None:
    try:
        return int(jax.devices()[0].memory_stats().get("peak_bytes_in_use"))
    except Exception:
        return None
