"""The docs build strictly (a broken link fails) and their results pages are generated, not copied."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_results_pages_are_what_the_script_writes():
    r = subprocess.run([sys.executable, "scripts/docs_results.py", "--check"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_readme_is_short_with_the_two_commands_first():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) <= 200
    head = "\n".join(text.splitlines()[:60])
    assert "bash scripts/setup.sh && .venv/bin/ohil quickstart" in head
    assert "bash scripts/setup.sh && .venv/bin/python -m pytest -q -p no:cacheprovider" in head


def test_docs_build_strictly(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert (tmp_path / "site" / "perception" / "index.html").exists()


def test_the_readme_table_keeps_each_checkpoints_pooled_rows():
    """The README shows a checkpoint's pooled test rows in place of its per-seed ones; a
    checkpoint with no pooled row keeps its rows."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("docs_results", ROOT / "scripts" / "docs_results.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    table = "\n".join([
        "| policy | learner | suite | split |", "| --- | --- | --- | --- |",
        "| a.pt | x | push | test, 0 |", "| **a.pt** | x | push | test, **pooled (seeds 0, 2)** |",
        "| a.pt | x | pick-place | test, 0 |", "| b.pt | x | push | test, 0 |", "", "Written by it.",
    ])  # fmt: skip
    rows = mod.readme_rows(table).splitlines()
    assert rows[2:] == [
        "| **a.pt** | x | push | test, **pooled (seeds 0, 2)** |", "| a.pt | x | pick-place | test, 0 |",
        "| b.pt | x | push | test, 0 |", "", "Written by it.",
    ]  # fmt: skip
