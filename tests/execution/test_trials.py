"""The trial suite's composition and its report aggregation."""

from __future__ import annotations

from collections import Counter

import pytest

from pegboard.execution.trials import TrialResult, run_trials, summarize, trial_suite
from pegboard.model import Dependency


def test_suite_has_two_groups_of_three_subgroups_of_ten() -> None:
    trials = trial_suite()
    assert len(trials) == 60
    counts = Counter((t.group, t.subgroup) for t in trials)
    assert set(counts.values()) == {10}
    assert {g for g, _ in counts} == {Dependency.INDEPENDENT, Dependency.DEPENDENT}
    assert len({t.scene.id for t in trials}) == 60
    # Deterministic: the same suite every time.
    assert [t.scene.model_dump_json() for t in trial_suite(1)] == [t.scene.model_dump_json() for t in trial_suite(1)]
    for t in trials:
        if t.group is Dependency.DEPENDENT:
            assert t.scene.dependency is Dependency.DEPENDENT
            assert t.subgroup.replace("-", "_") in {v.value for v in t.scene.variants}


def test_summary_rates_and_failure_attribution() -> None:
    rows = [
        TrialResult(scene_id="a", group="independent", subgroup="1-pair", success=True),
        TrialResult(scene_id="b", group="independent", subgroup="1-pair", success=False, failed_skill="insert",
                    cause="insert: spiral search found no opening within 10 mm"),
        TrialResult(scene_id="c", group="dependent", subgroup="gear-chain", success=False, failed_skill="pick",
                    cause="pick: no object detected after 3 attempts"),
    ]
    report = summarize(rows, {"insert": [(True, 8.0), (False, 60.0)]}, [])
    assert report.success_by_group == {"dependent": 0.0, "independent": 0.5}
    assert report.success_by_subgroup["independent/1-pair"] == 0.5
    assert report.failures_by_skill_and_cause == {"insert: spiral search": 1, "pick: no object detected": 1}
    assert report.skills["insert"].runs == 2 and report.skills["insert"].successes == 1
    assert report.skills["insert"].mean_duration_s == pytest.approx(34.0)


@pytest.mark.slow
def test_first_trial_of_each_subgroup_runs_end_to_end() -> None:
    trials = trial_suite(1)
    report, traces = run_trials(trials)
    assert len(report.results) == 6
    assert all(r.sim_time_s > 0 for r in report.results)
    assert report.success_by_group["independent"] > 0
