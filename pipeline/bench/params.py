"""Documented parameter records: every bench parameter carries its unit and its source.

``param(default, unit, source)`` builds a dataclass field whose metadata a reader (or ``describe``) can list.
Records that several materials share (:mod:`pipeline.bench.thermal`) declare only units (``quantity``); each
material fills them with ``documented(Record, name=(value, source), …)``, which also returns the sources for
``describe``. ``with_overrides`` applies dotted overrides from ``params.yaml`` and names any key that does not exist.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


def param(default: Any, unit: str, source: str) -> Any:
    """A dataclass field with a unit and a source (literature value, paper, or stated assumption)."""
    return dataclasses.field(default=default, metadata={"unit": unit, "source": source})


def quantity(unit: str) -> Any:
    """A field of a shared record: its unit only; every material documents its own value and source."""
    return dataclasses.field(metadata={"unit": unit})


def documented(record: type[T], prefix: str, **values: tuple[Any, str]) -> tuple[T, dict[str, str]]:
    """``record(**{name: value})`` and the sources by dotted name (``prefix.name``), for :func:`describe`."""
    instance = record(**{k: v for k, (v, _) in values.items()})
    return instance, {f"{prefix}.{k}": source for k, (_, source) in values.items()}


def describe(record: Any, prefix: str = "", sources: dict[str, str] | None = None) -> list[dict[str, Any]]:
    """Flatten a (nested) parameter record into rows of name, value, unit and source.

    A field's source is the one ``sources`` (or the record's ``SOURCES``) names for it, else its own metadata's: a
    material documents the values it sets in a shared record.
    """
    sources = {**getattr(record, "SOURCES", {}), **(sources or {})}
    rows: list[dict[str, Any]] = []
    for f in dataclasses.fields(record):
        value = getattr(record, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            rows.extend(describe(value, prefix=f"{name}.", sources=sources))
        else:
            rows.append({"name": name, "value": value, "unit": f.metadata.get("unit", ""),
                         "source": sources.get(name) or f.metadata.get("source", "")})
    return rows


def with_overrides(record: T, overrides: dict[str, Any]) -> T:
    """Return a copy of ``record`` with dotted overrides applied (``{"thermal.emissivity": 0.2}``).

    Raises ``KeyError`` naming the first key that is not a parameter, and ``TypeError`` for a value whose
    type does not match the default's.
    """
    result = record
    for dotted, value in overrides.items():
        result = _replace_path(result, dotted.split("."), value, dotted)
    return result


def _replace_path(record: Any, path: list[str], value: Any, dotted: str) -> Any:
    names = {f.name for f in dataclasses.fields(record)}
    head = path[0]
    if head not in names:
        raise KeyError(f"unknown bench parameter '{dotted}' (known at this level: {', '.join(sorted(names))})")
    current = getattr(record, head)
    if len(path) > 1:
        if not dataclasses.is_dataclass(current):
            raise KeyError(f"unknown bench parameter '{dotted}': '{head}' is a value, not a group")
        return dataclasses.replace(record, **{head: _replace_path(current, path[1:], value, dotted)})
    if dataclasses.is_dataclass(current):
        raise KeyError(f"bench parameter '{dotted}' is a group; set one of its fields")
    if isinstance(current, bool) != isinstance(value, bool) or (
        isinstance(current, (int, float)) and not isinstance(value, (int, float))
    ):
        raise TypeError(f"bench parameter '{dotted}' = {value!r}: expected a {type(current).__name__}")
    if isinstance(current, float):
        value = float(value)
    return dataclasses.replace(record, **{head: value})
