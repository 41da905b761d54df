"""Reading a task instruction: which of the paper's three modes (section III-A) it asks for, and for what.

An instruction names either everything (macro: "assemble everything", "put it all together"), every pair of
one type (category: "put the round pegs in their holes", "stack the gears") or the one pair of a type that is
smallest or largest (attribute: "insert the biggest hex pin"). :func:`parse_instruction` reads that from the
words a user writes, not only from the generator's canonical phrases.

How it reads, in three steps:

1. **Tokens.** Case-folded, Unicode-normalised words and numbers; every other character (hyphens, commas,
   slashes, quotes) separates words, so "peg-in-hole", "peg in hole" and "Peg, in: hole!" read alike.
2. **Lexicon.** Each word, or multi-word phrase ("hub gear", "six sided", "on top of"), longest first, gets
   one sense from a small explicit lexicon: a shape, a part noun (peg, hole, gear, hub gear, shaft), a size,
   a macro cue, an attachment preposition, or a function word. Nouns also match their plurals. A word the
   lexicon does not have is *not understood* and the instruction is rejected, naming it: "assemble the blue
   ones" fails on "blue" instead of quietly becoming "assemble everything".
3. **Roles.** The first attachment preposition after a part word ("on", "into", "onto", ...) splits the
   instruction into the part that moves and the part it goes onto ("with" reverses the two, as in "fill the
   holes with pegs"). Pegs, holes and shafts have one role each; a gear is the moving part before the split
   and the receiving part after it, so "gear on gear" and "gear onto the hub gear" read as gear-on-gear and
   "gears on shafts" as gear-on-shaft.

What the three modes cannot express is an error with the reason, never a guess: several pair types at once
("square and round pegs", "pegs and gears"), two opposite sizes ("large and small"), a middle size, counts
("two pegs"), negations ("all but the gears"), a size word with no pair type, or nothing recognisable at all.

Why a lexicon and not an NLP library: the domain's vocabulary is closed (five pair types, three shapes, two
size extremes), and what must be decided is which of those an instruction names and whether it names anything
else. A lemmatiser or tagger would still need this same table of domain synonyms and would add a dependency
(and a model download) for the plural endings, which the lexicon generates for its own nouns exactly. The
lexicon is data: widening it is a one-line change that the table-driven tests pin.
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from types import MappingProxyType

from pegboard.model import PairType, Shape, TaskMode


class PairSelectionError(ValueError):
    """The instruction cannot be understood or selects nothing in this observation."""


class InstructionError(PairSelectionError):
    """The instruction cannot be understood: unknown words, or a request the three modes cannot express."""


@dataclass(frozen=True)
class TaskIntent:
    """What an instruction asks for: a mode, optionally a pair type and a size extreme."""

    mode: TaskMode
    pair_type: PairType | None = None
    smallest: bool | None = None


class Noun(str, Enum):
    """The part nouns an instruction can use (synonyms map onto these)."""

    PEG = "peg"
    HOLE = "hole"
    GEAR = "gear"
    HUB = "hub gear"
    SHAFT = "shaft"


class Size(str, Enum):
    """Size words: the two extremes the attribute mode picks, and the middle, which it cannot."""

    SMALL = "small"
    LARGE = "large"
    MEDIUM = "medium"


class Sense(str, Enum):
    """What a lexicon entry is."""

    SHAPE = "shape"
    NOUN = "noun"
    SIZE = "size"
    MACRO = "macro"
    """A word that, when no pair type is named, asks for everything ("everything", "assembly", "together")."""
    ATTACH = "attach"
    """A preposition between the moving part and the receiving part ("on", "into", "onto")."""
    WITH = "with"
    """A preposition that introduces the moving part after the receiving one ("fill the holes with pegs")."""
    STACK = "stack"
    """A verb that puts a gear onto another gear."""
    FUNCTION = "function"
    """A word that carries no selection: articles, quantifiers, verbs of placing, politeness."""
    NUMBER = "number"
    NEGATION = "negation"


@dataclass(frozen=True)
class Entry:
    """The meaning of one lexicon entry."""

    sense: Sense
    value: Shape | Noun | Size | None = None
    plain: bool = False
    """For sizes: a plain adjective ("small", "big") rather than a superlative ("smallest", "biggest")."""
    universal: bool = False
    """A universal quantifier ("all", "every", "each", "both")."""


SHAPE_WORDS: dict[Shape, tuple[str, ...]] = {
    Shape.CIRCLE: ("circle", "circles", "circular", "round", "rounded", "cylinder", "cylinders", "cylindrical"),
    Shape.HEXAGON: ("hexagon", "hexagons", "hexagonal", "hex", "hexes", "six sided", "6 sided"),
    Shape.SQUARE: ("square", "squares", "squared", "box", "boxy", "four sided", "4 sided"),
}
"""Peg and hole cross-sections (gears and shafts have none an instruction selects by)."""

NOUN_WORDS: dict[Noun, tuple[str, ...]] = {
    Noun.PEG: ("peg", "pin", "rod", "plug", "dowel"),
    Noun.HOLE: ("hole", "socket", "slot", "fixture", "hole fixture", "receptacle", "opening", "cavity"),
    Noun.GEAR: ("gear", "cog", "cogwheel", "cog wheel", "gear wheel", "gearwheel", "wheel", "spur",
                "spur gear", "spur wheel", "sprocket", "pinion"),
    Noun.HUB: ("hub", "hub gear", "hubbed gear", "hub wheel", "base gear", "stub", "gear hub"),
    Noun.SHAFT: ("shaft", "axle", "spindle", "post", "pole", "arbor", "arbour", "pillar"),
}
"""Part nouns, singular (plurals are generated): the last word of a phrase takes the plural ending."""

SIZE_WORDS: dict[Size, tuple[str, ...]] = {
    Size.SMALL: ("smallest", "tiniest", "littlest", "least", "minimum", "minimal", "min", "narrowest",
                 "thinnest", "slimmest"),
    Size.LARGE: ("largest", "biggest", "hugest", "greatest", "maximum", "max", "widest", "thickest", "fattest"),
    Size.MEDIUM: ("medium", "middle", "mid", "midsize", "midsized", "intermediate", "average", "moderate"),
}
PLAIN_SIZE_WORDS: dict[Size, tuple[str, ...]] = {
    Size.SMALL: ("small", "smaller", "little", "tiny", "tinier", "mini", "miniature", "narrow", "thin"),
    Size.LARGE: ("large", "larger", "big", "bigger", "huge", "giant", "wide", "wider", "thick"),
}
"""Plain (not superlative) size adjectives: "the large one" picks the largest, "every large peg" is rejected."""

MACRO_WORDS = (
    "everything", "all", "whole", "entire", "entirety", "completely", "full", "fully",
    "assembly", "together", "anything", "kit", "lot", "rest",
)
MACRO_VERBS = ("assemble", "build", "complete", "finish")
"""Verbs that, with no pair type named, ask for everything; each also matches its inflections."""
MACRO_NOUNS = ("pair", "part", "piece", "component", "item", "object", "thing")
"""Generic nouns: with no pair type named they mean every pair ("assemble all pairs")."""

ATTACH_WORDS = ("on", "onto", "in", "into", "inside", "to", "upon", "over", "atop", "on top of", "on to", "in to")
WITH_WORDS = ("with", "using")
UNIVERSAL_WORDS = ("all", "every", "each", "both")
NUMBER_WORDS = ("two", "three", "four", "five", "six", "seven", "eight", "nine", "ten", "eleven", "twelve",
                "couple", "several", "few", "many", "some")
NEGATION_WORDS = ("not", "no", "none", "except", "excluding", "without", "but", "never", "dont", "don",
                  "doesnt", "others", "besides", "apart", "instead", "leave", "skip", "ignore")
"""Words that restrict a selection in a way the three modes cannot."""

FUNCTION_WORDS = (
    # articles, pronouns, possessives
    "the", "a", "an", "this", "that", "these", "those", "its", "it", "their", "them", "they", "his", "her",
    "my", "our", "your", "you", "i", "id", "im", "we", "me", "us", "ones", "which", "where", "only",
    # quantifiers that select nothing by themselves
    "every", "each", "both", "any",
    # helpers of the verbs of placing (the verbs themselves, with their inflections, are PLACING_VERBS)
    "do", "go", "goes", "belong", "belongs", "is", "are", "be", "up", "down", "back", "ahead",
    # requests and manner
    "please", "kindly", "can", "could", "would", "will", "shall", "should", "must", "want", "like", "need",
    "let", "lets", "try", "just", "simply", "carefully", "gently", "precisely", "properly", "correctly",
    "now", "then", "first", "next", "finally", "also", "too", "and", "robot",
    # modifiers that do not change which pairs are meant
    "respective", "respectively", "corresponding", "matching", "appropriate", "right", "correct", "proper",
    "own", "available", "remaining", "free", "empty", "open", "single", "kind", "type", "sort", "shape",
    "shaped", "size", "sized", "diameter", "width", "radius", "other", "top", "upper", "bottom", "lower",
    "insertion", "than", "plugging", "plugged", "of", "for", "at", "from", "by", "board", "pegboard", "table",
    "workspace",
)

PLACING_VERBS = (
    "put", "place", "insert", "mount", "fit", "attach", "install", "set", "slide", "push", "press", "seat",
    "drop", "stick", "move", "fill", "load", "populate", "join", "connect", "get", "take", "pick", "grab",
    "bring", "position",
)
"""Verbs of placing; each also matches its -s, -ing and -ed forms ("inserting", "placed")."""
_DOUBLING = frozenset({"put", "set", "fit", "get", "drop", "plug", "grab"})
_IRREGULAR = {"put": ("put",), "set": ("set",), "take": ("took", "taken"), "get": ("got",), "bring": ("brought",)}


def _verb_forms(verb: str) -> tuple[str, ...]:
    """A verb's -s, -ing and -ed forms (the few irregular pasts of :data:`PLACING_VERBS` from a table)."""
    if verb in _DOUBLING:
        stem = verb + verb[-1]
    elif verb.endswith("e"):
        stem = verb[:-1]
    else:
        stem = verb
    third = verb + ("es" if verb.endswith(("s", "x", "ch", "sh")) else "s")
    past = _IRREGULAR.get(verb, (stem + "ed",))
    return (verb, third, stem + "ing", *past)


PRONOUN_ONE_AFTER = frozenset({"the", "that", "this", "each", "every", "which", "any"})
"""Words after which "one" is a pronoun ("the large one", "each one"); elsewhere it is a count ("one peg")."""

VERB_NOUNS = frozenset({"plug"})
"""Nouns that are also verbs of placing: at the head of the instruction they are the verb ("plug the pins in")."""

_MAX_PHRASE = 3


def _plural(word: str) -> str:
    return word + ("es" if word.endswith(("s", "x", "ch", "sh")) else "s")


def _phrase_forms(phrase: str) -> list[tuple[str, ...]]:
    """The token tuples of a noun phrase: as written and with its last word in the plural."""
    words = tuple(phrase.split())
    return [words, (*words[:-1], _plural(words[-1]))]


def _build_lexicon() -> dict[tuple[str, ...], Entry]:
    lex: dict[tuple[str, ...], Entry] = {}

    def add(phrase: tuple[str, ...] | str, entry: Entry) -> None:
        key = tuple(phrase.split()) if isinstance(phrase, str) else phrase
        if key in lex and lex[key] != entry:
            raise ValueError(f"lexicon: {' '.join(key)!r} has two senses")  # a table error, caught at import
        lex[key] = entry

    for word in FUNCTION_WORDS:
        add(word, Entry(Sense.FUNCTION, universal=word in UNIVERSAL_WORDS))
    for verb in PLACING_VERBS:
        for form in _verb_forms(verb):
            add(form, Entry(Sense.FUNCTION))
    for word in MACRO_WORDS:
        add(word, Entry(Sense.MACRO, universal=word in UNIVERSAL_WORDS))
    for verb in MACRO_VERBS:
        for form in _verb_forms(verb):
            add(form, Entry(Sense.MACRO))
    for noun in MACRO_NOUNS:
        for noun_form in _phrase_forms(noun):
            add(noun_form, Entry(Sense.MACRO))
    for shape, words in SHAPE_WORDS.items():
        for word in words:
            add(word, Entry(Sense.SHAPE, shape))
    for part, words in NOUN_WORDS.items():
        for word in words:
            for noun_form in _phrase_forms(word):
                add(noun_form, Entry(Sense.NOUN, part))
    for size, words in SIZE_WORDS.items():
        for word in words:
            add(word, Entry(Sense.SIZE, size))
    for size, words in PLAIN_SIZE_WORDS.items():
        for word in words:
            add(word, Entry(Sense.SIZE, size, plain=True))
    for word in ATTACH_WORDS:
        add(word, Entry(Sense.ATTACH))
    for word in WITH_WORDS:
        add(word, Entry(Sense.WITH))
    for word in _verb_forms("stack"):
        add(word, Entry(Sense.STACK))
    for word in NUMBER_WORDS:
        add(word, Entry(Sense.NUMBER))
    add("one", Entry(Sense.NUMBER))  # a pronoun after a determiner or a size or shape word, see read()
    for word in NEGATION_WORDS:
        add(word, Entry(Sense.NEGATION))
    if any(len(k) > _MAX_PHRASE for k in lex):
        raise ValueError("lexicon: phrase longer than the matcher reads")
    return lex


LEXICON: Mapping[tuple[str, ...], Entry] = MappingProxyType(_build_lexicon())
"""Token tuple -> meaning, built once from the word tables above (read-only)."""

_INNER_APOSTROPHE = re.compile(r"(?<=\w)['\u2019](?=\w)")
_TOKEN = re.compile(r"[^\W_]+")
_DIGITS = re.compile(r"\d+")


def tokenize(instruction: str) -> list[str]:
    """Case-folded word and number tokens; any other character separates words ("don't" -> "dont")."""
    text = unicodedata.normalize("NFKC", instruction).casefold()
    text = _INNER_APOSTROPHE.sub("", text)
    return _TOKEN.findall(text)


@dataclass(frozen=True)
class Reading:
    """The lexicon's reading of an instruction: one (words, entry) per recognised phrase, in order, and the
    words it did not recognise."""

    words: tuple[tuple[str, Entry], ...]
    unknown: tuple[str, ...]


def read(instruction: str) -> Reading:
    """Match the instruction's tokens against :data:`LEXICON`, longest phrase first."""
    tokens = tokenize(instruction)
    out: list[tuple[str, Entry]] = []
    unknown: list[str] = []
    i = 0
    while i < len(tokens):
        for n in range(min(_MAX_PHRASE, len(tokens) - i), 0, -1):
            entry = LEXICON.get(tuple(tokens[i:i + n]))
            if entry is not None:
                phrase = " ".join(tokens[i:i + n])
                if not out and phrase in VERB_NOUNS:
                    entry = Entry(Sense.FUNCTION)
                elif phrase == "one" and out and (
                        out[-1][0] in PRONOUN_ONE_AFTER or out[-1][1].sense in (Sense.SIZE, Sense.SHAPE)):
                    entry = Entry(Sense.FUNCTION)
                out.append((phrase, entry))
                i += n
                break
        else:
            token = tokens[i]
            if _DIGITS.fullmatch(token):
                out.append((token, Entry(Sense.NUMBER)))
            else:
                unknown.append(token)
            i += 1
    return Reading(tuple(out), tuple(dict.fromkeys(unknown)))


_PEG_TYPES = {Shape.CIRCLE: PairType.CIRCLE_PEG_IN_HOLE, Shape.HEXAGON: PairType.HEXAGON_PEG_IN_HOLE,
              Shape.SQUARE: PairType.SQUARE_PEG_IN_HOLE}


def _quoted(words: list[str] | tuple[str, ...]) -> str:
    return ", ".join(f"{w!r}" for w in words)


def _noun_before_attach(words: tuple[tuple[str, Entry], ...]) -> bool:
    """Whether a part noun comes before the next attachment preposition (what "with" introduces)."""
    for _, entry in words:
        if entry.sense is Sense.ATTACH:
            return False
        if entry.sense is Sense.NOUN:
            return True
    return False


def _roles(reading: Reading) -> tuple[set[Noun], set[Noun], bool]:
    """(moving nouns, receiving nouns, stack verb seen), from the split at the first attachment preposition
    that follows a part word, or at "with" when it introduces a part noun ("fill the holes with pegs"), which
    reverses the sides ("the gear with the largest diameter on a shaft" splits at "on")."""
    content = (Sense.NOUN, Sense.SHAPE)
    split, reverse = None, False
    seen_part = False
    words = reading.words
    for idx, (_, entry) in enumerate(words):
        if entry.sense in content:
            seen_part = True
        elif entry.sense is Sense.ATTACH and seen_part:
            split = idx
            break
        elif entry.sense is Sense.WITH and seen_part and _noun_before_attach(words[idx + 1:]):
            split, reverse = idx, True
            break
    moving: set[Noun] = set()
    receiving: set[Noun] = set()
    stack = any(e.sense is Sense.STACK for _, e in reading.words)
    for idx, (_, entry) in enumerate(reading.words):
        if entry.sense is not Sense.NOUN or not isinstance(entry.value, Noun):
            continue
        noun = entry.value
        side = None if split is None else ("before" if idx < split else "after")
        before_moves = not reverse
        if noun is Noun.PEG:
            moving.add(noun)
        elif noun in (Noun.HOLE, Noun.SHAFT):
            receiving.add(noun)
        elif noun is Noun.GEAR:
            # A gear is the moving part unless it is on the receiving side of the split ("gear on gear").
            on_moving_side = side is None or (side == "before") == before_moves
            (moving if on_moving_side else receiving).add(noun)
        else:  # a hub gear receives, unless it is on the moving side of a split ("hub gear onto the shaft")
            on_moving_side = side is not None and (side == "before") == before_moves
            (moving if on_moving_side else receiving).add(noun)
    return moving, receiving, stack


def _pair_type(instruction: str, reading: Reading) -> PairType | None:
    """The one pair type the instruction names, None when it names none; raises when it names several or an
    impossible combination."""
    shapes = list(dict.fromkeys(e.value for _, e in reading.words if isinstance(e.value, Shape)))
    moving, receiving, stack = _roles(reading)
    nouns = moving | receiving
    peg_family = bool(shapes) or bool(nouns & {Noun.PEG, Noun.HOLE})
    gear_family = bool(nouns & {Noun.GEAR, Noun.HUB, Noun.SHAFT})
    if peg_family and gear_family:
        named = [w for w, e in reading.words if e.sense in (Sense.SHAPE, Sense.NOUN)]
        raise InstructionError(
            f"instruction {instruction!r}: names pegs or holes and gears or shafts ({_quoted(named)}); "
            "an instruction selects one pair type, or everything")
    if peg_family:
        if len(shapes) > 1:
            raise InstructionError(
                f"instruction {instruction!r}: names several shapes ({', '.join(s.value for s in shapes)}); "
                "an instruction selects one pair type, or everything")
        if not shapes:
            raise InstructionError(
                f"instruction {instruction!r}: which pegs? name a shape (round, hexagonal or square)")
        return _PEG_TYPES[shapes[0]]
    if not gear_family:
        return None
    if Noun.HUB in moving:
        raise InstructionError(
            f"instruction {instruction!r}: asks for hub gears onto shafts; the modes select a pair type "
            "(gears on shafts), not which kind of gear moves")
    if stack and not receiving:
        receiving.add(Noun.GEAR)
    if Noun.SHAFT in receiving and receiving & {Noun.GEAR, Noun.HUB}:
        raise InstructionError(
            f"instruction {instruction!r}: asks for gears on shafts and gears on gears; an instruction "
            "selects one pair type, or everything")
    if Noun.SHAFT in receiving:
        return PairType.GEAR_ON_SHAFT
    if receiving & {Noun.GEAR, Noun.HUB}:
        return PairType.GEAR_ON_GEAR
    raise InstructionError(
        f"instruction {instruction!r}: gears onto what? say shafts (gear-on-shaft) or hub gears (gear-on-gear)")


def parse_instruction(instruction: str, mode: TaskMode | None = None) -> TaskIntent:
    """Read the instruction's mode, pair type and size extreme; ``mode`` overrides the inferred mode.

    Raises :class:`InstructionError` (a :class:`PairSelectionError`) naming what was not understood: unknown
    words, several pair types, conflicting or middle sizes, counts, negations, a size with no pair type, or
    an instruction that names nothing.
    """
    reading = read(instruction)
    if not reading.words and not reading.unknown:
        raise InstructionError(f"instruction {instruction!r}: empty")
    if reading.unknown:
        raise InstructionError(f"instruction {instruction!r}: does not understand {_quoted(reading.unknown)}")
    for sense, what in ((Sense.NEGATION, "restrictions"), (Sense.NUMBER, "counts")):
        found = [w for w, e in reading.words if e.sense is sense]
        if found:
            raise InstructionError(
                f"instruction {instruction!r}: {_quoted(found)}: {what} are not one of the three modes "
                "(everything, every pair of a type, or the smallest/largest pair of a type)")
    sizes = {e.value for _, e in reading.words if e.sense is Sense.SIZE}
    size_words = [w for w, e in reading.words if e.sense is Sense.SIZE]
    if Size.MEDIUM in sizes:
        raise InstructionError(
            f"instruction {instruction!r}: {_quoted(size_words)}: the attribute mode picks only the smallest "
            "or the largest pair of a type")
    if {Size.SMALL, Size.LARGE} <= sizes:
        raise InstructionError(f"instruction {instruction!r}: conflicting size words {_quoted(size_words)}")
    plain = any(e.plain for _, e in reading.words if e.sense is Sense.SIZE)
    universal = [w for w, e in reading.words if e.universal]
    if plain and universal:
        raise InstructionError(
            f"instruction {instruction!r}: {_quoted(universal)} with {_quoted(size_words)}: the attribute mode "
            "picks the one smallest or largest pair (say 'the smallest ...'), not every small or large one")
    smallest = None if not sizes else Size.SMALL in sizes
    pair_type = _pair_type(instruction, reading)
    macro = any(e.sense is Sense.MACRO for _, e in reading.words)
    if pair_type is None and mode is None:
        if smallest is not None:
            raise InstructionError(
                f"instruction {instruction!r}: {_quoted(size_words)} of what? name a pair type "
                "(e.g. 'the smallest round peg')")
        if not macro:
            raise InstructionError(
                f"instruction {instruction!r}: names no pair type and does not ask for everything")
    inferred = (
        TaskMode.ATTRIBUTE if smallest is not None and pair_type is not None
        else TaskMode.CATEGORY if pair_type is not None
        else TaskMode.MACRO
    )
    chosen = mode or inferred
    if chosen is not TaskMode.MACRO and pair_type is None:
        raise PairSelectionError(f"instruction {instruction!r}: names no pair type (e.g. 'square peg-in-hole')")
    if chosen is TaskMode.ATTRIBUTE and smallest is None:
        raise PairSelectionError(f"instruction {instruction!r}: attribute mode needs 'smallest' or 'largest'")
    return TaskIntent(chosen, pair_type if chosen is not TaskMode.MACRO else None, smallest)
