"""Stage S — JS-Trans: divergence-driven supportive-action reasoning and local graph augmentation (paper IV-C).

``augment(local_plans, observation, model) -> list[LocalPlan]`` is the stage (Algorithm 3); the features are
in :mod:`.features`, the Table III edits in :mod:`.edits`, the single-token Transformer and its checkpoint in
:mod:`.network`, training and Table-V evaluation in :mod:`.training`. torch is needed by :mod:`.network`
(the ``learn`` extra); features and edits are numpy-only.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from pegboard.model import LocalPlan, Observation
from pegboard.planning.augment.edits import (
    AugmentError,
    EditTargets,
    Flags,
    apply_edits,
    bind_parameters,
    sanitise_edges,
)
from pegboard.planning.augment.features import (
    EPSILON,
    INPUT_DIM,
    FeatureError,
    FeatureKind,
    PairView,
    Reference,
    delta_js,
    delta_prob,
    features,
    js_divergence,
    l1_normalise,
    pair_view,
)

__all__ = [
    "EPSILON", "INPUT_DIM", "AugmentError", "EditTargets", "FeatureError", "FeatureKind", "Flags", "PairView",
    "Reference", "apply_edits", "augment", "augment_with_report", "bind_parameters", "delta_js", "delta_prob",
    "features", "js_divergence", "l1_normalise", "pair_view", "sanitise_edges",
]


if TYPE_CHECKING:
    from pegboard.planning.augment.network import JSTransModel
    from pegboard.planning.augment.pipeline import AugmentReport


def augment(
    local_plans: Sequence[LocalPlan], observation: Observation, model: JSTransModel | None = None
) -> list[LocalPlan]:
    """Stage S (a lazy wrapper, so importing this package does not import torch); see
    :func:`pegboard.planning.augment.pipeline.augment`."""
    from pegboard.planning.augment.pipeline import augment as _augment

    return _augment(local_plans, observation, model)


def augment_with_report(
    local_plans: Sequence[LocalPlan], observation: Observation, model: JSTransModel | None = None
) -> tuple[list[LocalPlan], AugmentReport]:
    """Stage S and its report of uncovered supportive needs (``FAIL:`` lines); a lazy wrapper of
    :func:`pegboard.planning.augment.pipeline.augment_with_report`."""
    from pegboard.planning.augment.pipeline import augment_with_report as _augment_with_report

    return _augment_with_report(local_plans, observation, model)
