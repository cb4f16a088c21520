"""Language prior: how relevant a landmark category or a room type is when looking for a target.

This is the offline stand-in for the paper's GPT-4o direction judgment (Sec. 4, App. A/G).
Two sources, both clearly labelled in `LanguagePrior.source`:

* ``LanguagePrior.load()`` reads the precomputed table ``systems/decision/data/language_prior.json``,
  built by ``scripts/build_language_prior.py`` from a real pretrained sentence-embedding model
  (sentence-transformers/all-MiniLM-L6-v2). No model is imported at run time: this module
  needs only the standard library, numpy and ``scenes``.
* ``LanguagePrior.uniform()`` is the "no language prior" fallback: every pair has the same
  value. Its source says so.

Optional and off by default: ``LlmDirectionClient`` asks an OpenAI-compatible chat-completions
endpoint (the paper's deployment uses GPT-4o) for a direction judgment, a relevance table or
a word-to-category mapping, with a timeout, a response size limit and clear errors. Nothing
in the navigator calls it unless a user configures it.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import urllib.error
import urllib.request
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from scenes import categories
from scenes.scenario import ROOM_TYPES

DEFAULT_TABLE = Path(__file__).with_name("data") / "language_prior.json"
UNIFORM_SOURCE = "uniform (no language prior: every pair has the same relevance)"


class LanguagePriorError(ValueError):
    """A bad name, a malformed table, or a failed / malformed LLM answer."""


def _goal_target(target: str | int) -> str:
    """Canonical goal-category name for a name, synonym or id; LanguagePriorError otherwise."""
    try:
        if isinstance(target, (int, np.integer)) and not isinstance(target, bool):
            cat = categories.by_id(int(target))
        else:
            cat = categories.by_name(str(target))
    except KeyError as e:
        raise LanguagePriorError(
            f"unknown target {target!r}; goal categories: {', '.join(categories.goal_names())}"
        ) from e
    if not cat.goal:
        raise LanguagePriorError(
            f"{cat.name!r} is not a goal category; goal categories: "
            f"{', '.join(categories.goal_names())}")
    return cat.name


def _landmark_names() -> list[str]:
    return [c.name for c in categories.all_categories() if c.kind == "object"]


def _room_key(room: str) -> str | None:
    key = re.sub(r"[\s\-]+", "_", str(room).strip().lower())
    return key if key in ROOM_TYPES else None


@dataclasses.dataclass(frozen=True)
class LanguagePrior:
    """rel(target, landmark | room) in [0, 1]; immutable, so one instance can be shared."""

    table: Mapping[str, Mapping[str, float]]  # {goal target: {object landmark or room type: rel}}
    source: str  # where the numbers come from (model name, "uniform ...", "llm:...")
    metadata: Mapping[str, object] = dataclasses.field(default_factory=dict)  # provenance

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike | None = None) -> "LanguagePrior":
        """Loads and validates the precomputed table (default: the one shipped in systems/data)."""
        path = Path(path) if path is not None else DEFAULT_TABLE
        try:
            doc = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise LanguagePriorError(
                f"language-prior table not found: {path} "
                "(regenerate with scripts/build_language_prior.py)") from None
        except json.JSONDecodeError as e:
            raise LanguagePriorError(f"{path}: not valid JSON: {e}") from None
        if not isinstance(doc, dict) or "relevance" not in doc:
            raise LanguagePriorError(f"{path}: missing 'relevance' table")
        meta = {k: v for k, v in doc.items() if k not in ("relevance", "raw_cosine")}
        source = f"{doc.get('source', 'table')}: {doc.get('model', 'unknown model')}"
        return cls.from_table(doc["relevance"], source=source, metadata=meta, where=str(path))

    @classmethod
    def from_table(cls, table: Mapping, *, source: str, metadata: Mapping | None = None,
                   where: str = "table") -> "LanguagePrior":
        """Validates a {target: {landmark_or_room: rel}} table covering every goal x key pair.

        Target and landmark names may be synonyms; they are stored canonically.
        """
        if not isinstance(table, Mapping):
            raise LanguagePriorError(f"{where}: relevance table must be a mapping")
        keys = _landmark_names() + list(ROOM_TYPES)
        out: dict[str, dict[str, float]] = {}
        for t_raw, row in table.items():
            t = _goal_target(t_raw)
            if not isinstance(row, Mapping):
                raise LanguagePriorError(f"{where}: row {t_raw!r} must be a mapping")
            clean: dict[str, float] = {}
            for k_raw, v in row.items():
                k = _room_key(k_raw) or categories.canonical_name(str(k_raw))
                if k not in keys:
                    raise LanguagePriorError(
                        f"{where}: {t_raw!r} -> unknown landmark or room {k_raw!r}; "
                        f"known: {', '.join(keys)}")
                try:
                    fv = float(v)
                except (TypeError, ValueError):
                    raise LanguagePriorError(f"{where}: {t}/{k}: not a number: {v!r}") from None
                if not (math.isfinite(fv) and 0.0 <= fv <= 1.0):
                    raise LanguagePriorError(f"{where}: {t}/{k}: {fv} not in [0, 1]")
                clean[k] = fv
            missing = [k for k in keys if k not in clean]
            if missing:
                raise LanguagePriorError(f"{where}: target {t!r} lacks {', '.join(missing)}")
            out[t] = clean
        missing_t = [t for t in categories.goal_names() if t not in out]
        if missing_t:
            raise LanguagePriorError(f"{where}: no rows for targets {', '.join(missing_t)}")
        return cls(table=out, source=source, metadata=dict(metadata or {}))

    @classmethod
    def uniform(cls, value: float = 0.5) -> "LanguagePrior":
        """The fallback with no language knowledge: rel = `value` for every pair."""
        if not 0.0 <= value <= 1.0:
            raise LanguagePriorError(f"uniform value {value} not in [0, 1]")
        keys = _landmark_names() + list(ROOM_TYPES)
        table = {t: {k: float(value) for k in keys} for t in categories.goal_names()}
        return cls(table=table, source=UNIFORM_SOURCE, metadata={"uniform_value": value})

    # ---- queries ------------------------------------------------------------------------
    @property
    def is_uniform(self) -> bool:
        return self.source == UNIFORM_SOURCE

    @property
    def targets(self) -> list[str]:
        return list(self.table)

    @property
    def landmarks(self) -> list[str]:
        return _landmark_names()

    @property
    def room_types(self) -> list[str]:
        return list(ROOM_TYPES)

    def relevance(self, target: str | int, landmark: str | int) -> float:
        """rel(target, landmark) for an object category (name, synonym or id) or a room type."""
        t = _goal_target(target)
        if isinstance(landmark, str) and _room_key(landmark) is not None:
            return self.table[t][_room_key(landmark)]
        return self.table[t][self._landmark(landmark)]

    def room_relevance(self, target: str | int, room: str) -> float:
        """rel(target, room type); room is one of scenes.scenario.ROOM_TYPES."""
        t = _goal_target(target)
        key = _room_key(room)
        if key is None:
            raise LanguagePriorError(f"unknown room type {room!r}; known: {', '.join(ROOM_TYPES)}")
        return self.table[t][key]

    def room_ranking(self, target: str | int) -> list[tuple[str, float]]:
        """Room types sorted by decreasing relevance (ties keep ROOM_TYPES order)."""
        t = _goal_target(target)
        return sorted(((r, self.table[t][r]) for r in ROOM_TYPES), key=lambda rv: -rv[1])

    def relevance_by_id(self, target: str | int, fill: float = 0.0) -> np.ndarray:
        """Lookup array a[category_id] = rel(target, category) (`fill` for non-object ids).

        Use it on label images: ``prior.relevance_by_id("cat")[labels]``.
        """
        t = _goal_target(target)
        lut = np.full(max(c.id for c in categories.all_categories()) + 1, float(fill))
        for name in _landmark_names():
            lut[categories.id_of(name)] = self.table[t][name]
        return lut

    def _landmark(self, landmark: str | int) -> str:
        known = _landmark_names()
        try:
            if isinstance(landmark, (int, np.integer)) and not isinstance(landmark, bool):
                name = categories.by_id(int(landmark)).name
            else:
                name = categories.by_name(str(landmark)).name
        except KeyError:
            name = None
        if name not in known:
            raise LanguagePriorError(
                f"unknown landmark {landmark!r}; object categories: {', '.join(known)}; "
                f"room types: {', '.join(ROOM_TYPES)}")
        return name


# ------------------------------------------------------------------------------------------
# Optional adapter for an OpenAI-compatible chat endpoint (off by default).
# ------------------------------------------------------------------------------------------
DIRECTIONS = ("left", "right", "forward", "back")


@dataclasses.dataclass(kw_only=True)
class LlmDirectionConfig:
    """An OpenAI-compatible chat-completions endpoint (e.g. GPT-4o as in the paper)."""

    # Base URL up to and including the API version, e.g. "https://host/v1"; the client POSTs
    # to f"{base_url}/chat/completions".
    base_url: str = ""
    # Model name sent in the request.
    model: str = "gpt-4o"
    # Name of the environment variable holding the API key; "" sends no Authorization header.
    api_key_env: str = "OPENAI_API_KEY"
    # Seconds to wait for the whole HTTP exchange.
    timeout_s: float = 20.0
    # Largest response body accepted, bytes; larger answers are an error, not truncated.
    max_response_bytes: int = 1_000_000
    # Ask for a JSON object via response_format (some servers reject the field: set False).
    json_mode: bool = True
    # Sampling temperature (0 = as deterministic as the server allows).
    temperature: float = 0.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class DirectionJudgment:
    direction: str  # one of DIRECTIONS (robot body frame)
    room: str | None  # a ROOM_TYPES entry the target is probably in, or None
    landmark: str | None  # canonical object category to head for, or None
    raw: str  # the model's message text, for logs


class LlmDirectionClient:
    """Chat-completions client: direction judgment, relevance table, word -> category."""

    def __init__(self, config: LlmDirectionConfig):
        if not config.base_url:
            raise LanguagePriorError("LlmDirectionConfig.base_url is empty")
        if not config.timeout_s > 0 or config.max_response_bytes <= 0:
            raise LanguagePriorError("timeout_s and max_response_bytes must be positive")
        self._config = config

    # ---- transport ----------------------------------------------------------------------
    def chat(self, system: str, user: str) -> str:
        """One chat-completions request; returns choices[0].message.content."""
        cfg = self._config
        body = {"model": cfg.model, "temperature": cfg.temperature,
                "messages": [{"role": "system", "content": system},
                             {"role": "user", "content": user}]}
        if cfg.json_mode:
            body["response_format"] = {"type": "json_object"}
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if cfg.api_key_env:
            key = os.environ.get(cfg.api_key_env)
            if not key:
                raise LanguagePriorError(
                    f"environment variable {cfg.api_key_env} (api_key_env) is not set")
            headers["Authorization"] = f"Bearer {key}"
        url = cfg.base_url.rstrip("/") + "/chat/completions"
        req = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers,
                                     method="POST")
        try:
            with urllib.request.urlopen(req, timeout=cfg.timeout_s) as resp:
                data = resp.read(cfg.max_response_bytes + 1)
        except urllib.error.HTTPError as e:
            detail = e.read(2000).decode(errors="replace")
            raise LanguagePriorError(f"LLM endpoint {url}: HTTP {e.code}: {detail}") from None
        except (urllib.error.URLError, TimeoutError, OSError) as e:
            reason = getattr(e, "reason", e)
            raise LanguagePriorError(f"LLM endpoint {url}: {reason}") from None
        if len(data) > cfg.max_response_bytes:
            raise LanguagePriorError(
                f"LLM endpoint {url}: response larger than {cfg.max_response_bytes} bytes")
        try:
            msg = json.loads(data)["choices"][0]["message"]["content"]
        except (ValueError, KeyError, IndexError, TypeError):
            raise LanguagePriorError(
                f"LLM endpoint {url}: not a chat-completions response: {data[:200]!r}") from None
        if not isinstance(msg, str):
            raise LanguagePriorError(f"LLM endpoint {url}: message content is not text")
        return msg

    # ---- tasks --------------------------------------------------------------------------
    def judge_direction(self, target: str | int, observation: str) -> DirectionJudgment:
        """Asks which way to go; `observation` is a text description of what the robot sees."""
        t = _goal_target(target)
        system = ("You guide a quadruped robot searching an indoor scene for an object. "
                  "Answer with one JSON object only: {\"direction\": one of "
                  f"{list(DIRECTIONS)}, \"room\": one of {list(ROOM_TYPES)} or null, "
                  f"\"landmark\": one of {_landmark_names()} or null}}.")
        user = f"Target: {t.replace('_', ' ')}.\nWhat the robot sees: {observation}"
        raw = self.chat(system, user)
        ans = _parse_json_object(raw)
        direction = str(ans.get("direction", "")).strip().lower()
        if direction not in DIRECTIONS:
            raise LanguagePriorError(
                f"LLM answer: direction {ans.get('direction')!r} not in {list(DIRECTIONS)}")
        room = ans.get("room")
        if room is not None:
            room = _room_key(str(room))
            if room is None:
                raise LanguagePriorError(
                    f"LLM answer: room {ans.get('room')!r} not in {list(ROOM_TYPES)}")
        landmark = ans.get("landmark")
        if landmark is not None:
            name = categories.canonical_name(str(landmark))
            if name not in _landmark_names():
                raise LanguagePriorError(f"LLM answer: unknown landmark {landmark!r}")
            landmark = name
        return DirectionJudgment(direction=direction, room=room, landmark=landmark, raw=raw)

    def relevance_prior(self) -> LanguagePrior:
        """Asks for the full relevance table and validates it like the shipped one."""
        keys = _landmark_names() + list(ROOM_TYPES)
        system = ("Answer with one JSON object only: {target: {landmark_or_room: relevance}} "
                  "where relevance in [0, 1] says how likely the target is found near that "
                  "object or in that room type.")
        user = (f"Targets: {categories.goal_names()}.\nLandmarks and rooms (give every one): "
                f"{keys}.")
        raw = self.chat(system, user)
        table = _parse_json_object(raw)
        return LanguagePrior.from_table(table, source=f"llm: {self._config.model}",
                                        metadata={"base_url": self._config.base_url},
                                        where="LLM answer")

    def map_word(self, word: str, vocabulary: Sequence[str] | None = None) -> str | None:
        """Maps an unseen word to one of `vocabulary` (default: goal categories) or None."""
        vocab = list(vocabulary) if vocabulary is not None else categories.goal_names()
        system = ("Map the user's word to the closest category in the list, or null if none "
                  "fits. Answer with one JSON object only: {\"category\": name or null}.")
        raw = self.chat(system, f"Categories: {vocab}.\nWord: {word}")
        cat = _parse_json_object(raw).get("category")
        if cat is None:
            return None
        name = categories.canonical_name(str(cat))
        if name not in vocab:
            raise LanguagePriorError(f"LLM answer: category {cat!r} not in {vocab}")
        return name

    def word_mapper(self):
        """A callable for systems.decision.instruction.parse_instruction(word_mapper=...)."""
        return lambda word: self.map_word(word)


def _parse_json_object(text: str) -> dict:
    """Parses a JSON object from a model message, tolerating a ```json fence around it."""
    s = text.strip()
    fence = re.match(r"^```(?:json)?\s*(.*?)\s*```$", s, flags=re.S)
    if fence:
        s = fence.group(1)
    try:
        obj = json.loads(s)
    except json.JSONDecodeError:
        raise LanguagePriorError(f"LLM answer is not JSON: {text[:200]!r}") from None
    if not isinstance(obj, dict):
        raise LanguagePriorError(f"LLM answer is not a JSON object: {text[:200]!r}")
    return obj
