"""Progress output in a log: whole lines with count, rate and time left, every 30 s or 10%."""

from __future__ import annotations

import io
import re

from ohil import progress


def test_a_log_gets_a_line_each_tenth_and_a_final_line(monkeypatch):
    clock = iter(range(0, 10**6))
    monkeypatch.setattr(progress.time, "monotonic", lambda: next(clock) * 0.001)  # 1 ms per call
    out = io.StringIO()
    bar = progress.tqdm(total=1000, desc="train", unit="step", file=out)
    assert isinstance(bar, progress.LogProgress)
    for _ in range(1000):
        bar.update()
        bar.set_postfix(loss="0.5")
    bar.close()
    lines = out.getvalue().splitlines()
    assert 10 <= len(lines) <= 11 and "\r" not in out.getvalue()
    assert re.fullmatch(r"train: 100/1000 \(10%\) [\d.]+ step/s, \d\d:\d\d left, loss=0.5", lines[0])
    assert lines[-1].startswith("train: 1000/1000 (100%)") and "done in" in lines[-1]


def test_a_slow_stage_reports_every_30_seconds(monkeypatch):
    now = [0.0]
    monkeypatch.setattr(progress.time, "monotonic", lambda: now[0])
    out = io.StringIO()
    bar = progress.tqdm(total=10**6, desc="generate", unit="unit", file=out)
    for _ in range(100):
        now[0] += 3.0  # 3 s an update: 300 s in all, far from 10% of the total
        bar.update()
    assert len(out.getvalue().splitlines()) == 10


def test_a_terminal_keeps_tqdm(monkeypatch):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    bar = progress.tqdm(total=3, file=Tty())
    assert not isinstance(bar, progress.LogProgress)
    bar.close()
