"""The manifest results carry: the processor is recorded, since weights reproduce bit for bit only on the same
CPU kernels."""

from __future__ import annotations

import platform
import sys

import pytest

from pegboard.provenance import cpu_info, manifest


def test_the_manifest_names_the_processor_and_torchs_kernel_level_once_torch_is_loaded() -> None:
    torch = pytest.importorskip("torch")
    info = cpu_info()
    assert info["machine"] == platform.machine()
    assert info["torch_cpu_capability"] == str(torch.backends.cpu.get_cpu_capability())
    assert manifest({}, {})["cpu"] == info


def test_cpu_info_does_not_import_torch(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delitem(sys.modules, "torch", raising=False)
    info = cpu_info()
    assert info["torch_cpu_capability"] is None and "torch" not in sys.modules
