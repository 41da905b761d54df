"""Stage cache keys hold what determines a stage's output: the resolved LLM configuration, the stage's code and
shipped data (JS-Trans weights), so a changed endpoint, model or checkpoint recomputes instead of replaying."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from pegboard.evaluation.cache import StageCache, cache_key, code_version
from pegboard.evaluation.pipeline import Pipeline
from pegboard.evaluation.stages import c0_config, default_registry
from pegboard.model import LocalPlanSet


@pytest.fixture
def isolated_llm_env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> pytest.MonkeyPatch:
    for var in ("PEGBOARD_LLM", "PEGBOARD_LLM_CONFIG", "PEGBOARD_LLM_BASE_URL", "PEGBOARD_LLM_MODEL",
                "PEGBOARD_LLM_API_KEY_ENV"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    return monkeypatch


def _d_key(tmp_path: Path) -> str:
    pipeline = Pipeline(c0_config(), default_registry(), StageCache(tmp_path / "stages"))
    return cache_key("D", pipeline.key_config("D"), ["observation", "instruction"])


def test_the_stage_d_key_follows_the_resolved_llm_endpoint_and_model(
    isolated_llm_env: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    embedded = _d_key(tmp_path)
    isolated_llm_env.setenv("PEGBOARD_LLM", "openai")
    openai = _d_key(tmp_path)
    isolated_llm_env.setenv("PEGBOARD_LLM_BASE_URL", "http://127.0.0.1:9/v1")
    dead = _d_key(tmp_path)
    isolated_llm_env.setenv("PEGBOARD_LLM_MODEL", "other-model")
    other_model = _d_key(tmp_path)
    assert len({embedded, openai, dead, other_model}) == 4
    isolated_llm_env.setenv("PEGBOARD_LLM_MODEL", "")  # empty means unset, as in the registry
    assert _d_key(tmp_path) == dead


def test_the_stage_d_key_follows_a_config_profile(isolated_llm_env: pytest.MonkeyPatch, tmp_path: Path) -> None:
    config = tmp_path / "llm.json"
    isolated_llm_env.setenv("PEGBOARD_LLM_CONFIG", str(config))
    isolated_llm_env.setenv("PEGBOARD_LLM", "mine")
    keys = []
    for profile in ({"model": "a"}, {"model": "b"}, {"model": "b", "endpoint": "completion"}):
        config.write_text(json.dumps({"profiles": {"mine": {"backend": "openai", **profile}}}))
        keys.append(_d_key(tmp_path))
    assert len(set(keys)) == 3


def test_a_backend_default_is_part_of_the_key(tmp_path: Path) -> None:
    # c0 passes no max_rounds: the backend's default (5) must still be in the key, so changing it recomputes.
    pipeline = Pipeline(c0_config(), default_registry(), StageCache(tmp_path))
    assert pipeline.key_config("D")["options"]["max_rounds"] == 5
    assert pipeline.key_config("T")["options"] == {"cross": True, "prune": True, "staged": True}


def _package(root: Path) -> Path:
    files = {
        "model/core.py": "A = 1\n", "perception/p.py": "P = 1\n", "planning/decompose/d.py": "D = 1\n",
        "planning/augment/s.py": "S = 1\n", "planning/topo/t.py": "T = 1\n", "cli.py": "CLI = 1\n",
        "execution/e.py": "E = 1\n", "data/models/jstrans/weights.pt": "w1", "data/prompts/few_shot.json": "[]",
        "baselines/b.py": "B = 1\n", "evaluation/bench.py": "R = 1\n", "evaluation/pipeline.py": "Q = 1\n",
    }
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    return root


def _versions(root: Path) -> dict[str, dict[str, object]]:
    return {stage: code_version(stage, root) for stage in "PDST"}


@pytest.mark.parametrize(("edited", "changed"), [
    ("data/models/jstrans/weights.pt", {"S"}),  # a retrained JS-Trans
    ("data/prompts/few_shot.json", {"D"}),
    ("planning/topo/t.py", {"T"}),
    ("planning/augment/s.py", {"S"}),
    ("perception/p.py", {"P"}),
    ("model/core.py", {"P", "D", "S", "T"}),  # shared code is every stage's code
    ("cli.py", set()),
    ("execution/e.py", set()),
    ("baselines/b.py", set()),  # a baseline planner is no stage's code
    ("evaluation/bench.py", set()),  # nor the bench's reports
    ("evaluation/pipeline.py", {"P", "D", "S", "T"}),  # the runner is
])
def test_the_code_version_changes_exactly_for_the_stages_that_read_a_file(
    tmp_path: Path, edited: str, changed: set[str]
) -> None:
    root = _package(tmp_path / "pegboard")
    before = _versions(root)
    (root / edited).write_text((root / edited).read_text() + "# edit\n")
    after = _versions(root)
    assert {s for s in "PDST" if before[s] != after[s]} == changed


def test_the_shipped_weights_hash_is_in_the_s_key(tmp_path: Path) -> None:
    data = Pipeline(c0_config(), default_registry(), StageCache(tmp_path)).key_config("S")["code"]["data"]
    weights = Path(__file__).resolve().parents[2] / "src/pegboard/data/models/jstrans/weights.pt"
    import hashlib

    assert data["data/models/jstrans/weights.pt"] == hashlib.sha256(weights.read_bytes()).hexdigest()


def test_the_same_inputs_give_the_same_keys_in_a_new_process(
    isolated_llm_env: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    isolated_llm_env.setenv("PEGBOARD_LLM", "openai")
    isolated_llm_env.setenv("PEGBOARD_LLM_BASE_URL", "http://127.0.0.1:9/v1")
    script = (
        "import json, sys\n"
        "from pathlib import Path\n"
        "from pegboard.evaluation.cache import StageCache, cache_key\n"
        "from pegboard.evaluation.pipeline import Pipeline\n"
        "from pegboard.evaluation.stages import c0_config, default_registry\n"
        "p = Pipeline(c0_config(), default_registry(), StageCache(Path(sys.argv[1])))\n"
        "print(json.dumps({s: cache_key(s, p.key_config(s), ['x']) for s in 'PDST'}))\n"
    )
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True, check=True)
    here = Pipeline(c0_config(), default_registry(), StageCache(tmp_path))
    assert json.loads(done.stdout) == {s: cache_key(s, here.key_config(s), ["x"]) for s in "PDST"}


@pytest.mark.parametrize("content", [b"{not json", b"\xff\xfe", b"[" * 10_000, b'{"schema_version": 0}'])
def test_a_corrupt_entry_is_a_miss_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, content: bytes
) -> None:
    cache = StageCache(tmp_path)
    path = cache.path("D", "k")
    path.parent.mkdir(parents=True)
    path.write_bytes(content)
    with caplog.at_level(logging.WARNING, logger="pegboard.evaluation.cache"):
        assert cache.get("D", "k", LocalPlanSet) is None
    assert any("recomputing" in r.getMessage() for r in caplog.records)
