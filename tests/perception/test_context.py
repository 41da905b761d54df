"""Scene context for peg/hole shapes: the joint reading of a peg and the hole it fits."""

from __future__ import annotations

import pytest

from pegboard.perception.learned.context import ShapeReading, pair_shapes


def _r(circle: float, hexagon: float, square: float) -> ShapeReading:
    return ShapeReading({"circle": circle, "hexagon": hexagon, "square": square})


def _always(i: int, j: int, s: str) -> bool:
    return True


def test_an_unsure_peg_takes_the_shape_of_a_sure_hole() -> None:
    out = pair_shapes([_r(0.6, 0.4, 0.0)], [_r(0.03, 0.95, 0.02)], _always, prior_nats=2.0)
    assert set(out) == {0}
    hole, joint = out[0]
    assert hole == 0
    assert max(joint, key=lambda s: joint[s]) == "hexagon"
    assert sum(joint.values()) == pytest.approx(1.0)
    assert joint["hexagon"] == pytest.approx(0.4 * 0.95 / (0.6 * 0.03 + 0.4 * 0.95))


def test_a_sure_peg_is_not_talked_out_of_its_shape() -> None:
    # log(0.01 * 0.95) - log(0.99) - log(0.95) = -4.6 nats: the prior of 2 cannot pay for it
    assert pair_shapes([_r(0.99, 0.01, 0.0)], [_r(0.03, 0.95, 0.02)], _always, prior_nats=2.0) == {}


def test_a_zero_prior_turns_the_context_off() -> None:
    assert pair_shapes([_r(0.6, 0.4, 0.0)], [_r(0.03, 0.95, 0.02)], _always, prior_nats=0.0) == {}


def test_only_shapes_under_which_the_sizes_fit_count() -> None:
    def fits_as_circle_only(i: int, j: int, s: str) -> bool:
        return s == "circle"

    # both lean hexagon, but as hexagons their sizes do not fit: the pair can only be read as circles
    out = pair_shapes([_r(0.3, 0.7, 0.0)], [_r(0.3, 0.7, 0.0)], fits_as_circle_only, prior_nats=3.0)
    assert out[0][1] == {"circle": 1.0, "hexagon": 0.0, "square": 0.0}
    assert pair_shapes([_r(0.3, 0.7, 0.0)], [_r(0.3, 0.7, 0.0)], lambda i, j, s: False, prior_nats=3.0) == {}


def test_one_hole_goes_to_the_peg_that_agrees_with_it() -> None:
    pegs = [_r(0.6, 0.4, 0.0), _r(0.05, 0.95, 0.0)]
    out = pair_shapes(pegs, [_r(0.02, 0.96, 0.02)], _always, prior_nats=2.0)
    assert set(out) == {1}


def test_agreeing_parts_keep_their_shape() -> None:
    out = pair_shapes([_r(0.1, 0.1, 0.8)], [_r(0.1, 0.1, 0.8)], _always, prior_nats=2.0)
    joint = out[0][1]
    assert max(joint, key=lambda s: joint[s]) == "square"
