"""``skinjax run``: one rollout on MuJoCo C paced to wall-clock time (docs/method.md §13).

The rollout is the C backend's own (``backends.mujoco_c.run`` with a batch of one); its per-tick
hook paces it (``--speed``), shows it (the MuJoCo viewer when a display exists, otherwise a one-line
status), writes a trace that ``skinjax serve --replay`` reads, and records a video offscreen
(``mujoco.Renderer``) with the pads coloured by level and the contact force written on it.
"""
from __future__ import annotations

import math
import os
import pathlib
import sys
import time

import numpy as np

from skinjax import defaults as D
from skinjax.errors import InputError

LEVEL_RGBA = np.array([[0.85, 0.15, 0.1, 1.0], [0.95, 0.65, 0.1, 1.0], [0.2, 0.7, 0.25, 1.0]])  # 0 red .. 2 green
MODE_NAMES = ("TASK", "STOPPED", "AVOID_AWAY", "AVOID_RETURN")


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform == "win32"


def trace_columns(n_pads: int, thresholds: bool = False) -> list[str]:
    cols = ["t_s", *(f"q{i}_rad" for i in range(6)), *(f"qd{i}_rad_s" for i in range(6))]
    for name in ("level", "pressure", "force_n", "force_est_n", "mass_est_kg"):
        cols += [f"pad{p}_{name}" for p in range(n_pads)]
    return cols + ["contact_force_n", "firing", "mode", "phase"] + (
        [f"pad{p}_threshold_n" for p in range(n_pads)] if thresholds else [])


class Trace:
    """Per-tick rows: time, joint state, per-pad level, lagged pressure (fraction of the range),
    peak pad force, the policy's estimates, the body part's contact force, firing, mode, phase;
    with ``thresholds_n`` (each level's pressure threshold, N: ``run --config``) each pad's threshold
    at its level, what an integrator writes to the skin controller."""

    def __init__(self, n_pads: int, thresholds_n: np.ndarray | None = None):
        self.columns = trace_columns(n_pads, thresholds_n is not None)
        self.thresholds_n = thresholds_n
        self.rows: list[np.ndarray] = []

    def add(self, v, slot: int = 0) -> None:
        cs, kin, sens = v.cs, v.kin, v.sens
        g = lambda x: np.asarray(x)[slot]
        self.rows.append(np.concatenate([
            [g(cs.t_s)], kin.q[slot], kin.qd[slot], g(cs.thresholds.levels), g(cs.detection.pressure),
            sens.pad_force_max_n[slot], g(cs.thresholds.force_n), g(cs.thresholds.mass_kg),
            [sens.contact_force_max_n[slot], g(cs.detection.firing), g(cs.reaction.mode), g(cs.task.phase)],
            [] if self.thresholds_n is None else self.thresholds_n[np.clip(g(cs.thresholds.levels), 0, 2)],
        ]).astype(np.float64))

    def frame(self):
        import pandas as pd

        df = pd.DataFrame(np.stack(self.rows) if self.rows else np.zeros((0, len(self.columns))), columns=self.columns)
        ints = [c for c in df.columns if c.endswith("_level")] + ["firing", "mode", "phase"]
        return df.astype({c: np.int32 for c in ints})

    def write(self, path: pathlib.Path) -> None:
        from skinjax import files

        df = self.frame()
        if path.suffix == ".parquet":
            files.atomic_write_parquet(df, path)
        else:
            files.atomic_write_csv(df, path, float_format="%.17g")  # round-trips float64 exactly


class Recorder:
    """Offscreen frames at ``fps`` of simulated time: pads coloured by level, the contact force and
    the time written in a corner; saved as GIF (Pillow) or MP4 (imageio, if installed)."""

    def __init__(self, m, meta, path: pathlib.Path, size_px=D.RECORD_SIZE_PX, fps: float = D.RECORD_FPS):
        import copy

        import mujoco

        self.mujoco = mujoco
        self.path, self.fps, self.meta = path, fps, meta
        self.m = copy.copy(m)  # its pad colours change; the simulated models stay as they are
        self.d = mujoco.MjData(self.m)
        w, h = size_px
        self.m.vis.global_.offwidth, self.m.vis.global_.offheight = max(w, 640), max(h, 480)
        try:
            self.renderer = mujoco.Renderer(self.m, height=h, width=w)
        except Exception as e:
            gl = os.environ.get("MUJOCO_GL", "glfw (default)")
            raise InputError("--record", f"no offscreen OpenGL here (MUJOCO_GL={gl}: {e}); try MUJOCO_GL=egl "
                                         "or MUJOCO_GL=osmesa") from None
        self.cam = mujoco.MjvCamera()
        self.cam.lookat[:] = (0.35, 0.45, 0.35)
        self.cam.distance, self.cam.azimuth, self.cam.elevation = 2.3, 135.0, -25.0
        self.frames: list[np.ndarray] = []
        self.next_t_s = 0.0
        self.full = mujoco.mjtState.mjSTATE_FULLPHYSICS

    def add(self, v, slot: int = 0) -> None:
        t = float(np.asarray(v.cs.t_s)[slot])
        if t + 1e-9 < self.next_t_s:
            return
        self.next_t_s += 1.0 / self.fps
        mj = self.mujoco
        mj.mj_setState(self.m, self.d, v.state[slot], self.full)
        mj.mj_forward(self.m, self.d)
        levels = np.asarray(v.cs.thresholds.levels)[slot]
        self.m.geom_rgba[self.meta.pad_geom_ids] = LEVEL_RGBA[np.clip(levels, 0, 2)]
        self.renderer.update_scene(self.d, camera=self.cam)
        img = self.renderer.render().copy()
        force = float(v.sens.contact_force_max_n[slot])
        self.frames.append(_caption(img, f"t {t:5.2f} s  contact {force:6.1f} N  levels "
                                         + "".join(str(int(x)) for x in levels)))

    def close(self) -> None:
        self.renderer.close()

    def write(self) -> int:
        write_video(self.path, self.frames, self.fps)
        return len(self.frames)


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    im = Image.fromarray(img)
    draw = ImageDraw.Draw(im)
    draw.rectangle((0, 0, im.width, 14), fill=(0, 0, 0))
    draw.text((4, 2), text, fill=(255, 255, 255))
    return np.asarray(im)


def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in str(text).lower().split("x"))
    except ValueError:
        raise InputError("--record-size", f"expected WIDTHxHEIGHT, e.g. 480x360 (got {text!r})") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise InputError("--record-size", f"each side must be in [16, 4096] pixels (got {w}x{h})")
    return w, h


def check_video_path(path: pathlib.Path) -> None:
    if path.suffix.lower() not in (".gif", ".mp4"):
        raise InputError("--record", f"write .gif or .mp4 (got {path.name!r})")
    if path.suffix.lower() == ".mp4":
        try:
            import imageio.v3  # noqa: F401
        except ImportError:
            raise InputError("--record", "writing .mp4 needs imageio with ffmpeg (pip install 'imageio[ffmpeg]'); "
                                         ".gif needs nothing more") from None


def write_video(path: pathlib.Path, frames: list[np.ndarray], fps: float) -> None:
    from skinjax import files

    def write(tmp: str) -> None:
        if path.suffix.lower() == ".gif":
            from PIL import Image

            ims = [Image.fromarray(f) for f in frames]
            ims[0].save(tmp, format="GIF", save_all=True, append_images=ims[1:], duration=round(1000 / fps), loop=0)
        else:
            import imageio.v3 as iio

            iio.imwrite(tmp, np.stack(frames), fps=fps, extension=".mp4")

    files.atomic_write(path, write)


class Status:
    """One line on stderr, rewritten a few times a second."""

    def __init__(self, every_s: float = 0.2):
        self.every_s, self.next_s, self.shown = every_s, 0.0, False

    def add(self, v, slot: int = 0, force: bool = False) -> None:
        now = time.monotonic()
        if now < self.next_s and not force:
            return
        self.next_s = now + self.every_s
        g = lambda x: np.asarray(x)[slot]
        levels = "".join(str(int(x)) for x in g(v.cs.thresholds.levels))
        mode = MODE_NAMES[int(g(v.cs.reaction.mode))]
        sys.stderr.write(f"\rt {float(g(v.cs.t_s)):6.2f} s  phase {int(g(v.cs.task.phase))}  {mode:<12} "
                         f"levels {levels}  contact {float(v.sens.contact_force_max_n[slot]):6.1f} N  "
                         f"{'FIRING' if bool(g(v.cs.detection.firing)) else '      '}")
        sys.stderr.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\n")


class Viewer:
    def __init__(self, m, meta):
        import copy

        import mujoco
        import mujoco.viewer

        self.mujoco, self.meta = mujoco, meta
        self.m = copy.copy(m)
        self.d = mujoco.MjData(self.m)
        self.handle = mujoco.viewer.launch_passive(self.m, self.d)

    def add(self, v, slot: int = 0) -> None:
        if not self.handle.is_running():
            raise KeyboardInterrupt  # the window was closed
        mj = self.mujoco
        with self.handle.lock():
            mj.mj_setState(self.m, self.d, v.state[slot], mj.mjtState.mjSTATE_FULLPHYSICS)
            mj.mj_forward(self.m, self.d)
            levels = np.asarray(v.cs.thresholds.levels)[slot]
            self.m.geom_rgba[self.meta.pad_geom_ids] = LEVEL_RGBA[np.clip(levels, 0, 2)]
        self.handle.sync()

    def close(self) -> None:
        self.handle.close()


class Pacer:
    """Holds the rollout to ``speed`` simulated seconds per wall second (0: no waiting)."""

    def __init__(self, speed: float):
        self.speed, self.start, self.first_tick_wall_s = speed, None, None

    def add(self, v, slot: int = 0) -> None:
        if self.first_tick_wall_s is None:  # after the controller's compile (or its cache load)
            self.first_tick_wall_s = time.monotonic()
        if self.speed <= 0:
            return
        t = float(np.asarray(v.cs.t_s)[slot])
        if self.start is None:
            self.start = time.monotonic() - t / self.speed
        delay = self.start + t / self.speed - time.monotonic()
        if delay > 0:
            time.sleep(delay)


class LastLevels:
    """The pads' threshold levels after the latest tick (slot 0)."""

    def __init__(self, n_pads: int):
        self.levels = np.zeros(n_pads, np.int64)

    def add(self, v, slot: int = 0) -> None:
        self.levels = np.asarray(v.cs.thresholds.levels)[slot].astype(np.int64)


# what a setting file fixes in ``run`` (flag, its default); each flag defaults to None (not given):
# given beside --config, even at its default, it is refused
RUN_SETTING_FLAGS = (("policy", "effective_mass"), ("reaction", "stop"), ("v_max", D.V_MAX_M_S),
                     ("human_mass", D.HUMAN_MASS_KG), ("stiffness", D.STIFFNESS_N_M),
                     ("force_limit", D.FORCE_LIMIT_N), ("region", ""), ("paper_compat", False))


def setting_rollout(args):
    """``run --config SETTING.toml``: the rollout of the setting (every parameter column it fixes)
    in ``--scenario`` with ``--seed`` / ``--rep``; its ``[sim]`` (robot, task) and each level's
    pressure threshold (N). A flag the file sets, given beside it, is refused (one source of truth);
    a scenario outside the file's claim runs, with a note."""
    import pandas as pd

    from skinjax.sweeps import setting

    s, _, thresholds_n = setting.for_live(args.config, args, RUN_SETTING_FLAGS)
    if s.scenarios and args.scenario not in s.scenarios:  # a file without [claim] names none
        print(f"skinjax run: note: {args.scenario!r} is not among the scenarios the setting was chosen on "
              f"({', '.join(s.scenarios)})", file=sys.stderr)
    df = pd.DataFrame({"scenario": [args.scenario], "seed": [args.seed], "rep": [args.rep]})
    for k, v in s.values.items():
        df[k] = [v]
    return df, s.sim, thresholds_n  # ``load`` admits only SimConfig's fields in setting.SETTING_SIM


def main(args) -> int:
    import copy

    from skinjax import backends, params as P, rollout, simulate, system
    from skinjax.rollout import SimConfig

    if not (math.isfinite(args.speed) and 0 <= args.speed <= 1000):
        raise InputError("--speed", f"must be in [0, 1000] (0: as fast as possible; got {args.speed:g})")
    if not 0 < args.max_time <= D.MAX_TIME_LIMIT_S:
        raise InputError("--max-time", f"must be in (0, {D.MAX_TIME_LIMIT_S:g}] s (got {args.max_time:g})")
    if not 0 <= args.seed < 2**31 or not 0 <= args.rep < 2**31:
        raise InputError("--seed", "seed and rep must be in [0, 2^31)")
    from skinjax import files

    # output paths checked before anything runs: a directory, a bad suffix or a read-only place
    trace_path = files.check_file(args.trace, "--trace", (".parquet", ".csv")) if args.trace else None
    rec_path = files.check_file(args.record, "--record", (".gif", ".mp4")) if args.record else None
    if rec_path is not None:
        check_video_path(rec_path)
    size_px = parse_size(args.record_size)
    if not (math.isfinite(args.record_fps) and 0 < args.record_fps <= D.CONTROL_RATE_HZ):
        raise InputError("--record-fps", f"must be in (0, {D.CONTROL_RATE_HZ:g}] (got {args.record_fps:g})")
    thresholds_n = None
    if getattr(args, "config", None):
        df, sim, thresholds_n = setting_rollout(args)
        cfg = SimConfig(max_time_s=args.max_time, **sim)
    else:
        from skinjax.sweeps import setting

        setting.fill_defaults(args, RUN_SETTING_FLAGS)
        df = P.grid(policy=args.policy, reaction=args.reaction, scenario=args.scenario, v_max_m_s=args.v_max,
                    human_mass_kg=args.human_mass, stiffness_n_m=args.stiffness, force_limit_n=args.force_limit,
                    region=args.region, seed=args.seed, rep=args.rep)
        cfg = SimConfig(max_time_s=args.max_time, paper_compat=args.paper_compat)
    prm = P.to_params(df, cfg)  # validates every value before anything runs
    sys_ = system.build(cfg)
    m, meta = copy.copy(sys_.model), sys_.meta  # the viewer colours the pads in its own copy

    pacer = Pacer(args.speed)
    hooks: list = [pacer]
    trace = Trace(meta.n_pads, thresholds_n) if trace_path is not None else None
    recorder = Recorder(m, meta, rec_path, size_px, args.record_fps) if rec_path is not None else None
    viewer = None
    if args.viewer and has_display():
        try:
            viewer = Viewer(m, meta)
        except Exception as e:  # a display that cannot open a GL window: the status line instead
            print(f"skinjax run: no viewer ({e}); showing a status line", file=sys.stderr)
    elif args.viewer:
        note = "" if args.quiet else "; a status line instead"
        print(f"skinjax run: no display for the viewer{note}", file=sys.stderr)
    status = None if viewer is not None or args.quiet else Status()
    last_levels = LastLevels(meta.n_pads) if thresholds_n is not None else None  # only --config reports them
    hooks += [h for h in (trace, recorder, viewer, status, last_levels) if h is not None]

    def on_tick(v) -> None:
        for h in hooks:
            h.add(v)

    try:
        res = backends.run(prm, cfg, backend="mujoco", on_tick=on_tick)
    finally:
        if status is not None:
            status.close()
        if viewer is not None:
            viewer.close()
    wall_s = time.monotonic() - (pacer.first_tick_wall_s or time.monotonic())
    frame = P.table(df).reset_index(drop=True)
    import pandas as pd

    out = pd.concat([frame, pd.DataFrame(rollout.results(res.state, prm))], axis=1)
    print(simulate.summary_line(next(out.itertuples())))
    if thresholds_n is not None:
        per_pad = thresholds_n[np.clip(last_levels.levels, 0, 2)]
        print(f"--config {args.config}: pressure thresholds of levels 0, 1, 2: "
              f"{', '.join(f'{x:g}' for x in thresholds_n)} N; per pad at the end: "
              f"{', '.join(f'{x:g}' for x in per_pad)} N")
    print(f"simulated {float(out.task_time_s.iloc[0]):.2f} s in {wall_s:.2f} s wall time from the first tick "
          f"(--speed {args.speed:g})")
    if trace is not None:
        trace.write(trace_path)
        print(f"wrote {len(trace.rows)} ticks to {trace_path}")
    if recorder is not None:
        n = recorder.write()
        recorder.close()
        print(f"wrote {n} frames to {rec_path}")
    return 0
