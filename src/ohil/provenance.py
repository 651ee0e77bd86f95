"""Where a result came from: the command, the git revision, the seed and the preset."""

from __future__ import annotations

import shlex
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

OUTPUT_FOLDERS = ("results/", "checkpoints/")
"""Changes here are outputs of these very commands; they do not make the code dirty."""


def git_rev() -> str:
    """The current commit (``-dirty`` if code has uncommitted changes), or ``unknown``."""
    root = Path(__file__).resolve().parents[2]
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        status = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True
        ).stdout.splitlines()
        dirty = [line for line in status if not line[3:].startswith(OUTPUT_FOLDERS)]
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def command_line() -> str:
    """The command as the user typed it (``ohil ...``)."""
    argv = list(sys.argv)
    if argv and Path(argv[0]).name in ("ohil", "__main__.py", "cli.py"):
        argv[0] = "ohil"
    return shlex.join(argv)


def provenance(seed: int | None, preset: str | None = None, command: str | None = None) -> dict:
    """The fields every JSON in ``results/`` carries beside its numbers."""
    out = {"command": command or command_line(), "git_rev": git_rev(), "seed": seed}
    if preset is not None:
        out["preset"] = preset
    out["created"] = datetime.now(UTC).isoformat(timespec="seconds")
    return out


def script_provenance(seed: int | None, preset: str | None = "default") -> dict:
    """:func:`provenance` for a project script, named as it is run from the repository root
    (``.venv/bin/python scripts/NAME.py ...``)."""
    argv = [f"scripts/{Path(sys.argv[0]).name}", *sys.argv[1:]]
    return provenance(seed, preset, ".venv/bin/python " + shlex.join(argv))


def write_result(out: str | Path, result: dict, table: str, note: str = "", verb: str = "Written") -> str:
    """Save a result of ``results/``: ``result`` (which carries its :func:`provenance`) as JSON at
    ``out``, and ``table`` as markdown beside it (``out`` with ``.md``), followed by ``note`` and a
    line that names the command and the revision that wrote it. Both writes are atomic.
    Returns the markdown."""
    from ohil.config import atomic_write_text, save_json

    save_json(out, result)
    sign = f"{verb} by `{result['command']}` (revision {result['git_rev']})."
    text = table.rstrip("\n") + "\n\n" + (note.strip() + " " if note.strip() else "") + sign + "\n"
    atomic_write_text(Path(out).with_suffix(".md"), text)
    return text
