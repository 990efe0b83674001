"""Latency of the deployment loop (writes results/bench/serve.json).

1. The single-robot update alone (``ThresholdEstimator.update``, the numpy path ``skinjax serve``
   runs) against the plain per-pad MuJoCo C + numpy loop of ``bench/thresholds.py`` and the jitted
   path (what a policy without a numpy twin runs), interleaved in the same run so that they share the machine's load.
2. ``skinjax serve`` as a subprocess on loopback UDP, one datagram at a time: from sending a joint
   state to receiving its reply (p50 / p99 / max), and the server's own arrival-to-reply figures.
   ``udp``: back to back (the next message as soon as the reply came); ``udp_25hz``: one message
   every 40 ms, as a robot at the policy rate sends them, on the machine as it is (``idle``: no load
   of ours; the load average says what else ran) and ``loaded``: with one busy process per core
   beside it. Between messages at 25 Hz the caches go cold, so these are the figures that matter.

    python bench/serve_latency.py [--messages 10000] [--paced 750] [--n 3000]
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
from skinjax.realtime import PolicySetting, ThresholdEstimator

ROOT = RESULTS.parents[1]


def _times(fn, n) -> np.ndarray:
    out = np.empty(n)
    for i in range(n):
        t = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t
    return out


def update_section(n: int, rounds: int = 5) -> dict:
    est = ThresholdEstimator(PolicySetting("effective_mass"))
    m, meta = load_model()
    d = mujoco.MjData(m)
    q, qd = np.asarray(START_POSE_RAD, float), np.array([0.3, 0.2, -0.3, 0.2, 0.1, 0.1])

    jit_est = ThresholdEstimator(PolicySetting("effective_mass"), use_twin=False)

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


def _realtime_priority() -> None:  # in the child, before exec: as ``chrt -f 10 skinjax serve ...``
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))


def _serve(extra=(), realtime: bool = False) -> tuple[subprocess.Popen, socket.socket, int, list[str]]:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "skinjax.cli", "serve", "--udp", "127.0.0.1:0", "--reply",
           f"127.0.0.1:{rx.getsockname()[1]}", "--per-message", *extra]
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_realtime_priority if realtime else None)
    while True:
        line = proc.stderr.readline()
        if not line:
            raise RuntimeError("serve did not start")
        if "listening on udp" in line:
            return proc, rx, int(line.split("listening on udp ")[1].split(";")[0].rsplit(":", 1)[1]), cmd


def _round_trips(messages: int, warmup: int, rate_hz: float | None, realtime: bool = False) -> dict:
    """``messages`` round trips to a fresh ``skinjax serve`` (after ``warmup``), back to back
    (``rate_hz`` None) or one every 1/rate_hz s on the monotonic clock; the server's statistics."""
    proc, rx, port, cmd = _serve(realtime=realtime)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(0)
    pool = [(np.asarray(START_POSE_RAD) + rng.uniform(-0.5, 0.5, 6), rng.uniform(-1, 1, 6)) for _ in range(64)]
    rtt = np.empty(messages)
    next_s = time.monotonic()
    for i in range(warmup + messages):
        q, qd = pool[i % len(pool)]
        data = json.dumps({"t": float(i), "q": q.tolist(), "qd": qd.tolist()}).encode()
        if rate_hz is not None:
            next_s += 1.0 / rate_hz
        t0 = time.perf_counter()
        tx.sendto(data, ("127.0.0.1", port))
        while True:  # skip the watchdog's lines, if any
            reply = rx.recv(65536)
            t1 = time.perf_counter()
            r = json.loads(reply)
            if r["fresh"] and r["stamp_s"] == float(i):
                break
        if i >= warmup:
            rtt[i - warmup] = t1 - t0
        if rate_hz is not None:
            wait = next_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    server = json.loads(err.split("skinjax serve: stats ")[1].splitlines()[0])
    us = rtt * 1e6
    return {"messages": messages, "warmup_messages": warmup, "round_trip_us": {
        "p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
        "mean": float(us.mean())}, "server": server, "command": " ".join(["skinjax", *cmd[3:]])}


def udp_section(messages: int, warmup: int = 300) -> dict:
    out = _round_trips(messages, warmup, None)
    out["target_p99_us"] = 1000.0
    out["note"] = ("round trip = sender's sendto of one JSON joint state to receiving its reply on loopback, one "
                   "message in flight, back to back; the server's latency is a datagram's kernel receive time "
                   "(SO_TIMESTAMPNS) to its reply sent")
    return out


def _busy(n: int) -> list[subprocess.Popen]:
    """n processes that spin (one per core: another job on the machine), at our priority."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def paced_section(messages: int, rate_hz: float = 25.0, warmup: int = 50) -> dict:
    out = {"rate_hz": rate_hz, "target_p99_us": 1000.0, "target_is": "server p99 at 25 Hz on an idle core"}
    for case in ("idle", "loaded", "loaded_realtime"):
        load = _busy(os.cpu_count() or 1) if case.startswith("loaded") else []
        try:
            if load:
                time.sleep(1.0)
            before = list(os.getloadavg())
            r = _round_trips(messages, warmup, rate_hz, realtime=case.endswith("realtime"))
            r["load_average_1_5_15_before"], r["load_average_1_5_15_after"] = before, list(os.getloadavg())
            r["busy_processes"] = len(load)
        except (OSError, subprocess.SubprocessError) as e:  # no permission for a real-time priority here
            r = {"skipped": f"{type(e).__name__}: {e}"}
        finally:
            for p in load:
                p.kill()
                p.wait()
        out[case] = r
    out["note"] = (f"one message every {1e3 / rate_hz:g} ms (a robot at the policy rate); round trip as in udp; "
                   "idle: nothing of ours beside the server and the sender (other work on the machine shows in the "
                   "load average), loaded: one spinning process per core beside them, loaded_realtime: the same "
                   "with the server at SCHED_FIFO priority 10 (chrt -f 10 skinjax serve ...)")
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--messages", type=int, default=10_000)
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--paced", type=int, default=750, help="messages at 25 Hz per case (750: 30 s each)")
    ap.add_argument("--out", default=str(RESULTS / "serve.json"))
    args = ap.parse_args()
    info = device_info()
    info["load_average_1_5_15"] = list(os.getloadavg())
    payload = {"device": info, "update": update_section(args.n), "udp": udp_section(args.messages),
               "udp_25hz": paced_section(args.paced)}
    payload["device"]["load_average_after"] = list(os.getloadavg())
    print(write_section(args.out, info["platform"], payload))
    print(json.dumps(payload, indent=1))


if __name__ == "__main__":
    main()
