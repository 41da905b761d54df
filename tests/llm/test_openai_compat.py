"""The OpenAI-compatible backend against a real (scripted) HTTP server on loopback."""

from __future__ import annotations

import socket

import pytest

from pegboard.llm import LLMError, LLMTimeoutError, LLMUnavailableError
from pegboard.llm.openai_compat import OpenAICompatible

from .conftest import FakeOpenAIServer, FakeServerScript, chat_reply

SCHEMA = {"type": "object", "properties": {"steps": {"type": "array"}}, "required": ["steps"]}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_chat_request_shape_auth_and_usage(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MY_TEST_KEY", "sekret")
    script = FakeServerScript([(200, chat_reply('{"steps":[]}'), 0.0)])
    with FakeOpenAIServer(script) as server:
        llm = OpenAICompatible(base_url=server.base_url, model="m1", api_key_env="MY_TEST_KEY")
        out = llm.complete("hi", json_schema=SCHEMA, max_tokens=7, temperature=0.3, seed=4,
                           stop=("\n\n",))
    assert out.text == '{"steps":[]}' and out.prompt_tokens == 11 and out.completion_tokens == 5
    assert out.backend == "openai" and out.model == "m1" and out.latency_s >= 0
    body = script.requests[0]
    assert body["_path"] == "/v1/chat/completions"
    assert body["messages"] == [{"role": "user", "content": "hi"}]
    assert body["max_tokens"] == 7 and body["seed"] == 4 and body["stop"] == ["\n\n"]
    assert body["response_format"]["type"] == "json_schema"
    assert body["response_format"]["json_schema"]["schema"] == SCHEMA
    assert script.headers[0]["Authorization"] == "Bearer sekret"


def test_completion_route_and_llama_cpp_schema_style() -> None:
    reply = {"choices": [{"text": "ok", "finish_reason": "stop"}],
             "usage": {"prompt_tokens": 1, "completion_tokens": 1}}
    script = FakeServerScript([(200, reply, 0.0)])
    with FakeOpenAIServer(script) as server:
        llm = OpenAICompatible(base_url=server.base_url, endpoint="completion", structured_output="none",
                               api_key_env="PEGBOARD_TEST_UNSET_KEY")
        assert llm.complete("raw prompt", json_schema=SCHEMA).text == "ok"
    body = script.requests[0]
    assert body["_path"] == "/v1/completions" and body["prompt"] == "raw prompt"
    assert "response_format" not in body and "Authorization" not in script.headers[0]


def test_transient_errors_are_retried_with_backoff() -> None:
    script = FakeServerScript([(503, "busy", 0.0), (429, "slow down", 0.0), (200, chat_reply("fine"), 0.0)])
    sleeps: list[float] = []
    with FakeOpenAIServer(script) as server:
        llm = OpenAICompatible(base_url=server.base_url, max_retries=3, backoff_s=0.25, sleep=sleeps.append)
        assert llm.complete("x").text == "fine"
    assert sleeps == [0.25, 0.5] and len(script.requests) == 3


def test_client_errors_are_not_retried() -> None:
    script = FakeServerScript([(400, '{"error": "bad schema"}', 0.0)])
    with FakeOpenAIServer(script) as server:
        llm = OpenAICompatible(base_url=server.base_url, sleep=lambda _s: None)
        with pytest.raises(LLMError, match="HTTP 400.*bad schema"):
            llm.complete("x")
    assert len(script.requests) == 1


def test_unreachable_endpoint_is_a_clear_error_after_bounded_retries() -> None:
    sleeps: list[float] = []
    url = f"http://127.0.0.1:{_free_port()}/v1"
    llm = OpenAICompatible(base_url=url, max_retries=2, backoff_s=0.1, sleep=sleeps.append, timeout_s=2)
    expected = r"cannot reach http://127\.0\.0\.1:\d+/v1/chat/completions \(3 tries\)"
    with pytest.raises(LLMUnavailableError, match=expected):
        llm.complete("x")
    assert sleeps == [0.1, 0.2]


def test_timeout_is_retried_then_reported() -> None:
    script = FakeServerScript([(200, chat_reply("late"), 1.5)])
    with FakeOpenAIServer(script) as server:
        llm = OpenAICompatible(base_url=server.base_url, timeout_s=0.3, max_retries=1, sleep=lambda _s: None)
        with pytest.raises(LLMTimeoutError, match="did not answer within 0.3 s"):
            llm.complete("x")
    assert len(script.requests) == 2


def test_bad_response_shapes() -> None:
    script = FakeServerScript([(200, "not json", 0.0), (200, {"choices": []}, 0.0)])
    with FakeOpenAIServer(script) as server:
        llm = OpenAICompatible(base_url=server.base_url)
        with pytest.raises(LLMError, match="non-JSON"):
            llm.complete("x")
        with pytest.raises(LLMError, match="unexpected response shape"):
            llm.complete("x")


def test_configuration_errors() -> None:
    with pytest.raises(ValueError, match="base_url"):
        OpenAICompatible(base_url="localhost:8000")
    with pytest.raises(ValueError):
        OpenAICompatible(endpoint="telepathy")
