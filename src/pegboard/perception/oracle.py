"""The oracle perception backend ``oracle``: the true scene as an Observation, for upper-bound rows only.

It keeps the scene's part ids and order, exact poses and sizes, and one-hot group distributions built from
the ground-truth labels. Nothing reported as a result of the *system* may use it: it exists so that the
execution upper bound (oracle plans executed under the sensing boundary) and the ``D=oracle`` rows can be
measured with perception taken out of the question, and it says so in the Observation's ``backend`` field.
"""

from __future__ import annotations

from pegboard.model import SEMANTIC_GROUPS, Instance, Observation, PartKind, Scene
from pegboard.perception.standin import box_px, category_of, true_labels

BACKEND_NAME = "oracle"


def oracle_observation(scene: Scene) -> Observation:
    """The truth as an Observation (ids equal the scene's part ids; see the module docstring)."""
    instances = []
    for part in scene.parts:
        truth = true_labels(scene, part)
        groups = {name: {lab: (1.0 if lab == label else 0.0) for lab in SEMANTIC_GROUPS[name].labels}
                  for name, label in truth.items()}
        category = category_of(part)
        instances.append(Instance(
            id=part.id, category=category, category_prior={category: 1.0}, box_px=box_px(part),
            pose=part.pose, size_mm=None if part.kind is PartKind.GRIPPER else part.nominal_mm,
            stub_mm=part.stub_mm, groups=groups, rests_on=part.rests_on, mounted_on=part.mounted_on,
        ))
    return Observation(scene_id=scene.id, backend=BACKEND_NAME, seed=None, instances=instances)
