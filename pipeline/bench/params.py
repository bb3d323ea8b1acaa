"""Documented parameter records: every bench parameter carries its unit and its source.

``param(default, unit, source)`` builds a dataclass field whose metadata a reader (or ``describe``) can list;
``with_overrides`` applies dotted overrides from ``params.yaml`` and names any key that does not exist.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

T = TypeVar("T")


def param(default: Any, unit: str, source: str) -> Any:
    """A dataclass field with a unit and a source (literature value, paper, or stated assumption)."""
    return dataclasses.field(default=default, metadata={"unit": unit, "source": source})


def describe(record: Any, prefix: str = "") -> list[dict[str, Any]]:
    """Flatten a (nested) parameter record into rows of name, value, unit and source."""
    rows: list[dict[str, Any]] = []
    for f in dataclasses.fields(record):
        value = getattr(record, f.name)
        name = f"{prefix}{f.name}"
        if dataclasses.is_dataclass(value):
            rows.extend(describe(value, prefix=f"{name}."))
        else:
            rows.append({"name": name, "value": value, "unit": f.metadata.get("unit", ""),
                         "source": f.metadata.get("source", "")})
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
