"""The category table (SCENARIO_FORMAT.md), loaded from ``categories.yaml``.

Ids are stable: label images carry them. Everything that needs a category id or
name goes through this module, so the table lives in exactly one data file.
"""

from __future__ import annotations

import dataclasses
import functools
import re
from pathlib import Path

import yaml

_TABLE_PATH = Path(__file__).with_name("categories.yaml")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Category:
    id: int
    name: str
    kind: str  # object | structure | hazard | none
    goal: bool
    color: tuple[float, float, float]


@functools.lru_cache(maxsize=1)
def _load():
    with open(_TABLE_PATH) as f:
        raw = yaml.safe_load(f)
    cats = [Category(id=int(c["id"]), name=str(c["name"]), kind=str(c["kind"]),
                     goal=bool(c["goal"]), color=tuple(float(x) for x in c["color"]))
            for c in raw["categories"]]
    by_name = {c.name: c for c in cats}
    by_id = {c.id: c for c in cats}
    assert len(by_name) == len(cats) and len(by_id) == len(cats), "duplicate category"
    synonyms = {str(k): str(v) for k, v in raw.get("synonyms", {}).items()}
    for v in synonyms.values():
        assert v in by_name, v
    return cats, by_name, by_id, synonyms


def all_categories() -> list[Category]:
    return list(_load()[0])


def names() -> list[str]:
    return [c.name for c in _load()[0]]


def goal_names() -> list[str]:
    return [c.name for c in _load()[0] if c.goal]


def synonyms() -> dict[str, str]:
    return dict(_load()[3])


def by_name(name: str) -> Category:
    """Looks up a category by canonical name or synonym; raises KeyError listing the vocabulary."""
    canonical = canonical_name(name)
    if canonical is None:
        raise KeyError(
            f"unknown category {name!r}; known: {', '.join(names())}; "
            f"synonyms: {', '.join(sorted(synonyms()))}")
    return _load()[1][canonical]


def by_id(category_id: int) -> Category:
    try:
        return _load()[2][int(category_id)]
    except KeyError:
        raise KeyError(f"unknown category id {category_id}") from None


def canonical_name(word: str) -> str | None:
    """Maps a name or synonym (case, spaces, '-' and '_' tolerant) to its canonical name."""
    key = re.sub(r"[\s_\-]+", " ", str(word).strip().lower())
    table = _load()
    for name in table[1]:
        if key == name.replace("_", " "):
            return name
    return table[3].get(key)


def id_of(name: str) -> int:
    return by_name(name).id


WALL = 30
FLOOR = 31
DOOR = 32
PIT = 40
CLUTTER = 41
UNKNOWN = 0
