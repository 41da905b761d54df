"""The real backends with the real model: embedded llama.cpp, and the OpenAI-compatible backend against
``python -m llama_cpp.server`` serving the same GGUF on loopback. Slow (model load and CPU inference)."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from pegboard.llm import CachedBackend, LLMRequestError, ResponseCache
from pegboard.llm.embedded import EmbeddedLlama, ensure_gemma_gguf
from pegboard.llm.openai_compat import OpenAICompatible
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.decompose import decompose_detailed
from pegboard.planning.decompose.parse import parse_plan
from pegboard.planning.decompose.prompt import PLAN_CUE, few_shot_prefix, plan_schema
from pegboard.scenes import load_suite

pytestmark = pytest.mark.slow

SERVER_START_TIMEOUT_S = 90.0
KINDS_PROMPT = few_shot_prefix() + (
    "pair: peg_1 into hole_1 (circle peg in hole)\nmale peg_1: circle peg 16.0mm visible free\n"
    "female hole_1: circle hole 16.5mm visible aligned\ngripper: empty at (0.30,0.00,0.25)\n"
    "goal: inserted(peg_1,hole_1)\n" + PLAN_CUE
)


def _schema() -> dict:  # type: ignore[type-arg]
    from pegboard.model import PartKind

    return plan_schema("peg_1", "hole_1", {"peg_1": PartKind.PEG, "hole_1": PartKind.HOLE})


@pytest.fixture(scope="module")
def model_path() -> Path:
    pytest.importorskip("llama_cpp")
    return ensure_gemma_gguf()


def test_embedded_grammar_constrained_plan(model_path: Path) -> None:
    llm = EmbeddedLlama(model_path=model_path)
    first = llm.complete(KINDS_PROMPT, json_schema=_schema(), max_tokens=96, stop=("\n\n",))
    again = llm.complete(KINDS_PROMPT, json_schema=_schema(), max_tokens=96, stop=("\n\n",))
    assert first.text == again.text  # greedy and seeded: deterministic
    parsed = parse_plan(first.text, {"peg_1", "hole_1"})
    assert not parsed.fail, parsed.fail  # the grammar guarantees well-formed steps over the pair's parts
    assert first.prompt_tokens > 300 and 0 < first.completion_tokens <= 96 and first.backend == "embedded"


def test_embedded_refuses_a_request_over_its_context_window_as_a_request_error(model_path: Path) -> None:
    llm = EmbeddedLlama(model_path=model_path)
    with pytest.raises(LLMRequestError, match="context window"):
        llm.complete(KINDS_PROMPT * 6, max_tokens=160)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def llama_server(model_path: Path) -> Iterator[str]:
    pytest.importorskip("uvicorn")
    pytest.importorskip("sse_starlette")
    pytest.importorskip("starlette_context")
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "llama_cpp.server", "--model", str(model_path), "--host", "127.0.0.1",
         "--port", str(port), "--n_ctx", "2048", "--n_threads", "2", "--verbose", "False"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    base = f"http://127.0.0.1:{port}/v1"
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    try:
        while True:
            if proc.poll() is not None:
                err = proc.stderr.read().decode()[-2000:] if proc.stderr else ""
                pytest.fail(f"llama_cpp.server exited with {proc.returncode}: {err}")
            try:
                with urllib.request.urlopen(f"{base}/models", timeout=2) as resp:
                    if resp.status == 200:
                        break
            except OSError:
                pass
            if time.monotonic() > deadline:
                pytest.fail("llama_cpp.server did not come up")
            time.sleep(0.5)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()


def test_openai_backend_against_llama_cpp_server(llama_server: str, tmp_path: Path) -> None:
    completion = OpenAICompatible(base_url=llama_server, model="gemma", endpoint="completion",
                                  structured_output="json_object_schema", timeout_s=120, max_retries=1)
    out = completion.complete(KINDS_PROMPT, json_schema=_schema(), max_tokens=96, stop=("\n\n",))
    assert not parse_plan(out.text, {"peg_1", "hole_1"}).fail, out.text
    assert out.prompt_tokens > 300 and out.completion_tokens > 0 and out.backend == "openai"

    chat = OpenAICompatible(base_url=llama_server, model="gemma", endpoint="chat",
                            structured_output="json_object_schema", timeout_s=120, max_retries=1)
    reply = chat.complete(KINDS_PROMPT, json_schema=_schema(), max_tokens=96)
    assert isinstance(json.loads(reply.text), dict)  # response_format schema -> grammar on the server

    # Stage D through the HTTP backend, cached: a second run makes no request.
    scene = load_suite("bench100").scenes[0]
    obs = NoisyTruthPerception().observe(scene)
    cached = CachedBackend(completion, ResponseCache(tmp_path))
    first = decompose_detailed(obs, "largest hexagon peg-in-hole", cached)
    assert len(first.pairs) == 1 and first.pairs[0].calls and cached.misses >= 1
    misses = cached.misses
    again = decompose_detailed(obs, "largest hexagon peg-in-hole", cached)
    # The same plans; only the attempts' cost records differ (a replayed call is marked cached).
    def shape(result):  # type: ignore[no-untyped-def]
        return [(p.nodes, p.edges, p.source, [a.response for a in p.attempts]) for p in result.plans]

    assert cached.misses == misses and shape(again) == shape(first)
    assert all(c.cached for p in again.pairs for c in p.calls)
