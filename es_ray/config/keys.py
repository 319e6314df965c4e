"""How a config key is declared: `key(default, doc, check)`, its default, the one line that
documents it and the constraint its value must meet, checked for every key alike
(es_ray.config.validation.check_keys) and written into the generated reference."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Range:
    """A number's allowed range, checked when the key is not null: at least `low` (more than it,
    with `open_low`), at most `high`; a bad value is the error line `<key>: <problem> (allowed:
    <allowed>)`, `problem` formatted with the value."""

    low: float | None = None
    high: float | None = None
    open_low: bool = False
    allowed: str = ""
    problem: str = "{}"

    def holds(self, value) -> bool:
        if self.low is not None and (value <= self.low if self.open_low else value < self.low):
            return False
        return self.high is None or value <= self.high


@dataclass(frozen=True)
class OneOf:
    """A string key's allowed values, written once: the check and the error line's allowed part
    (`a | b`) come from `choices`."""

    choices: tuple[str, ...]
    problem: str = "{!r}"
    separator: str = " | "

    @property
    def allowed(self) -> str:
        return self.separator.join(self.choices)

    def holds(self, value) -> bool:
        return value in self.choices


@dataclass(frozen=True)
class Each:
    """Every item of a list key within `range`."""

    range: Range
    allowed: str = ""
    problem: str = "{}"

    def holds(self, value) -> bool:
        return all(self.range.holds(v) for v in value)


def key(default: Any, doc: str, check: Range | OneOf | Each | None = None) -> Any:
    """A config key: its default, the one line that documents it (the config reference in the
    documentation is generated from these; see `describe`) and the constraint its value must
    meet (`check`), declared here beside it and checked for every key alike (`check_keys`)."""
    return field(default=default, metadata={"doc": doc, "check": check})


def key_list(default: list, doc: str, check: Each | None = None) -> Any:
    """A key whose default is a list (a fresh copy for each config)."""
    return field(default_factory=lambda: list(default), metadata={"doc": doc, "check": check})


def key_dict(default: dict, doc: str) -> Any:
    """A key whose default is a mapping (a fresh copy for each config)."""
    return field(default_factory=lambda: dict(default), metadata={"doc": doc})


def section(cls: type, doc: str) -> Any:
    return field(default_factory=cls, metadata={"doc": doc})
