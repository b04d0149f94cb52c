"""How a verb prints its result: for a person, or as JSON under --json."""

from __future__ import annotations

import json


def emit(args, record: dict, text: str) -> None:
    """A verb's result: ``text`` for a person, or ``record`` as JSON under --json."""
    print(json.dumps(record, indent=2, default=str) if getattr(args, "json", False) else text)
