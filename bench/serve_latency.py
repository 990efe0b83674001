"""Latency of the deployment loop (writes results/bench/serve.json).

1. The single-robot update alone (``ThresholdEstimator.update``, the numpy path ``skinjax serve``
   runs) against the plain per-pad MuJoCo C + numpy loop of ``bench/thresholds.py`` and the jitted
   path (what a policy without a numpy twin runs), interleaved in the same run so that they share the machine's load.
2. ``skinjax serve`` as a subprocess on loopback UDP, one datagram at a time: from sending a joint
   state to receiving its reply (p50 / p99 / max), and the server's own arrival-to-reply figures.

    python bench/serve_latency.py [--messages 10000] [--n 3000]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time

import jax
import mujoco
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
from _common import RESULTS, device_info, write_section
from thresholds import reference_loop

from skinjax.model import load_model
from skinjax.model.build import START_POSE_RAD
from skinjax.realtime import ThresholdEstimator

ROOT = RESULTS.parents[1]


def _times(fn, n) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t
    return out


def update_section(n: int, rounds: int = 5) -> dict:
    est = ThresholdEstimator("effective_mass")
    m, meta = load_model()
    d = mujoco.MjData(m)
    q, qd = np.asarray(START_POSE_RAD, float), np.array([0.3, 0.2, -0.3, 0.2, 0.1, 0.1])

    jit_est = ThresholdEstimator("effective_mass", use_twin=False)

    def jitted():  # the path of a policy without a numpy twin: MuJoCo C kinematics + the jitted batch function
        return jax.block_until_ready(jit_est.update(q, qd).levels)

    cases = {"update": lambda: est.update(q, qd), "reference_loop": lambda: reference_loop(m, d, meta, q, qd),
             "jitted_update": jitted}
    for fn in cases.values():
        fn()
    samples = {k: [] for k in cases}
    for _ in range(rounds):  # interleaved blocks: a load spike from elsewhere hits every case alike
        for k, fn in cases.items():
            samples[k].append(_times(fn, n // rounds))
    med = {k: float(np.median(np.concatenate(v))) for k, v in samples.items()}
    levels = est.update(q, qd).levels
    return {
        "update_s": med["update"], "reference_loop_s": med["reference_loop"], "jitted_update_s": med["jitted_update"],
        "speedup_update_vs_reference_loop": med["reference_loop"] / med["update"],
        "speedup_update_vs_jitted_update": med["jitted_update"] / med["update"],
        "update_p99_s": float(np.percentile(np.concatenate(samples["update"]), 99)),
        "target_update_s": 50e-6, "target_speedup_vs_reference_loop": 2.0,
        "levels_agree_with_reference_loop": bool(np.array_equal(levels, reference_loop(m, d, meta, q, qd))),
        "levels": levels.tolist(), "iterations_each": n,
        "note": "median of n calls each, interleaved in 5 blocks; update = ThresholdEstimator.update "
                "(EFFECTIVE_MASS, 11 pads, input checks included); reference_loop = bench/thresholds.py's "
                "per-pad MuJoCo C + numpy loop; jitted_update = ThresholdEstimator(use_twin=False).update: MuJoCo C "
                "kinematics + the jitted policies.thresholds (a policy without a numpy twin)",
    }


def udp_section(messages: int, warmup: int = 300) -> dict:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "skinjax.cli", "serve", "--udp", "127.0.0.1:0", "--reply",
           f"127.0.0.1:{rx.getsockname()[1]}", "--per-message"]
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    port = None
    while port is None:
        line = proc.stderr.readline()
        if not line:
            raise RuntimeError("serve did not start")
        if "listening on udp" in line:
            port = int(line.split("listening on udp ")[1].split(";")[0].rsplit(":", 1)[1])
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(0)
    pool = [(np.asarray(START_POSE_RAD) + rng.uniform(-0.5, 0.5, 6), rng.uniform(-1, 1, 6)) for _ in range(64)]
    rtt = np.empty(messages)
    for i in range(warmup + messages):
        q, qd = pool[i % len(pool)]
        data = json.dumps({"t": float(i), "q": q.tolist(), "qd": qd.tolist()}).encode()
        t0 = time.perf_counter()
        tx.sendto(data, ("127.0.0.1", port))
        while True:  # skip the watchdog's lines, if any
            r = json.loads(rx.recv(65536))
            if r["fresh"] and r["stamp_s"] == float(i):
                break
        if i >= warmup:
            rtt[i - warmup] = time.perf_counter() - t0
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    server = json.loads(err.split("skinjax serve: stats ")[1].splitlines()[0])
    us = rtt * 1e6
    return {"messages": messages, "warmup_messages": warmup, "round_trip_us": {
        "p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
        "mean": float(us.mean())}, "target_p99_us": 1000.0, "server": server,
        "command": " ".join(["skinjax", *cmd[3:]]),
        "note": "round trip = sender's sendto of one JSON joint state to receiving its reply on loopback, one "
                "message in flight; the server's latency is arrival (after recv) to reply sent"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--messages", type=int, default=10_000)
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--out", default=str(RESULTS / "serve.json"))
    args = ap.parse_args()
    info = device_info()
    info["load_average_1_5_15"] = list(os.getloadavg())
    payload = {"device": info, "update": update_section(args.n), "udp": udp_section(args.messages)}
    payload["device"]["load_average_after"] = list(os.getloadavg())
    print(write_section(args.out, info["platform"], payload))
    print(json.dumps(payload, indent=1))


if __name__ == "__main__":
    main()
