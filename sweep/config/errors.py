"""Config errors: one line naming the key, the value and what is allowed, with the closest
key for a typo."""

from __future__ import annotations

from typing import Any

from .text import toml_value

REFERENCE = "docs/CONFIG.md"
#: the keys of a range table {start, stop, num[, spacing][, endpoint]}


def _distance(a: str, b: str) -> int:
    """Edit distance with transpositions (optimal string alignment)."""
    d = [[i + j if i * j == 0 else 0 for j in range(len(b) + 1)] for i in range(len(a) + 1)]
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            cost = a[i - 1] != b[j - 1]
            d[i][j] = min(d[i - 1][j] + 1, d[i][j - 1] + 1, d[i - 1][j - 1] + cost)
            if i > 1 and j > 1 and a[i - 1] == b[j - 2] and a[i - 2] == b[j - 1]:
                d[i][j] = min(d[i][j], d[i - 2][j - 2] + 1)
    return d[-1][-1]


def closest(name: str, candidates: Any) -> str | None:
    """closest(name, candidates) -> the candidate a typo most likely meant, or None.

    Case is ignored; a candidate qualifies within an edit distance of 1 per 3 characters
    (at least 1: ``io`` -> ``i0``, ``modle`` -> ``model``); the nearest wins, the first
    listed on a tie.
    """
    best, best_d = None, max(1, len(name) // 3) + 1
    for c in candidates:
        dist = _distance(name.lower(), str(c).lower())
        if dist < best_d:
            best, best_d = str(c), dist
    return best


def unknown_key_message(key: str, value: Any, allowed: Any) -> str:
    """The one-line message of an unknown key: the key, its value, the closest allowed key
    (if a typo is likely) and the allowed keys."""
    allowed = list(allowed)
    guess = closest(key.rsplit(".", 1)[-1], allowed)
    prefix = key.rsplit(".", 1)[0] + "." if "." in key else ""
    hint = f"; did you mean {prefix}{guess}?" if guess else ""
    return f"unknown key {key} (value {toml_text(value)}){hint} (allowed: {', '.join(allowed)})"


def toml_text(value: Any) -> str:
    """A value as TOML writes it (true, "0.2", [1.0, 2.0]); repr for what TOML cannot hold."""
    try:
        return toml_value(value)
    except TypeError:
        return repr(value)


def type_name(value: Any) -> str:
    """The TOML type of a value, for messages: "a boolean", "a string", "an integer", ..."""
    for t, name in ((bool, "a boolean"), (str, "a string"), (int, "an integer"),
                    (float, "a float"), (list, "a list"), (dict, "a table")):  # fmt: skip
        if isinstance(value, t):
            return name
    return f"a {type(value).__name__}"


def is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def number_error(key: str, value: Any, expected: str = "a number") -> str:
    """The message of a value of the wrong type where ``expected`` (a number, an integer) is
    needed; a number written as a string gets the hint to drop the quotes."""
    msg = f"{key} = {toml_text(value)}: expected {expected}, got {type_name(value)}"
    if isinstance(value, str):
        try:
            float(value)
            msg += f"; write {value.strip()} without quotes"
        except ValueError:
            pass
    if isinstance(value, bool) and expected != "true or false":
        msg += " (true/false are not numbers)"
    return msg


class ConfigError(ValueError):
    """A bad config or argument; its message is one line for the user."""


def with_reference(msg: str) -> str:
    """``msg`` with the pointer to the reference appended (one line)."""
    return f"{msg} See {REFERENCE}" if msg.endswith("?") else f"{msg}; see {REFERENCE}"
