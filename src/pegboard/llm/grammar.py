"""JSON schema -> GBNF grammar conversion, for llama.cpp engines reached without a schema-aware route."""

from __future__ import annotations

import json
from typing import Any

from pegboard.llm.base import LLMError


def json_schema_to_gbnf(json_schema: dict[str, Any]) -> str:
    """The GBNF grammar llama.cpp derives from ``json_schema`` (needs llama-cpp-python's converter)."""
    try:
        from llama_cpp.llama_grammar import json_schema_to_gbnf as convert
    except ImportError as err:
        raise LLMError(
            "converting a JSON schema to a GBNF grammar needs llama-cpp-python; use structured_output="
            "'json_schema' or 'none' instead"
        ) from err
    return str(convert(json.dumps(json_schema)))
