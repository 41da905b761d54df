"""Reading instructions: paraphrases of the three modes, and clear errors for what the modes cannot express.

The tables are written from how a user would phrase a request, not from any suite's instructions.
"""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pegboard.model import PairType, TaskMode
from pegboard.planning.decompose import PairSelectionError, parse_instruction
from pegboard.planning.decompose.instructions import LEXICON, InstructionError, Sense, read, tokenize
from pegboard.scenes.catalogue import PAIR_PHRASE
from pegboard.scenes.generator import MACRO_INSTRUCTIONS

CIRCLE, HEX, SQUARE = PairType.CIRCLE_PEG_IN_HOLE, PairType.HEXAGON_PEG_IN_HOLE, PairType.SQUARE_PEG_IN_HOLE
SHAFT, GOG = PairType.GEAR_ON_SHAFT, PairType.GEAR_ON_GEAR

MACRO = [
    "assemble everything", "Assemble everything.", "assemble all pairs", "complete the assembly",
    "put everything together", "finish the assembly", "all pairs", "assemble all the parts",
    "please assemble everything", "put it all together", "assemble", "assembly", "complete the whole assembly",
    "build the entire kit", "insert everything", "put all the parts where they belong", "assemble the rest",
    "could you finish the assembly?",
    "assemble every pair", "fit all components together", "do the full assembly",
    "finish assembling everything", "Put all the pieces together.", "Assemble all of the pairs.", "the assembled kit",
]

CATEGORY = [
    # circle
    ("circle peg-in-hole", CIRCLE), ("put the round pegs in their holes", CIRCLE),
    ("insert every circular pin into its socket", CIRCLE), ("cylindrical rods into the round holes", CIRCLE),
    ("Insert all round plugs.", CIRCLE), ("fill the circular slots with pegs", CIRCLE),
    ("plug the round pins in", CIRCLE), ("circles", CIRCLE), ("round peg in round hole", CIRCLE),
    # hexagon
    ("hexagon peg-in-hole", HEX), ("Insert all the hexagon pegs", HEX), ("put each hex peg into its hole", HEX),
    ("six-sided pins into the hexagonal sockets", HEX), ("hexagonal pegs", HEX),
    ("I'd like you to put every 6-sided dowel in its fixture", HEX), ("the hex ones into the hex holes", HEX),
    # square
    ("square peg-in-hole", SQUARE), ("put the square pegs into the square holes", SQUARE),
    ("insert all box pins", SQUARE), ("four-sided plugs into their slots", SQUARE),
    ("fill every square hole fixture", SQUARE), ("square pegs in square holes, please", SQUARE),
    # gear on shaft
    ("gear-on-shaft", SHAFT), ("put the gears on the shafts", SHAFT), ("mount every gear onto its shaft", SHAFT),
    ("slide the cogs over the axles", SHAFT), ("wheels on spindles", SHAFT), ("fill the posts with gears", SHAFT),
    ("put the spur gears on the shafts", SHAFT), ("gears onto shafts", SHAFT), ("mount all gears on the posts", SHAFT),
    ("fill every shaft", SHAFT),
    # gear on gear
    ("gear-on-gear", GOG), ("mount the gears on gears", GOG), ("gear on gear", GOG), ("stack the gears", GOG),
    ("put the gear onto the hub gear", GOG), ("mount the spur gears on the hub gears", GOG),
    ("put each cog on top of its hub", GOG), ("stack gears", GOG), ("fill the hub gears with gears", GOG),
    ("gears on gears", GOG), ("place the gear on the stub of the hub gear", GOG),
    ("mount the gear onto the other gear", GOG), ("put the top gear on the hub", GOG),
    ("placing each gear on top of a hub gear", GOG), ("stacking the cogs", GOG),
]

ATTRIBUTE = [
    ("smallest circle peg-in-hole", CIRCLE, True), ("largest circle peg-in-hole", CIRCLE, False),
    ("the tiniest round peg", CIRCLE, True), ("insert the biggest circular pin into its hole", CIRCLE, False),
    ("of the round pegs, insert the large one", CIRCLE, False), ("the small round one", CIRCLE, True),
    ("put the little cylindrical rod in", CIRCLE, True), ("largest of all the round pegs", CIRCLE, False),
    ("smallest hexagon peg-in-hole", HEX, True), ("the huge hex peg", HEX, False),
    ("the least six-sided pin", HEX, True), ("biggest hexagonal plug into its socket", HEX, False),
    ("smallest square peg-in-hole", SQUARE, True), ("insert the big square peg", SQUARE, False),
    ("the minimum box pin", SQUARE, True), ("the largest square one", SQUARE, False),
    ("largest gear-on-shaft", SHAFT, False), ("smallest gear-on-shaft", SHAFT, True),
    ("put the biggest cog on its axle", SHAFT, False), ("mount the smallest gear onto a shaft", SHAFT, True),
    ("the tiny gear on the post", SHAFT, True), ("smallest gear on gear", GOG, True),
    ("insert the round peg with the smallest diameter", CIRCLE, True),
    ("mount the gear with the largest diameter on a shaft", SHAFT, False),
    ("take the biggest hexagon peg and insert it", HEX, False),
]

NOT_UNDERSTOOD = [
    ("make me a sandwich", "'sandwich'"),
    ("assemble the blue ones", "'blue'"),
    ("large and small square pegs", "conflicting size"),
    ("stack the small gear on the big gear", "conflicting size"),
    ("the biggest and the smallest round peg", "conflicting size"),
    ("the large one", "of what"),
    ("the smallest pair", "of what"),
    ("put the square peg in the round hole", "several shapes"),
    ("square and round pegs", "several shapes"),
    ("pegs and gears", "pegs or holes and gears"),
    ("put the pegs in the holes and the gears on the shafts", "pegs or holes and gears"),
    ("put the gears on the shafts and on the hub gears", "gears on shafts and gears on gears"),
    ("put the pegs in the holes", "name a shape"),
    ("mount the gears", "onto what"),
    ("mount the hub gear on the shaft", "hub gears onto shafts"),
    ("the medium square peg", "'medium'"),
    ("insert two square pegs", "counts"),
    ("insert one square peg", "counts"),
    ("assemble everything except the gears", "restrictions"),
    ("do not assemble the pegs", "restrictions"),
    ("insert every small square peg", "not every small"),
    ("please", "names no pair type"),
    ("put the pegs away", "'away'"),
    ("assemble everything except the others", "restrictions"),
    ("put the round pegs into the round holes and the square pegs into the square holes", "several shapes"),
    ("", "empty"),
    ("?!", "empty"),
]


@pytest.mark.parametrize("text", MACRO)
def test_macro_paraphrases(text: str) -> None:
    assert parse_instruction(text) == parse_instruction("assemble everything")
    assert parse_instruction(text).mode is TaskMode.MACRO


@pytest.mark.parametrize(("text", "ptype"), CATEGORY)
def test_category_paraphrases(text: str, ptype: PairType) -> None:
    intent = parse_instruction(text)
    assert (intent.mode, intent.pair_type, intent.smallest) == (TaskMode.CATEGORY, ptype, None)


@pytest.mark.parametrize(("text", "ptype", "smallest"), ATTRIBUTE)
def test_attribute_paraphrases(text: str, ptype: PairType, smallest: bool) -> None:
    intent = parse_instruction(text)
    assert (intent.mode, intent.pair_type, intent.smallest) == (TaskMode.ATTRIBUTE, ptype, smallest)


@pytest.mark.parametrize(("text", "reason"), NOT_UNDERSTOOD)
def test_what_the_modes_cannot_express_is_an_error_naming_it(text: str, reason: str) -> None:
    with pytest.raises(InstructionError, match=reason.replace("(", r"\(")) as err:
        parse_instruction(text)
    assert isinstance(err.value, PairSelectionError)  # callers that catch selection errors still do
    assert repr(text) in str(err.value)


def test_the_generators_canonical_phrases_read_as_their_mode() -> None:
    for text in MACRO_INSTRUCTIONS:
        assert parse_instruction(text).mode is TaskMode.MACRO
    for ptype, phrase in PAIR_PHRASE.items():
        assert parse_instruction(phrase) == parse_instruction(phrase.upper())
        assert (parse_instruction(phrase).mode, parse_instruction(phrase).pair_type) == (TaskMode.CATEGORY, ptype)
        for word, smallest in (("smallest", True), ("largest", False)):
            intent = parse_instruction(f"{word} {phrase}")
            assert (intent.mode, intent.pair_type, intent.smallest) == (TaskMode.ATTRIBUTE, ptype, smallest)


def test_an_explicit_mode_overrides_but_still_needs_what_it_selects_by() -> None:
    assert parse_instruction("square peg-in-hole", TaskMode.MACRO).pair_type is None
    with pytest.raises(PairSelectionError, match="names no pair type"):
        parse_instruction("assemble everything", TaskMode.CATEGORY)
    with pytest.raises(PairSelectionError, match="smallest"):
        parse_instruction("square peg-in-hole", TaskMode.ATTRIBUTE)
    with pytest.raises(InstructionError, match="'sandwich'"):  # an override never hides unknown words
        parse_instruction("make me a sandwich", TaskMode.MACRO)


def test_phrases_match_longest_first_and_plurals_are_generated() -> None:
    senses = [(w, e.sense) for w, e in read("mount the spur gears on the hub gears").words]
    assert senses == [("mount", Sense.FUNCTION), ("the", Sense.FUNCTION), ("spur gears", Sense.NOUN),
                      ("on", Sense.ATTACH), ("the", Sense.FUNCTION), ("hub gears", Sense.NOUN)]
    for key, entry in LEXICON.items():
        if entry.sense is Sense.NOUN and not key[-1].endswith("s"):
            assert LEXICON[(*key[:-1], key[-1] + "s")] == entry or LEXICON[(*key[:-1], key[-1] + "es")] == entry
    assert tokenize("Don't put the six-sided PIN’s in!") == ["dont", "put", "the", "six", "sided", "pins", "in"]


# Property: reading is invariant to case, whitespace and punctuation between words.
# No apostrophe: between two letters it joins them ("don't" -> "dont").
_SEPARATORS = st.text(alphabet=" \t\n,.;:!?-/()\"", min_size=1, max_size=4)
_ALL_POSITIVE = [*MACRO, *(t for t, _ in CATEGORY), *(t for t, _, _ in ATTRIBUTE)]


def _disguise(data: st.DataObject, text: str) -> str:
    words = tokenize(text)
    out = data.draw(st.sampled_from(["", " ", "  ", "\t", "... ", "\""]))
    for i, word in enumerate(words):
        cased = "".join(c.upper() if data.draw(st.booleans()) else c for c in word)
        out += cased
        if i < len(words) - 1:
            out += data.draw(_SEPARATORS)
    return out + data.draw(st.sampled_from(["", ".", "!", " ?", " \n", "..."]))


def _reads_alike(data: st.DataObject) -> None:
    text = data.draw(st.sampled_from(_ALL_POSITIVE))
    assert parse_instruction(_disguise(data, text)) == parse_instruction(text), text


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_parsing_ignores_case_whitespace_and_punctuation(data: st.DataObject) -> None:
    _reads_alike(data)


@pytest.mark.slow
@settings(max_examples=1000, deadline=None)
@given(st.data())
def test_parsing_ignores_case_whitespace_and_punctuation_long(data: st.DataObject) -> None:
    _reads_alike(data)


def _fails_alike(data: st.DataObject) -> None:
    text = data.draw(st.sampled_from([t for t, _ in NOT_UNDERSTOOD if tokenize(t)]))
    with pytest.raises(InstructionError):
        parse_instruction(_disguise(data, text))


@settings(max_examples=25, deadline=None)
@given(st.data())
def test_disguised_nonsense_is_still_rejected(data: st.DataObject) -> None:
    _fails_alike(data)
