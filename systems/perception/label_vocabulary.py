"""Open-vocabulary labels -> this project's categories (issue 18 item 3).

An open-vocabulary segmenter names what it sees in free text ("armchair", "potted plant",
"waste bin", "a red office chair"); the mapper and the value map need category ids
(scenes/categories.yaml). :class:`LabelMapper` maps a phrase to a category or to ``unknown``
(id 0), and is built so that an unsure phrase becomes ``unknown``, never a wrong category.

What ships, honestly: the sentence-embedding model behind the language prior
(scripts/build_language_prior.py, all-MiniLM-L6-v2) is not installed at run time, and the shipped
table systems/decision/data/language_prior.json holds target-to-landmark relevances, not phrase
embeddings, so no new phrase can be embedded from what ships. The mapping is therefore lexical
over a shipped, hand-curated phrase table (systems/perception/data/label_vocabulary.json: the
names COCO / LVIS / ADE20K / HM3D spell), with a similarity threshold:

1. normalise: lower case, '_' / '-' / punctuation to spaces, articles dropped, plural tokens
   singularised where the singular is in the table's vocabulary;
2. a non-literal depiction ("toy cat", "picture of a chair", "cat statue") -> unknown;
3. the exact phrase (score 1.0) in the category table, or in ``not_categories`` (things a
   segmenter names that are none of ours: "cushion", "cat bed", "remote") -> unknown;
4. the head noun: "X of / on / with ... Y" keeps X, then the longest suffix that is a table
   phrase ("wooden coffee table" -> "coffee table"; "sofa cushion" -> "cushion" -> unknown),
   score ``head_score``;
5. the character-trigram cosine against every table phrase (spelling variants, "trashcans",
   "tv-set"): accepted only at >= ``min_similarity`` and ``min_margin`` above the best phrase of
   any other category or of ``not_categories``;
6. optionally, where a user has a sentence-embedding model, ``embed`` (texts -> (n, d) array):
   cosine against the embeddings of every table phrase, same threshold-and-margin rule
   (``min_embedding_cosine``, ``min_margin``);
7. anything else -> unknown.

A score below ``min_similarity`` is unknown. Pure functions of (phrase, table, config); the
:class:`LabelMapper` only caches results.
"""

import dataclasses
import functools
import json
import re
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from scenes import categories

DEFAULT_VOCABULARY = Path(__file__).with_name("data") / "label_vocabulary.json"
UNKNOWN = "unknown"
_ARTICLES = frozenset({"a", "an", "the", "some", "several", "one", "two", "three"})
_PREPOSITIONS = ("of", "on", "in", "with", "near", "next", "beside", "under", "behind", "by", "at",
                 "for", "from", "inside", "above", "below", "against")


class LabelVocabularyError(ValueError):
    """A malformed vocabulary table."""


@dataclasses.dataclass(kw_only=True)
class LabelMapperConfig:
    vocabulary_file: str = ""  # phrase table JSON; "" = systems/perception/data/label_vocabulary.json
    min_similarity: float = 0.8  # a match scoring below this is unknown (exact = 1.0, head = head_score)
    head_score: float = 0.9  # score of a head-noun (suffix) match
    min_margin: float = 0.1  # fuzzy / embedding matches: best score minus the best other category's (or not-category's)
    min_embedding_cosine: float = 0.6  # embedding matches (only with an `embed` function) below this are unknown
    extra_phrases: dict[str, list[str]] = dataclasses.field(default_factory=dict)  # category -> more phrases (a user's segmenter's class names)


@dataclasses.dataclass(frozen=True)
class LabelMatch:
    category: str  # canonical category name, or "unknown"
    category_id: int  # its id (0 = unknown)
    score: float  # similarity of the accepted match in [0, 1]; 0 when unknown
    how: str  # exact | head | fuzzy | embedding | not_category | non_literal | empty | no_match


@dataclasses.dataclass(frozen=True)
class LabelTable:
    phrases: dict  # normalised phrase -> category name (canonical), or UNKNOWN for not_categories
    non_literal: frozenset  # tokens that make a phrase a depiction (toy, picture, statue, ...)
    vocabulary: frozenset  # every token of every phrase (for singularisation)
    source: str  # where the table came from


def normalise(phrase: str) -> list[str]:
    """Lower-case word tokens; '_' / '-' / punctuation split; articles dropped."""
    text = str(phrase).lower().replace("'s", " ")
    return [t for t in re.sub(r"[^a-z0-9]+", " ", text).split() if t not in _ARTICLES]


def _singular(token: str, vocabulary: frozenset) -> str:
    if token in vocabulary or len(token) <= 3:
        return token
    forms = []
    if token.endswith("ies"):
        forms.append(token[:-3] + "y")
    if token.endswith("ves"):
        forms += [token[:-3] + "f", token[:-3] + "fe"]
    if token.endswith("es"):
        forms.append(token[:-2])
    if token.endswith("s"):
        forms.append(token[:-1])
    for f in forms:
        if f in vocabulary:
            return f
    return token


def load_table(path: str | Path | None = None, extra_phrases: dict | None = None) -> LabelTable:
    """Loads and validates the phrase table (every category name must exist in categories.yaml)."""
    path = Path(path) if path else DEFAULT_VOCABULARY
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise LabelVocabularyError(f"label vocabulary not found: {path}") from None
    except json.JSONDecodeError as e:
        raise LabelVocabularyError(f"{path}: not valid JSON: {e}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("categories"), dict):
        raise LabelVocabularyError(f"{path}: missing 'categories' table")
    rows = {k: list(v) for k, v in doc["categories"].items()}
    for k, v in (extra_phrases or {}).items():
        rows.setdefault(k, []).extend(v)
    phrases: dict[str, str] = {}
    for name, plist in rows.items():
        canonical = categories.canonical_name(name)
        if canonical is None or canonical == UNKNOWN:
            raise LabelVocabularyError(f"{path}: unknown category {name!r}; known: {', '.join(categories.names())}")
        for p in [canonical.replace("_", " ")] + list(plist):
            key = " ".join(normalise(p))
            if key and phrases.setdefault(key, canonical) != canonical:
                raise LabelVocabularyError(f"{path}: phrase {p!r} is listed under {phrases[key]!r} and {canonical!r}")
    for p in doc.get("not_categories", []):
        key = " ".join(normalise(p))
        if key in phrases and phrases[key] != UNKNOWN:
            raise LabelVocabularyError(f"{path}: {p!r} is both a phrase of {phrases[key]!r} and a not-category")
        phrases[key] = UNKNOWN
    vocab = frozenset(t for p in phrases for t in p.split())
    non_literal = frozenset(t for p in doc.get("non_literal_modifiers", []) for t in normalise(p))
    return LabelTable(phrases=phrases, non_literal=non_literal, vocabulary=vocab,
                      source=f"{doc.get('source', 'table')} ({path.name})")


def _trigrams(text: str) -> dict[str, int]:
    s = f"  {text.replace(' ', '')} "
    out: dict[str, int] = {}
    for i in range(len(s) - 2):
        out[s[i:i + 3]] = out.get(s[i:i + 3], 0) + 1
    return out


def trigram_cosine(a: str, b: str) -> float:
    """Cosine of the character-trigram counts of two phrases (spaces ignored), in [0, 1]."""
    ta, tb = _trigrams(a), _trigrams(b)
    dot = sum(v * tb.get(k, 0) for k, v in ta.items())
    na = sum(v * v for v in ta.values()) ** 0.5
    nb = sum(v * v for v in tb.values()) ** 0.5
    return float(dot / (na * nb)) if na > 0 and nb > 0 else 0.0


def _best_by_category(scores: Sequence[tuple[float, str]]) -> list[tuple[float, str]]:
    """(score, category) best per category, highest first (UNKNOWN counts as a category)."""
    best: dict[str, float] = {}
    for s, c in scores:
        best[c] = max(best.get(c, -1.0), s)
    return sorted(((s, c) for c, s in best.items()), reverse=True)


def _match(category: str, score: float, how: str) -> LabelMatch:
    if category == UNKNOWN:
        return LabelMatch(UNKNOWN, 0, 0.0, how)
    return LabelMatch(category, categories.id_of(category), float(score), how)


def map_label(phrase: str, table: LabelTable, config: LabelMapperConfig,
              embed: Callable[[list[str]], np.ndarray] | None = None,
              phrase_embeddings: tuple | None = None) -> LabelMatch:
    """The category of a free-text label (module doc, steps 1-7)."""
    tokens = [_singular(t, table.vocabulary) for t in normalise(phrase)]
    if not tokens:
        return _match(UNKNOWN, 0.0, "empty")
    text = " ".join(tokens)
    if text in table.phrases:  # exact (also a not-category, or an exact depiction like "vase of flowers")
        c = table.phrases[text]
        return _match(c, 1.0, "exact" if c != UNKNOWN else "not_category")
    if any(t in table.non_literal for t in tokens):
        return _match(UNKNOWN, 0.0, "non_literal")
    head = tokens
    for i, t in enumerate(tokens):
        if i > 0 and t in _PREPOSITIONS:
            head = tokens[:i]
            break
    for i in range(len(head)):
        key = " ".join(head[i:])
        if key in table.phrases:
            c = table.phrases[key]
            if c == UNKNOWN:
                return _match(UNKNOWN, 0.0, "not_category")
            if config.head_score >= config.min_similarity:
                return _match(c, config.head_score, "head")
            break
    ranked = _best_by_category([(trigram_cosine(text, p), c) for p, c in table.phrases.items()])
    if ranked and ranked[0][1] != UNKNOWN and ranked[0][0] >= config.min_similarity:
        runner = ranked[1][0] if len(ranked) > 1 else 0.0
        if ranked[0][0] - runner >= config.min_margin:
            return _match(ranked[0][1], ranked[0][0], "fuzzy")
    if embed is not None and phrase_embeddings is not None:
        keys, mat = phrase_embeddings
        v = np.asarray(embed([" ".join(normalise(phrase))]), np.float64).reshape(-1)
        v = v / max(float(np.linalg.norm(v)), 1e-12)
        cos = mat @ v
        ranked = _best_by_category([(float(s), table.phrases[k]) for k, s in zip(keys, cos)])
        if ranked and ranked[0][1] != UNKNOWN and ranked[0][0] >= config.min_embedding_cosine:
            runner = ranked[1][0] if len(ranked) > 1 else 0.0
            if ranked[0][0] - runner >= config.min_margin:
                return _match(ranked[0][1], ranked[0][0], "embedding")
    return _match(UNKNOWN, 0.0, "no_match")


class LabelMapper:
    """``mapper(phrase) -> LabelMatch``, cached; ``describe()`` says which table and thresholds.

    ``embed`` (optional): a sentence-embedding function, texts -> (n, d) array (e.g.
    sentence-transformers' ``model.encode``), used only for phrases the lexical steps leave unknown.
    """

    def __init__(self, config: LabelMapperConfig | None = None,
                 embed: Callable[[list[str]], np.ndarray] | None = None):
        self.config = config or LabelMapperConfig()
        if not (0.0 < self.config.min_similarity <= 1.0) or self.config.min_margin < 0:
            raise ValueError("LabelMapperConfig: min_similarity must be in (0, 1] and min_margin >= 0")
        self.table = load_table(self.config.vocabulary_file or None, self.config.extra_phrases)
        self._embed = embed
        self._phrase_embeddings = None
        if embed is not None:
            keys = sorted(self.table.phrases)
            mat = np.asarray(embed(keys), np.float64).reshape(len(keys), -1)
            mat /= np.maximum(np.linalg.norm(mat, axis=1, keepdims=True), 1e-12)
            self._phrase_embeddings = (keys, mat)
        self._cache: dict[str, LabelMatch] = {}

    def __call__(self, phrase: str) -> LabelMatch:
        key = str(phrase)
        hit = self._cache.get(key)
        if hit is None:
            hit = map_label(key, self.table, self.config, self._embed, self._phrase_embeddings)
            if len(self._cache) < 10_000:
                self._cache[key] = hit
        return hit

    def category_id(self, phrase: str) -> int:
        return self(phrase).category_id

    def describe(self) -> dict:
        return {"label_table": self.table.source, "min_similarity": self.config.min_similarity,
                "head_score": self.config.head_score, "min_margin": self.config.min_margin,
                "embedding": self._embed is not None}


@functools.lru_cache(maxsize=1)
def default_mapper() -> LabelMapper:
    """The shipped table with the default thresholds (shared; the mapper is read-only but for its cache)."""
    return LabelMapper()
