"""Fakes and fixtures for stage-D tests: scripted language models and perceived bench100 pairs."""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import pytest

from pegboard.evaluation.association import associate
from pegboard.llm import Completion, LLMError
from pegboard.model import Observation, Scene
from pegboard.perception import oracle_observation
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.scenes import load_suite

_PAIR_RE = re.compile(r"^pair: (\S+) (?:into|onto) (\S+) ", re.MULTILINE)


def pair_in_prompt(prompt: str) -> tuple[str, str]:
    """The (male, female) of the pair a stage-D prompt asks about (its last ``pair:`` line)."""
    male, female = _PAIR_RE.findall(prompt)[-1]
    return male, female


def correct_plan(male: str, female: str, *, held: bool = False) -> str:
    """A plan that passes the D sanity check for a free (or held) male."""
    steps = [["localize", female]] + ([] if held else [["localize", male], ["pick", male]])
    return json.dumps({"steps": steps + [["insert", male, female]]})


@dataclass
class FakeLLM:
    """A scripted backend: ``script`` is a list of replies (str, or an exception to raise), used in order and
    the last one repeated, or a function prompt -> reply. Records every prompt."""

    script: Sequence[str | Exception] | Callable[[str], str]
    name: str = "fake"
    model: str = "scripted"
    prompts: list[str] = field(default_factory=list)
    kwargs: list[dict[str, Any]] = field(default_factory=list)

    def complete(self, prompt: str, **kwargs: Any) -> Completion:
        self.prompts.append(prompt)
        self.kwargs.append(kwargs)
        if callable(self.script):
            reply: str | Exception = self.script(prompt)
        else:
            reply = self.script[min(len(self.prompts), len(self.script)) - 1]
        if isinstance(reply, Exception):
            raise reply
        return Completion(text=reply, backend=self.name, model=self.model, prompt_tokens=len(prompt) // 4,
                          completion_tokens=len(reply) // 4, latency_s=0.001)


def oracle_reply(prompt: str) -> str:
    """A FakeLLM script that always answers a correct plan (held male when the prompt says so)."""
    male, female = pair_in_prompt(prompt)
    tail = prompt[prompt.rfind("pair: "):]
    return correct_plan(male, female, held=f"holding {male} " in tail)


@pytest.fixture
def oracle_llm() -> FakeLLM:
    return FakeLLM(oracle_reply)


@pytest.fixture(scope="session")
def bench_scenes() -> list[Scene]:
    return list(load_suite("bench100").scenes)


@pytest.fixture(scope="session")
def bench_observations(bench_scenes: list[Scene]) -> dict[str, Observation]:
    perception = NoisyTruthPerception(profile="finetuned", seed=0)
    return {s.id: perception.observe(s) for s in bench_scenes}


@pytest.fixture(scope="session")
def bench_truth_observations(bench_scenes: list[Scene]) -> dict[str, Observation]:
    """The oracle perception of every bench100 scene: instance ids equal the scene's part ids, so tests of the
    loop's mechanics can name parts."""
    return {s.id: oracle_observation(s) for s in bench_scenes}


def scene_ids(observation: Observation, scene: Scene) -> dict[str, str]:
    """Instance id -> scene part id (the evaluation's association; perception names parts its own way)."""
    return associate(observation, scene)


__all__ = ["FakeLLM", "LLMError", "correct_plan", "oracle_reply", "pair_in_prompt", "scene_ids"]
