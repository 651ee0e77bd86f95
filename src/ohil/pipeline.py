"""The whole method end to end on one preset: ``ohil quickstart``.

Two paths. By default the quickstart evaluates the small checkpoints shipped in
``checkpoints/`` (the demo encoder on the perceive-then-act body, the two calibrated phase
predictors: each trained on training-split data only at the ``default`` preset, by the
command and revision ``checkpoints/README.md`` names) on freshly generated held-out tasks.
``--retrain`` trains everything from nothing at the preset instead (primitive data, phase
predictors, a 5-minute DAML), which 20 minutes on 2 cores cannot make succeed; its report
says so. Each stage is one of the ``ohil`` commands a user would type, run in a child process
with its own progress bar, so the report can list the exact commands that made it.
A stage whose output is already complete is skipped, so a rerun (or a rerun after the
job was killed) reuses what is done: generation merges only once every part exists,
training resumes from its last checkpoint, and evaluations are written atomically.
"""

from __future__ import annotations

import dataclasses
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
    retrain: bool = False
    """Train from nothing at the preset; else evaluate the shipped checkpoints (``checkpoints``)."""
    checkpoints: str | None = None
    """The shipped checkpoints' folder; None: the repository's ``checkpoints/``."""
    windows: str = "10,20,30,45,60"
    """The sliding window's lengths tried on the validation tasks (the pretrained path)."""
    understood_tasks: int = 2
    """Held-out pick & place subtasks whose picture of what the learner took from its demo the
    report shows (the pretrained path)."""
    extra: dict = field(default_factory=dict)

    @classmethod
    def for_preset(
        cls, preset: str, workers: int = 2, seed: int = 0, retrain: bool = False, checkpoints: str | None = None
    ) -> PipelineConfig:
        """The quickstart's sizes for ``preset``: ``tiny`` one task and trial per stage (a smoke
        run, no time budget, one window length); any other preset the report's counts: 20
        held-out tasks x 2 trials from the shipped checkpoints (5 validation tasks choose the
        sliding window), or, with ``retrain``, 3 x 2 and a 5-minute DAML budget."""
        from ohil.config import get_preset

        get_preset(preset)  # an unknown name is refused here, before anything is written
        common = dict(workers=workers, seed=seed, retrain=retrain, checkpoints=checkpoints)
        if preset == "tiny":
            return cls(preset, test_tasks=1, validation_tasks=1, segmentation_tasks=1, trials=1, daml_minutes=None,
                       windows="20", understood_tasks=1, **common)  # fmt: skip
        if retrain:
            return cls(preset, **common)
        return cls(preset, test_tasks=20, validation_tasks=5, segmentation_tasks=20, **common)


SHIPPED = {
    "policy": "one_shot_encoder.pt",
    "robot_phase": "phase_robot.pt",
    "demonstrator_phase": "phase_demonstrator.pt",
}
"""The shipped checkpoints the pretrained quickstart evaluates (``checkpoints/README.md``)."""


def shipped_checkpoints(folder: str | Path | None = None) -> dict[str, Path]:
    """The shipped checkpoints' paths; a clear error when one is missing."""
    from ohil.errors import UserError

    root = Path(folder) if folder is not None else Path(__file__).resolve().parents[2] / "checkpoints"
    if root.resolve().is_relative_to(Path.cwd().resolve()):  # the stage commands (and their results) name
        root = root.resolve().relative_to(Path.cwd().resolve())  # them from the working folder, not this machine
    paths = {k: root / name for k, name in SHIPPED.items()}
    missing = [str(p) for p in paths.values() if not p.is_file()]
    if missing:
        raise UserError(
            f"the quickstart's shipped checkpoints are missing ({', '.join(missing)}); run it from a clone of the "
            "repository, pass --checkpoints FOLDER, or train everything from nothing with --retrain"
        )
    return paths


# fmt: off
def segment_stage(out: Path, test: Path, who: str, phase: Path) -> PipelineStage:
    """Segment the first task's demo by ``who`` with the phase predictor ``phase``."""
    seg = out / "segments" / who
    args = ["segment", str(test), "--phase", str(phase), "--demo", f"task_000000/{who}", "--out", str(seg)]
    return PipelineStage(f"segment the first {who} demonstration (at its calibrated eps)", args, seg / "segments.json")


def stages(out: Path, cfg: PipelineConfig) -> list[PipelineStage]:
    return retrain_stages(out, cfg) if cfg.retrain else pretrained_stages(out, cfg)


def pretrained_stages(out: Path, cfg: PipelineConfig) -> list[PipelineStage]:
    """Fresh held-out tasks, the shipped checkpoints: segment, compose, slide, and the picture of
    what the learner took from a demo. Data is generated at the ``quickstart`` preset (the
    ``default`` preset's 64x64 camera, which the checkpoints were trained on) whatever the
    preset's counts."""
    ck = shipped_checkpoints(cfg.checkpoints)
    d = out / "data"
    common = ["--seed", str(cfg.seed)]
    test, val = d / f"{cfg.suite}_test.h5", d / f"{cfg.suite}_val.h5"
    tasks = max(cfg.test_tasks, cfg.segmentation_tasks)
    phases = ["--demonstrator-phase", str(ck["demonstrator_phase"]), "--robot-phase", str(ck["robot_phase"])]
    workers = ["--workers", str(cfg.workers)]

    def generate(split: str, count: int, path: Path) -> list[str]:
        return ["generate", "compound", "--suite", cfg.suite, "--split", split, "--count", str(count),
                "--preset", "quickstart", *workers, "--out", str(path), *common]

    evaluate = ["evaluate", "compound", "--data", str(test), "--policy", str(ck["policy"]), *phases,
                "--methods", "composition,sliding-window", "--demo-embodiment", "robot", "--tasks",
                str(cfg.test_tasks), "--trials", str(cfg.trials), "--validation", str(val), "--windows", cfg.windows,
                "--validation-tasks", str(cfg.validation_tasks), *workers, "--preset", "default",
                "--out", str(out / "compound"), *common]
    seg_eval = ["evaluate", "segmentation", *phases, "--data", str(test), "--validation", str(val),
                "--preset", "default", "--out", str(out / "segmentation.json")]
    understood = out / "understood"
    picture = ["evaluate", "primitives", "--policy", str(ck["policy"]), "--suite", "pick-place", "--split", "test",
               "--tasks", str(cfg.understood_tasks), "--trials", "1", "--videos", str(understood / "videos"),
               "--video-tasks", str(cfg.understood_tasks), "--preset", "default", "--out",
               str(understood / "primitives.json"), *workers, *common]
    return [
        PipelineStage(f"generate {cfg.suite} validation demonstrations (validation textures)",
                      generate("validation", cfg.validation_tasks, val), val),
        PipelineStage(f"generate {cfg.suite} test demonstrations (held-out textures)",
                      generate("test", tasks, test), test),
        *(segment_stage(out, test, who, ck[f"{who}_phase"]) for who in ("demonstrator", "robot")),
        PipelineStage(f"score the segmentation of every held-out {cfg.suite} demonstration", seg_eval,
                      out / "segmentation.json"),
        PipelineStage("compose: one robot demonstration per task, new placements (Algorithm 1 vs the sliding "
                      "window, its length chosen on the validation tasks)", evaluate, out / "compound" / "results.json"),
        PipelineStage("what the learner took from a demo: held-out pick & place, the adapted heat maps",
                      picture, understood / "primitives.json"),
    ]


def retrain_stages(out: Path, cfg: PipelineConfig) -> list[PipelineStage]:
    """Everything from nothing at ``cfg.preset``: primitive data, phase predictors, DAML."""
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
        *(segment_stage(out, test, who, r / f"phase_{who}") for who in ("demonstrator", "robot")),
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
    todo = stages(out, cfg)  # before anything is written: missing shipped checkpoints are refused here
    out.mkdir(parents=True, exist_ok=True)
    if (out / "config.json").exists():  # a rerun resumes its own path only: never mix two runs' stages
        old = json.loads((out / "config.json").read_text())
        mine = {"retrain": cfg.retrain, "preset": cfg.preset}
        theirs = {"retrain": old.get("retrain", True), "preset": old.get("preset")}
        if mine != theirs:
            from ohil.errors import UserError

            raise UserError(
                f"{out} holds a quickstart run with {theirs}, not {mine}; pass another --out (or delete {out})"
            )
    from ohil.provenance import provenance

    save_json(out / "config.json", {**provenance(cfg.seed, cfg.preset), **dataclasses.asdict(cfg)})
    log = json.loads((out / "pipeline.json").read_text()) if (out / "pipeline.json").exists() else {"stages": {}}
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
    pictures = sorted((out / "understood" / "videos").glob("*_understood.png"))
    understood = "".join(
        f"<figure>{_img(p, out, 720)}<figcaption>{html.escape(p.stem)}</figcaption></figure>" for p in pictures
    )
    commands = "\n".join(
        f"<li><code>{html.escape(command_text(s))}</code> "
        f"({log['stages'].get(s.name, {}).get('seconds', 'reused')} s)</li>"
        for s in todo
    )
    choice = results.get("window_choice")
    window = (
        f"<p>The sliding window's length, {choice['chosen']} demo frames, was chosen on {choice['tasks']} validation "
        f"tasks (validation textures) from the lengths {html.escape(', '.join(choice['scores']))}.</p>"
        if choice
        else ""
    )
    if cfg.retrain:
        path_text = (
            "This run trained every model from nothing at this preset (<code>--retrain</code>): minutes of CPU "
            "training that show the pipeline working, not the method's numbers, which need the perceive-then-act "
            "body and the demo encoder (see the README)."
        )
    else:
        path_text = (
            "This run evaluated the small checkpoints shipped in <code>checkpoints/</code> (the demo encoder on the "
            "perceive-then-act body and the two calibrated phase predictors, trained on training-split data at the "
            "<code>default</code> preset; <code>checkpoints/README.md</code> names the command and revision of each) "
            "on freshly generated held-out tasks. <code>ohil quickstart --retrain</code> trains from nothing instead."
        )
    understood_block = (
        f"<h2>What the learner took from a demonstration</h2><p>Held-out pick &amp; place subtasks: the demo frames "
        f"the encoder reads, then the heat maps that the adapted perception gives on the rollout's first frame "
        f"(crosses: its estimates; circles: the truth, for scoring only).</p>{understood}"
        if pictures
        else ""
    )
    page = f"""<!doctype html>
<html><head><meta charset="utf-8"><title>ohil quickstart</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:2em auto}} table{{border-collapse:collapse}}
td,th{{border:1px solid #bbb;padding:4px 8px}} figure{{display:inline-block;margin:6px}} code{{font-size:85%}}</style>
</head><body>
<h1>ohil quickstart: {html.escape(cfg.suite)}, preset <code>{html.escape(cfg.preset)}</code></h1>
<p>One robot demonstration per held-out task (held-out textures), {results["trials_per_task"]} trials per task
from new placements of the same objects; revision <code>{html.escape(str(results.get("git_rev")))}</code>,
seed {results.get("seed")}. {path_text}</p>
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
{window}
<h2>Rollouts</h2>
{"".join(gif_blocks) or "<p>no rollout videos</p>"}
{understood_block}
<h2>Commands</h2>
<ol>{commands}</ol>
</body></html>
"""
    path = out / "report.html"
    atomic_write_text(path, page)
    return path
