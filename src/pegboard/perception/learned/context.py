"""Scene context for peg and hole shapes: read the shape of a peg and of the hole it fits together.

A peg seen from the observation camera is 7-15 px wide, and the CLIP model confuses circle and hexagon pegs
(about one peg in seven on the val renders), while the hole in a fixture, a dark opening on a bright top face, is
read far more reliably. Each one's identity distribution is an independent reading, but an assembly cell is laid
out in pairs: when a peg and a hole of matching size are both in view, "they are the same shape" is a strong
hypothesis, and the product of their two distributions is the posterior under it.

:func:`pair_shapes` turns that into one joint decision. Every peg (not a shaft) and every hole is a node; a
(peg, hole) edge exists for each shape ``s`` under which the two measured sizes fit (sizes are snapped per
shape, so ``s`` changes them), with weight

    PAIRING_PRIOR_NATS + log p_peg(s) + log p_hole(s) - log max p_peg - log max p_hole

(the log-odds of the pair hypothesis against reading each part on its own). A maximum-weight matching over the
edges of positive weight (``scipy.optimize.linear_sum_assignment``) picks at most one hole per peg and one peg
per hole; a matched peg and hole both take the normalised product ``p_peg * p_hole`` as their distribution. An
unmatched part keeps its own reading, and an edge whose two parts already agree weighs exactly the prior, so
the step only ever moves a part to a shape it gave at least ``exp(-PAIRING_PRIOR_NATS)`` of its best label's
probability. Nothing here reads the scene: only the two distributions and the measured sizes. The prior was
chosen on the val renders (``benchmarks/bench_perception_context.py``), never on a reporting suite.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

PAIRING_PRIOR_NATS = 3.0
"""Log-odds bonus of the hypothesis that a peg and a hole that fit each other are a pair (see the module doc)."""
SHAPES = ("circle", "hexagon", "square")
_FLOOR = 1e-9


@dataclass(frozen=True)
class ShapeReading:
    """One peg's or hole's shape distribution, keyed by shape word (``circle``, ``hexagon``, ``square``)."""

    probs: dict[str, float]

    def best(self) -> float:
        """The probability of its most likely shape."""
        return max(self.probs.values())

    def log(self, shape: str) -> float:
        """log p(shape), floored so that a zero gives a finite, hopeless weight."""
        return math.log(max(self.probs.get(shape, 0.0), _FLOOR))


def pair_shapes(pegs: Sequence[ShapeReading], holes: Sequence[ShapeReading],
                fit: Callable[[int, int, str], bool], *, prior_nats: float = PAIRING_PRIOR_NATS
                ) -> dict[int, tuple[int, dict[str, float]]]:
    """Peg index -> (hole index, the pair's joint shape distribution) for the matched pegs.

    ``fit(i, j, s)`` says whether peg ``i`` fits hole ``j`` when both are read as shape ``s`` (their sizes
    snapped as that shape). ``prior_nats`` <= 0 disables the step (no peg is matched). Deterministic; the
    result does not depend on the order of ties beyond the index order of the inputs.
    """
    if prior_nats <= 0.0 or not pegs or not holes:
        return {}
    weight = np.zeros((len(pegs), len(holes)))
    for i, peg in enumerate(pegs):
        for j, hole in enumerate(holes):
            gains = [peg.log(s) + hole.log(s) for s in SHAPES if fit(i, j, s)]
            if gains:
                w = prior_nats + max(gains) - math.log(peg.best()) - math.log(hole.best())
                weight[i, j] = max(0.0, w)
    if not weight.any():
        return {}
    rows, cols = linear_sum_assignment(weight, maximize=True)
    out: dict[int, tuple[int, dict[str, float]]] = {}
    for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
        if weight[i, j] <= 0.0:
            continue
        joint = {s: pegs[i].probs.get(s, 0.0) * holes[j].probs.get(s, 0.0) if fit(i, j, s) else 0.0
                 for s in SHAPES}
        total = sum(joint.values())
        if total <= 0.0:  # pragma: no cover - a positive weight needs a fitting shape of non-zero probability
            continue
        out[i] = (j, {s: v / total for s, v in joint.items()})
    return out
