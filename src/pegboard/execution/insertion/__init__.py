"""The insertion policy's environment and its robot-side interface (paper V-B).

* :mod:`.spaces`: the 7-D action mapping and the 12-D F/T observation fusion, shared by the environment and
  the insert skill (robot-side: F/T samples and forward kinematics only);
* :mod:`.reward`: the shaped reward and its weights (privileged state, training only);
* :mod:`.env`: ``pegboard/PegInsert-v0``, fine insertion on the real cell physics.

Nothing is registered with Gymnasium on import: :func:`register_envs` does it, explicitly and idempotently,
with a lazy ``"module:Class"`` entry point (so registering imports neither MuJoCo nor the cell).
"""

from __future__ import annotations

ENV_ID = "pegboard/PegInsert-v0"
ENTRY_POINT = "pegboard.execution.insertion.env:PegInsertEnv"


def register_envs() -> None:
    """Register :data:`ENV_ID` in Gymnasium's registry unless it is there already (safe to call repeatedly)."""
    import gymnasium  # the optional ``rl`` extra: imported only by callers that want the environment

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ENTRY_POINT)


__all__ = ["ENTRY_POINT", "ENV_ID", "register_envs"]
