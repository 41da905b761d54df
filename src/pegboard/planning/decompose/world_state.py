"""ConstructWorldState (Algorithm 1): the structured world state w_{t,j} of one pair, from the Observation.

w_{t,j} holds the pair's two components (geometry and the argmax label of every mutually exclusive semantic
group), the end effector (pose and the part perception believes it holds), the parts that matter to this pair
(blockers resting on either component, the held part) and the goal token. It is built only from what
perception reported, never from the scene.
"""

from __future__ import annotations

from pegboard.model import (
    SEMANTIC_GROUPS,
    Category,
    ComponentState,
    EndEffector,
    Instance,
    Observation,
    Pair,
    Pose,
    WorldState,
)
from pegboard.world import State, perceived_part, perceived_state, tok
from pegboard.world.actions import held_part


def component_state(inst: Instance, observation: Observation) -> ComponentState:
    """One component: perceived kind and shape, estimated size, pose, discrete group states and blockers."""
    part = perceived_part(inst)
    states = {name: inst.label(name) for name in inst.groups if SEMANTIC_GROUPS[name].kind == "state"}
    blockers = sorted(i.id for i in observation.instances if i.rests_on == inst.id)
    return ComponentState(
        id=inst.id,
        category=part.kind.value,
        shape=part.shape.value,
        size_mm=inst.size_mm,
        pose=inst.pose,
        states=states,
        blocked_by=blockers,
    )


def build_world_state(observation: Observation, pair: Pair, state: State | None = None) -> WorldState:
    """w_{t,j} for ``pair`` (``state`` is the perceived symbolic state, computed when not given)."""
    s0 = perceived_state(observation) if state is None else state
    male = component_state(observation.instance(pair.male), observation)
    female = component_state(observation.instance(pair.female), observation)
    gripper = next((i for i in observation.instances if i.category is Category.GRIPPER), None)
    held = held_part(s0)
    others: list[ComponentState] = []
    related = [*male.blocked_by, *female.blocked_by]
    if held is not None and held != pair.male:
        related.append(held)
    for other_id in dict.fromkeys(related):
        if other_id not in (pair.male, pair.female):
            others.append(component_state(observation.instance(other_id), observation))
    return WorldState(
        pair_id=pair.id,
        pair_type=pair.type.value,
        male=male,
        female=female,
        end_effector=EndEffector(pose=gripper.pose if gripper else Pose(), holding=held),
        others=others,
        goal=str(tok("inserted", pair.male, pair.female)),
    )
