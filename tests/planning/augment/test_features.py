"""JS-Trans features: L1 normalisation, base-2 JS divergence, Delta_JS / Delta_prob layout, ablation features."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from pegboard.evaluation.association import instances_of
from pegboard.model import SEMANTIC_GROUPS
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.augment import (
    EPSILON,
    INPUT_DIM,
    FeatureError,
    FeatureKind,
    Reference,
    delta_js,
    delta_prob,
    features,
    js_divergence,
    l1_normalise,
    pair_view,
)
from pegboard.planning.augment.features import pad_truncate
from pegboard.scenes import load_suite

dists = st.lists(st.floats(min_value=0.0, max_value=10.0), min_size=2, max_size=2).filter(lambda v: sum(v) > 1e-3)


def test_l1_normalisation_uses_epsilon() -> None:
    out = l1_normalise([1.0, 3.0])
    assert np.allclose(out, [1.0 / (4.0 + EPSILON), 3.0 / (4.0 + EPSILON)])
    assert np.all(l1_normalise([0.0, 0.0]) == 0.0)  # epsilon keeps an all-zero group finite


def test_js_identical_is_zero_and_disjoint_is_one_bit() -> None:
    assert js_divergence([0.3, 0.7], [0.3, 0.7]) == pytest.approx(0.0, abs=1e-9)
    assert js_divergence([1.0, 0.0], [0.0, 1.0]) == pytest.approx(1.0, abs=1e-6)
    # JS([1,0], [1/2,1/2]) with m = [3/4, 1/4], straight from the definition (base 2).
    expected = 0.5 * math.log2(1 / 0.75) + 0.5 * (0.5 * math.log2(0.5 / 0.75) + 0.5 * math.log2(0.5 / 0.25))
    assert js_divergence([1.0, 0.0], [0.5, 0.5]) == pytest.approx(expected, abs=1e-6)
    # Unnormalised inputs are L1-normalised first.
    assert js_divergence([2.0, 0.0], [1.0, 1.0]) == pytest.approx(expected, abs=1e-6)


@given(dists, dists)
def test_js_is_symmetric_and_bounded(p: list[float], q: list[float]) -> None:
    a, b = js_divergence(p, q), js_divergence(q, p)
    assert a == pytest.approx(b, abs=1e-9)
    assert -1e-12 <= a <= 1.0 + 1e-6


def _ref_obs():  # type: ignore[no-untyped-def]
    return NoisyTruthPerception(seed=0).observe(load_suite("s0_ref").scenes[0])


def test_baseline_against_itself_has_zero_features() -> None:
    obs = _ref_obs()
    ref = Reference.from_observation(obs)
    male = next(i.id for i in obs.instances if i.category.value == "peg")
    female = next(i.id for i in obs.instances if i.category.value == "hole")
    view = pair_view(obs, male, female)
    assert np.allclose(delta_js(view, ref), 0.0, atol=1e-7)
    assert np.allclose(delta_prob(view, ref), 0.0, atol=1e-7)
    x = features(view, ref)
    assert x.shape == (INPUT_DIM,) and x.dtype == np.float32
    assert np.allclose(x, 0.0, atol=1e-6)


def test_variant_features_flag_the_deviation() -> None:
    ref = Reference.from_observation(_ref_obs())
    train = {s.id: s for s in load_suite("train").scenes}
    holding = next(s for s in train.values() if s.held_part)
    obs = NoisyTruthPerception(seed=3).observe(holding)
    inst = instances_of(obs, holding)
    pair = holding.goal_pairs[0].model_copy(update={"male": inst[holding.goal_pairs[0].male],
                                                    "female": inst[holding.goal_pairs[0].female]})
    js = delta_js(pair_view(obs, pair.male, pair.female), ref)
    assert js[2] > 0.5  # the tool (gripper occupancy) diverges strongly from the empty baseline gripper
    # Delta_prob layout: role-major, SEMANTIC_GROUPS order; the tool's occupancy slot is the last group.
    dp = delta_prob(pair_view(obs, pair.male, pair.female), ref)
    per_role = sum(len(g.labels) for g in SEMANTIC_GROUPS.values())
    assert dp.shape == (3 * per_role,)
    occ = dp[2 * per_role + per_role - 2: 3 * per_role]
    assert occ[0] > 0.5 and occ[1] < -0.5  # more "occupied", less "empty" than the baseline


def test_pad_and_truncate() -> None:
    assert pad_truncate(np.ones(3), 5).tolist() == [1, 1, 1, 0, 0]
    assert pad_truncate(np.arange(10.0), 4).tolist() == [0, 1, 2, 3]


def test_logit_features_and_missing_embeddings() -> None:
    obs = _ref_obs()
    ref = Reference.from_observation(obs)
    male = next(i.id for i in obs.instances if i.category.value == "peg")
    female = next(i.id for i in obs.instances if i.category.value == "hole")
    view = pair_view(obs, male, female)
    assert np.allclose(features(view, ref, FeatureKind.LOGITS), 0.0)
    with pytest.raises(FeatureError, match="embedding"):
        features(view, ref, FeatureKind.EMBEDDING)


def test_missing_instance_is_a_feature_error() -> None:
    obs = _ref_obs()
    with pytest.raises(FeatureError, match="no_such_part"):
        pair_view(obs, "no_such_part", "hole_1")
