"""Scene context: a male and the female it fits are read together (pegboard.perception.learned.context)."""

from __future__ import annotations

import pytest

from pegboard.perception.learned.context import marginal, pair_readings


def _r(circle: float, hexagon: float, square: float) -> dict[str, float]:
    return {"circle": circle, "hexagon": hexagon, "square": square}


def _same(i: int, j: int, a: str, b: str) -> bool:
    return a == b


def test_an_unsure_peg_takes_the_shape_of_a_sure_hole() -> None:
    out = pair_readings([_r(0.6, 0.4, 0.0)], [_r(0.03, 0.95, 0.02)], _same, prior_nats=2.0)
    assert set(out) == {0}
    hole, joint = out[0]
    assert hole == 0
    shapes = marginal(joint, 0)
    assert max(shapes, key=lambda s: shapes[s]) == "hexagon"
    assert sum(joint.values()) == pytest.approx(1.0)
    assert joint[("hexagon", "hexagon")] == pytest.approx(0.4 * 0.95 / (0.6 * 0.03 + 0.4 * 0.95))
    assert marginal(joint, 1) == pytest.approx(shapes)  # both sides of a same-shape pair agree


def test_a_sure_peg_is_not_talked_out_of_its_shape() -> None:
    # log(0.01 * 0.95) - log(0.99) - log(0.95) = -4.6 nats: a prior of 2 cannot pay for it
    assert pair_readings([_r(0.99, 0.01, 0.0)], [_r(0.03, 0.95, 0.02)], _same, prior_nats=2.0) == {}


def test_a_zero_prior_turns_the_context_off() -> None:
    assert pair_readings([_r(0.6, 0.4, 0.0)], [_r(0.03, 0.95, 0.02)], _same, prior_nats=0.0) == {}


def test_only_label_pairs_that_fit_count() -> None:
    def circles_only(i: int, j: int, a: str, b: str) -> bool:
        return a == b == "circle"

    # both lean hexagon, but as hexagons they do not fit: the pair can only be read as circles
    out = pair_readings([_r(0.3, 0.7, 0.0)], [_r(0.3, 0.7, 0.0)], circles_only, prior_nats=3.0)
    assert out[0][1] == {("circle", "circle"): pytest.approx(1.0)}
    assert pair_readings([_r(0.3, 0.7, 0.0)], [_r(0.3, 0.7, 0.0)], lambda i, j, a, b: False, prior_nats=3.0) == {}


def test_one_female_goes_to_the_male_that_agrees_with_it() -> None:
    out = pair_readings([_r(0.6, 0.4, 0.0), _r(0.05, 0.95, 0.0)], [_r(0.02, 0.96, 0.02)], _same, prior_nats=2.0)
    assert set(out) == {1}


def test_sizes_on_either_side_may_differ_when_the_fit_rule_pairs_them() -> None:
    # a gear whose bore is read surely 8.5 mm and a shaft read 10 mm (0.6) or 8 mm (0.4): the bore decides
    bore_fits = {(8.5, 8.0), (10.5, 10.0), (6.5, 6.0)}
    out = pair_readings([{8.5: 0.97, 10.5: 0.03}], [{10.0: 0.6, 8.0: 0.4}],
                        lambda i, j, a, b: (a, b) in bore_fits, prior_nats=3.0)
    joint = out[0][1]
    assert max(joint, key=lambda k: joint[k]) == (8.5, 8.0)


def test_empty_readings_have_no_edges() -> None:
    assert pair_readings([{}], [_r(0.1, 0.1, 0.8)], _same, prior_nats=3.0) == {}
