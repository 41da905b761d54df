"""Scene context: a male and the female it fits are read together.

Each instance's identity distribution and size are independent readings, and some are weak: a peg seen from
the observation camera is 7-15 px wide and the CLIP model confuses circle and hexagon pegs (about one peg in
seven on the val renders), and a shaft's 6-10 mm pin is 4-7 px wide, so its size class is often off by one.
Their partners are read far more reliably: a hole is a dark opening in a bright fixture, a gear's size shows in
its 30-50 mm disk. An assembly cell is laid out in pairs, so "this male and this female that fit each other are
a pair" is a strong hypothesis, and under it the product of the two readings is the posterior.

:func:`pair_readings` makes that one joint decision per scene. A reading is a distribution over labels (a peg's
or a hole's (shape, size), a gear's or a shaft's size); a (male, female) edge exists when some pair of labels
``(a, b)`` fits (the catalogue's shape and clearance rule), and weighs

    prior + max over fitting (a, b) of [log p_male(a) + log p_female(b)] - log max p_male - log max p_female

(the log-odds of the pair hypothesis against reading each part on its own; an edge whose two parts already fit
as read weighs exactly the prior). A maximum-weight matching over the edges of positive weight
(``scipy.optimize.linear_sum_assignment``) gives at most one female per male and one male per female; a matched
pair takes the joint distribution over its fitting label pairs, proportional to ``p_male(a) * p_female(b)``.
An unmatched part keeps its own reading. So the step only ever moves a part to a label it gave at least
``exp(-prior)`` of its best label's probability (jointly with its partner). Nothing here reads the scene: only
readings and the fit rule. The prior and the size temperature were chosen on the val renders
(``benchmarks/bench_perception_context.py``), never on a reporting suite.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable, Mapping, Sequence
from typing import TypeVar

import numpy as np
from scipy.optimize import linear_sum_assignment

PAIRING_PRIOR_NATS = 3.0
"""Log-odds bonus of the hypothesis that a male and a female that fit each other are a pair. On the val renders
with Mask R-CNN (size temperature 4 mm) the context off finds 369 of the 587 goal pairs and gets 24 of 120 scenes'
selection exactly right; a prior of 3 finds 465 and 56, a prior of 5 470 and 58. 3 is kept: 5 would overrule a
reading 99 % sure of its shape (log 0.01 = -4.6) for any partner, and gains two val scenes."""
_FLOOR = 1e-12

A = TypeVar("A", bound=Hashable)
B = TypeVar("B", bound=Hashable)


def _log(p: float) -> float:
    return math.log(max(p, _FLOOR))


def pair_readings(males: Sequence[Mapping[A, float]], females: Sequence[Mapping[B, float]],
                  fit: Callable[[int, int, A, B], bool], *, prior_nats: float = PAIRING_PRIOR_NATS
                  ) -> dict[int, tuple[int, dict[tuple[A, B], float]]]:
    """Male index -> (female index, the pair's joint distribution over fitting label pairs) for matched males.

    ``males[i]`` and ``females[j]`` are label distributions; ``fit(i, j, a, b)`` says whether male ``i`` read as
    ``a`` fits female ``j`` read as ``b``. ``prior_nats`` <= 0 turns the context off (nothing is matched).
    Deterministic.
    """
    if prior_nats <= 0.0 or not males or not females:
        return {}
    weight = np.zeros((len(males), len(females)))
    for i, male in enumerate(males):
        if not male:
            continue
        best_m = _log(max(male.values()))
        for j, female in enumerate(females):
            if not female:
                continue
            gains = [_log(pa) + _log(pb) for a, pa in male.items() if pa > 0.0
                     for b, pb in female.items() if pb > 0.0 and fit(i, j, a, b)]
            if gains:
                weight[i, j] = max(0.0, prior_nats + max(gains) - best_m - _log(max(female.values())))
    if not weight.any():
        return {}
    rows, cols = linear_sum_assignment(weight, maximize=True)
    out: dict[int, tuple[int, dict[tuple[A, B], float]]] = {}
    for i, j in zip(rows.tolist(), cols.tolist(), strict=True):
        if weight[i, j] <= 0.0:
            continue
        joint = {(a, b): pa * pb for a, pa in males[i].items() for b, pb in females[j].items()
                 if pa > 0.0 and pb > 0.0 and fit(i, j, a, b)}
        total = sum(joint.values())
        out[i] = (j, {k: v / total for k, v in joint.items()})
    return out


def marginal(joint: Mapping[tuple[A, B], float], side: int) -> dict[Hashable, float]:
    """The distribution of one side (0 male, 1 female) of a joint distribution over label pairs."""
    out: dict[Hashable, float] = {}
    for labels, p in joint.items():
        out[labels[side]] = out.get(labels[side], 0.0) + p
    return out
