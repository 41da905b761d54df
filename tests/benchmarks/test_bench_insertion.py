"""``benchmarks/bench_insertion.py``: one real spiral-only case, and the summary's comparison of modes."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest


@pytest.fixture(scope="module")
def bench(benchmark_script: Callable[[str], ModuleType]) -> ModuleType:
    """``benchmarks/bench_insertion.py`` as a module."""
    return benchmark_script("bench_insertion")


def _row(case: str, mode: str, ok: bool, clearance: float = 0.5, error: float = 2.0) -> dict[str, object]:
    return {"case": case, "mode": mode, "success": ok, "clearance_mm": clearance, "xy_error_mm": error,
            "time_s": 10.0, "peak_force_n": 20.0 if mode == "spiral" else 12.0, "mean_contact_force_n": 5.0}


def test_summary_names_the_cases_one_mode_loses(bench: ModuleType) -> None:
    rows = [_row("a", "spiral", True), _row("a", "hybrid", False), _row("b", "spiral", False, error=6.0),
            _row("b", "hybrid", True, error=6.0), _row("c", "spiral", True, 2.0), _row("c", "hybrid", True, 2.0)]
    s = bench.summarise(rows, ["spiral", "hybrid"])
    assert s["hybrid_fails_where_spiral_passes"] == ["a"] and s["hybrid_passes_where_spiral_fails"] == ["b"]
    assert s["spiral"]["success_pct_0p5mm_error_le_5mm"] == 100.0
    assert s["hybrid"]["success_pct_0p5mm_error_6_8mm"] == 100.0
    assert s["hybrid"]["mean_peak_force_n"] < s["spiral"]["mean_peak_force_n"]


def test_a_hand_off_variants_rows_are_compared_with_the_spiral_rows(bench: ModuleType) -> None:
    # --hand-off confirmed names its rows hybrid-confirmed, so they sit beside the spiral rows in one .jsonl
    rows = [_row("a", "spiral", True), _row("a", "hybrid-confirmed", False), _row("b", "spiral", True)]
    s = bench.summarise(rows, ["spiral", "hybrid-confirmed"])
    assert s["hybrid_fails_where_spiral_passes"] == ["a"] and s["hybrid-confirmed"]["cases"] == 1


def test_an_aligned_case_seats_and_the_run_resumes(bench: ModuleType, tmp_path: Path) -> None:
    out = tmp_path / "grid.json"
    args = ["--clearances", "2", "--errors", "0", "--tilts", "0", "--shapes", "circle", "--spiral-only",
            "--out", str(out)]
    assert bench.main(args) == 0
    doc = json.loads(out.read_text())
    (row,) = doc["rows"]
    assert row["success"] and row["true_seated"] and row["peak_force_n"] > 0 and row["mode"] == "spiral"
    assert row["insert_attempts"] == 1 and row["policy_fallback_pushes"] == 0
    assert bench.main(args) == 0  # resumed from the .jsonl: the case is not run again
    assert len(out.with_suffix(".jsonl").read_text().splitlines()) == 1


def test_a_missing_policy_is_a_clear_error(bench: ModuleType, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert bench.main(["--policy-dir", str(tmp_path), "--limit", "1", "--out", str(tmp_path / "g.json")]) == 2
    assert "no insertion policy here" in capsys.readouterr().err


def test_shards_split_the_cases_and_the_unsharded_rerun_reports_them_all(bench: ModuleType, tmp_path: Path) -> None:
    out = tmp_path / "grid.json"
    base = ["--clearances", "2", "--errors", "0", "1", "--tilts", "0", "--shapes", "circle", "--spiral-only",
            "--out", str(out)]
    assert bench.main([*base, "--shard", "1/2"]) == 0
    assert not out.exists()  # a shard writes no summary
    (only,) = [json.loads(line) for line in out.with_suffix(".jsonl").read_text().splitlines()]
    assert only["xy_error_mm"] == 1.0  # case 1 of 2
    assert bench.main(base) == 0  # runs case 0 only, reports both
    assert len(json.loads(out.read_text())["rows"]) == 2
    assert bench.main([*base, "--shard", "2/2"]) == 2


def test_a_round_peg_slid_across_the_ring_seats_without_a_contact_spike(bench: ModuleType) -> None:
    # 0.5 mm clearance, 4 mm XY error: at MuJoCo's default CCD settings the peg, resting level on the ring,
    # got a sideways contact with 3.2 mm of penetration mid-spiral and one F/T sample of 127 N (a safety stop).
    from pegboard.execution.insertion.env import PairShape
    from pegboard.model import SizeClass

    row = bench.run_case(PairShape.CIRCLE, SizeClass.M, 0.5, 4.0, 0.0, 0, None)
    assert row["success"], row["failure"]
    assert row["peak_force_n"] < 50.0


@pytest.mark.slow
def test_hybrids_false_seat_is_seen_by_the_camera_and_not_reported_as_a_seat(bench: ModuleType) -> None:
    # circle 16 mm, 0.5 mm clearance, 6 mm XY error, 2 degrees tilt, shipped policy: the grasp-based depth
    # sensed 88 % of full depth while the peg stood 20 mm short of its seat; before the camera's look after
    # the let-go the skill reported success here. Now the skill's verdict agrees with the truth.
    from pegboard.execution.insertion.env import PairShape
    from pegboard.execution.insertion.policy import InsertionPolicy
    from pegboard.model import SizeClass

    row = bench.run_case(PairShape.CIRCLE, SizeClass.M, 0.5, 6.0, 2.0, 0, InsertionPolicy.load(None))
    assert row["sensed_success"] == row["true_seated"], row
