"""``benchmarks/bench_performance.py``: a tiny real run has every planner and every ratio field, and a timeout is
counted, never used as a time. No timing is asserted."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import pytest

RATIO_FIELDS = ("ratio_of_medians", "ratio_of_means", "median_per_scene_ratio")


@pytest.fixture(scope="module")
def bench(benchmark_script: Callable[[str], ModuleType]) -> ModuleType:
    """``benchmarks/bench_performance.py`` as a module."""
    return benchmark_script("bench_performance")


def test_tiny_run_reports_every_planner_with_ratios(bench: ModuleType, tmp_path: Path) -> None:
    out = tmp_path / "perf.json"
    m = bench
    assert m.main(["--limit", "1", "--sizes", "2", "--repeats", "2", "--timeout", "60", "--no-progress",
                   "--json", str(out)]) == 0
    report = json.loads(out.read_text(encoding="utf-8"))
    assert report["manifest"]["config"]["sizes"] == [2]
    summary = report["bench100"]["summary"]
    assert set(summary) == {*m.SUITE_PLANNERS, m.INCLUDED}
    for name, row in summary.items():
        assert row["scenes"] == 1, name
        for key in RATIO_FIELDS:
            assert key in row, (name, key)
    # Every ratio is against C0-excl of the same run: the baseline's own ratio is exactly one.
    assert all(summary[m.BASELINE][key] == 1.0 for key in RATIO_FIELDS)
    llm = report["bench100"]["llm"]
    # The committed cache answers every call of the first scene, at least one per pair, with its recorded latency.
    assert llm["calls"] >= llm["pairs"] > 0 and llm["total_latency_s"] > 0
    scene = report["bench100"]["rows"][0]["planners"]
    assert scene[m.BASELINE]["status"] == "PLANNED"
    assert scene[m.INCLUDED]["seconds"] == pytest.approx(scene[m.BASELINE]["seconds"] + llm["total_latency_s"],
                                                          abs=1e-3)
    for key, kind in (("scaling", "noisy"), ("scaling_exact", "exact")):
        (row,) = report[key]
        assert row["pairs"] == 2 and row["observation"] == kind
        assert set(row["planners"]) == {*m.SCALING_PLANNERS, m.INCLUDED}
        assert all("ratio_vs_c0_excl" in cell for cell in row["planners"].values())
        assert row["planners"][m.INCLUDED]["estimated"] is True
    # On the exact Observation every plan is dry-run on the truth; every planner solves the seeded 2-pair scene.
    exact = report["scaling_exact"][0]["planners"]
    assert all(exact[name]["executable"] for name in m.SCALING_PLANNERS)
    table = out.with_suffix(".md").read_text(encoding="utf-8")
    assert all(f"| {name} |" in table for name in summary)


FAKE_ROWS = [
    {"planners": {"C0-excl": {"status": "PLANNED", "seconds": 1.0}, "C1": {"status": "PLANNED", "seconds": 3.0}}},
    {"planners": {"C0-excl": {"status": "PLANNED", "seconds": 2.0}, "C1": {"status": "TIMEOUT", "seconds": None}}},
    {"planners": {"C0-excl": {"status": "PLANNED", "seconds": 4.0}, "C1": {"status": "NO_PLAN", "seconds": 2.0}}},
]
"""Hand-written scene rows (a fake run) for the summary arithmetic."""


def test_a_timeout_is_counted_and_left_out_of_times_and_ratios(bench: ModuleType) -> None:
    summary = bench.summarise(FAKE_ROWS, ["C0-excl", "C1"])["C1"]
    assert summary["timeouts"] == 1 and summary["answered"] == 2
    assert summary["median_s"] == 2.5 and summary["max_s"] == 3.0
    # Matched against C0-excl on the two scenes C1 answered (1.0 and 4.0 s), not on the one it timed out.
    assert summary["matched_scenes"] == 2
    assert summary["ratio_of_means"] == pytest.approx(5.0 / 5.0)
    assert summary["median_per_scene_ratio"] == pytest.approx((3.0 + 0.5) / 2)


def test_a_spent_htn_budget_is_a_timeout_without_a_time(bench: ModuleType) -> None:
    m = bench
    scene = m.load_suite("bench100").scenes[0]
    call = m.c1_plan(m.observe(scene), scene.task.instruction, 1e-9)
    assert call.status == m.TIMEOUT
    assert call.row()["seconds"] is None
