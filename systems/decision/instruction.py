"""Instruction parsing: a scenario's `target` and free-text `instruction` -> NavigationTask.

The paper uses GPT-4o for instruction parsing; this is a deterministic, offline parser over
the project's category vocabulary (scenes/categories.yaml: names, synonyms, plurals) and the
room types of scenes.scenario.ROOM_TYPES. It finds

* the target: from `target` (name or synonym), else the first goal-category mention in the
  instruction that is not introduced by a spatial relation;
* landmark hints: other object/structure mentions with the relation that introduces them
  ("behind the sofa" -> sofa, behind), and room hints ("in the kitchen" -> kitchen, in).

Relations (canonical): behind, near, next to, under, on, in, beside, in front of. A few
variants map onto them (underneath/beneath/below -> under, on top of -> on, inside -> in,
close to / by -> near). A landmark with no relation word gets "near".

Unknown target words raise InstructionError listing the vocabulary. An optional
`word_mapper` (e.g. systems.decision.language_prior.LlmDirectionClient.word_mapper()) may map an
unseen word to a goal category; it is off by default.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from collections.abc import Callable

from scenes import categories
from scenes.scenario import ROOM_TYPES

RELATIONS = ("behind", "near", "next to", "under", "on", "in", "beside", "in front of")
# Phrase (lower case, space separated) -> canonical relation. Longest phrases are tried first.
_RELATION_PHRASES = {
    "behind": "behind", "in back of": "behind",
    "near": "near", "nearby": "near", "close to": "near", "by": "near", "around": "near",
    "next to": "next to",
    "under": "under", "underneath": "under", "beneath": "under", "below": "under",
    "on": "on", "on top of": "on", "atop": "on", "onto": "on", "upon": "on",
    "in": "in", "inside": "in", "inside of": "in", "within": "in", "into": "in",
    "beside": "beside", "alongside": "beside",
    "in front of": "in front of",
}
# Room-type words beyond the ROOM_TYPES names themselves ('_' -> ' '). "other" is not a word
# anyone uses for a room, so it is never matched in text.
_ROOM_SYNONYMS = {
    "lounge": "living_room", "restroom": "bathroom", "washroom": "bathroom",
    "hall": "hallway", "corridor": "hallway", "study": "office",
    "dining area": "dining_room", "living area": "living_room",
}
# Skipped between a relation word and the noun it introduces ("behind the big sofa").
_DETERMINERS = {"the", "a", "an", "some", "my", "your", "our", "his", "her", "their", "this",
                "that", "these", "those", "any", "one"}
_MAX_MODIFIERS = 2
# Words that carry no target meaning; everything else unmatched is reported as unknown.
_FILLER = _DETERMINERS | {
    "find", "go", "to", "navigate", "look", "for", "search", "locate", "get", "reach", "walk",
    "move", "head", "toward", "towards", "please", "and", "or", "of", "at", "with", "is",
    "are", "it", "its", "where", "there", "here", "room", "hiding", "hidden", "sitting",
    "standing", "lying", "placed", "located", "somewhere", "me", "i", "you", "can", "could",
    "would", "should", "want", "need", "then", "stop", "when", "see", "up", "down", "other",
    "which", "from", "be", "s",
} | {w for p in _RELATION_PHRASES for w in p.split()}


class InstructionError(ValueError):
    """The target could not be determined; the message lists the vocabulary."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class LandmarkHint:
    category_id: int | None  # object/structure category id; None for a room hint
    name: str  # canonical category name, or a ROOM_TYPES entry for a room hint
    relation: str  # one of RELATIONS: where the target is relative to this landmark
    kind: str = "object"  # "object" (category) | "room" (room type)


@dataclasses.dataclass(frozen=True, kw_only=True)
class NavigationTask:
    target_id: int
    target_name: str  # canonical goal-category name
    landmark_hints: list[LandmarkHint] = dataclasses.field(default_factory=list)
    raw: str = ""  # the instruction text as given ("" when none)

    @property
    def object_hints(self) -> list[LandmarkHint]:
        return [h for h in self.landmark_hints if h.kind == "object"]

    @property
    def room_hints(self) -> list[LandmarkHint]:
        return [h for h in self.landmark_hints if h.kind == "room"]


@dataclasses.dataclass(frozen=True)
class _Mention:
    start: int  # token index
    end: int  # one past the last token
    name: str  # canonical category name or room type
    kind: str  # "object" | "room"


def _norm(text: str) -> list[str]:
    text = text.lower().replace("'s", " ")
    return re.sub(r"[^a-z0-9]+", " ", text).split()


def _plurals(phrase: str) -> set[str]:
    """English plural of a phrase's last word (simple rules; enough for this vocabulary)."""
    *head, last = phrase.split()
    if re.search(r"(s|x|z|ch|sh)$", last):
        forms = {last + "es"}
    elif re.search(r"[^aeiou]y$", last):
        forms = {last[:-1] + "ies"}
    elif last.endswith("fe"):
        forms = {last[:-2] + "ves", last + "s"}
    elif last.endswith("f"):
        forms = {last[:-1] + "ves", last + "s"}
    else:
        forms = {last + "s"}
    return {" ".join(head + [f]) for f in forms}


@functools.lru_cache(maxsize=1)
def _phrase_table() -> dict[tuple[str, ...], tuple[str, str]]:
    """Token tuple -> (canonical name, kind) for category names, synonyms, plurals, rooms."""
    table: dict[tuple[str, ...], tuple[str, str]] = {}

    def add(phrase: str, name: str, kind: str):
        for p in {phrase} | _plurals(phrase):
            table.setdefault(tuple(p.split()), (name, kind))

    for c in categories.all_categories():
        if c.kind in ("object", "structure"):
            add(c.name.replace("_", " "), c.name, "object")
    for syn, name in categories.synonyms().items():
        if categories.by_name(name).kind in ("object", "structure"):
            add(syn, name, "object")
    for r in ROOM_TYPES:
        if r != "other":
            add(r.replace("_", " "), r, "room")
    for syn, r in _ROOM_SYNONYMS.items():
        add(syn, r, "room")
    return table


@functools.lru_cache(maxsize=1)
def _relation_table() -> dict[tuple[str, ...], str]:
    return {tuple(p.split()): r for p, r in _RELATION_PHRASES.items()}


def _find_mentions(tokens: list[str]) -> list[_Mention]:
    table = _phrase_table()
    longest = max(len(k) for k in table)
    out, i = [], 0
    while i < len(tokens):
        for n in range(min(longest, len(tokens) - i), 0, -1):
            hit = table.get(tuple(tokens[i:i + n]))
            if hit:
                out.append(_Mention(i, i + n, hit[0], hit[1]))
                i += n
                break
        else:
            i += 1
    return out


def _relation_before(tokens: list[str], start: int, floor: int) -> str | None:
    """The relation phrase ending just before `start` (skipping determiners and up to
    _MAX_MODIFIERS other words), not reaching back past token index `floor`."""
    rel = _relation_table()
    longest = max(len(k) for k in rel)
    j, modifiers = start, 0
    while j > floor:
        for n in range(min(longest, j - floor), 0, -1):
            hit = rel.get(tuple(tokens[j - n:j]))
            if hit:
                return hit
        word = tokens[j - 1]
        if word in _DETERMINERS:
            j -= 1
        elif modifiers < _MAX_MODIFIERS and word not in _FILLER:
            modifiers += 1
            j -= 1
        else:
            return None
    return None


def _vocabulary_text() -> str:
    syn = sorted(s for s, n in categories.synonyms().items() if categories.by_name(n).goal)
    return (f"known targets: {', '.join(categories.goal_names())}; "
            f"synonyms: {', '.join(syn)} (plurals accepted)")


def _resolve_target_word(word: str, word_mapper: Callable[[str], str | None] | None):
    """Canonical goal category for `word` (name, synonym, plural), else via word_mapper."""
    tokens = _norm(word)
    hit = _phrase_table().get(tuple(tokens))
    name = hit[0] if hit and hit[1] == "object" else categories.canonical_name(word)
    if name is not None and categories.by_name(name).goal:
        return name
    if name is not None:
        raise InstructionError(f"{word!r} ({name}) is not a goal category; {_vocabulary_text()}")
    if word_mapper is not None:
        return _checked_mapping(word, word_mapper(word))
    return None


def _checked_mapping(word: str, mapped: str | None) -> str | None:
    if mapped is None:
        return None
    name = categories.canonical_name(str(mapped))
    if name is None or not categories.by_name(name).goal:
        raise InstructionError(
            f"word_mapper mapped {word!r} to {mapped!r}, which is not a goal category; "
            f"{_vocabulary_text()}")
    return name


def parse_instruction(target: str | None, instruction: str | None, *,
                      word_mapper: Callable[[str], str | None] | None = None) -> NavigationTask:
    """Parses a target and/or a free-text instruction into a NavigationTask.

    `target` wins when given; the instruction then only contributes landmark and room hints.
    Without `target` the first goal-category mention not introduced by a relation is the
    target. `word_mapper(word) -> category name | None` is consulted only for words the
    vocabulary does not know (off by default).
    """
    raw = instruction or ""
    tokens = _norm(raw)
    mentions = _find_mentions(tokens)
    relations: list[str | None] = []
    for k, m in enumerate(mentions):
        floor = mentions[k - 1].end if k > 0 else 0
        relations.append(_relation_before(tokens, m.start, floor))
    # "kitchen table": a room word right before an object word modifies it.
    for k in range(len(mentions) - 1):
        a, b = mentions[k], mentions[k + 1]
        if a.kind == "room" and b.kind == "object" and a.end == b.start:
            relations[k + 1], relations[k] = relations[k], "in"

    target_name: str | None = None
    target_mention: int | None = None
    if target is not None and str(target).strip():
        target_name = _resolve_target_word(str(target), word_mapper)
        if target_name is None:
            raise InstructionError(f"unknown target {target!r}; {_vocabulary_text()}")
    else:
        for k, m in enumerate(mentions):
            if m.kind == "object" and relations[k] is None and categories.by_name(m.name).goal:
                target_name, target_mention = m.name, k
                break
        if target_name is None:
            covered = {i for m in mentions for i in range(m.start, m.end)}
            unknown = [w for i, w in enumerate(tokens) if i not in covered and w not in _FILLER]
            if word_mapper is not None:
                for w in unknown:
                    target_name = _checked_mapping(w, word_mapper(w))
                    if target_name is not None:
                        break
            if target_name is None:
                found = [m.name for m in mentions]
                raise InstructionError(
                    f"no target in instruction {raw!r}"
                    + (f"; unknown words: {', '.join(unknown)}" if unknown else "")
                    + (f"; landmarks only: {', '.join(found)}" if found else "")
                    + f"; {_vocabulary_text()}")

    hints: list[LandmarkHint] = []
    seen: set[tuple[str, str, str]] = set()
    for k, m in enumerate(mentions):
        if k == target_mention:
            continue
        if m.kind == "object" and m.name == target_name and relations[k] is None:
            continue  # the target named again ("find the cat; the cat is ...")
        relation = relations[k] or ("in" if m.kind == "room" else "near")
        key = (m.kind, m.name, relation)
        if key in seen:
            continue
        seen.add(key)
        hints.append(LandmarkHint(
            category_id=categories.id_of(m.name) if m.kind == "object" else None,
            name=m.name, relation=relation, kind=m.kind))
    return NavigationTask(target_id=categories.id_of(target_name), target_name=target_name,
                          landmark_hints=hints, raw=raw)
