"""Shared fixtures: the committed suites and a few small hand-picked scenes."""

from __future__ import annotations

import os
from collections.abc import Callable

import pytest
from hypothesis import settings

from pegboard.model import Scene, Suite
from pegboard.scenes import load_suite

os.environ.setdefault("MUJOCO_GL", "egl")

# Property tests draw the same examples on every run unless HYPOTHESIS_PROFILE=explore: a CI run must not pass or
# fail by the luck of the draw. Exploring finds new counterexamples; each one found is kept as a regression test.
settings.register_profile("deterministic", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))


@pytest.fixture()
def run_cli(capsys: pytest.CaptureFixture[str]) -> Callable[[list[str]], tuple[int, str]]:
    """Run the command line in-process: (exit code, stdout + stderr)."""
    from pegboard.cli import main

    def run(args: list[str]) -> tuple[int, str]:
        with pytest.raises(SystemExit) as exc:
            main(args)
        captured = capsys.readouterr()
        code = exc.value.code
        return (code if isinstance(code, int) else 0), captured.out + captured.err

    return run


@pytest.fixture(scope="session")
def bench100() -> Suite:
    """The committed 100-scene benchmark."""
    return load_suite("bench100")


@pytest.fixture(scope="session")
def train_suite() -> Suite:
    """The committed training split (8 baseline + 45 variant single-pair scenes)."""
    return load_suite("train")


@pytest.fixture(scope="session")
def s0_ref_scene() -> Scene:
    """The canonical baseline scene S0_ref."""
    return load_suite("s0_ref").scenes[0]


@pytest.fixture(scope="session")
def dependent_scene(bench100: Suite) -> Scene:
    """The first dependent bench100 scene."""
    return next(s for s in bench100.scenes if s.dependency.value == "dependent")
