"""``skinjax serve`` and ``skinjax run``: the live loop as a real UDP subprocess (batch-equal replies, the
watchdog, bad messages), stdin, replay of a ``run --trace``, ``run`` against the batch backend, the video."""
import json
import math
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time
import warnings

import jax
import numpy as np
import pandas as pd
import pytest

from skinjax import backends, kinematics, params as P, policies, realtime, rollout, serve
from skinjax.cli import main
from skinjax.model.build import START_POSE_RAD

ROOT = pathlib.Path(__file__).resolve().parents[1]
ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
RATE_HZ = 5.0  # watchdog after 2 periods = 0.4 s; the rate tick after that would come at 0.6 s
QD = [0.4, 1.2, -1.6, 0.8, 0.6, 0.4]  # levels spread over 0, 1, 2 at the start pose (test_realtime)


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "skinjax.cli", *args], env=ENV, capture_output=True, text=True,
                          timeout=kw.pop("timeout", 240), **kw)


def random_states(n, seed=0):
    rng = np.random.default_rng(seed)
    q = START_POSE_RAD + rng.uniform(-0.6, 0.6, (n, 6))
    qd = rng.uniform(-1.2, 1.2, (n, 6))
    qd[0] = 0.0  # every pad at rest: undefined direction, level 0
    qd[1, 1:] = 0.0  # only the base turns
    qd[2, :5] = 0.0  # only wrist_3 turns: pads 0-9 exactly at rest, pad 10 moving
    return q, qd


def batch_outputs(policy, q, qd, estimation=policies.DEFAULT_ESTIMATION):
    """``policies.thresholds`` (float32, vmapped: the batch path) on MuJoCo C kinematics."""
    from skinjax.model import load_model

    m, meta = load_model()
    stack = jax.tree_util.tree_map(lambda x: x.astype(np.float32), kinematics.from_mujoco_states(m, meta, q, qd))
    pid, pp = policies.policy_id(policy), policies.policy_params(estimation=estimation)
    return jax.tree_util.tree_map(np.asarray, jax.vmap(lambda k: policies.thresholds(pid, k, meta, pp))(stack))


def assert_close_or_both_nan(a, b, what):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert np.array_equal(np.isnan(a), np.isnan(b)), what
    np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], rtol=2e-5, atol=1e-5, err_msg=what)


@pytest.mark.parametrize("policy", list(policies.POLICIES))
def test_numpy_path_equals_batch_functions(policy):
    q, qd = random_states(24)
    ref = batch_outputs(policy, q, qd)
    est = realtime.ThresholdEstimator(realtime.PolicySetting(policy))
    outs = [est.update(qi, qdi) for qi, qdi in zip(q, qd)]
    assert np.array_equal(np.stack([o.levels for o in outs]), ref.levels)
    for field in ("force_n", "effective_mass_kg", "speed_m_s"):
        assert_close_or_both_nan(np.stack([getattr(o, field) for o in outs]), getattr(ref, field), field)
    if policy in ("link_velocity", "effective_mass"):
        assert set(np.unique(ref.levels)) == {0, 1, 2}  # the states exercise every level
        assert outs[0].levels.tolist() == [0] * 11  # at rest: no direction, no estimate
    assert est.update(q[3], qd[3], stamp_s=0.0, now_s=1.0).levels.tolist() == [0] * 11  # stale


# ----------------------------------------------------------------------------- UDP subprocess
class UdpServer:
    def __init__(self, *extra):
        self.rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.rx.bind(("127.0.0.1", 0))
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "skinjax.cli", "serve", "--udp", "127.0.0.1:0", "--reply",
             f"127.0.0.1:{self.rx.getsockname()[1]}", "--rate", str(RATE_HZ), "--per-message", *extra],
            env=ENV, stderr=subprocess.PIPE, text=True)
        self.err: list[str] = []
        self.stamp_s = 1000.0
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = self.proc.stderr.readline()
            assert line, f"serve ended early: {''.join(self.err)}"
            self.err.append(line)
            if "listening on udp" in line:
                self.port = int(line.split("listening on udp ")[1].split(";")[0].rsplit(":", 1)[1])
                return
        raise AssertionError("serve did not start: " + "".join(self.err))

    def send(self, payload) -> None:
        data = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
        self.tx.sendto(data, ("127.0.0.1", self.port))

    def recv(self, timeout=5.0) -> dict:
        self.rx.settimeout(timeout)
        return json.loads(self.rx.recv(65536))

    def drain(self) -> None:
        self.rx.setblocking(False)
        try:
            while True:
                self.rx.recv(65536)
        except BlockingIOError:
            pass

    def answer(self, q, qd, **extra) -> dict:
        """Send a fresh state; the reply that answers it (its stamp), skipping the watchdog's lines."""
        self.stamp_s += 0.002  # stamps must advance, or the message is a repeat
        t = self.stamp_s
        self.send({"t": t, "q": list(map(float, q)), "qd": list(map(float, qd)), **extra})
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            r = self.recv()
            if r["fresh"] and r["stamp_s"] == t:
                return r
        raise AssertionError("no reply to a good message")

    def stop(self) -> dict:
        self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=20)
        self.err.append(err)
        assert self.proc.returncode == 0, "".join(self.err)
        stats = [ln for ln in "".join(self.err).splitlines() if ln.startswith("skinjax serve: stats ")]
        return json.loads(stats[-1][len("skinjax serve: stats "):])


@pytest.fixture(scope="module")
def udp():
    s = UdpServer()
    yield s
    if s.proc.poll() is None:
        s.proc.kill()


def test_udp_replies_equal_batch_functions(udp):
    q, qd = random_states(8, seed=1)
    ref = batch_outputs("effective_mass", q, qd)
    for i in range(len(q)):
        r = udp.answer(q[i], qd[i])
        assert r["levels"] == ref.levels[i].tolist()
        for key, field in (("force_n", "force_n"), ("effective_mass_kg", "effective_mass_kg")):
            got = np.array([np.nan if x is None else x for x in r[key]])
            assert_close_or_both_nan(got, getattr(ref, field)[i], key)
    # joint names in the ROS driver's alphabetical order map to the model's order
    names = ["elbow_joint", "shoulder_lift_joint", "shoulder_pan_joint", "wrist_1_joint", "wrist_2_joint",
             "wrist_3_joint"]
    order = [2, 1, 0, 3, 4, 5]  # model index of each name
    r = udp.answer(np.asarray(START_POSE_RAD)[order], np.asarray(QD)[order], name=names)
    assert r["levels"] == udp.answer(START_POSE_RAD, QD)["levels"] == [2, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1]


def test_watchdog_sets_level_0_within_two_periods_and_recovers(udp):
    udp.answer(START_POSE_RAD, QD)
    sent = time.monotonic()  # the last state; the sender stops here
    while True:
        r = udp.recv()
        if not r["fresh"]:
            break
    elapsed = time.monotonic() - sent
    assert r["levels"] == [0] * 11
    two_periods = 2 / RATE_HZ
    assert two_periods - 0.01 <= elapsed <= two_periods + 0.12, elapsed  # not at the next rate tick (0.6 s)
    later = [udp.recv() for _ in range(2)]  # and it stays there, at the rate
    assert all(not x["fresh"] and x["levels"] == [0] * 11 for x in later)
    assert udp.answer(START_POSE_RAD, QD)["levels"] == [2, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1]  # states are back


GOOD = {"q": list(START_POSE_RAD), "qd": QD}
BAD_MESSAGES = {
    "truncated JSON": (b'{"q": [0.1, 0.2', "json"),
    "not an object": (b"[1, 2, 3]", "json"),
    "q too short": (json.dumps({**GOOD, "q": GOOD["q"][:5]}).encode(), "q"),
    "qd too long": (json.dumps({**GOOD, "qd": [*QD, 0.0]}).encode(), "qd"),
    "qd missing": (json.dumps({"q": GOOD["q"]}).encode(), "qd"),
    "a string in q": (json.dumps({**GOOD, "q": ["0.1", *GOOD["q"][1:]]}).encode(), "q"),
    "NaN in q": (json.dumps({**GOOD, "q": [float("nan"), *GOOD["q"][1:]]}).encode(), "nonfinite"),
    "Infinity in qd": (json.dumps({**GOOD, "qd": [*QD[:5], float("inf")]}).encode(), "nonfinite"),
    "unknown joint name": (json.dumps({**GOOD, "name": ["a", "b", "c", "d", "e", "f"]}).encode(), "name"),
    "repeated joint name": (json.dumps({**GOOD, "name": ["elbow"] * 6}).encode(), "name"),
    "stamp not a number": (json.dumps({**GOOD, "t": "now"}).encode(), "t"),
    "a negative stamp": (json.dumps({**GOOD, "t": -1e308}).encode(), "t"),
    "oversize datagram": (json.dumps({**GOOD, "pad": "x" * 5000}).encode(), "oversize"),
    "not UTF-8": (b"\xff\xfe\x00", "json"),
    "deeply nested JSON": (b"[" * 4000, "json"),
    "an integer beyond float range": (json.dumps({**GOOD, "q": [10**400, *GOOD["q"][1:]]}).encode(), "nonfinite"),
    "names not strings": (json.dumps({**GOOD, "name": [[1], {}, 2, 3, 4, 5]}).encode(), "name"),
    # finite, but no state the arm can be in (its joint range, its speed limits; realtime.state_fault)
    "q = 1e308 everywhere": (json.dumps({**GOOD, "q": [1e308] * 6}).encode(), "range"),
    "a joint at 1e6 rad": (json.dumps({**GOOD, "q": [*GOOD["q"][:2], 1e6, *GOOD["q"][3:]]}).encode(), "range"),
    "a speed 25x the limit": (json.dumps({**GOOD, "qd": [QD[0], 50.0, *QD[2:]]}).encode(), "range"),
}
DROPS_STATE = ("nonfinite", "range")  # an undefined or impossible state: level 0 at once, not at the watchdog


def test_survives_each_bad_message_and_keeps_answering(udp):
    """Last of the UDP tests: it stops the server and reads its statistics."""
    want = udp.answer(START_POSE_RAD, QD)["levels"]
    for what, (payload, _) in BAD_MESSAGES.items():
        udp.send(payload)
        if BAD_MESSAGES[what][1] in DROPS_STATE:  # a level-0 line before the watchdog
            r = udp.recv(timeout=0.3)  # the watchdog would take 0.4 s
            assert not r["fresh"] and r["levels"] == [0] * 11, what
        assert udp.answer(START_POSE_RAD, QD)["levels"] == want, what
    assert udp.proc.poll() is None
    stats = udp.stop()
    reasons = {}
    for _, reason in BAD_MESSAGES.values():
        reasons[reason] = reasons.get(reason, 0) + 1
    assert stats["malformed_by_reason"] == reasons
    assert stats["malformed"] == len(BAD_MESSAGES)
    assert stats["fresh"] >= len(BAD_MESSAGES) + 1 and stats["stopped"] == "SIGTERM"
    lat = stats["latency_us"]
    # microseconds from arrival to reply: the median above the 1 us a clock read takes and below the
    # 200 ms output period (a value in seconds or ns, or replies held to the next tick, fail)
    assert lat["n"] == stats["fresh"] and 1.0 < lat["p50"] < 0.2e6 and lat["p50"] <= lat["p99"] <= lat["max"]
    err = "".join(udp.err)
    assert err.count("malformed message (not valid JSON)") == 1  # reported once, then counted


def test_stdin_lines_and_a_last_level_0_line_at_end_of_input(capsys, monkeypatch):
    """The lines come in one read: one batch, answered by its newest state; each line still checked."""
    lines = [json.dumps({"t": 1.0, **GOOD}), '{"q": [1, 2', json.dumps({"t": 1.0, **GOOD}),
             json.dumps({"t": 2.0, **GOOD})]  # the repeated stamp is the same sample: not fresh
    r, w = os.pipe()
    os.write(w, ("\n".join(lines) + "\n").encode())
    os.close(w)
    with open(r, "rb", buffering=0) as stdin:
        monkeypatch.setattr(sys, "stdin", type("Stdin", (), {"buffer": stdin})())
        assert main(["serve", "--stdin", "--per-message", "--policy", "link_velocity"]) == 0
    cap = capsys.readouterr()
    out = [json.loads(x) for x in cap.out.splitlines()]
    fresh = [x for x in out if x["fresh"]]
    assert [x["stamp_s"] for x in fresh] == [2.0]  # t = 1 was superseded by t = 2 in the same read
    assert fresh[0]["levels"] == batch_outputs("link_velocity", [START_POSE_RAD], [QD]).levels[0].tolist()
    assert out[-1]["levels"] == [0] * 11 and not out[-1]["fresh"]
    stats = json.loads(cap.err.split("skinjax serve: stats ")[1])
    assert stats["malformed_by_reason"] == {"json": 1} and stats["repeated_stamps"] == 1
    assert stats["messages"] == 4 and stats["superseded"] == 1 and stats["fresh"] == 1 and stats["largest_batch"] == 4


def recv_all(sock, until=lambda r: False, timeout_s=5.0) -> list[dict]:
    """The datagrams on ``sock`` up to the first for which ``until`` holds, or all that came within
    ``timeout_s`` (the rate's lines never stop)."""
    out, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sock.settimeout(max(1e-3, deadline - time.monotonic()))
        try:
            out.append(json.loads(sock.recv(65536)))
        except TimeoutError:
            break
        if until(out[-1]):
            break
    return out


def test_a_flood_is_answered_by_its_newest_states_never_by_old_ones():
    """Datagrams queued while the server could not read (stopped: the extreme of busy) are judged by
    their kernel receive time, so none of them is answered fresh; a flood while it runs is answered
    by its newest states only. Each message's stamp is its send time on the host's monotonic clock,
    the server's clock too, so a reply's age is t_s - stamp_s."""
    if not serve.UdpSource("127.0.0.1", 0, 4096, log=lambda t: None).kernel_times:
        pytest.skip("no kernel receive times (SO_TIMESTAMPNS) here")
    rate_hz = 25.0
    max_age_s = 2 / rate_hz
    s = UdpServer("--rate", str(rate_hz))
    s.rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)  # keep the replies until read
    last = [0.0]

    def send(n):
        for _ in range(n):
            t = last[0] = max(time.monotonic(), last[0] + 1e-6)  # stamps must advance
            s.send({"t": t, **GOOD})

    try:
        send(1)
        assert recv_all(s.rx, until=lambda r: r["fresh"])[-1]["fresh"]
        os.kill(s.proc.pid, signal.SIGSTOP)
        try:
            send(3000)  # the kernel queues what fits in the receive buffer and drops the rest
            time.sleep(0.3)  # the queued states are older than the watchdog now
        finally:
            os.kill(s.proc.pid, signal.SIGCONT)
        send(2000)  # as fast as this process can, while the server works through the queue
        time.sleep(0.2)
        send(1)  # one last state on an idle server: answered
        replies = recv_all(s.rx, until=lambda r: r["fresh"] and r["stamp_s"] == last[0])
        stats = s.stop()
    finally:
        if s.proc.poll() is None:
            os.kill(s.proc.pid, signal.SIGCONT)
            s.proc.kill()
    fresh = [r for r in replies if r["fresh"]]
    ages_s = np.array([r["t_s"] - r["stamp_s"] for r in fresh])
    assert len(fresh) >= 2 and fresh[-1]["stamp_s"] == last[0]
    # the slack: the sender's own time from reading its clock to sendto (the unfixed loop: ~0.3 s)
    assert ages_s.max() <= max_age_s + 0.005, np.sort(ages_s)[-5:]
    assert stats["messages"] == stats["fresh"] + stats["superseded"] + stats["late"]  # none lost or doubled
    assert stats["late"] >= 1 and stats["superseded"] >= 100 and stats["largest_batch"] > 1
    assert stats["stale_episodes"] >= 1 and stats["malformed"] == 0
    assert stats["kernel_dropped"] > 0 and stats["messages"] + stats["kernel_dropped"] <= 5002  # the kernel's count
    assert "superseded by newer states" in "".join(s.err)


IMPOSSIBLE = {  # finite values, but no state the UR10e can be in
    "q = 1e308 everywhere": ([1e308] * 6, QD),
    "a joint at 1e6 rad": ([*START_POSE_RAD[:2], 1e6, *START_POSE_RAD[3:]], QD),
    "the elbow past its range and the margin": ([*START_POSE_RAD[:2], math.pi + 0.11, *START_POSE_RAD[3:]], QD),
    "a speed 25x the limit": (START_POSE_RAD, [QD[0], 50.0, *QD[2:]]),
    "a speed just past the limit and the margin": (START_POSE_RAD, [2.094 * 1.51, *QD[1:]]),
    "a speed -1e300": (START_POSE_RAD, [*QD[:5], -1e300]),
}


def test_an_impossible_joint_state_gives_level_0_at_once_and_is_not_fresh():
    lines, now = [], [10.0]
    loop = serve.Loop(realtime.ThresholdEstimator(), lines.append, per_message=True, clock=lambda: now[0],
                      log=lambda s: None)
    out = lambda: [json.loads(x) for x in lines]
    for i, (what, (q, qd)) in enumerate(IMPOSSIBLE.items()):
        now[0] += 0.01
        loop.handle(json.dumps({"t": 2.0 * i, **GOOD}).encode(), now[0])
        assert out()[-1]["fresh"] and out()[-1]["levels"] == [2, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1], what
        n = len(lines)
        loop.handle(json.dumps({"t": 2.0 * i + 1, "q": list(q), "qd": list(qd)}).encode(), now[0])
        assert len(lines) == n + 1 and loop.stale, what  # at once, not at the watchdog
        assert not out()[-1]["fresh"] and out()[-1]["levels"] == [0] * 11, what
        loop.tick(now[0])  # and the rate's lines too, until a good state comes
        assert not out()[-1]["fresh"] and out()[-1]["levels"] == [0] * 11, what
    assert loop.malformed == {"range": len(IMPOSSIBLE)} and loop.counts["fresh"] == len(IMPOSSIBLE)
    # within the stated margins: a state at the limits is a state (answered)
    lim = START_POSE_RAD.copy()
    lim[2] = math.pi + 0.09
    loop.handle(json.dumps({"q": lim.tolist(), "qd": [2.094 * 1.49, *QD[1:]]}).encode(), now[0])
    assert out()[-1]["fresh"]
    # one impossible state in a batch drops the good one before it; a good one after it counts
    good = json.dumps({**GOOD}).encode()
    bad = json.dumps({**GOOD, "q": [1e308] * 6}).encode()
    loop.handle_batch([(good, now[0]), (bad, now[0])])
    assert loop.stale and not out()[-1]["fresh"]
    loop.handle_batch([(bad, now[0]), (good, now[0])])
    assert not loop.stale and out()[-1]["fresh"]
    # the other inputs take the same checks: a trace's row, an RTDE sample
    df = pd.DataFrame({"t_s": [0.0, 0.01, 0.02], **{f"q{i}_rad": [START_POSE_RAD[i]] * 3 for i in range(6)},
                       **{f"qd{i}_rad_s": [QD[i], 50.0 if i == 1 else QD[i], QD[i]] for i in range(6)}})
    rlines = []
    stats = serve.replay(serve.Loop(realtime.ThresholdEstimator(), rlines.append, per_message=True,
                                    log=lambda s: None), df, speed=0)
    assert [json.loads(x)["fresh"] for x in rlines][:3] == [True, False, True] and stats["malformed"] == 1
    fake = FakeRtde()
    fake.getActualQ = lambda: [1e308] * 6
    rtde_loop = serve.Loop(realtime.ThresholdEstimator(), rlines.append, per_message=True, log=lambda s: None)
    serve.RtdeSource("ur", module=fake).poll(rtde_loop)
    assert rtde_loop.malformed == {"range": 1} and rtde_loop.counts["fresh"] == 0 and rtde_loop.stale


class FakeRtde:
    """Stands in for ``rtde_receive`` (its method names): a controller whose timestamp advances only when told."""

    def __init__(self):
        self.t, self.connected, self.asked = 0.0, True, None

    def RTDEReceiveInterface(self, host, frequency, variables):
        self.asked = variables
        return self

    def isConnected(self):
        return self.connected

    def getTimestamp(self):
        return self.t

    def getActualQ(self):
        return list(START_POSE_RAD)

    def getActualQd(self):
        return QD


def test_rtde_source_uses_stamps_as_freshness():
    fake, lines = FakeRtde(), []
    src = serve.RtdeSource("ur", module=fake)
    assert fake.asked == ["actual_q", "actual_qd", "timestamp"]
    loop = serve.Loop(realtime.ThresholdEstimator(), lines.append, per_message=True, log=lambda s: None)
    for _ in range(3):  # a stamp that does not advance is the same sample
        src.poll(loop)
    fake.t = 0.002
    src.poll(loop)
    assert loop.counts["fresh"] == 2 and loop.counts["repeated_stamps"] == 2
    assert json.loads(lines[-1])["levels"] == [2, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1]
    fake.connected = False  # the cable is pulled: nothing fresh, the watchdog takes over
    src.poll(loop)
    loop.tick(loop.fresh_at_s + loop.max_age_s + 1e-3)
    assert json.loads(lines[-1])["levels"] == [0] * 11 and loop.stale


# ----------------------------------------------------------------------------- run, trace, replay, video
RUN = ("--policy", "effective_mass", "--reaction", "stop", "--scenario", "+y:hand", "--rep", "0")


@pytest.fixture(scope="module")
def run_once(tmp_path_factory):
    """One ``run --speed 0`` with a trace and a small video (without a working GL, the video is left out)."""
    d = tmp_path_factory.mktemp("run")
    trace, video = d / "trace.csv", d / "run.gif"
    video_args = ("--record", str(video), "--record-fps", "5", "--record-size", "160x120")
    r = cli("run", *RUN, "--speed", "0", "--quiet", "--trace", str(trace), *video_args)
    no_gl = None
    if r.returncode != 0 and "skinjax: error: --record: no offscreen OpenGL" in r.stderr:
        no_gl = r.stderr.strip()
        r = cli("run", *RUN, "--speed", "0", "--quiet", "--trace", str(trace))
    assert r.returncode == 0, r.stderr
    return r.stdout, trace, (video if no_gl is None else None), no_gl


def test_run_agrees_with_the_batch_backend(run_once):
    stdout, *_ = run_once
    summary = stdout.splitlines()[0]
    total = float(summary.split("total")[1].split()[0])
    reacted = "reacted in" in summary
    reaction_ms = float(summary.split("reacted in")[1].split()[0])
    peak_n = float(summary.split("F_peak")[1].split()[0])
    df = P.grid(policy="effective_mass", reaction="stop", scenario="+y:hand", rep=[1, 0])
    prm = P.to_params(df)
    res = backends.run(prm, rollout.SimConfig(), backend="mujoco", slots=1)  # two rows through one slot
    want = rollout.results(res.state, prm)
    assert reacted == bool(want["reacted"][1]) is True
    # the same code path (one slot, one row at a time): equal up to the summary line's rounding
    assert abs(total - float(want["total_time_s"][1])) <= 0.005 + 1e-9
    assert abs(reaction_ms - 1e3 * float(want["reaction_time_s"][1])) <= 0.5 + 1e-6
    assert abs(peak_n - float(want["peak_force_n"][1])) <= 0.05 + 1e-4


def test_replay_of_a_run_trace_reproduces_its_levels(run_once, tmp_path, capsys):
    _, trace, *_ = run_once
    tr = pd.read_csv(trace)
    assert tr["t_s"].is_monotonic_increasing and len(tr) > 400
    levels = tr[[f"pad{p}_level" for p in range(11)]].to_numpy()
    assert main(["serve", "--replay", str(trace), "--speed", "0"]) == 0
    out = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    fresh = [x for x in out if x["fresh"]]
    assert len(fresh) == pytest.approx(tr["t_s"].iloc[-1] * 25, abs=2)  # one line per 25 Hz period
    row = {round(t, 6): i for i, t in enumerate(tr["t_s"])}
    for x in fresh:
        i = row[round(x["t_s"], 6)]
        assert x["levels"] == levels[i].tolist(), x["t_s"]
        est = tr[[f"pad{p}_force_est_n" for p in range(11)]].to_numpy()[i]
        assert_close_or_both_nan([np.nan if v is None else v for v in x["force_n"]], est, "force")
    assert len({tuple(x["levels"]) for x in fresh}) > 3  # the levels change during the rollout
    # the same trace as parquet, through the loop in-process
    pq = tmp_path / "trace.parquet"
    tr.to_parquet(pq)
    lines = []
    loop = serve.Loop(realtime.ThresholdEstimator(), lines.append, log=lambda s: None)
    serve.replay(loop, serve.read_trace(str(pq)), speed=0)
    assert [json.loads(x)["levels"] for x in lines if json.loads(x)["fresh"]] == [x["levels"] for x in fresh]


def test_record_writes_a_playable_video(run_once):
    *_, video, no_gl = run_once
    if video is None:
        pytest.skip(f"no offscreen GL backend here: {no_gl}")
    from PIL import Image, ImageSequence

    with Image.open(video) as im:
        frames = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(im)]
    assert len(frames) >= 20 and frames[0].shape == (120, 160, 3)  # 5 fps over about 5 s
    assert np.std(frames[len(frames) // 2]) > 5  # not blank
    assert any(not np.array_equal(frames[0], f) for f in frames[1:])  # the robot moves


def test_pacer_holds_wall_clock_time():
    from types import SimpleNamespace

    from skinjax.run import Pacer

    p, t0 = Pacer(2.0), time.monotonic()
    for t in np.arange(1, 41) * 0.01:  # 0.4 s simulated at 2x
        p.add(SimpleNamespace(cs=SimpleNamespace(t_s=np.array([t]))))
    assert 0.18 <= time.monotonic() - t0 <= 0.5


# ----------------------------------------------------------------------------- bad command lines
BAD_CLI = [
    (["serve"], "input"),
    (["serve", "--stdin", "--udp", "5000"], "input"),
    (["serve", "--udp", "10.1.2.3:5000"], "--udp"),
    (["serve", "--udp", "127.0.0.1:99999"], "--udp"),
    (["serve", "--udp", "127.0.0.1:port"], "--udp"),
    (["serve", "--stdin", "--rate", "0"], "--rate"),
    (["serve", "--stdin", "--rate", "nan"], "--rate"),
    (["serve", "--stdin", "--reply", "nowhere"], "--reply"),
    (["serve", "--stdin", "--reply", "no-such-host.invalid:5006"], "--reply"),
    (["serve", "--stdin", "--max-bytes", "10"], "--max-bytes"),
    (["serve", "--stdin", "--stamp-max-age", "-1"], "--stamp-max-age"),
    (["serve", "--stdin", "--policy", "nope"], "policy"),
    (["serve", "--stdin", "--human-mass", "-1"], "--human-mass"),
    # the parameter table's ranges (params.COLUMNS), as simulate and sweeps apply them: no float32 overflow
    (["serve", "--stdin", "--human-mass", "1e300"], "--human-mass"),
    (["serve", "--stdin", "--force-limit", "1e300"], "--force-limit"),
    (["serve", "--stdin", "--stiffness", "1e300"], "--stiffness"),
    (["serve", "--stdin", "--human-mass", "501"], "--human-mass"),
    (["thresholds", "--policy", "effective_mass", "--q", "0,0,0,0,0,0", "--qd", "0,0,0,0,0,0", "--human-mass",
      "1e300"], "--human-mass"),
    (["thresholds", "--policy", "effective_mass", "--q", "0,0,0,0,0,0", "--qd", "0,0,0,0,0,0", "--force-limit",
      "1e300"], "--force-limit"),
    (["serve", "--replay", "/nonexistent/trace.csv"], "--replay"),
    (["run", "--speed", "-1"], "--speed"),
    (["run", "--record", "out.avi"], "--record"),
    (["run", "--record-size", "big"], "--record-size"),
    (["run", "--trace", "out.txt"], "--trace"),
    (["run", "--trace", "/proc/no/trace.csv"], "--trace"),
    (["run", "--record-fps", "0"], "--record-fps"),
    (["run", "--policy", "nope"], "policy"),
    (["run", "--scenario", "+q:hand"], "scenario"),
]


@pytest.mark.parametrize("argv,field", BAD_CLI, ids=[" ".join(a) for a, _ in BAD_CLI])
def test_bad_options_give_one_error_line(capsys, argv, field):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # refused before anything casts 1e300 to float32 and overflows
        assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"skinjax: error: {field}: "), err


def test_mp4_without_imageio_is_one_error_line(capsys):
    try:
        import imageio.v3  # noqa: F401

        pytest.skip("imageio is installed here")
    except ImportError:
        pass
    assert main(["run", "--record", "run.mp4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("skinjax: error: --record: writing .mp4 needs imageio"), err


def test_rtde_without_ur_rtde_is_one_error_line(capsys):
    try:
        import rtde_receive  # noqa: F401

        pytest.skip("ur_rtde is installed here")
    except ImportError:
        pass
    assert main(["serve", "--rtde", "192.0.2.1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["skinjax: error: --rtde: needs ur_rtde, the optional extra: pip install 'skinjax[ur]'"]


def test_replay_of_a_trace_with_a_gap_goes_to_level_0(tmp_path):
    t = np.round(np.arange(1, 31) * 0.01, 6)
    t[15:] += 0.5  # the recording stopped for half a second
    df = pd.DataFrame({"t_s": t, **{f"q{i}_rad": START_POSE_RAD[i] for i in range(6)},
                       **{f"qd{i}_rad_s": QD[i] for i in range(6)}})
    lines = []
    loop = serve.Loop(realtime.ThresholdEstimator(), lines.append, log=lambda s: None)
    stats = serve.replay(loop, df, speed=0)
    out = [json.loads(x) for x in lines]
    gap = [x for x in out if not x["fresh"] and 0.15 < x["t_s"] < 0.66]
    assert gap and all(x["levels"] == [0] * 11 for x in gap)
    assert math.isclose(gap[0]["t_s"], 0.15 + 2 / 25, abs_tol=1e-6)  # two 25 Hz periods after the last row
    assert out[-2]["fresh"] and stats["stale_episodes"] == 1


def test_loop_rate_watchdog_and_non_finite_on_a_fake_clock():
    lines, now = [], [0.0]
    loop = serve.Loop(realtime.ThresholdEstimator(), lines.append, rate_hz=25.0, clock=lambda: now[0],
                      log=lambda s: None)
    out = lambda: [json.loads(x) for x in lines]
    loop.tick(0.0)  # no state yet: level 0
    assert out()[-1]["levels"] == [0] * 11 and not out()[-1]["fresh"]
    loop.handle(json.dumps({"t": 1.0, **GOOD}).encode(), 0.01)
    assert len(lines) == 1  # at a rate, answers go out on the ticks only
    assert loop.next_wake(0.01) == pytest.approx(0.04)
    loop.tick(0.04)
    assert out()[-1]["fresh"] and out()[-1]["levels"] == [2, 1, 1, 0, 0, 0, 0, 0, 0, 1, 1]
    assert loop.next_wake(0.05) == pytest.approx(0.08)  # the next tick, before the watchdog at 0.09
    loop.tick(0.08)
    assert loop.next_wake(0.085) == pytest.approx(0.09)  # the watchdog's deadline comes before the tick at 0.12
    loop.tick(0.09)
    assert loop.stale and out()[-1]["levels"] == [0] * 11
    loop.handle(json.dumps({"t": 2.0, **GOOD}).encode(), 0.10)
    assert not loop.stale
    n = len(lines)
    loop.handle(json.dumps({**GOOD, "qd": [*QD[:5], float("nan")]}).encode(), 0.11)  # undefined: at once
    assert len(lines) == n + 1 and out()[-1]["levels"] == [0] * 11 and loop.stale
