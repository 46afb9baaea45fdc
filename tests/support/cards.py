"""Editing card dictionaries by dotted path."""

from __future__ import annotations

import re
from typing import Any


def set_path(data: dict[str, Any], path: str, value: Any) -> None:
    """``set_path(d, "observation.terms[0].clip", 1.0)``; a missing mapping on the way is created."""
    keys = [int(k) if k.isdigit() else k for k in re.findall(r"[^.\[\]]+", path)]
    node: Any = data
    for key in keys[:-1]:
        if isinstance(key, str) and node.get(key) is None:
            node[key] = {}
        node = node[key]
    node[keys[-1]] = value
