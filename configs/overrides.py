"""Dotted-key overrides for the dataclass configs, from Python (`terrain__num_rows=2` or
`{"terrain.num_rows": 2}`) and from the command line (`--set terrain.num_rows=2`)."""

from __future__ import annotations

import ast
import dataclasses
from typing import Any


def _parse(text: str) -> Any:
    """A command-line value: a Python literal when it parses as one, else the raw string."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def _parse_bool(dotted: str, text: str) -> bool:
    """true/false, yes/no, on/off, 1/0 in any case: a bare 'false' string would otherwise be truthy."""
    words = {"true": True, "yes": True, "on": True, "1": True, "false": False, "no": False, "off": False, "0": False}
    if text.strip().lower() not in words:
        raise ValueError(f"'{dotted}' is a bool: got '{text}' (fix: {dotted}=true or {dotted}=false)")
    return words[text.strip().lower()]


def set_field(cfg: Any, dotted: str, value: Any) -> None:
    """Set `cfg.a.b.c = value`, with a clear error naming the valid fields on a typo."""
    *path, last = dotted.replace("__", ".").split(".")
    node = cfg
    for i, name in enumerate(path + [last]):
        names = [f.name for f in dataclasses.fields(node)] if dataclasses.is_dataclass(node) else []
        if name not in names:
            where = ".".join(path[:i]) or type(cfg).__name__
            raise KeyError(f"unknown config field '{dotted}': '{name}' is not in {where}; valid: {', '.join(names)}")
        if i < len(path):
            node = getattr(node, name)
    old = getattr(node, last)
    if isinstance(old, bool) and isinstance(value, str):
        value = _parse_bool(dotted, value)
    if isinstance(value, str) and not isinstance(old, str):
        value = _parse(value)
    if isinstance(old, tuple) and isinstance(value, list):
        value = tuple(value)
    if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    setattr(node, last, value)


def apply_overrides(cfg: Any, overrides: dict[str, Any] | None = None) -> Any:
    """Apply every `dotted.key: value` pair to `cfg` in place and return it."""
    for key, value in (overrides or {}).items():
        set_field(cfg, key, value)
    return cfg


def parse_set_args(items: list[str] | None) -> dict[str, Any]:
    """`["a.b=1", "c=x"]` -> {"a.b": "1", "c": "x"}; values are typed when applied."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--set expects key=value, got '{item}' (e.g. --set terrain.num_rows=2)")
        key, value = item.split("=", 1)
        out[key.strip()] = value.strip()
    return out
