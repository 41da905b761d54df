"""A renderer and a torch optimizer in one process (the EGL/Triton LLVM clash, see pegboard.execution.gl)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("torch")

SCRIPT = textwrap.dedent("""
    import mujoco, torch
    from pegboard.execution.gl import new_renderer
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    data = mujoco.MjData(model)
    renderer = new_renderer(model, 32, 32)
    renderer.update_scene(data)
    assert renderer.render().shape == (32, 32, 3)
    torch.optim.Adam(torch.nn.Linear(2, 2).parameters())  # imports torch._dynamo, and Triton with it
    print("survived")
""")


def test_an_optimizer_after_a_rendered_frame_does_not_crash_the_process() -> None:
    # In a child process: without the fix the child dies of SIGSEGV, which must fail this test, not pytest.
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, f"rc={proc.returncode}\n{proc.stderr[-2000:]}"
    assert "survived" in proc.stdout
