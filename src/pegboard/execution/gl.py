"""Offscreen MuJoCo renderers, created so that a later torch optimizer cannot crash the process.

Why this module exists: with ``MUJOCO_GL=egl`` on a machine without a GPU, the first GL context loads Mesa's
llvmpipe, which loads its own LLVM. PyTorch's CUDA wheels ship Triton, whose ``libtriton.so`` carries another
LLVM; torch loads it lazily, the first time ``torch._dynamo`` is imported (building any ``torch.optim``
optimizer does that). When Triton's LLVM is loaded *after* Mesa's, its static initialisers register LLVM
debug counters into the map Mesa's copy already owns and the process dies with a segmentation fault
(seen here: render one frame, then ``torch.optim.Adam(...)``; gdb shows ``libtriton.so``'s
``PassBuilder.cpp`` initialiser freeing a bucket of Mesa's ``DenseMap``). Loaded in the other order both
work. So every renderer in pegboard is made by :func:`new_renderer`, which loads Triton's library first
when Triton is installed (0.2 s, once per process) and does nothing when it is not.
"""

from __future__ import annotations

import importlib
import importlib.util

import mujoco


def load_triton_before_gl() -> None:
    """Load Triton's native library now, if it is installed, so that it precedes Mesa's LLVM in this process."""
    if importlib.util.find_spec("triton") is None:
        return
    try:
        importlib.import_module("triton._C.libtriton")
    except ImportError:  # a Triton without its native part cannot collide with Mesa either
        return


def new_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` for *model*, made after :func:`load_triton_before_gl` (see the module docstring)."""
    load_triton_before_gl()
    return mujoco.Renderer(model, height, width)
