"""Bad-input catalogue of the command line (issue 10): every case is exit 2, one line on stderr naming the file
or option and the problem, and no traceback; outputs are refused before any work and never left partial."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from pegboard.cli import main
from pegboard.model import Suite
from pegboard.world import global_plan

Setup = Callable[[Path], list[str]]


def _invoke(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        main(args)
    captured = capsys.readouterr()
    code = exc.value.code
    return (code if isinstance(code, int) else 0), captured.out, captured.err


@pytest.fixture()
def files(tmp_path: Path, bench100: Suite) -> Path:
    """tmp_path with scene.json, plan.json (its oracle plan) and a few hostile files."""
    scene = bench100.scenes[3]
    (tmp_path / "scene.json").write_text(scene.model_dump_json(indent=2))
    (tmp_path / "plan.json").write_text(global_plan(scene).model_dump_json(indent=2))
    (tmp_path / "deep.json").write_text("[" * 5000 + "]" * 5000)
    (tmp_path / "latin1.json").write_bytes(b'{"id": "caf\xe9"}')
    (tmp_path / "ints.json").write_text(json.dumps(list(range(300_000))))
    (tmp_path / "empty.json").write_text("")
    (tmp_path / "sub").mkdir()
    return tmp_path


def _scene_with(tmp: Path, name: str, edit: Callable[[dict], None]) -> str:
    data = json.loads((tmp / "scene.json").read_text())
    edit(data)
    (tmp / name).write_text(json.dumps(data))
    return str(tmp / name)


def _raw_nan(tmp: Path) -> str:
    text = (tmp / "scene.json").read_text().replace('"x_m": 0.', '"x_m": NaN, "_x": 0.', 1)
    (tmp / "nan.json").write_text(text)
    return str(tmp / "nan.json")


def _male_is_hole(d: dict) -> None:
    kinds = {p["id"]: p["kind"] for p in d["parts"]}
    hole = next(i for i, k in kinds.items() if k == "hole")
    pair = next(p for p in d["pairs"] if kinds[p["male"]] in ("peg", "gear") and p["female"] != hole)
    other = next(p for p in d["pairs"] if p["female"] == hole)
    other["female"], pair["male"] = other["male"], hole  # swap roles so no part is male (female) of two pairs


def _weird_id(d: dict) -> None:
    d["parts"][0]["rests_on"] = "[bold]peg_1"
    d["parts"][0]["rest_relation"] = "stacked"
    d["parts"][0]["kind"] = "peg"


CASES: dict[str, tuple[Setup, list[str]]] = {
    # --- input files (every loader)
    "oracle-missing": (lambda t: ["oracle", str(t / "nope.json")], ["nope.json", "no such file"]),
    "oracle-directory": (lambda t: ["oracle", str(t / "sub")], ["sub", "is a directory"]),
    "oracle-empty": (lambda t: ["oracle", str(t / "empty.json")], ["empty.json", "empty file"]),
    "oracle-deep": (lambda t: ["oracle", str(t / "deep.json")], ["deep.json", "nested deeper"]),
    "oracle-latin1": (lambda t: ["oracle", str(t / "latin1.json")], ["latin1.json", "not valid UTF-8"]),
    "oracle-nan": (lambda t: ["oracle", _raw_nan(t)], ["nan.json", "NaN is not allowed"]),
    "oracle-male-is-hole": (lambda t: ["oracle", _scene_with(t, "mh.json", _male_is_hole)],
                            ["mh.json", ".male:", "a male must be a peg or a gear"]),
    "oracle-markup-in-id": (lambda t: ["oracle", _scene_with(t, "[bold]x.json", _weird_id)],
                            ["[bold]x.json", "parts[gear_1].rests_on", "'[bold]peg_1'"]),
    "check-plan-ints": (lambda t: ["check", str(t / "scene.json"), str(t / "ints.json")],
                        ["ints.json", "too many JSON values"]),
    "check-plan-deep": (lambda t: ["check", str(t / "scene.json"), str(t / "deep.json")], ["deep.json", "nested"]),
    "check-plan-latin1": (lambda t: ["check", str(t / "scene.json"), str(t / "latin1.json")], ["latin1.json", "UTF-8"]),
    "check-plan-scalar": (lambda t: ["check", str(t / "scene.json"), str(t / "empty.json")], ["empty.json", "empty"]),
    "check-suite-as-scene": (lambda t: ["check", str(t / "suite.json"), str(t / "plan.json")],
                             ["suite.json", "suite file, not a scene"]),
    "bt-deep": (lambda t: ["bt", str(t / "deep.json")], ["deep.json", "nested"]),
    "bt-schema": (lambda t: ["bt", str(t / "scene.json")], ["scene.json", "scene_id"]),
    "execute-deep-plan": (lambda t: ["execute", str(t / "scene.json"), str(t / "deep.json")], ["deep.json"]),
    "execute-latin1-scene": (lambda t: ["execute", str(t / "latin1.json"), str(t / "plan.json")], ["latin1.json"]),
    "show-missing": (lambda t: ["scenes", "show", str(t / "nope.json")], ["nope.json", "no such file"]),
    # --- suite names are registry names, never paths
    "list-path-suite": (lambda t: ["scenes", "list", "../models/jstrans/metrics"], ["unknown suite"]),
    "show-path-suite": (lambda t: ["scenes", "show", "../models/jstrans/metrics/x"], ["unknown suite"]),
    "stats-unknown": (lambda t: ["scenes", "stats", "nope"], ["unknown suite 'nope'"]),
    "generate-unknown": (lambda t: ["scenes", "generate", "nope", "-o", str(t / "g.json")], ["unknown suite"]),
    "eval-jstrans-suite": (lambda t: ["eval", "jstrans", "--suite", "nope"], ["--suite", "unknown suite 'nope'"]),
    "eval-topo-suite": (lambda t: ["eval", "topo", "--suite", "../x"], ["--suite", "unknown suite"]),
    # --- option values
    "execute-negative-seed": (lambda t: ["execute", str(t / "scene.json"), str(t / "plan.json"), "--seed", "-1"],
                              ["--seed"]),
    "execute-huge-seed": (lambda t: ["execute", str(t / "scene.json"), str(t / "plan.json"), "--seed", str(2**70)],
                          ["--seed"]),
    "plan-negative-seed": (lambda t: ["plan", "bench100/b100_d06", "--perception-seed", "-3"], ["--perception-seed"]),
    "generate-huge-seed": (lambda t: ["scenes", "generate", "s0_ref", "--seed", str(2**70), "-o", str(t / "g.json")],
                           ["--seed"]),
    "train-negative-seed": (lambda t: ["train", "jstrans", "--seed", "-1", "-o", str(t / "m")], ["--seed"]),
    "train-features": (lambda t: ["train", "jstrans", "--features", "bogus", "-o", str(t / "m")],
                       ["--features", "'bogus'"]),
    "eval-seed": (lambda t: ["eval", "jstrans", "--seed", "-1"], ["--seed"]),
    "plan-unknown-llm": (lambda t: ["plan", "bench100/b100_d06", "--llm", "nosuch", "--run-dir", str(t / "r"),
                                    "--cache-dir", str(t / "c")], ["--llm nosuch", "unknown LLM backend"]),
    "unknown-option": (lambda t: ["oracle", "--bogus"], ["--bogus"]),
    "unknown-schema": (lambda t: ["schema", "nope"], ["unknown schema 'nope'"]),
    "eval-model-not-dir": (lambda t: ["eval", "jstrans", "--model", str(t / "scene.json")], ["--model", "scene.json"]),
    "eval-model-corrupt": (lambda t: ["eval", "jstrans", "--model", str(t / "badmodel")],
                           ["--model", "badmodel", "not a usable JS-Trans checkpoint"]),
    # --- output paths: refused before any work
    "oracle-out-is-input": (lambda t: ["oracle", str(t / "scene.json"), "-o", str(t / "scene.json")],
                            ["scene.json", "is an input"]),
    "oracle-out-dir": (lambda t: ["oracle", str(t / "scene.json"), "-o", str(t / "sub")], ["sub", "is a directory"]),
    "oracle-out-device": (lambda t: ["oracle", str(t / "scene.json"), "-o", os.devnull],
                          ["/dev/null", "not a regular"]),
    "oracle-out-below-file": (lambda t: ["oracle", str(t / "scene.json"), "-o", str(t / "plan.json" / "x")],
                              ["plan.json", "not a directory"]),
    "bt-dot-is-input": (lambda t: ["bt", str(t / "plan.json"), "--dot", str(t / "plan.json")],
                        ["--dot", "is an input"]),
    "bt-dot-device": (lambda t: ["bt", str(t / "plan.json"), "--dot", os.devnull], ["--dot", "not a regular"]),
    "execute-trace-is-input": (lambda t: ["execute", str(t / "scene.json"), str(t / "plan.json"), "--trace",
                                          str(t / "plan.json")], ["--trace", "is an input"]),
    "execute-video-dir": (lambda t: ["execute", str(t / "scene.json"), str(t / "plan.json"), "--video",
                                     str(t / "sub")], ["--video", "is a directory"]),
    "execute-same-outputs": (lambda t: ["execute", str(t / "scene.json"), str(t / "plan.json"), "--video",
                                        str(t / "o.mp4"), "--trace", str(t / "o.mp4")], ["--trace", "--video"]),
    "train-out-file": (lambda t: ["train", "jstrans", "-o", str(t / "scene.json")], ["--out", "not a directory"]),
    "train-out-foreign-dir": (lambda t: ["train", "jstrans", "-o", str(t)], ["--out", "not a model checkpoint"]),
    "export-nonempty": (lambda t: ["scenes", "export", "s0_ref", str(t)], ["not empty"]),
    "export-below-file": (lambda t: ["scenes", "export", "s0_ref", str(t / "plan.json" / "d")], ["not a directory"]),
    "generate-out-device": (lambda t: ["scenes", "generate", "s0_ref", "-o", os.devnull], ["/dev/null"]),
    "plan-run-dir-file": (lambda t: ["plan", "bench100/b100_d06", "--run-dir", str(t / "plan.json")],
                          ["--run-dir", "not a directory"]),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_is_one_line_and_exit_2(name: str, files: Path, bench100: Suite,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    setup, fragments = CASES[name]
    (files / "suite.json").write_text(Suite(name="x", seed=0, generator="-", scenes=bench100.scenes[:2])
                                      .model_dump_json())
    (files / "badmodel").mkdir()
    (files / "badmodel" / "config.json").write_text('{"net": {"nope": 1}}')
    args = setup(files)
    before = sorted(p.name for p in files.rglob("*"))
    code, _, err = _invoke(args, capsys)
    assert code == 2, (args, err)
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert sorted(p.name for p in files.rglob("*")) == before  # nothing written, not even a temp file
    assert os.path.exists(os.devnull) and not Path(os.devnull).is_file()


def test_debug_before_or_after_the_subcommand_adds_the_traceback_and_keeps_exit_2(tmp_path: Path) -> None:
    for args in (["--debug", "oracle", "nope.json"], ["oracle", "nope.json", "--debug"]):
        res = subprocess.run([sys.executable, "-m", "pegboard.cli", *args], capture_output=True, text=True,
                             cwd=tmp_path, timeout=120, check=False)
        assert res.returncode == 2, res.stderr
        assert "Traceback" in res.stderr and "error: nope.json: no such file" in res.stderr


def _as_from_a_terminal() -> None:
    """The child's SIGINT as a shell gives it: default and unblocked. A test process may hold SIGINT ignored or
    blocked (a library's handler from an earlier test), and a child inherits both, which is not what the
    command meets in use."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _wait_until_blocked_on_the_fifo(pid: int, limit_s: float = 120.0) -> None:
    """Until the process sleeps opening the FIFO (Linux: /proc/PID/wchan), so the signal cannot land in its
    imports on a loaded machine; elsewhere a fixed pause."""
    wchan = Path(f"/proc/{pid}/wchan")
    if not wchan.exists():
        time.sleep(5)
        return
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if wchan.read_text().strip() == "wait_for_partner":
            return
        time.sleep(0.1)
    raise AssertionError(f"process {pid} never blocked opening the FIFO")


def test_ctrl_c_prints_interrupted_and_exits_130(tmp_path: Path) -> None:
    # A FIFO that nobody writes: the command blocks reading it until SIGINT arrives.
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)
    proc = subprocess.Popen([sys.executable, "-m", "pegboard.cli", "oracle", str(fifo), "-o", str(tmp_path / "o.json")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_as_from_a_terminal)
    try:
        _wait_until_blocked_on_the_fifo(proc.pid)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["interrupted"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo.json"]


def test_markup_in_names_prints_intact(tmp_path: Path, bench100: Suite, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "[bold]x.json"
    path.write_text(bench100.scenes[3].model_dump_json())
    out = tmp_path / "[red]plan.json"
    code, stdout, _ = _invoke(["oracle", str(path), "-o", str(out)], capsys)
    assert code == 0 and out.exists()
    code, stdout, _ = _invoke(["check", str(path), str(out)], capsys)
    assert code == 0 and "EXECUTABLE" in stdout
    code, stdout, _ = _invoke(["scenes", "export", "s0_ref", str(tmp_path / "[b]dir")], capsys)
    assert code == 0 and "[b]dir" in stdout and (tmp_path / "[b]dir" / "S0_ref.json").exists()
