"""Stage X: the simulated UR3 cell, force-aware skills and the behaviour-tree executor.

MuJoCo picks its OpenGL platform when it is first imported, and only EGL works on these CPU-only machines
(DESIGN.md), so this package defaults ``MUJOCO_GL`` to ``egl`` before anything imports :mod:`mujoco`. An
explicit setting in the environment wins.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
