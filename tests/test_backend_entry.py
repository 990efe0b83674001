"""A backend added in one file (this one) and one ``backends.register`` call is a backend everywhere:
a sweep, its resume, ``reproduce`` and ``verify`` (docs/architecture.md, "Where to add"). The test
backend is MuJoCo C under another name, with chunks of 4 rows (so a tiny sweep has several) and a
slot per row: its rows are MuJoCo C's, bit for bit."""
from __future__ import annotations

import dataclasses

import pandas as pd
import pytest

from skinjax import backends
from skinjax.backends import mujoco_c
from skinjax.errors import InputError


@dataclasses.dataclass(frozen=True)
class SmallOptions:
    """The options it takes: MuJoCo C's stepping and slots (fewer than MuJoCo C's)."""

    slots: int | None = None
    progress: object = None
    stepping: str = "uniform"

    def __post_init__(self):
        mujoco_c.MujocoOptions(slots=self.slots, stepping=self.stepping)  # checked as MuJoCo C checks them


def _run(params, cfg, opts: SmallOptions):
    return mujoco_c.run(params, cfg, mujoco_c.MujocoOptions(slots=opts.slots, progress=opts.progress,
                                                            stepping=opts.stepping, workers=1))


SMALL = backends.Backend(
    "small_c", _run, SmallOptions, sweep_chunk=4, whole_grid=False,
    frame_options=lambda n_rows, options, shape_rows: {"slots": n_rows},
    physics=lambda options, cfg: {k: v for k, v in (options or {}).items() if k == "stepping" and v != "uniform"},
    rate=lambda options: 1e5,
    # its flags: --stepping is every backend's (the first entry's flag); --slots its own, on sweep only
    flags=(backends.STEPPING, backends.Flag("slots", (("sweep", "small_c: slots stepped together"),), int)))


@pytest.fixture
def small():
    backends.register(SMALL)
    yield SMALL
    backends.unregister(SMALL.name)


def _rows(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=[c for c in df.columns if c.startswith("wall")], errors="ignore").reset_index(drop=True)


def test_a_registered_backend_runs_a_sweep_a_resume_reproduce_and_verify(small, tmp_path, capsys):
    from skinjax.paper import experiment
    from skinjax.sweeps import setting, sweep

    assert "small_c" in backends.names()
    # its options are its own: one it does not take is refused by the flag, before anything is written
    with pytest.raises(InputError) as e:
        sweep.run("examples/tiny.toml", out=str(tmp_path / "no"), backend="small_c", options={"workers": 2})
    assert e.value.field == "--workers" and not (tmp_path / "no").exists()
    # a dry run asks its rate and chunk
    assert sweep.run("examples/tiny.toml", out=str(tmp_path / "dry"), backend="small_c", dry_run=True) is None
    assert "in 3 chunks of 4" in capsys.readouterr().out
    # a sweep: 12 rows in 3 chunks of 4; MuJoCo C's rows, bit for bit
    out = tmp_path / "run"
    got = sweep.run("examples/tiny.toml", out=str(out), backend="small_c", options={"stepping": "uniform"})
    assert len(list((out / "chunks").glob("*.parquet"))) == 3
    ref = sweep.run("examples/tiny.toml", out=str(tmp_path / "ref"), backend="mujoco", chunk_size=4,
                    options={"stepping": "uniform"})
    pd.testing.assert_frame_equal(_rows(got), _rows(ref))
    # a resume: a lost chunk is recomputed, the same rows; another backend's resume is refused
    (out / "chunks" / "00001.parquet").unlink()
    again = sweep.run("examples/tiny.toml", out=str(out), backend="small_c", options={"stepping": "uniform"})
    pd.testing.assert_frame_equal(_rows(again), _rows(got))
    with pytest.raises(InputError, match="small_c"):
        sweep.run("examples/tiny.toml", out=str(out), backend="mujoco", options={"stepping": "uniform"})
    # reproduce, tiny
    tables = experiment.reproduce(reps=1, backend="small_c", out=tmp_path / "paper", scenarios=["-x:hand"],
                                  policies=["uniform"], figures=False)
    assert tables and (tmp_path / "paper" / "rollouts.parquet").exists()
    # verify a setting
    path = tmp_path / "s.toml"
    path.write_text('[setting]\npolicy = "uniform"\nreaction = "stop"\nv_max_m_s = 0.5\n\n'
                    '[claim]\nmax_bound = 0.99\nscenarios = ["-x:hand"]\n')
    rc, rep = setting.verify(str(path), contacts=2, backend="small_c")
    assert rep["contacts"] == 2 and rc in (0, 1)


def test_an_unregistered_backend_is_named_once(tmp_path):
    from skinjax.sweeps import sweep

    with pytest.raises(InputError, match="unknown 'small_c'") as e:
        sweep.run("examples/tiny.toml", out=str(tmp_path / "r"), backend="small_c")
    assert e.value.field == "--backend"


def test_a_registered_backend_brings_its_flags(small, tmp_path, capsys):
    """The CLI's backend flags are the registered entries' (``Backend.flags``): registering one adds its
    own (``--slots``) to the commands it names, with no edit of the CLI; unregistered, it is gone."""
    from skinjax import cli

    def sweep_flags():
        sub = next(a for a in cli.build_parser()._actions if isinstance(a, __import__("argparse")._SubParsersAction))
        return {a.option_strings[0]: a for a in sub.choices["sweep"]._actions if a.option_strings}, \
            {s for a in sub.choices["verify"]._actions for s in a.option_strings}

    flags, verify = sweep_flags()
    assert flags["--slots"].help == "small_c: slots stepped together" and flags["--slots"].default is None
    assert "--slots" not in verify and "--stepping" in verify
    assert [f for f in flags if f in ("--workers", "--stepping", "--impl", "--slots")] == \
        ["--workers", "--stepping", "--impl", "--slots"]  # registry order: MuJoCo C's, MJX's, then this one's
    rc = cli.main(["sweep", "examples/tiny.toml", "--backend", "small_c", "--slots", "2", "--dry-run",
                   "--out", str(tmp_path / "r")])
    assert rc == 0 and "on small_c" in capsys.readouterr().out
    # a flag this backend does not take is refused by its name
    assert cli.main(["sweep", "examples/tiny.toml", "--backend", "small_c", "--workers", "2", "--dry-run"]) == 2
    assert "--workers: the small_c backend does not take it (mujoco does)" in capsys.readouterr().err
    backends.unregister("small_c")
    try:
        assert "--slots" not in sweep_flags()[0]
    finally:
        backends.register(SMALL)
