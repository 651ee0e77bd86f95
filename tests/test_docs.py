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
