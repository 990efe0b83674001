"""``skinjax serve``: the threshold logic live on one robot, fail-safe (docs/method.md §13).

Joint states come in as JSON lines on stdin, UDP datagrams, from a UR controller through
``ur_rtde`` (the optional extra ``skinjax[ur]``), or from a recorded trace (``--replay``); per-pad
levels, force estimates and robot masses go out as JSON lines on stdout or to a UDP address, at a
fixed rate or per message. One thread, ``selectors`` for the inputs and the timers.

Fail-safe rules (whatever goes wrong goes to level 0, the most sensitive): a state's age is judged
from when it arrived (the kernel's receive time of a datagram, ``SO_TIMESTAMPNS`` on Linux; else the
read), and each wake reads everything queued and evaluates only the newest good state (the ones
before it are counted as superseded); a state older than the watchdog when it would be answered is
not used (counted as late). No fresh joint state for ``WATCHDOG_PERIODS`` output periods -> every
pad at level 0 until states return. A malformed message (bad JSON, not one value per joint of the
robot, unknown joint names, an oversize datagram) is counted, reported and skipped; a non-finite
value, or a state outside the robot's joint range or speed limits (``realtime.ThresholdEstimator.
state_fault``), drops the current state at once (level 0). The loop never exits on bad input;
SIGINT/SIGTERM (or the end of stdin / the trace) stop it with a last all-level-0 line and the
statistics on stderr. Any robot description (``--robot``; its joint names, count and limits from
the description), any registered policy (``--policy``).
"""
from __future__ import annotations

import collections
import gc
import json
import math
import os
import platform
import selectors
import signal
import socket
import struct
import sys
import time
from collections.abc import Callable

import numpy as np

from skinjax import defaults as D
from skinjax.errors import InputError


def trace_columns(n_joints: int) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """A trace's joint columns (``skinjax run --trace``): q0_rad.., qd0_rad_s.."""
    return tuple(f"q{i}_rad" for i in range(n_joints)), tuple(f"qd{i}_rad_s" for i in range(n_joints))


class BadMessage(ValueError):
    def __init__(self, reason: str, detail: str):
        self.reason, self.detail = reason, detail
        super().__init__(f"{reason}: {detail}")


def _base_name(name: str) -> str:
    n = name.strip().lower()
    return n[:-len("_joint")] if n.endswith("_joint") else n


def joint_index(name: str, joint_names) -> int | None:
    """Index in ``joint_names`` (the model's, e.g. ``ThresholdEstimator.joint_names``) of a joint name
    as drivers publish it: for the UR10e's ``shoulder_pan``, ``shoulder_pan_joint``,
    ``ur10e_shoulder_pan_joint``, ``arm/shoulder_pan_joint``; None if none matches."""
    n = _base_name(name)
    for i, model_name in enumerate(joint_names):
        base = _base_name(model_name)
        if n == base or n.endswith("_" + base) or n.endswith("/" + base):
            return i
    return None


class JointOrder:
    """Maps a message's joint order to the model's by name (UR's ROS driver publishes them sorted
    alphabetically); remembers the orders it has seen."""

    max_orders = 64  # remembered at most: a sender inventing name spellings must not grow memory without end

    def __init__(self, joint_names):
        self.joint_names = tuple(joint_names)
        self.n = len(self.joint_names)
        self._perm: dict[tuple, list[int]] = {}
        self._stacked: dict[tuple, tuple[int, ...]] = {}

    def stacked(self, names) -> tuple[int, ...]:
        """``permutation`` as an index into the stacked (q, qd) of a message: 2n entries."""
        ok = type(names) is list and all(type(x) is str for x in names)  # else unhashable: permutation says why
        idx = self._stacked.get(tuple(names)) if ok else None
        if idx is None:
            perm = self.permutation(names)  # raises BadMessage for names it cannot map
            if len(self._stacked) >= self.max_orders:
                self._stacked.clear()
            idx = self._stacked[tuple(names)] = tuple(perm + [self.n + i for i in perm])
        return idx

    def permutation(self, names) -> list[int]:
        n = self.n
        if not isinstance(names, list) or len(names) != n or not all(isinstance(x, str) for x in names):
            raise BadMessage("name", f"expected a list of {n} joint names")
        key = tuple(names)
        perm = self._perm.get(key)
        if perm is not None:
            return perm
        idx = [joint_index(x, self.joint_names) for x in key]
        if None in idx:
            raise BadMessage("name", f"unknown joint name {key[idx.index(None)]!r}")
        if sorted(idx) != list(range(n)):
            raise BadMessage("name", f"joint names repeat: {list(key)}")
        perm = [idx.index(k) for k in range(n)]  # model joint k is the message's entry perm[k]
        if len(self._perm) >= self.max_orders:
            self._perm.clear()
        self._perm[key] = perm
        return perm


_NUMBER_TYPES = frozenset((float, int))  # not bool (an int subclass, not a joint value): type() is exact


def _vector(msg: dict, key: str, n: int) -> list:
    v = msg.get(key)
    if type(v) is not list or len(v) != n:
        raise BadMessage(key, f"expected a list of {n} numbers, got {_describe(v)}")
    if not _NUMBER_TYPES.issuperset(map(type, v)):  # one C-level pass; the offender found only when there is one
        x = next(x for x in v if type(x) not in _NUMBER_TYPES)
        raise BadMessage(key, f"expected numbers, got {x!r}"[:200])
    return v


def _number(key: str, x) -> float:
    if type(x) not in _NUMBER_TYPES:
        raise BadMessage(key, f"expected numbers, got {x!r}"[:200])
    try:
        x = float(x)
    except OverflowError:  # an integer beyond float range
        raise BadMessage("nonfinite", f"{key} has a value beyond float range") from None
    if not math.isfinite(x):
        raise BadMessage("nonfinite", f"{key} has a non-finite value")
    return x


def _describe(v) -> str:
    return f"{len(v)} entries" if isinstance(v, list) else ("nothing" if v is None else type(v).__name__)


def joint_state(msg, order: JointOrder) -> tuple[float | None, list[float]]:
    """A decoded message ``{"t": s, "name": [n], "q": [n], "qd": [n]}`` (n joints of ``order``'s
    robot) -> (stamp, x), x the stacked (q, qd), 2n floats in the model's joint order. Not yet
    checked for finite values or limits (``ThresholdEstimator.state_fault``). Raises ``BadMessage``.
    Plain floats, no numpy: numpy's per-call cost dominates a message this small when the caches are cold."""
    if type(msg) is not dict:
        raise BadMessage("json", "not a JSON object")
    n = order.n
    q, qd = _vector(msg, "q", n), _vector(msg, "qd", n)
    try:
        x = list(map(float, q + qd))
    except OverflowError:  # an integer beyond float range
        raise BadMessage("nonfinite", "q or qd has a value beyond float range") from None
    names = msg.get("name")
    if names is not None:
        x = [x[i] for i in order.stacked(names)]
    t = msg.get("t")
    if t is not None:
        try:
            t = _number("t", t)
        except BadMessage:
            t = None
        # every sender's clock (a controller's uptime, epoch or monotonic time) reads >= 0
        if t is None or t < 0.0:
            raise BadMessage("t", f"expected a finite, non-negative number of seconds, got {msg.get('t')!r}"[:200])
    return t, x


def _json_float(x) -> str:
    """A time in full (shortest repr: a stamp is echoed exactly), null if None or not finite."""
    return repr(float(x)) if x is not None and math.isfinite(x) else "null"


def _json_numbers(a) -> str:
    """A float array as the inside of a JSON list, 7 significant digits (float32's; the batch path's
    precision), null where not finite: half the time of json.dumps's shortest repr, which was a
    third of a reply's cost."""
    v = a.tolist()
    if math.isfinite(sum(v)):  # the common case: no per-value test
        return ",".join([f"{x:.7g}" for x in v])
    return ",".join([f"{x:.7g}" if math.isfinite(x) else "null" for x in v])


def percentiles_us(values) -> dict:
    if not len(values):
        return {"n": 0, "p50": None, "p99": None, "max": None}
    a = np.asarray(values) * 1e6
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max())}


# Reasons for which a message reports an undefined or impossible state: the current state is dropped
# at once (level 0), not kept until the watchdog.
DROP_REASONS = ("nonfinite", "range", "error")


class Loop:
    """The deployment loop's logic, free of I/O: feed it what one wake read (``handle_batch``, or
    ``handle`` for one message) or states (``joint_state``) with their arrival times on ``clock``,
    call ``tick`` when ``next_wake`` comes; it calls ``emit`` with each output line.

    Of what one wake read only the newest good state is evaluated; every message is still decoded
    and checked, so each malformed one is counted. A state older than the watchdog (``max_age_s``
    after its arrival) when its answer is ready is not used: no reply marked fresh rests on it."""

    def __init__(self, estimator, emit: Callable[[str], None], *, rate_hz: float = D.SERVE_RATE_HZ,
                 per_message: bool = False, stamp_max_age_s: float | None = None,
                 max_bytes: int = D.MAX_MESSAGE_BYTES, clock: Callable[[], float] = time.monotonic,
                 log: Callable[[str], None] | None = None, pad_thresholds_n=None):
        self.est, self._emit_line = estimator, emit
        self.period_s = 1.0 / rate_hz
        self.max_age_s = D.WATCHDOG_PERIODS * self.period_s
        self.per_message, self.stamp_max_age_s, self.max_bytes = per_message, stamp_max_age_s, max_bytes
        self.clock = clock
        self.log = log or (lambda text: print(f"skinjax serve: {text}", file=sys.stderr, flush=True))
        self.order = JointOrder(estimator.joint_names)
        # a setting's level -> pressure threshold (N of contact force, level fraction x pressure range):
        # each reply then says what to write to the skin controller per pad (docs/method.md §16.1)
        self.pad_thresholds_n = None if pad_thresholds_n is None else np.asarray(pad_thresholds_n, np.float64)
        self.n = self.order.n
        self.out = None  # latest output from a fresh state
        self.fresh_at_s: float | None = None  # arrival time of that state
        self.stamp_s: float | None = None
        self.last_stamp_s: float | None = None
        self.stale = True  # no state yet: level 0
        self.next_tick_s: float | None = None
        self.counts = collections.Counter()
        self.malformed = collections.Counter()
        self.latency_s = collections.deque(maxlen=D.LATENCY_WINDOW)
        self.largest_batch = 0  # most messages read in one wake
        self.seq = 0
        self.latency_is = "arrival to reply sent" if per_message else "arrival to update done"
        self.log("every pad at level 0 until the first joint state")

    # ---- input
    def handle(self, data: bytes, arrival_s: float) -> None:
        """One datagram or line. Never raises: whatever goes wrong with a message is counted."""
        self.handle_batch(((data, arrival_s),))

    def handle_batch(self, items) -> None:
        """What one wake read, oldest first: (bytes, arrival time) pairs. Each is decoded and checked
        (and counted if malformed); the newest good state is evaluated, those before it are superseded.
        Never raises."""
        newest = None
        n = 0
        for data, arrival_s in items:
            n += 1
            try:
                state = self._decode(data, arrival_s)
            except BadMessage as e:
                newest = self._reject(e, arrival_s, newest)
                continue
            except Exception as e:  # a case the checks missed: fail safe and keep serving
                newest = self._reject(BadMessage("error", f"{type(e).__name__}: {e}"[:200]), arrival_s, newest)
                continue
            if state is not None:
                if newest is not None:
                    self.counts["superseded"] += 1
                newest = state
        self.counts["messages"] += n
        if n > self.largest_batch:
            self.largest_batch = n
        if newest is not None:
            self._use(*newest)

    def _decode(self, data: bytes, arrival_s: float):
        if len(data) > self.max_bytes:
            raise BadMessage("oversize", f"more than {self.max_bytes} bytes")
        try:
            msg = json.loads(data)
        except (ValueError, RecursionError):  # UnicodeDecodeError is a ValueError; deep nesting recurses
            raise BadMessage("json", "not valid JSON") from None
        stamp, x = joint_state(msg, self.order)
        return self._admit(stamp, x, arrival_s)

    def _admit(self, stamp, x, arrival_s: float):
        """A decoded state (stacked q, qd) -> (stamp, x, arrival) if it is a state the robot can be in
        and a new sample; None for a repeated or stale stamp. Raises ``BadMessage``."""
        fault = self.est.state_fault(x)
        if fault is not None:
            raise BadMessage(*fault)
        if stamp is not None:
            last = self.last_stamp_s
            if last is not None and last - D.STAMP_RESET_S < stamp <= last:
                self.counts["repeated_stamps"] += 1  # the same sample again, or out of order: not fresh
                return None
            if last is not None and stamp <= last:
                self.counts["stamp_resets"] += 1  # the sender's clock restarted (a rebooted controller)
            self.last_stamp_s = stamp
            if self.stamp_max_age_s is not None and time.time() - stamp > self.stamp_max_age_s:
                self.counts["stale_stamps"] += 1  # epoch stamps only (--stamp-max-age)
                return None
        return stamp, x, arrival_s

    def _reject(self, e: BadMessage, arrival_s: float, newest):
        """A malformed message within a batch; what stays the newest state after it."""
        if e.reason in DROP_REASONS and newest is not None:
            self.counts["superseded"] += 1  # an undefined state came after it: it is not the robot's now
            newest = None
        self.bad(e, arrival_s)
        return newest

    def bad(self, e: BadMessage, arrival_s: float) -> None:
        n = self.malformed[e.reason] = self.malformed[e.reason] + 1
        if n == 1 or math.log10(n).is_integer():  # the first, then at 10, 100, ...
            self.log(f"malformed message ({e.detail}); skipped, {n} of this kind so far")
        if e.reason in DROP_REASONS:  # an undefined or impossible state: do not keep the old one
            self._enter_stale(arrival_s, {"nonfinite": "a non-finite joint state",
                                          "range": "a joint state outside the robot's limits"}.get(
                                              e.reason, "a message that could not be handled"))

    def joint_state(self, stamp, q, qd, arrival_s: float) -> None:
        """One state in the model's order (a trace's row, an RTDE sample): the checks of a message
        (finite, within the robot's limits, a new stamp), then evaluated. Never raises."""
        try:
            state = self._admit(stamp, [*map(float, q), *map(float, qd)], arrival_s)
        except BadMessage as e:
            self.bad(e, arrival_s)
            return
        except Exception as e:
            self.bad(BadMessage("error", f"{type(e).__name__}: {e}"[:200]), arrival_s)
            return
        if state is not None:
            self._use(*state)

    def _use(self, stamp, x, arrival_s: float) -> None:
        """Evaluate the newest good state, unless it is older than the watchdog before or after."""
        now = self.clock()
        if now - arrival_s >= self.max_age_s:
            self._late(now, arrival_s)
            return
        try:
            out = self.est.update_valid(x[:self.n], x[self.n:])
        except Exception as e:  # fail safe and keep serving
            self.bad(BadMessage("error", f"{type(e).__name__}: {e}"[:200]), arrival_s)
            return
        done = self.clock()
        if done - arrival_s >= self.max_age_s:  # the update itself took it past the watchdog
            self._late(done, arrival_s)
            return
        self.out, self.fresh_at_s, self.stamp_s = out, arrival_s, stamp
        self.counts["fresh"] += 1
        if self.stale:
            self.stale = False
            if self.counts["fresh"] > 1 or self.counts["stale_episodes"]:
                self.log("joint states are back")
            else:
                self.log("first joint state")
        if self.per_message:
            self._emit(out, True, done)
        self.latency_s.append(self.clock() - arrival_s)

    def _late(self, now_s: float, arrival_s: float) -> None:
        n = self.counts["late"] = self.counts["late"] + 1
        if n == 1 or math.log10(n).is_integer():
            self.log(f"a joint state was {(now_s - arrival_s) * 1e3:.0f} ms old when it could be answered (the "
                     f"watchdog allows {self.max_age_s * 1e3:.0f} ms); not used, {n} so far")
        self._watchdog(now_s)

    # ---- timers
    def next_wake(self, now_s: float) -> float:
        if self.next_tick_s is None:
            self.next_tick_s = now_s
        wake = self.next_tick_s
        if not self.stale:
            wake = min(wake, self.fresh_at_s + self.max_age_s)
        return wake

    def _watchdog(self, now_s: float) -> None:
        if not self.stale and now_s - self.fresh_at_s >= self.max_age_s:
            self._enter_stale(now_s, f"no fresh joint state for {(now_s - self.fresh_at_s) * 1e3:.0f} ms")

    def tick(self, now_s: float) -> None:
        """The watchdog, and the output of a rate period that has come."""
        self._watchdog(now_s)
        if self.next_tick_s is None or now_s >= self.next_tick_s:
            if self.stale:
                self._emit(None, False, now_s)
            elif not self.per_message:
                self._emit(self.out, True, now_s)
            nt = (now_s if self.next_tick_s is None else self.next_tick_s) + self.period_s
            self.next_tick_s = nt if nt > now_s else now_s + self.period_s  # behind: skip, do not burst

    def _enter_stale(self, now_s: float, why: str) -> None:
        if not self.stale:
            self.stale = True
            self.counts["stale_episodes"] += 1
            self.log(f"{why}: every pad at level 0 until fresh states return")
            self._emit(None, False, now_s)
        self.out = None

    # ---- output
    def _emit(self, out, fresh: bool, t_s: float) -> None:
        if out is None:
            out = self.est.failsafe()
            self.counts["failsafe_replies"] += 1
        self.seq += 1
        self.counts["replies"] += 1
        # written out rather than json.dumps'd: the same object, in half the time (t_s and stamp_s
        # in full: they are times, and a stamp is echoed exactly)
        self._emit_line(
            f'{{"seq":{self.seq},"t_s":{_json_float(t_s)},"stamp_s":{_json_float(self.stamp_s if fresh else None)},'
            f'"fresh":{"true" if fresh else "false"},"levels":[{",".join(map(str, out.levels.tolist()))}],'
            f'"force_n":[{_json_numbers(out.force_n)}],"effective_mass_kg":[{_json_numbers(out.effective_mass_kg)}],'
            f'"speed_m_s":[{_json_numbers(out.speed_m_s)}]'
            + ("" if self.pad_thresholds_n is None else
               f',"threshold_n":[{_json_numbers(self.pad_thresholds_n[np.clip(out.levels, 0, 2)])}]') + "}")

    COUNTS = ("messages", "fresh", "superseded", "late", "kernel_dropped", "replies", "failsafe_replies",
              "stale_episodes", "stale_stamps", "repeated_stamps", "stamp_resets")

    def finish(self, now_s: float, why: str) -> dict:
        """The last line (every pad at level 0: whoever reads it must not keep an old answer) and
        the statistics."""
        self.stamp_s = None
        self._emit(None, False, now_s)
        stats = {"stopped": why, **{k: self.counts[k] for k in self.COUNTS}, "largest_batch": self.largest_batch,
                 "malformed": sum(self.malformed.values()), "malformed_by_reason": dict(self.malformed),
                 "latency_us": percentiles_us(self.latency_s), "latency_is": self.latency_is}
        lat = stats["latency_us"]
        summary = (f"stopped ({why}): {stats['messages']} messages, {stats['replies']} replies; "
                   + (f"latency p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, max {lat['max']:.0f} us "
                      f"({stats['latency_is']}); " if lat["n"] else "")
                   + f"{stats['malformed']} malformed, {stats['stale_episodes']} stale episodes, "
                     f"{stats['stale_stamps'] + stats['repeated_stamps']} stale or repeated stamps, "
                     f"{stats['superseded']} superseded by newer states, {stats['late']} too old to answer, "
                     f"{stats['kernel_dropped']} dropped by the kernel (receive buffer full)")
        self.log(summary)
        print("skinjax serve: stats " + json.dumps(stats), file=sys.stderr, flush=True)
        return stats


# ----------------------------------------------------------------------------- addresses, sources
def parse_address(field: str, text: str, default_host: str | None = None) -> tuple[str, int]:
    host, sep, port = str(text).rpartition(":")
    if not sep:
        host = default_host
    if not host:
        raise InputError(field, f"expected HOST:PORT, got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise InputError(field, f"port {port!r} is not a number") from None
    if not 0 <= p <= 65535:
        raise InputError(field, f"port must be in [0, 65535] (got {p})")
    return host.strip("[]"), p


def is_loopback(host: str) -> bool:
    import ipaddress

    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# Linux socket options Python does not name (asm-generic values; the few architectures with other
# numbers get no kernel times and fall back to the read's time, which the log says).
SO_TIMESTAMPNS = 35  # each datagram's kernel receive time (CLOCK_REALTIME), a struct timespec
SO_RXQ_OVFL = 40  # the count of datagrams the kernel dropped because the receive buffer was full
_TIME_NS_STRUCT = struct.Struct("@ll")
_UINT32 = struct.Struct("@I")
_KERNEL_TIMES = sys.platform == "linux" and platform.machine().lower().rstrip("0123456789") not in (
    "sparc", "parisc", "alpha", "mips")


class UdpSource:
    """Datagrams on a UDP socket. Every wake reads all that is queued (up to ``drain_max``), each with
    its kernel receive time: a burst is answered by its newest state, and a state that sat in the
    queue is judged by its real age."""

    drain_max = 256  # datagrams per wake at most (~4 ms of checks): a flood must not starve the timers

    def __init__(self, host: str, port: int, max_bytes: int, log: Callable[[str], None] | None = None):
        self.sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as e:
            raise InputError("--udp", f"cannot listen on {host}:{port}: {e.strerror or e}") from None
        self.sock.setblocking(False)
        self.bufsize = max_bytes + 1  # one byte more shows an oversize datagram
        self.eof = False
        self.name = "udp {}:{}".format(*self.sock.getsockname()[:2])
        self.kernel_times = False
        if _KERNEL_TIMES:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                self.kernel_times = self.sock.getsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS) == 1
                self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
            except OSError:
                pass
        if not self.kernel_times:
            (log or (lambda t: print(f"skinjax serve: {t}", file=sys.stderr, flush=True)))(
                "no kernel receive times on this system: a datagram's age is judged from when it is read")
        self.ancsize = socket.CMSG_SPACE(_TIME_NS_STRUCT.size) + socket.CMSG_SPACE(_UINT32.size)

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    def read(self, loop: Loop) -> None:
        recvmsg, bufsize, ancsize = self.sock.recvmsg, self.bufsize, self.ancsize
        got = []
        for _ in range(self.drain_max):
            try:
                data, anc, _flags, _addr = recvmsg(bufsize, ancsize)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable from an earlier reply: not input
                continue
            got.append((data, anc))
        if not got:
            return
        # both clocks read together, after the reads: a kernel (realtime) time becomes an age, then a
        # time on the loop's monotonic clock. A realtime clock stepped back reads as age 0 (as read
        # now); stepped forward, as old (level 0): never younger than it is, bar the step back.
        now_real, now = time.time(), loop.clock()
        items = []
        for data, anc in got:
            arrival = now
            for level, kind, value in anc:
                if level != socket.SOL_SOCKET:
                    continue
                if kind == SO_TIMESTAMPNS and len(value) >= _TIME_NS_STRUCT.size:
                    sec, ns = _TIME_NS_STRUCT.unpack_from(value)
                    age = now_real - (sec + ns * 1e-9)
                    if age > 0.0:
                        arrival = now - age
                elif kind == SO_RXQ_OVFL and len(value) >= _UINT32.size:
                    loop.counts["kernel_dropped"] = _UINT32.unpack_from(value)[0]  # cumulative, since the bind
            items.append((data, arrival))
        loop.handle_batch(items)


class StdinSource:
    """JSON lines on stdin. Every wake reads all that is buffered (up to ``drain_chunks`` reads):
    the lines of one wake are one batch, answered by its newest state. A pipe has no receive time:
    a line's age is judged from the read."""

    drain_chunks = 4  # 64 KiB reads per wake at most (a pipe holds 64 KiB): ~20 ms of checks

    def __init__(self, max_bytes: int, stream=None):
        self.fd = (stream or sys.stdin.buffer).fileno()
        self.was_blocking = os.get_blocking(self.fd)
        os.set_blocking(self.fd, False)  # the flag is shared with whoever else holds the terminal: restored in close
        self.buf = b""
        self.max_bytes = max_bytes
        self.skipping = False  # inside an oversize line: drop it up to its newline
        self.eof = False
        self.name = "stdin"

    def fileno(self) -> int:
        return self.fd

    def close(self) -> None:
        os.set_blocking(self.fd, self.was_blocking)

    def read(self, loop: Loop) -> None:
        chunks = []
        for _ in range(self.drain_chunks):
            try:
                chunk = os.read(self.fd, 1 << 16)
            except (BlockingIOError, InterruptedError):
                break
            if not chunk:
                self.eof = True
                chunks.append(b"\n")  # a last line without its newline still counts
                break
            chunks.append(chunk)
        if not chunks:
            return
        now = loop.clock()
        lines = []
        for chunk in chunks:
            self.buf += chunk
            *complete, self.buf = self.buf.split(b"\n")
            for line in complete:
                if self.skipping:
                    self.skipping = False
                    continue
                if line.strip():
                    lines.append((line, now))
            if len(self.buf) > self.max_bytes and not self.skipping:
                lines.append((self.buf, now))  # counted as oversize
                self.buf, self.skipping = b"", True
            elif self.skipping:
                self.buf = b""
        loop.handle_batch(lines)


class RtdeSource:
    """A UR controller through ``ur_rtde``'s receive interface (actual_q, actual_qd, timestamp only).
    Polled; its timestamp is the controller's uptime, so freshness is "the stamp advanced", and a
    sample's arrival is the poll that saw it advance."""

    poll_s = 0.002

    def __init__(self, host: str, frequency_hz: float = D.RTDE_FREQUENCY_HZ, module=None):
        if module is None:
            try:
                import rtde_receive as module
            except ImportError:
                raise InputError("--rtde", "needs ur_rtde, the optional extra: pip install 'skinjax[ur]'") from None
        self.module, self.host, self.frequency_hz = module, host, frequency_hz
        self.r = None
        self.next_connect_s = 0.0
        self.eof = False
        self.name = f"rtde {host}"
        self._connect(time.monotonic(), first=True)

    def _connect(self, now_s: float, first: bool = False) -> None:
        self.next_connect_s = now_s + D.RTDE_RECONNECT_S
        try:
            if self.r is None:
                self.r = self.module.RTDEReceiveInterface(self.host, self.frequency_hz,
                                                          ["actual_q", "actual_qd", "timestamp"])
            elif not self.r.isConnected():
                self.r.reconnect()
        except Exception as e:  # a robot that is off or unreachable is not a reason to stop
            if first:
                print(f"skinjax serve: rtde {self.host}: {e}; retrying every {D.RTDE_RECONNECT_S:g} s",
                      file=sys.stderr, flush=True)

    def poll(self, loop: Loop) -> None:
        now = loop.clock()
        if self.r is None or not self.r.isConnected():
            if now >= self.next_connect_s:
                self._connect(now)
            return
        try:
            msg = {"t": float(self.r.getTimestamp()), "q": [float(x) for x in self.r.getActualQ()],
                   "qd": [float(x) for x in self.r.getActualQd()]}
        except Exception:  # a connection lost between the calls: nothing fresh, the watchdog decides
            return
        # ur_rtde keeps only the controller's newest sample: each poll is a batch of one
        loop.counts["messages"] += 1
        try:
            stamp, x = joint_state(msg, loop.order)
        except BadMessage as e:
            loop.bad(e, now)
            return
        loop.joint_state(stamp, x[:loop.n], x[loop.n:], now)


def run_loop(loop: Loop, source) -> dict:
    """Serve until SIGINT/SIGTERM or the end of the input."""
    stop = []
    wake_r, wake_w = socket.socketpair()
    for s in (wake_r, wake_w):
        s.setblocking(False)
    old_fd = signal.set_wakeup_fd(wake_w.fileno(), warn_on_full_buffer=False)
    handler = lambda signum, frame: stop.append(signal.Signals(signum).name)
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    # select() also takes a regular file on stdin (always readable), which epoll refuses
    sel = selectors.SelectSelector() if isinstance(source, StdinSource) else selectors.DefaultSelector()
    sel.register(wake_r, selectors.EVENT_READ)
    polled = isinstance(source, RtdeSource)
    if not polled:
        sel.register(source, selectors.EVENT_READ)
    loop.log(f"listening on {source.name}; replies every {loop.period_s * 1e3:g} ms"
             + (" and per message" if loop.per_message else ""))
    try:
        while not stop and not source.eof:
            now = loop.clock()
            wake = loop.next_wake(now)
            if polled:
                wake = min(wake, now + source.poll_s)
            for key, _ in sel.select(max(0.0, wake - now)):
                if key.fileobj is wake_r:
                    try:
                        wake_r.recv(64)
                    except BlockingIOError:
                        pass
                else:
                    source.read(loop)
            if polled:
                source.poll(loop)
            loop.tick(loop.clock())
    finally:
        signal.set_wakeup_fd(old_fd)
        for s, h in old.items():
            signal.signal(s, h)
        sel.close()
        wake_r.close()
        wake_w.close()
        if hasattr(source, "close"):
            source.close()
    return loop.finish(loop.clock(), stop[0] if stop else "end of input")


# ----------------------------------------------------------------------------- replay
def read_trace(path: str, n_joints: int = 6):
    """A trace of ``skinjax run --trace`` (parquet or CSV); t_s, q0_rad.., qd0_rad_s.. (one each per
    joint of the robot) at least."""
    import pandas as pd

    p = str(path)
    try:
        df = pd.read_parquet(p) if p.endswith(".parquet") else pd.read_csv(p)
    except FileNotFoundError:
        raise InputError("--replay", f"no such file {p!r}") from None
    except Exception as e:
        raise InputError("--replay", f"cannot read {p!r} as {'parquet' if p.endswith('.parquet') else 'CSV'}: "
                                     f"{e}") from None
    trace_q, trace_qd = trace_columns(n_joints)
    missing = [c for c in ("t_s", *trace_q, *trace_qd) if c not in df.columns]
    if missing:
        raise InputError("--replay", f"{p!r} lacks the columns {', '.join(missing)}")
    for c in ("t_s", *trace_q, *trace_qd):
        try:
            df[c] = df[c].astype(np.float64)
        except (TypeError, ValueError):
            raise InputError("--replay", f"column {c} of {p!r} is not numeric") from None
    if len(df) == 0:
        raise InputError("--replay", f"{p!r} has no rows")
    if not df["t_s"].is_monotonic_increasing:
        raise InputError("--replay", f"t_s of {p!r} goes backwards")
    return df


def replay(loop: Loop, df, speed: float = 1.0) -> dict:
    """Feed a trace through ``loop`` on the trace's clock. At a rate, the output of a period is the
    state of the first row in it, as the rollout latches its policy (``rollout.common.crossed``);
    every row goes through the same checks as a live state (finite, within the robot's limits)."""
    t = df["t_s"].to_numpy(np.float64)
    trace_q, trace_qd = trace_columns(loop.order.n)
    Q, QD = df[list(trace_q)].to_numpy(np.float64), df[list(trace_qd)].to_numpy(np.float64)
    clock_t = [t[0] if len(t) else 0.0]
    loop.clock = lambda: clock_t[0]
    rate = 1.0 / loop.period_s
    start = time.monotonic()
    prev = None
    for i in range(len(t)):
        ti = float(t[i])
        if speed > 0:
            delay = start + (ti - t[0]) / speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        if prev is not None and ti - prev > loop.max_age_s and not loop.stale:
            loop.tick(prev + loop.max_age_s + 1e-9)  # a gap in the trace: the watchdog's answer
        clock_t[0] = ti
        loop.counts["messages"] += 1  # each row arrives at its t_s: a batch of one, its age 0 on the trace's clock
        if not math.isfinite(ti):
            loop.bad(BadMessage("nonfinite", f"row {i} has a non-finite value"), ti)
        else:
            loop.joint_state(None, Q[i], QD[i], ti)  # the checks of a live state: finite, within the limits
        due = prev is None or math.floor(ti * rate + 1e-4) != math.floor(prev * rate + 1e-4)
        if due and not loop.per_message:
            loop.next_tick_s = None
            loop.tick(ti)
        prev = ti
    loop.latency_s.clear()  # on the trace's clock there is no latency to measure
    loop.latency_is = "not measured in a replay"
    return loop.finish(clock_t[0], "end of trace")


# ----------------------------------------------------------------------------- command
# what a setting file fixes in ``serve`` (flag, its column or None for the file's [sim], its default); each
# flag defaults to None (not given): given beside --config, even at its default, it is refused
SETTING_FLAGS = (("policy", "policy", "effective_mass"), ("human_mass", "human_mass_kg", D.HUMAN_MASS_KG),
                 ("stiffness", "stiffness_n_m", D.STIFFNESS_N_M), ("force_limit", "force_limit_n", D.FORCE_LIMIT_N),
                 ("robot", None, "nominal"), ("mass_set", None, None), ("paper_compat", None, False))


def apply_setting(args) -> tuple[np.ndarray, tuple[int, int, int], tuple[float, float, float]]:
    """``--config SETTING.toml`` (``skinjax pareto --export``): the policy, mass, stiffness, force limit,
    robot, per-part levels and per-part force limits from the file (a flag given beside it is refused:
    one source of truth); returns each level's pressure threshold (N), the per-part levels and the
    per-part F_lim (NaN: the force limit)."""
    from skinjax import params as P
    from skinjax.sweeps import setting

    s, v, thresholds_n = setting.for_live(args.config, args, [(flag, default) for flag, _, default in SETTING_FLAGS])
    for flag, col, default in SETTING_FLAGS:
        setattr(args, flag, s.sim.get(flag, default) if col is None else v[col])
    return (thresholds_n, (int(v["upper_arm_level"]), int(v["lower_arm_level"]), int(v["hand_level"])),
            tuple(float(v[c]) for c in P.PART_FORCE_LIMITS))


def start_line(args, est, levels, part_limits) -> str:
    """What ``serve`` serves, in one line: the policy, robot, limits and setting file."""
    parts = ", ".join(f"{name} {'-' if math.isnan(f) else f'{f:g} N'}"
                      for name, f in zip(("upper_arm", "lower_arm", "hand"), part_limits))
    return (f"skinjax serve: policy {args.policy}, robot {est.meta.robot} ({est.n_joints} joints"
            f"{', mass set ' + args.mass_set if args.mass_set else ''}{', paper-compat' if args.paper_compat else ''}),"
            f" force limit {args.force_limit:g} N (per part: {parts}), human mass {args.human_mass:g} kg,"
            f" stiffness {args.stiffness:g} N/m, levels upper/lower/hand {'/'.join(str(x) for x in levels)},"
            f" setting {getattr(args, 'config', None) or 'none (flags and defaults)'}")


class OutputClosed(Exception):
    """stdout's reader went away (a broken pipe): ``serve`` stops as at the end of its input."""


def main(args) -> int:
    from skinjax import policies, realtime
    from skinjax.sweeps import setting

    thresholds_n, levels, part_limits = None, D.BODY_PART_LEVELS, (float("nan"),) * 3
    if getattr(args, "config", None):
        thresholds_n, levels, part_limits = apply_setting(args)
    else:
        setting.fill_defaults(args, [(flag, default) for flag, _, default in SETTING_FLAGS])
    policies.get(args.policy)  # an unregistered policy: InputError("policy", ...) before anything opens
    sources = [n for n in ("stdin", "udp", "rtde", "replay") if getattr(args, n) not in (None, False)]
    if len(sources) != 1:
        raise InputError("input", "give exactly one of --stdin, --udp [HOST:]PORT, --rtde HOST, --replay FILE"
                         + (f" (got {', '.join('--' + s for s in sources)})" if sources else ""))
    if not (math.isfinite(args.rate) and 0 < args.rate <= 10_000):
        raise InputError("--rate", f"must be in (0, 10000] Hz (got {args.rate:g})")
    if not 64 <= args.max_bytes <= 65507:
        raise InputError("--max-bytes", f"must be in [64, 65507] (got {args.max_bytes})")
    if args.stamp_max_age is not None and not (math.isfinite(args.stamp_max_age) and args.stamp_max_age > 0):
        raise InputError("--stamp-max-age", f"must be a positive number of seconds (got {args.stamp_max_age:g})")
    if not (math.isfinite(args.speed) and args.speed >= 0):
        raise InputError("--speed", f"must be >= 0 (0: as fast as possible; got {args.speed:g})")
    bind = args.bind or D.SERVE_BIND_HOST
    if args.udp is not None:
        host, port = parse_address("--udp", args.udp, default_host=bind)
        if not is_loopback(host) and host != args.bind:
            raise InputError("--udp", f"{host} is not loopback; pass --bind {host} to listen there on purpose")
    reply = parse_address("--reply", args.reply) if args.reply else None
    if reply is not None:
        try:  # a name that does not resolve would fail every send, silently
            socket.getaddrinfo(reply[0], reply[1], type=socket.SOCK_DGRAM)
        except OSError as e:
            raise InputError("--reply", f"cannot resolve {reply[0]!r}: {e.strerror or e}") from None
    est = realtime.ThresholdEstimator(
        realtime.PolicySetting(policy=args.policy, human_mass_kg=args.human_mass, stiffness_n_m=args.stiffness,
                               force_limit_n=args.force_limit, body_part_levels=levels,
                               part_force_limits_n=part_limits),
        system=realtime.served_system(getattr(args, "robot", "nominal"), args.mass_set, args.paper_compat))
    if args.rtde is not None and est.n_joints != 6:
        raise InputError("--rtde", f"reads a UR controller's 6 joints; robot {est.meta.robot!r} has {est.n_joints}")
    df = read_trace(args.replay, est.n_joints) if args.replay else None

    if reply is not None:
        out_sock = socket.socket(socket.AF_INET6 if ":" in reply[0] else socket.AF_INET, socket.SOCK_DGRAM)

        def emit(line: str) -> None:
            try:
                out_sock.sendto(line.encode(), reply)
            except OSError:  # nobody listening yet: the next period tries again
                pass
    else:
        write = sys.stdout.write

        def emit(line: str) -> None:
            try:
                write(line + "\n")
                sys.stdout.flush()
            except BrokenPipeError:  # its reader ended (`| head`): stop, and still report (stderr)
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # the last line, exit: no error
                raise OutputClosed from None

    est.update(est.start_pose_rad, np.zeros(est.n_joints))  # one-time costs (the jitted path compiles) first
    # the heap so far (JAX, MuJoCo, pandas: ~10^6 objects) out of the collector's reach: a full
    # collection walking it would stall a reply for milliseconds; what the loop allocates is still collected
    gc.collect()
    gc.freeze()
    source = None
    if args.stdin:
        source = StdinSource(args.max_bytes)
    elif args.udp is not None:
        source = UdpSource(host, port, args.max_bytes)
    elif args.rtde is not None:
        source = RtdeSource(args.rtde, args.rtde_frequency)
    # every input accepted and the source open: say what is served, in one line
    print(start_line(args, est, levels, part_limits), file=sys.stderr, flush=True)
    loop = Loop(est, emit, rate_hz=args.rate, per_message=args.per_message, stamp_max_age_s=args.stamp_max_age,
                max_bytes=args.max_bytes, pad_thresholds_n=thresholds_n)
    try:
        if df is not None:
            replay(loop, df, speed=args.speed)
        else:
            run_loop(loop, source)
    except OutputClosed:  # the loop has stopped (run_loop closed its source): its stop line and counts
        loop.finish(loop.clock(), "stdout closed")
    return 0
