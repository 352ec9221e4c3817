"""Markdown for ``report.md``: key-value tables, row tables, figure links."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any


def fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(fmt(x) for x in v)
    return str(v)


def kv(section: Mapping[str, Any]) -> list[str]:
    """A two-column table of one metrics section."""
    return ["| key | value |", "|---|---|", *(f"| {k} | {fmt(v)} |" for k, v in section.items()), ""]


def table(headers: Sequence[str], rows: Iterable[Sequence[Any]]) -> list[str]:
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(fmt(v) for v in r) + " |" for r in rows]
    return [*out, ""]


def figure(name: str, caption: str = "") -> list[str]:
    """Link to ``figures/<name>.png``."""
    return [f"![{caption or name}](figures/{name}.png)", ""]
