"""The README's five-command tour, from a fresh clone, leaves ``git status`` clean: every output goes
to the git-ignored ``runs/``; the committed ``results/`` is written only when ``--out`` names it.

The commands are read from the README's tour block and run in a clone of this repository, the
reproduce step at a tiny size (one scenario, one policy, one repetition)."""
import os
import pathlib
import re
import shlex
import shutil
import subprocess
import sys

import pytest

from skinjax.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY_REPRODUCE = ["--reps", "1", "--scenarios", "-x:hand", "--policies", "effective_mass", "--no-figures"]


def tour_commands() -> list[str]:
    """The shell lines of the README's tour block (``## The tour``), comments dropped."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"## The tour.*?```bash\n(.*?)```", text, re.S).group(1)
    return [ln.split(" #")[0].strip() for ln in block.splitlines() if ln.strip() and not ln.startswith("#")]


def test_the_readme_tour_has_five_steps_into_runs():
    cmds = tour_commands()
    skinjax = [c for line in cmds for c in line.split("&&") if "skinjax " in c]
    heads = [shlex.split(c.split("|")[-1])[1] for c in skinjax]
    assert heads == ["reproduce", "sweep", "pareto", "pareto", "verify", "serve"], heads
    assert "examples/tiny.toml" in " ".join(cmds)
    assert all("results/" not in c for c in cmds)


@pytest.mark.slow  # 50-130 s on 2 cores: a tiny reproduce, the tiny sweep, 60 verify contacts
@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_the_readme_tour_leaves_git_status_clean(tmp_path, monkeypatch, capsys):
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "-q", "--local", str(ROOT), str(clone)], check=True)
    assert subprocess.run(["git", "status", "--porcelain"], cwd=clone, capture_output=True, text=True).stdout == ""
    here = subprocess.run(["git", "status", "--porcelain", "results"], cwd=ROOT, capture_output=True, text=True).stdout
    monkeypatch.chdir(clone)
    for line in tour_commands():
        if line.startswith("source "):
            continue
        for cmd in (c.strip() for c in line.split("&&")):
            if "|" in cmd:  # echo STATE | skinjax serve ...: a subprocess with that stdin
                feed, serve = (s.strip() for s in cmd.split("|"))
                r = subprocess.run([sys.executable, "-m", "skinjax.cli", *shlex.split(serve)[1:]],
                                   input=shlex.split(feed)[1] + "\n", capture_output=True, text=True, timeout=300,
                                   cwd=clone, env={**os.environ, "JAX_PLATFORMS": "cpu"})
                assert r.returncode == 0, r.stderr
                assert r.stderr.startswith("skinjax serve: policy "), r.stderr
                assert '"fresh":true' in r.stdout.replace(" ", ""), r.stdout
                continue
            argv = shlex.split(cmd)[1:]
            if argv[0] == "reproduce":
                argv += TINY_REPRODUCE
            assert main(argv) == 0, (cmd, capsys.readouterr().err)
    capsys.readouterr()
    assert (clone / "runs" / "paper" / "report.md").is_file() and (clone / "runs" / "tiny" / "pareto").is_dir()
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=clone,
                            capture_output=True, text=True).stdout
    assert status == "", status
    # and nothing of this checkout's committed results was touched
    assert subprocess.run(["git", "status", "--porcelain", "results"], cwd=ROOT, capture_output=True,
                          text=True).stdout == here
