"""Renaming a scene's part ids consistently (tiling scenes into bigger ones, order/name invariance tests)."""

from __future__ import annotations

from collections.abc import Callable

from pegboard.model import Pair, Part, PartKind, Scene


def renamed_parts(scene: Scene, rename: Callable[[str], str], *, keep_gripper: bool = True
                  ) -> tuple[list[Part], list[Pair]]:
    """The scene's parts and pairs with every non-gripper part id replaced by ``rename(id)``, in their
    references too (``rests_on``, ``mounted_on``, a pair's male and female); pair ids are left as they are.
    ``keep_gripper=False`` drops the gripper (tiles that will share one)."""
    def new(part_id: str | None) -> str | None:
        return rename(part_id) if part_id is not None else None

    parts: list[Part] = []
    for part in scene.parts:
        if part.kind is PartKind.GRIPPER:
            if keep_gripper:
                parts.append(part)
            continue
        parts.append(part.model_copy(update={"id": rename(part.id), "rests_on": new(part.rests_on),
                                             "mounted_on": new(part.mounted_on)}))
    pairs = [p.model_copy(update={"male": rename(p.male), "female": rename(p.female)}) for p in scene.pairs]
    return parts, pairs
