"""The command-line error convention of scripts/ (issue 17, item 5; BUILD_NOTES.md "Script error paths").

A bad command line (a missing input file or folder, an unknown variant, world model, scenario
family or suite, a malformed seed list) is rejected before any work is done and before any
artefact is written. It is reported as ONE line on stderr, ``PROG: error: MESSAGE``, where the
message names the bad value, and the exit status is 2 (:data:`EXIT_USAGE`). No traceback.
argparse's own errors follow the same rule: :class:`ArgumentParser` prints no usage block.

Only the standard library is imported here, so any script can use it before its heavy imports.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

EXIT_USAGE = 2


class UsageError(ValueError):
    """Bad command-line input: reported as one line and exit status 2."""


def one_line(message) -> str:
    """``message`` on one line: the non-blank lines, stripped and joined with "; "."""
    return "; ".join(s.strip() for s in str(message).splitlines() if s.strip())


def fail(prog: str, message) -> int:
    """Prints ``PROG: error: MESSAGE`` (one line) on stderr; returns :data:`EXIT_USAGE`."""
    print(f"{prog}: error: {one_line(message)}", file=sys.stderr, flush=True)
    return EXIT_USAGE


class ArgumentParser(argparse.ArgumentParser):
    """argparse.ArgumentParser whose errors are one line, ``PROG: error: MESSAGE``, exit status 2
    (argparse's default also prints the usage block, several lines)."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {one_line(message)}\n")


def check_known(what: str, value, known) -> str:
    """``value`` if it is one of ``known``; else UsageError ``unknown WHAT 'VALUE' (known: a, b)``."""
    known = list(known)
    if value not in known:
        raise UsageError(f"unknown {what} {value!r} (known: {', '.join(map(str, known))})")
    return value


def check_file(path, what: str = "file") -> Path:
    """``path`` as a Path if it is an existing file; else UsageError ``WHAT PATH: no such file``
    (e.g. what="--scenario file")."""
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{what} {p}: " + ("a folder, not a file" if p.is_dir() else "no such file"))
    return p


def check_dir(path, what: str = "folder") -> Path:
    """``path`` as a Path if it is an existing folder; else UsageError ``WHAT PATH: no such folder``."""
    p = Path(path)
    if not p.is_dir():
        raise UsageError(f"{what} {p}: " + ("a file, not a folder" if p.exists() else "no such folder"))
    return p


def parse_resolution(text: str, option: str = "--resolution") -> tuple[int, int]:
    """"320x240" -> (320, 240); UsageError unless both are integers in 1..4096."""
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise UsageError(f"{option} {text!r}: expected WxH, e.g. 320x240") from None
    if w <= 0 or h <= 0 or w > 4096 or h > 4096:
        raise UsageError(f"{option} {text!r}: width and height must be in 1..4096")
    return w, h


def load_scenario_arg(path, option: str = "--scenario"):
    """The Scenario of a scenario-file argument; UsageError if the file is missing or rejected."""
    from scenes.scenario import ScenarioError, load_scenario  # noqa: PLC0415 (keeps this module light)

    check_file(path, f"{option} file")
    try:
        return load_scenario(path)
    except ScenarioError as e:
        raise UsageError(f"{option}: scenario rejected: {e}") from None


def check_world_model(name: str, option: str = "--world-model") -> str:
    """``name`` if the world-model registry knows it (systems/imagination/world_models/registry.py)."""
    from systems.imagination.world_models.registry import WORLD_MODEL_NAMES  # noqa: PLC0415

    return check_known(f"world model ({option})", name, WORLD_MODEL_NAMES)


def check_collision_monitor(value: str | None, option: str = "--collision-monitor") -> str:
    """``value`` ("" / None: not given) if it is on, off or a readable CollisionMonitorConfig YAML file."""
    if not value:
        return ""
    from evaluation.episode import collision_monitor_config_of  # noqa: PLC0415

    try:
        collision_monitor_config_of(value)
    except ValueError as e:
        raise UsageError(f"{option}: {e}") from None
    return value
