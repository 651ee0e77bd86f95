"""The whole method end to end on one preset: ``ohil quickstart``.

Each stage is one of the ``ohil`` commands a user would type, run in a child process
with its own progress bar, so the report can list the exact commands that made it.
A stage whose output is already complete is skipped, so a rerun (or a rerun after the
job was killed) reuses what is done: generation merges only once every part exists,
training resumes from its last checkpoint, and evaluations are written atomically.
"""

from __future__ import annotations

import html
import json
import shlex
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ohil.config import atomic_write_text, save_json

SUITE = "order-fulfillment-1"


@dataclass
class PipelineStage:
    name: str
    args: list[str]
    done: Path
    """The file whose existence marks the stage complete."""
    minutes: float | None = None
    """Time budget for training stages (the run checkpoints and stops)."""


@dataclass
class PipelineConfig:
    preset: str = "quickstart"
    suite: str = SUITE
    test_tasks: int = 3
    validation_tasks: int = 5
    """Validation compound tasks (training textures): the phase predictors' eps is chosen on them."""
    segmentation_tasks: int = 10
    """Held-out compound tasks whose segmentation the report scores."""
    trials: int = 2
    workers: int = 2
    threads: int = 2
    seed: int = 0
    phase_minutes: float | None = None
    """None: the preset's step counts decide (the phase predictor needs its body finished)."""
    daml_minutes: float | None = 5.0
    window: int = 20
    extra: dict = field(default_factory=dict)

    @classmethod
    def for_preset(cls, preset: str, workers: int = 2, seed: int = 0) -> PipelineConfig:
        """The quickstart's sizes for ``preset``: ``tiny`` one task and trial per stage (a smoke
        run, no time budget); any other preset the report's counts and a 5-minute DAML budget."""
        from ohil.config import get_preset

        get_preset(preset)  # an unknown name is refused here, before anything is written
        if preset == "tiny":
            return cls(preset, test_tasks=1, validation_tasks=1, segmentation_tasks=1, trials=1, workers=workers,
                       seed=seed, daml_minutes=None)  # fmt: skip
        return cls(preset, workers=workers, seed=seed)


# fmt: off
def stages(out: Path, cfg: PipelineConfig) -> list[PipelineStage]:
    d, r, p = out / "data", out / "runs", cfg.preset
    common = ["--seed", str(cfg.seed)]
    train = d / "primitives_train.h5"
    test = d / f"{cfg.suite}_test.h5"
    val = d / f"{cfg.suite}_val.h5"
    threads = ["--threads", str(cfg.threads)]

    def phase_stage(who: str) -> PipelineStage:
        run = r / f"phase_{who}"
        args = ["train", "phase", "--data", str(train), "--embodiment", who, "--preset", p, "--out", str(run),
                "--calibrate", str(val)]
        return PipelineStage(f"train the {who} phase predictor, choose its eps on validation videos",
                     [*args, *threads, *common], run / "calibration.json", cfg.phase_minutes)

    def segment_stage(who: str) -> PipelineStage:
        seg = out / "segments" / who
        args = ["segment", str(test), "--phase", str(r / f"phase_{who}"), "--demo", f"task_000000/{who}",
                "--out", str(seg)]
        return PipelineStage(f"segment the first {who} demonstration (at its calibrated eps)", args, seg / "segments.json")

    generate = ["generate", "primitives", "--preset", p, "--split", "train", "--out", str(train)]
    # The learned loss's alpha 0.05 is too large a step on BC gradients (see the README): 0.01.
    daml = ["train", "daml", "--data", str(train), "--demo-embodiment", "robot", "--inner-loss", "bc", "--first-order",
            "--alpha", "0.01", "--preset", p, "--out", str(r / "daml")]
    tasks = max(cfg.test_tasks, cfg.segmentation_tasks)
    compound = ["generate", "compound", "--suite", cfg.suite, "--split", "test", "--count", str(tasks),
                "--preset", p, "--out", str(test)]
    compound_val = ["generate", "compound", "--suite", cfg.suite, "--split", "validation", "--count",
                    str(cfg.validation_tasks), "--preset", p, "--out", str(val)]
    phases = ["--demonstrator-phase", str(r / "phase_demonstrator"), "--robot-phase", str(r / "phase_robot")]
    evaluate = ["evaluate", "compound", "--data", str(test), "--policy", str(r / "daml"), *phases,
                "--demo-embodiment", "robot", "--tasks", str(cfg.test_tasks), "--trials", str(cfg.trials),
                "--window", str(cfg.window), "--workers", str(cfg.workers), "--preset", p, "--out", str(out / "compound")]
    seg_eval = ["evaluate", "segmentation", *phases, "--data", str(test), "--validation", str(val), "--preset", p,
                "--out", str(out / "segmentation.json")]
    return [
        PipelineStage("generate primitive demonstrations", [*generate, "--workers", str(cfg.workers), *common], train),
        PipelineStage(f"generate {cfg.suite} validation demonstrations (training textures)", [*compound_val, *common], val),
        phase_stage("demonstrator"),
        phase_stage("robot"),
        PipelineStage("meta-train DAML (adapting from robot demos, as the paper's simulated Table 1)",
              [*daml, *threads, *common], r / "daml" / "summary.json", cfg.daml_minutes),
        PipelineStage(f"generate {cfg.suite} test demonstrations (held-out textures)", [*compound, *common], test),
        segment_stage("demonstrator"),
        segment_stage("robot"),
        PipelineStage(f"score the segmentation of every held-out {cfg.suite} demonstration", seg_eval,
              out / "segmentation.json"),
        PipelineStage("compose: one robot demonstration per task, new placements (Algorithm 1 vs sliding window)",
              [*evaluate, *common], out / "compound" / "results.json"),
    ]
# fmt: on


def command_text(stage: PipelineStage) -> str:
    args = [*stage.args, *(["--max-minutes", str(stage.minutes)] if stage.minutes else [])]
    return "ohil " + shlex.join(args)


def run(out: str | Path, cfg: PipelineConfig | None = None, echo=print) -> dict:
    """Run every stage not yet done; write ``out/report.html`` and ``out/pipeline.json``."""
    cfg = cfg or PipelineConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save_json(out / "config.json", cfg)
    log = json.loads((out / "pipeline.json").read_text()) if (out / "pipeline.json").exists() else {"stages": {}}
    todo = stages(out, cfg)
    start = time.monotonic()
    for i, stage in enumerate(todo, 1):
        text = command_text(stage)
        if stage.done.exists():
            echo(f"[{i}/{len(todo)}] {stage.name}: done already ({stage.done})")
            continue
        echo(f"[{i}/{len(todo)}] {stage.name}\n      {text}")
        t0 = time.monotonic()
        args = list(stage.args)
        if stage.minutes:
            args += ["--max-minutes", str(stage.minutes)]
            if (stage.done.parent / "last.pt").exists():
                args.append("--resume")  # killed mid-training: continue from the last checkpoint
        r = subprocess.run([sys.executable, "-m", "ohil.cli", *args])
        if r.returncode != 0:
            raise RuntimeError(f"stage '{stage.name}' failed (exit {r.returncode}); rerun `ohil quickstart` to resume")
        log["stages"][stage.name] = {"command": text, "seconds": round(time.monotonic() - t0, 1)}
        atomic_write_text(out / "pipeline.json", json.dumps(log, indent=2) + "\n")
    log["wall_seconds_this_run"] = round(time.monotonic() - start, 1)
    from ohil.provenance import provenance

    log.update(provenance(cfg.seed, cfg.preset))
    atomic_write_text(out / "pipeline.json", json.dumps(log, indent=2) + "\n")
    report = write_report(out, cfg, todo, log)
    echo(f"report: {report}")
    return log


def _img(path: Path, out: Path, width: int = 360) -> str:
    return f'<img src="{html.escape(str(path.relative_to(out)))}" width="{width}">'


def write_report(out: Path, cfg: PipelineConfig, todo: list[PipelineStage], log: dict) -> Path:
    """A one-page HTML report: success table, phase plots with boundaries, rollout GIFs, commands."""
    results = json.loads((out / "compound" / "results.json").read_text())
    rows = []
    for method, row in results["methods"].items():
        lo, hi = row["wilson_95"]
        failures = ", ".join(f"{k}: {v}" for k, v in sorted(row["failures"].items())) or "none"
        rows.append(
            f"<tr><td>{html.escape(method)}</td><td>{row['successes']} / {row['trials']}</td>"
            f"<td>{row['success_rate']:.1%}</td><td>[{lo:.1%}, {hi:.1%}]</td><td>{html.escape(failures)}</td>"
            f"<td>{row['phase_switches']} / {row['budget_switches']}</td></tr>"
        )
    quality = json.loads((out / "segmentation.json").read_text())
    seg_rows = []
    for who, row in quality["embodiments"].items():
        for suite, r in row["suites"].items():
            cells = []
            for key in ("learned", "time_only_baseline", "uvd_baseline"):
                err = r[key]["mean_boundary_error_frames"]
                cells.append(f"<td>{r[key]['right_count_share']:.0%} ({'-' if err is None else f'{err:.1f}'})</td>")
            seg_rows.append(f"<tr><td>{html.escape(who)}</td><td>{html.escape(suite)}</td>{''.join(cells)}</tr>")
    seg_blocks = []
    for who in ("demonstrator", "robot"):
        s = json.loads((out / "segments" / who / "segments.json").read_text())
        seg_blocks.append(
            f"<figure>{_img(out / 'segments' / who / 'phase.png', out, 480)}<figcaption>{who} demonstration: "
            f"found {html.escape(str(s['segments']))}, true {html.escape(str(s['true_segments']))}</figcaption></figure>"
        )
    gifs = sorted((out / "compound" / "videos").glob("*.gif"))
    gif_blocks = [f"<figure>{_img(g, out, 192)}<figcaption>{html.escape(g.stem)}</figcaption></figure>" for g in gifs]
    commands = "\n".join(
        f"<li><code>{html.escape(command_text(s))}</code> "
        f"({log['stages'].get(s.name, {}).get('seconds', 'reused')} s)</li>"
        for s in todo
    )
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>ohil quickstart</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}} table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:4px 8px}} figure{{display:inline-block;margin:6px}} code{{font-size:85%}}</style>
</head><body>
<h1>ohil quickstart: {html.escape(cfg.suite)}, preset <code>{html.escape(cfg.preset)}</code></h1>
<p>One robot demonstration per held-out task (held-out textures), {results["trials_per_task"]} trials per task
from new placements of the same objects; revision <code>{html.escape(str(results.get("git_rev")))}</code>,
seed {results.get("seed")}. The quickstart trains for minutes on a CPU: it shows the pipeline working, not the
method's best numbers (see the README for the <code>default</code> preset's results).</p>
<h2>Success</h2>
<table><tr><th>method</th><th>successes</th><th>rate</th><th>95% Wilson</th><th>failure stages</th>
<th>switches: phase / budget</th></tr>
{"".join(rows)}</table>
<h2>Segmentation</h2>
<p>Share of held-out demonstrations cut into the right number of primitives (mean boundary error in frames, on
those), each method's parameters chosen on the validation demonstrations:</p>
<table><tr><th>demonstration</th><th>suite</th><th>phase predictor</th><th>time only</th><th>UVD-style</th></tr>
{"".join(seg_rows)}</table>
<h3>The first task's demonstrations</h3>
{"".join(seg_blocks)}
<h2>Rollouts</h2>
{"".join(gif_blocks) or "<p>no rollout videos</p>"}
<h2>Commands</h2>
<ol>{commands}</ol>
</body></html>
"""
    path = out / "report.html"
    atomic_write_text(path, page)
    return path
