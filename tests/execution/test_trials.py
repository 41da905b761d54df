"""The trial suite's composition and its report aggregation."""

from __future__ import annotations

from collections import Counter

import pytest

from pegboard.execution import trials as trials_mod
from pegboard.execution.trials import (
    SkillRun,
    Trial,
    TrialRecord,
    TrialResult,
    report_from_records,
    run_trials,
    summarize,
    trial_suite,
)
from pegboard.model import Dependency, GlobalPlan, Observation, Scene
from pegboard.scenes import load_suite


def test_suite_is_the_committed_trials60_in_two_groups_of_three_subgroups_of_ten() -> None:
    trials = trial_suite()
    assert len(trials) == 60
    assert [t.scene for t in trials] == load_suite("trials60").scenes
    counts = Counter((t.group, t.subgroup) for t in trials)
    assert counts == {(g, s): 10 for g in (Dependency.INDEPENDENT, Dependency.DEPENDENT)
                      for s in ("llm", "supp", "mixed")}
    for t in trials:
        assert t.scene.dependency is t.group and t.subgroup in t.scene.id
    first = trial_suite(1)
    assert [t.scene.id for t in first] == ["trial_i_llm01", "trial_i_supp01", "trial_i_mixed01",
                                           "trial_d_llm01", "trial_d_supp01", "trial_d_mixed01"]


class _ScriptedTrials:
    """A fake executor for the runner's bookkeeping: records which scenes ran, succeeds on even indices."""

    def __init__(self) -> None:
        self.ran: list[str] = []

    def __call__(self, trial: Trial, planner: object, options: object,
                 perceive: object = None) -> tuple[TrialRecord, None]:
        self.ran.append(trial.scene.id)
        ok = int(trial.scene.id[-2:]) % 2 == 0
        row = TrialResult(scene_id=trial.scene.id, group=trial.group.value, subgroup=trial.subgroup, success=ok,
                          failed_skill=None if ok else "insert", cause=None if ok else "insert: spiral search x")
        return TrialRecord(result=row, skill_runs=[SkillRun(action="insert", success=ok, duration_s=2.0)],
                           real_time_factor=2.0), None


def _no_plan(scene: Scene, observation: Observation) -> GlobalPlan:
    raise AssertionError("the scripted executor never plans")


def test_run_dir_resumes_and_shards_share_the_suite(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    fake = _ScriptedTrials()
    monkeypatch.setattr(trials_mod, "run_trial", fake)
    suite = trial_suite(2)
    report0, _ = run_trials(suite, _no_plan, run_dir=tmp_path, shard=(0, 2))
    assert fake.ran == [t.scene.id for t in suite[0::2]] and len(report0.results) == 6
    report, _ = run_trials(suite, _no_plan, run_dir=tmp_path, shard=(1, 2))
    assert fake.ran[6:] == [t.scene.id for t in suite[1::2]]
    assert [r.scene_id for r in report.results] == [t.scene.id for t in suite]
    # A rerun with every record present executes nothing and reports the same.
    again, _ = run_trials(suite, _no_plan, run_dir=tmp_path)
    assert len(fake.ran) == 12 and again == report
    assert report.success_by_group == {"dependent": 0.5, "independent": 0.5}
    assert report.skills["insert"].runs == 12 and report.mean_real_time_factor == 2.0
    assert report == report_from_records(
        TrialRecord.model_validate_json((tmp_path / f"{t.scene.id}.json").read_text()) for t in suite)
    # A corrupt record is rerun, not trusted.
    (tmp_path / f"{suite[0].scene.id}.json").write_text("{not json")
    run_trials(suite, _no_plan, run_dir=tmp_path)
    assert fake.ran[-1] == suite[0].scene.id and len(fake.ran) == 13
    with pytest.raises(ValueError, match="shard 2/2"):
        run_trials(suite, _no_plan, shard=(2, 2))


def test_summary_rates_and_failure_attribution() -> None:
    rows = [
        TrialResult(scene_id="a", group="independent", subgroup="llm", success=True),
        TrialResult(scene_id="b", group="independent", subgroup="llm", success=False, failed_skill="insert",
                    cause="insert: spiral search found no opening within 10 mm"),
        TrialResult(scene_id="c", group="dependent", subgroup="supp", success=False, failed_skill="pick",
                    cause="pick: no object detected after 3 attempts"),
    ]
    report = summarize(rows, {"insert": [(True, 8.0), (False, 60.0)]}, [])
    assert report.success_by_group == {"dependent": 0.0, "independent": 0.5}
    assert report.success_by_subgroup["independent/llm"] == 0.5
    assert report.failures_by_skill_and_cause == {"insert: spiral search": 1, "pick: no object detected": 1}
    assert report.skills["insert"].runs == 2 and report.skills["insert"].successes == 1
    assert report.skills["insert"].mean_duration_s == pytest.approx(34.0)
    assert report.successes == 1 and report.trials == 3
    assert report.label == "execution upper bound (oracle perception + oracle plans)"


@pytest.mark.slow
def test_first_trial_of_each_subgroup_runs_end_to_end() -> None:
    trials = trial_suite(1)
    report, traces = run_trials(trials)
    assert len(report.results) == 6
    assert all(r.sim_time_s > 0 for r in report.results)
    assert report.success_by_group["independent"] > 0


@pytest.mark.slow
def test_a_gear_dropped_while_lifting_is_localized_again_and_picked(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # trial_d_llm02: gear_2 slips out of the fingers during pick's lift (gOBJ clears). pick used to give up
    # with gear_2 no longer localized, and every re-entry then failed on localized(gear_2); now pick looks for
    # it with the camera and grasps again as another local attempt.
    (trial,) = [t for t in trial_suite(10) if t.scene.id == "trial_d_llm02"]
    report, (trace,) = run_trials([trial])
    assert report.results[0].success, report.results[0].cause
    picks = [s for s in trace.steps if s.action == "pick"]
    assert all(s.status.value == "success" for s in picks) and trace.repairs == 0
    assert any(s.detail.get("attempts", 1.0) >= 2 for s in picks)  # the grasp after the drop, inside pick
