"""Loading evaluation JSONs for the paper-style tables (``ohil evaluate table``)."""

from __future__ import annotations

import json
from pathlib import Path

from ohil.errors import UserError


def load_evaluations(paths: list[Path]) -> tuple[str, list[dict]]:
    """The JSONs of several evaluations of one kind: ``("compound" | "primitives", dicts)``."""
    loaded = []
    for p in paths:
        try:
            r = json.loads(Path(p).read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise UserError(f"{p}: not a readable JSON file ({err})") from err
        if not isinstance(r, dict) or ("methods" not in r and "rows" not in r):
            raise UserError(f"{p}: neither a compound (`methods`) nor a primitive (`rows`) evaluation")
        loaded.append(r)
    kinds = {"methods" in r for r in loaded}
    if len(kinds) > 1:
        raise UserError("pass either compound or primitive evaluations, not both")
    return ("compound" if kinds == {True} else "primitives"), loaded
