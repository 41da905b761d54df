"""``pegboard train insertion``: what it refuses, and that a capped run replaces nothing and resumes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")


def _train(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pegboard.cli", "train", "insertion", *map(str, args)],
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})


def test_an_output_directory_with_foreign_files_is_refused_before_training(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    proc = _train("--out", out, "--run-dir", tmp_path / "run")
    assert proc.returncode != 0
    assert "notes.txt" in proc.stderr + proc.stdout and "refusing" in proc.stderr + proc.stdout
    assert not (tmp_path / "run").exists()  # refused before any work
    assert [p.name for p in out.iterdir()] == ["notes.txt"]


def test_a_capped_run_leaves_the_output_alone_and_checkpoints_for_the_next_call(tmp_path: Path) -> None:
    out, run = tmp_path / "policy", tmp_path / "run"
    out.mkdir()
    (out / "policy.json").write_text('{"earlier": true}')
    proc = _train("--out", out, "--run-dir", run, "--envs", "1", "--wall-cap", "0")
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout[proc.stdout.index("{"):])
    assert report["finished"] is False and report["stopped_by"] == "wall_cap"
    assert report["steps_done"] < report["total_steps"] and report["run_dir"] == str(run)
    assert (out / "policy.json").read_text() == '{"earlier": true}'  # not replaced by an unfinished run
    assert sorted(p.name for p in out.iterdir()) == ["policy.json"]
    assert (run / "checkpoint.pt").is_file()


def test_an_unknown_recipe_or_another_recipe_without_out_is_refused(tmp_path: Path) -> None:
    proc = _train("--recipe", "bogus", "--out", tmp_path / "o", "--run-dir", tmp_path / "run")
    assert proc.returncode != 0 and "bogus" in proc.stderr + proc.stdout and "grasp" in proc.stderr + proc.stdout
    proc = _train("--recipe", "grasp", "--run-dir", tmp_path / "run")
    assert proc.returncode != 0 and "--out" in proc.stderr + proc.stdout
    assert not (tmp_path / "run").exists() and not (tmp_path / "o").exists()
