"""The ``ohil`` command line. It parses arguments and calls library functions, nothing more."""

from __future__ import annotations

import contextlib
import dataclasses
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

from ohil.cli_options import config_options, fail, parse_int_list
from ohil.config import EMBODIMENTS, BCConfig, DAMLConfig, PhaseConfig

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="One-shot hierarchical imitation learning.",
)
bench_app = typer.Typer(no_args_is_help=True, help="Measure the benchmark's parts.")
app.add_typer(bench_app, name="bench")
generate_app = typer.Typer(no_args_is_help=True, help="Generate demonstration data (sharded, resumable).")
app.add_typer(generate_app, name="generate")
data_app = typer.Typer(no_args_is_help=True, help="Inspect and check data sets.")
app.add_typer(data_app, name="data")
train_app = typer.Typer(no_args_is_help=True, help="Train models (resumable; DDP under torchrun).")
app.add_typer(train_app, name="train")
evaluate_app = typer.Typer(no_args_is_help=True, help="Measure trained models.")
app.add_typer(evaluate_app, name="evaluate")
import_app = typer.Typer(no_args_is_help=True, help="Bring your own data: video folders, LeRobot v3 data sets.")
app.add_typer(import_app, name="import")
export_app = typer.Typer(no_args_is_help=True, help="Write our data in other formats (LeRobot v3).")
app.add_typer(export_app, name="export")

ImageSizeOption = Annotated[
    Optional[int],
    typer.Option(
        min=16,
        max=640,
        help="Square frames of this many pixels in place of the preset's (the same episodes, seed for seed: only "
        "the render differs).",
    ),
]
"""``ohil generate primitives | compound | scenes --image-size``."""


_fail = fail


@contextlib.contextmanager
def _user_errors(*also: type[BaseException]):
    """Errors a user can fix become one red line and exit status 2.

    Only :class:`ohil.errors.UserError` (``DataError`` and ``CheckpointError`` are ones) and
    the types in ``also`` (``TrainingDiverged`` for training): any other exception is a bug
    and keeps its traceback.
    """
    from ohil.errors import UserError

    try:
        yield
    except (UserError, *also) as err:
        if sys.stderr.isatty():
            typer.echo("", err=True)  # off the line of a progress bar that was running
        _fail(str(err))


def _threads(threads: int) -> None:
    """Set torch's CPU threads, refusing a count below one in one line."""
    import torch

    if threads < 1:
        _fail(f"--threads must be at least 1, got {threads}")
    torch.set_num_threads(threads)


@app.command()
def render(
    env: Annotated[str, typer.Option(help="Env name, e.g. order-fulfillment-2 (see `ohil envs`).")],
    out: Annotated[Path, typer.Option(help="Output file: .gif, .mp4 or .png (a strip of frames).")],
    embodiment: Annotated[str, typer.Option(help="robot or demonstrator.")] = "robot",
    seed: Annotated[int, typer.Option(min=0, help="Episode seed (task, placement and expert).")] = 0,
    size: Annotated[int, typer.Option(help="Square image size in pixels.")] = 128,
    split: Annotated[str, typer.Option(help="Texture split: train or test.")] = "train",
) -> None:
    """Render one scripted expert episode so a person can look at a task."""
    from ohil.data.inspect import render_expert_episode

    with _user_errors():
        info = render_expert_episode(env, embodiment, seed, out, size, split)
    typer.echo(
        f"{info['env']} ({info['embodiment']}, seed {seed}): {info['frames']} frames, "
        f"success={info['success']}, primitives at {info['boundaries']} -> {out}"
    )


@app.command()
def envs() -> None:
    """List the registered environments."""
    from ohil import sim

    for name in sim.ENVS:
        kind = "primitive" if name in sim.PRIMITIVE_ENVS else "compound"
        typer.echo(f"{name:22s} {kind}")


@app.command()
def quickstart(
    out: Annotated[Path, typer.Option(help="Output folder (data, runs, report.html).")] = Path("out/quickstart"),
    preset: Annotated[str, typer.Option(help="quickstart (the report's counts) or tiny (a smoke run).")] = (
        "quickstart"
    ),
    retrain: Annotated[
        bool,
        typer.Option(
            "--retrain",
            help="Train every model from nothing at the preset instead of evaluating the shipped checkpoints.",
        ),
    ] = False,
    checkpoints: Annotated[
        Optional[Path], typer.Option(help="Folder of the shipped checkpoints; default: the repository's.")
    ] = None,
    workers: Annotated[int, typer.Option(help="Processes for data generation and trials.")] = 2,
    seed: Annotated[int, typer.Option(min=0, help="Seed of data, training and trials.")] = 0,
) -> None:
    """The method on fresh held-out tasks: data, segmentation, composition vs the sliding window, HTML report.

    By default it evaluates the small checkpoints shipped in checkpoints/ (about 15 minutes on 2
    cores); --retrain trains them from nothing at the preset instead. A rerun skips every stage
    that is complete and resumes one that was interrupted.
    """
    from ohil.pipeline import PipelineConfig, run

    with _user_errors():
        cfg = PipelineConfig.for_preset(
            preset, workers=workers, seed=seed, retrain=retrain, checkpoints=str(checkpoints) if checkpoints else None
        )
        try:
            run(out, cfg, echo=typer.echo)
        except RuntimeError as err:
            _fail(str(err))


@bench_app.command("experts")
def bench_experts_cmd(
    out: Annotated[Path, typer.Option(help="JSON file to write.")] = Path("results/experts.json"),
    episodes: Annotated[int, typer.Option(help="Episodes per env, embodiment and texture split.")] = 50,
    seed: Annotated[int, typer.Option(min=0, help="First episode seed.")] = 0,
    workers: Annotated[int, typer.Option(help="Worker processes.")] = 1,
    env: Annotated[Optional[list[str]], typer.Option(help="Envs to run (repeatable); default all.")] = None,
) -> None:
    """Scripted experts' success rate and episode length (no rendering)."""
    from ohil import sim
    from ohil.config import save_json
    from ohil.experts.bench import bench_experts
    from ohil.provenance import provenance

    names = env or list(sim.ENVS)
    unknown = [n for n in names if n not in sim.ENVS]
    if unknown:
        _fail(f"unknown env(s) {unknown}; choose from {sorted(sim.ENVS)}")
    if episodes < 1:
        _fail("--episodes must be at least 1")
    origin = provenance(seed)  # before the run: the revision the numbers come from
    result = bench_experts(names, episodes, seed=seed, workers=workers)
    save_json(out, {**origin, **result})
    for r in result["rows"]:
        typer.echo(
            f"{r['env']:22s} {r['embodiment']:12s} {r['texture_split']:5s} "
            f"success {r['success_rate']:6.1%}  mean length {r['mean_length']:6.1f}"
        )
    typer.echo(f"wrote {out}")


def _run_generation(units, job, out: Path, preset: str, seed: int, workers: int, shard: int, num_shards: int):
    from ohil.config import save_json
    from ohil.data.generate import generate
    from ohil.provenance import provenance

    origin = provenance(seed, preset)

    def write_config():
        save_json(out.with_name(out.stem + ".config.json"), {**origin, "job": job, "units": len(units)})

    from ohil.data.generate import Interrupted

    try:
        summary = generate(
            units, job, out, origin, workers=workers, shard=shard, num_shards=num_shards, on_start=write_config
        )
    except Interrupted as err:  # typer turns a KeyboardInterrupt into exit 130 silently: say what was kept
        typer.secho(f"\n{err}", err=True, fg="yellow")
        raise typer.Exit(130) from err
    if summary.get("already_complete"):
        typer.echo(f"{out} is already complete (same configuration); nothing to do")
        return
    typer.echo(
        f"{summary['units_done_now']} units generated now ({summary['frames']} frames, "
        f"{summary['expert_failures']} expert failures discarded)"
    )
    if summary["merged"]:
        typer.echo(f"wrote {out}")
    else:
        typer.echo(f"shard {shard}/{num_shards} done; {out} is written once every shard has finished")


@generate_app.command("primitives")
def generate_primitives(
    out: Annotated[Path, typer.Option(help="HDF5 file to write.")],
    preset: Annotated[str, typer.Option(help="tiny, quickstart, default or paper.")] = "default",
    split: Annotated[
        str, typer.Option(help="train, validation (textures carved from training's) or test (held out).")
    ] = "train",
    seed: Annotated[int, typer.Option(min=0, help="Base seed of the data set.")] = 0,
    workers: Annotated[int, typer.Option(help="Worker processes on this machine.")] = 1,
    shard: Annotated[int, typer.Option(help="This shard's index (for cluster schedulers).")] = 0,
    num_shards: Annotated[int, typer.Option(help="Number of shards.")] = 1,
    perturb: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="DART: noise (action units) on the robot expert's executed reach actions; the recorded "
            "actions stay the expert's corrections. 0: none.",
        ),
    ] = 0.0,
    drop: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="Share of the robot's picks that drop their object once in the carry (the grip forced open), "
            "the expert waiting for it to come to rest and going back for it. 0: none.",
        ),
    ] = 0.0,
    drop_grip: Annotated[
        str,
        typer.Option(
            help="The fingers while the expert waits after a drop: open (they stay parted) or closed (they "
            "close again on nothing, as after a slip).",
        ),
    ] = "open",
    image_size: ImageSizeOption = None,
) -> None:
    """Primitive demonstrations: K by the robot and K by the demonstrator per subtask."""
    from ohil.config import get_preset, to_dict
    from ohil.data.generate import Job, primitive_units
    from ohil.experts import DROP_GRIPS

    if split not in ("train", "validation", "test"):
        _fail(f"--split must be train, validation or test, got {split!r}")
    with _user_errors():
        p = get_preset(preset)
        if image_size is not None:
            p.env.image_size = (image_size, image_size)
        if drop_grip not in DROP_GRIPS:
            _fail(f"--drop-grip must be one of {', '.join(DROP_GRIPS)}, got {drop_grip!r}")
        job = Job("primitives", to_dict(p.env), p.data.demos_per_subtask, split, perturb, drop, drop_grip)
        _run_generation(primitive_units(p, split, seed), job, out, preset, seed, workers, shard, num_shards)


@generate_app.command("compound")
def generate_compound(
    suite: Annotated[str, typer.Option(help="order-fulfillment-1/2/3, serving-same or serving-different.")],
    out: Annotated[Path, typer.Option(help="HDF5 file to write.")],
    count: Annotated[Optional[int], typer.Option(help="Tasks; default: the preset's compound_tasks.")] = None,
    preset: Annotated[str, typer.Option(help="Preset (image size and count).")] = "default",
    split: Annotated[str, typer.Option(help="validation (validation textures) or test (held out).")] = "test",
    seed: Annotated[int, typer.Option(min=0, help="Base seed.")] = 0,
    workers: Annotated[int, typer.Option(help="Worker processes.")] = 1,
    shard: Annotated[int, typer.Option(help="This shard's index.")] = 0,
    num_shards: Annotated[int, typer.Option(help="Number of shards.")] = 1,
    image_size: ImageSizeOption = None,
) -> None:
    """Compound demonstrations for evaluation: one continuous episode per embodiment per task.
    Rendered larger than the phase predictors' input (--image-size), they are area-resized
    for them (render once and resize)."""
    from ohil import sim
    from ohil.config import get_preset, to_dict
    from ohil.data.generate import Job, compound_units

    if suite not in sim.COMPOUND_ENVS:
        _fail(f"unknown compound suite {suite!r}; choose from {list(sim.COMPOUND_ENVS)}")
    if split not in ("validation", "test"):
        _fail(f"--split must be validation or test, got {split!r}")
    with _user_errors():
        p = get_preset(preset)
        n = count if count is not None else p.data.compound_tasks
        if n < 1:
            _fail("--count must be at least 1")
        if image_size is not None:
            p.env.image_size = (image_size, image_size)
        job = Job("compound", to_dict(p.env), 1, split)
        _run_generation(compound_units(suite, n, split, seed), job, out, preset, seed, workers, shard, num_shards)


@generate_app.command("scenes")
def generate_scenes(
    out: Annotated[Path, typer.Option(help="HDF5 file to write.")],
    scenes: Annotated[int, typer.Option(min=1, help="Scenes in all shards.")] = 6000,
    preset: Annotated[str, typer.Option(help="Preset whose camera and image size render the scenes.")] = "default",
    split: Annotated[str, typer.Option(help="train, validation or test textures.")] = "train",
    seed: Annotated[int, typer.Option(min=0, help="Base seed.")] = 0,
    workers: Annotated[int, typer.Option(help="Worker processes on this machine.")] = 1,
    shard: Annotated[int, typer.Option(help="This shard's index (for cluster schedulers).")] = 0,
    num_shards: Annotated[int, typer.Option(help="Number of shards.")] = 1,
    image_size: ImageSizeOption = None,
    layout: Annotated[
        str,
        typer.Option(
            help="bin: pick & place scenes with a bin (`ohil train slot`); containers: push and pick & "
            "place scenes with two containers (`ohil train verifier`); pushes: frames from within scripted pushes, "
            "the pushed receptacle where it stands (`ohil train locator --point pushed`)."
        ),
    ] = "bin",
) -> None:
    """First frames of fresh scenes (no expert): with a bin and which of its spots hold objects,
    what `ohil train slot` trains a release-point body's slot head on; or with two containers and
    where both stand, what `ohil train verifier` trains the receptacle verifier on; or (--layout
    pushes) frames from within expert pushes, what `ohil train locator --point pushed` trains on."""
    from ohil.config import get_preset, to_dict
    from ohil.data.generate import Job
    from ohil.data.scenes import SCENES_PER_UNIT, scene_units

    if split not in ("train", "validation", "test"):
        _fail(f"--split must be train, validation or test, got {split!r}")
    with _user_errors():
        p = get_preset(preset)
        if image_size is not None:
            p.env.image_size = (image_size, image_size)
        job = Job("scenes", to_dict(p.env), SCENES_PER_UNIT, split)
        units = scene_units(scenes, split, seed, layout)
        _run_generation(units, job, out, preset, seed, workers, shard, num_shards)


@data_app.command("info")
def data_info(path: Annotated[Path, typer.Argument(help="A data set.")]) -> None:
    """Counts, sizes, lengths and splits."""
    import json

    from ohil.data.inspect import info
    from ohil.data.store import DataError

    try:
        typer.echo(json.dumps(info(path), indent=2))
    except DataError as err:
        _fail(str(err))


@data_app.command("validate")
def data_validate(path: Annotated[Path, typer.Argument(help="A data set.")]) -> None:
    """Run every check the loaders rely on; exit non-zero with the reason on a bad file."""
    from ohil.data.inspect import validate
    from ohil.data.store import DataError

    try:
        summary = validate(path)
    except DataError as err:
        _fail(str(err))
    typer.echo(
        f"{path}: ok ({summary['kind']}, {summary.get('demos', summary.get('tasks'))} entries, {summary['frames']} frames)"
    )


@data_app.command("show")
def data_show(
    path: Annotated[Path, typer.Argument(help="A data set.")],
    demo: Annotated[str, typer.Option(help="demo_000012, its number, or task_000003/robot.")],
    out: Annotated[Path, typer.Option(help=".gif, .mp4 or .png strip.")],
) -> None:
    """Write one demonstration with its phase drawn along the bottom."""
    from ohil.data.inspect import show

    with _user_errors():
        typer.echo(f"wrote {show(path, demo, out)}")


DataOption = Annotated[Path, typer.Option(help="Primitive data set (from `ohil generate primitives`).")]
RunOption = Annotated[Path, typer.Option(help="Run folder (checkpoints, logs, TensorBoard).")]
PresetOption = Annotated[str, typer.Option(help="Training settings: tiny, quickstart, default or paper.")]
StepsOption = Annotated[Optional[int], typer.Option(help="Override the preset's step count.")]
ResumeOption = Annotated[bool, typer.Option(help="Continue the run in --out from its last checkpoint.")]
MinutesOption = Annotated[Optional[float], typer.Option(help="Checkpoint and stop after this long.")]
SeedOption = Annotated[int, typer.Option(min=0, help="Seed of initialisation, batches and dropout.")]
ThreadsOption = Annotated[int, typer.Option(help="torch CPU threads.")]
LrOption = Annotated[float, typer.Option(min=0.0, help="Adam learning rate.")]
EvalEveryOption = Annotated[int, typer.Option(min=1, help="Validate and checkpoint every this many steps.")]
OptimiserStepsOption = Annotated[int, typer.Option(min=1, help="Optimiser steps.")]
DemoEmbodimentOption = Annotated[
    str, typer.Option(help="Whose one-shot demonstrations to adapt from: demonstrator (videos) or robot.")
]

PHASE_OPTIONS = tuple(f.name for f in dataclasses.fields(PhaseConfig) if f.name != "steps")
DAML_OPTIONS = tuple(f.name for f in dataclasses.fields(DAMLConfig) if f.name != "steps")
LSTM_OPTIONS = ("meta_batch", "frames", "lr", "eval_every", "shift", "pose_target", "pose_weight")
LSTM_OPTIONS += ("conv_strides", "standardize_actions")
BC_OPTIONS = tuple(f.name for f in dataclasses.fields(BCConfig) if f.name != "steps")
DAML_FLAGS = {
    "first_order": "--first-order/--second-order",
    "learn_alpha": "--learn-alpha/--fixed-alpha",
    "standardize_actions": "--standardize-actions/--raw-actions",
}


def _train(start, steps: int | None, threads: int, out: Path, report) -> None:
    """Run a training command: ``start()`` returns the loop's summary; ``report(summary)``
    says what it reached (the last validation numbers)."""
    from ohil.train.loop import TrainingDiverged

    if steps is not None and steps < 1:
        _fail(f"--steps must be at least 1, got {steps}")
    _threads(threads)
    with _user_errors(TrainingDiverged):
        summary = start()
    state = "finished" if summary["finished"] else "stopped by the time budget (rerun with --resume)"
    typer.echo(f"{state} at step {summary['steps']}; {report(summary)} -> {out}")


def _meta_report(summary: dict) -> str:
    last = summary["last"] or {}
    after, before = last.get("val_loss", float("nan")), last.get("val_bc_pre_adaptation", float("nan"))
    return f"validation BC after adaptation {after:.4f}, before {before:.4f}"


def _bc_report(summary: dict) -> str:
    return f"validation BC {(summary['last'] or {}).get('val_loss', float('nan')):.4f}"


@train_app.command("phase")
@config_options(PhaseConfig, PHASE_OPTIONS)
def train_phase(
    data: DataOption,
    embodiment: Annotated[str, typer.Option(help="demonstrator or robot: whose demos to learn from.")],
    out: RunOption,
    overrides: dict,
    preset: PresetOption = "default",
    steps: Annotated[Optional[int], typer.Option(help="Override the preset's step count (LSTM and heads).")] = None,
    calibrate: Annotated[
        Optional[list[Path]],
        typer.Option(help="Validation compound stores: choose eps on them and store it in the checkpoint."),
    ] = None,
    vgg16: Annotated[Optional[Path], typer.Option(help="Local VGG-16 state dict for the first conv layer.")] = None,
    resume: ResumeOption = False,
    max_minutes: MinutesOption = None,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
) -> None:
    """Train a phase predictor (conv + LSTM to the phase t/T), optionally calibrating its eps."""
    from ohil.train.phase import train_phase_run

    if embodiment not in EMBODIMENTS:
        _fail(f"--embodiment must be demonstrator or robot, got {embodiment!r}")

    def start() -> dict:
        overrides["steps"] = steps
        summary = train_phase_run(
            data, embodiment, out, preset, overrides, resume=resume, max_minutes=max_minutes, vgg16=vgg16, seed=seed
        )
        if calibrate and summary["stage"] == "predictor":  # also a run stopped by --max-minutes: its best.pt
            from ohil.evaluate.segmentation import calibrate_phase

            chosen = calibrate_phase(out, calibrate)
            typer.echo(
                f"calibrated on {chosen['videos']} validation videos: eps {chosen['eps']}, min tail {chosen['min_tail']} "
                f"(right count {chosen['right_count_share']:.0%}) -> {chosen['checkpoint']}"
            )
        return summary

    _train(start, steps, threads, out, lambda summary: f"best validation loss {summary['best_val_loss']:.5f}")


@train_app.command("daml")
@config_options(DAMLConfig, DAML_OPTIONS, DAML_FLAGS)
def train_daml(
    data: DataOption,
    out: RunOption,
    overrides: dict,
    demo_embodiment: DemoEmbodimentOption = "demonstrator",
    preset: PresetOption = "default",
    steps: StepsOption = None,
    resume: ResumeOption = False,
    max_minutes: MinutesOption = None,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
) -> None:
    """Meta-train the DAML one-shot imitator (theta and the learned loss psi)."""
    from ohil.train.daml import train_meta_run

    overrides["steps"] = steps
    _train(
        lambda: train_meta_run("daml", data, out, demo_embodiment, preset, overrides, resume, max_minutes, seed),
        steps, threads, out, _meta_report,
    )  # fmt: skip


@train_app.command("lstm")
@config_options(DAMLConfig, LSTM_OPTIONS, DAML_FLAGS)
def train_lstm(
    data: DataOption,
    out: RunOption,
    overrides: dict,
    demo_embodiment: DemoEmbodimentOption = "demonstrator",
    preset: Annotated[str, typer.Option(help="Same settings (steps, meta-batch, frames) as DAML's.")] = "default",
    steps: StepsOption = None,
    resume: ResumeOption = False,
    max_minutes: MinutesOption = None,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
) -> None:
    """Train the LSTM meta-learner baseline (Duan et al.): an LSTM reads the demo video."""
    from ohil.train.daml import train_meta_run

    overrides["steps"] = steps
    _train(
        lambda: train_meta_run("lstm", data, out, demo_embodiment, preset, overrides, resume, max_minutes, seed),
        steps, threads, out, _meta_report,
    )  # fmt: skip


@train_app.command("ensemble")
def train_ensemble(
    body: Annotated[Path, typer.Option(help="An `ohil train conditioned` (perception) run or checkpoint.")],
    controllers: Annotated[
        str,
        typer.Option(
            help="Comma-separated `ohil train oracle` or `train conditioned` checkpoints whose controllers act as "
            "one (the mean of their actions) in place of the body's own."
        ),
    ],
    out: Annotated[Path, typer.Option(help="The composed checkpoint (a .pt file).")],
) -> None:
    """Compose a perception body and several controllers into one checkpoint (no training)."""
    from ohil.train.perception import compose_ensemble

    with _user_errors():
        parts = compose_ensemble(body, controllers, out)
    n = len(parts["controllers"].get("ensemble", [parts["controllers"]]))
    typer.echo(f"{body} with the mean of {n} controller checkpoint(s) -> {out}")


@train_app.command("oracle")
@config_options(BCConfig, BC_OPTIONS)
def train_oracle(
    data: DataOption,
    out: RunOption,
    overrides: dict,
    preset: PresetOption = "default",
    steps: StepsOption = None,
    resume: ResumeOption = False,
    max_minutes: MinutesOption = None,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
    clock: Annotated[
        int,
        typer.Option(
            min=0,
            help="Feed the controller its grip clock (the commands in a row that kept the grip as it is), capped "
            "at this many steps: it tells the expert's grasp hold from the lift that follows (0: none).",
        ),
    ] = 0,
    chunk: Annotated[
        int,
        typer.Option(
            min=1,
            help="Actions the controller predicts per frame (action chunking; a rollout acts on the temporal "
            "ensemble of its recent chunks): it carries the robot through the expert's timed pauses (1: one).",
        ),
    ] = 1,
    release_point: Annotated[
        bool,
        typer.Option(
            help="Give the controller a pick's release point (the free spot of the receptacle, where the expert "
            "drops the object) in place of the receptacle's centre.",
        ),
    ] = False,
) -> None:
    """Ladder rung 1: behaviour cloning from privileged state (positions, which is the target)."""
    from ohil.train.bc import train_bc_run

    overrides["steps"] = steps
    options = {"clock": clock, "chunk": chunk, "release_point": release_point}
    _train(
        lambda: train_bc_run("oracle", data, out, preset, overrides, options, resume, max_minutes, seed),
        steps, threads, out, _bc_report,
    )  # fmt: skip


@train_app.command("conditioned")
@config_options(BCConfig, BC_OPTIONS)
def train_conditioned(
    data: DataOption,
    out: RunOption,
    overrides: dict,
    preset: PresetOption = "default",
    steps: StepsOption = None,
    body: Annotated[
        str,
        typer.Option(
            help="perception (heat maps and positions, then a controller: needs the data's privileged positions) "
            "or end-to-end (DAML's network told the descriptor: for data with no positions)."
        ),
    ] = "perception",
    controller: Annotated[
        Optional[Path],
        typer.Option(help="perception: an `ohil train oracle` run or checkpoint to start the controller from."),
    ] = None,
    controller_mode: Annotated[
        Optional[str],
        typer.Option(
            help="perception: frozen (the loaded controller as it is; the default with --controller), privileged "
            "(BC on true positions; the default without), estimates (BC on true positions and, from "
            "--controller-start on, on the perception's estimates) or errors (the --init perception frozen; BC on "
            "true positions and on true positions plus its errors on --error-data's frames)."
        ),
    ] = None,
    controller_start: Annotated[
        float, typer.Option(min=0.0, max=1.0, help="perception: share of the run before estimates mode uses estimates.")
    ] = 0.5,
    validation_data: Annotated[
        Optional[Path],
        typer.Option(help="perception: a store on the validation textures to validate and choose best.pt on."),
    ] = None,
    heatmap_weight: Annotated[
        float, typer.Option(min=0.0, help="perception: weight of the heat-map cross-entropy.")
    ] = 1.0,
    point_weight: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="perception: weight of the second look's point loss (smooth L1, image pixels, between each "
            "crop's expected position and the true point; 0: its cross-entropy alone).",
        ),
    ] = 0.0,
    refine_jitter: Annotated[
        float,
        typer.Option(
            min=0.0, help="perception: sd of the second look's crop-centre noise in training, in first-look pixels."
        ),
    ] = 1.0,
    refine_coords: Annotated[
        bool,
        typer.Option(
            help="perception: the second look reads its crop's coordinates (--no-refine-coords: zeros, so that "
            "it must find the point in what the crop shows)."
        ),
    ] = True,
    correction_keypoints: Annotated[
        bool,
        typer.Option(
            help="perception: the correction MLP reads every trunk channel's keypoint (--no-correction-keypoints: "
            "zeros, so that the arm elsewhere in the image cannot move the estimate)."
        ),
    ] = True,
    film: Annotated[
        bool,
        typer.Option(
            help="perception: the context also scales and shifts every trunk layer (FiLM, starting as the "
            "identity, so an --init run without it loads unchanged)."
        ),
    ] = False,
    relabel: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="perception: share of pick frames whose target (before the grasp) and receptacle (a "
            "container) are relabelled as another object or container of the scene, descriptor and position "
            "alike (needs a frozen controller).",
        ),
    ] = 0.0,
    relabel_push: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="perception: share of two-container push frames (before the container moves) relabelled as a "
            "push of the other container, its goal moved with it (needs a frozen controller).",
        ),
    ] = 0.0,
    table_state: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="perception: share of pick frames whose target rests on the table (or in the receptacle) whose "
            "robot state, as the perception reads it, is another frame's of the batch, so that the state alone "
            "cannot put the target in the hand (the controller reads the true state).",
        ),
    ] = 0.0,
    table_state_of: Annotated[
        str,
        typer.Option(help="perception: what --table-state takes from the other frame: state (hand and grip) or grip."),
    ] = "state",
    release_point: Annotated[
        bool,
        typer.Option(
            help="perception: estimate a pick's release point (the free spot of the receptacle) in place of the "
            "receptacle's centre, for a controller trained with `ohil train oracle --release-point`.",
        ),
    ] = False,
    slot_window: Annotated[
        int,
        typer.Option(
            min=0,
            help="perception, with --release-point: the slot head reads a k x k grid of the trunk's maps, "
            "detached, around where an object in each spot shows its middle (0: one sample at the spot).",
        ),
    ] = 0,
    slot_share: Annotated[
        float,
        typer.Option(
            min=0.0,
            max=1.0,
            help="perception, with --release-point: share of each batch drawn from bin picks before their grasp "
            "(the frames that train the slot head).",
        ),
    ] = 0.0,
    train_new: Annotated[
        bool,
        typer.Option(
            help="perception: train only the parts the --init checkpoint lacks (e.g. a slot look added with "
            "--slot-crop); the rest, and the frozen controller, stay as they are.",
        ),
    ] = False,
    keep: Annotated[
        str,
        typer.Option(
            help="perception: parts of the --init perception to keep as they are, comma-separated (e.g. "
            "slot_look,slot_look_head: a slot look trained on fresh scenes by `ohil train slot`, which the demos' "
            "few scenes would otherwise teach by heart).",
        ),
    ] = "",
    slot_crop: Annotated[
        int,
        typer.Option(
            min=0,
            help="perception, with --release-point: the slot head reads a crop this many image pixels each side "
            "of each spot, through convs of its own (0: the trunk's maps at the spot).",
        ),
    ] = 0,
    position_loss: Annotated[
        str, typer.Option(help="perception: mse or l1, the estimates' error in decimetres that trains them.")
    ] = "mse",
    filters: Annotated[int, typer.Option(min=1, help="perception: conv filters per layer.")] = 32,
    window: Annotated[
        int,
        typer.Option(min=0, help="perception: read each heat map within this many map pixels of its peak (0: all)."),
    ] = 0,
    init: Annotated[
        Optional[Path],
        typer.Option(
            help="perception: a run of this command to start both networks from (with --controller: the perception "
            "alone)."
        ),
    ] = None,
    colour_augment: Annotated[
        bool, typer.Option(help="perception: permute colour channels and scale brightness, descriptor alike.")
    ] = False,
    refine: Annotated[
        int,
        typer.Option(
            min=0,
            help="perception: a second look at a crop this many image pixels either side of each first "
            "estimate (0: none).",
        ),
    ] = 0,
    refine_points: Annotated[
        int,
        typer.Option(
            min=1,
            max=3,
            help="perception: heat maps with a second look, in order object, receptacle, goal (2: not the goal).",
        ),
    ] = 3,
    refine_scale: Annotated[
        int, typer.Option(min=1, help="perception: crop pixels per image pixel in the second look.")
    ] = 2,
    trunk_size: Annotated[
        Optional[int],
        typer.Option(
            min=16,
            help="perception: the first look reads the images area-resized to this square size (default: the "
            "data's own); with larger frames the second look crops real pixels.",
        ),
    ] = None,
    freeze_perception: Annotated[
        bool,
        typer.Option(
            help="perception: keep the --init perception as it is and train the controller alone (with "
            "--controller-mode privileged or estimates)."
        ),
    ] = False,
    error_data: Annotated[
        Optional[Path],
        typer.Option(
            help="perception, --controller-mode errors: a store on the validation textures whose frames the --init "
            "perception estimates; its errors, demo by demo, are added to the controller's true inputs."
        ),
    ] = None,
    goal_frames: Annotated[
        str,
        typer.Option(
            help="perception: push frames that train the goal: all, or still (before the receptacle moves: what a "
            "body that holds the goal reads)."
        ),
    ] = "all",
    push_share: Annotated[
        float,
        typer.Option(min=0.0, max=0.99, help="perception: share of each batch drawn from push frames (0: uniform)."),
    ] = 0.0,
    hold: Annotated[
        str,
        typer.Option(
            help="perception: estimates the body holds for the episode from its first frame, comma-separated: goal "
            "(a push's), receptacle (a pick's), or none."
        ),
    ] = "none",
    displaced_goal: Annotated[
        bool,
        typer.Option(
            help="perception: a container push's goal as the receptacle's estimate plus a learned offset, chosen "
            "by a goal-kind head (the bin's goal, a marker, stays the goal map's)."
        ),
    ] = False,
    conv_strides: Annotated[
        Optional[str], typer.Option(help="end-to-end: conv strides, one per layer, e.g. 2,2,1,1 (default: 2,2,1,1).")
    ] = None,
    entry: Annotated[
        str, typer.Option(help="end-to-end: where the descriptor enters: input (image channels) or film (first layer).")
    ] = "input",
    aux_weight: Annotated[
        Optional[float], typer.Option(min=0.0, help="end-to-end: weight of the auxiliary position loss (default 1).")
    ] = None,
    resume: ResumeOption = False,
    max_minutes: MinutesOption = None,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
) -> None:
    """Ladder rung 2, told the target's and receptacle's appearance: perceive then act (default), or end to end."""
    overrides["steps"] = steps
    if body not in ("perception", "end-to-end"):
        _fail(f"--body must be perception or end-to-end, got {body!r}")
    if entry not in ("input", "film"):
        _fail(f"--entry must be input or film, got {entry!r}")
    if body == "perception" and (conv_strides is not None or aux_weight is not None or entry != "input"):
        _fail("--conv-strides, --entry and --aux-weight set the end-to-end body: add --body end-to-end")
    if body == "perception":
        from ohil.train.perception import PerceptionOptions, train_perception_run

        with _user_errors():
            options = PerceptionOptions(
                controller=None if controller is None else str(controller), controller_mode=controller_mode,
                controller_start=controller_start,
                validation_data=None if validation_data is None else str(validation_data),
                heatmap_weight=heatmap_weight, filters=filters, window=window,
                init=None if init is None else str(init), colour_augment=colour_augment, refine=refine,
                refine_points=refine_points, goal_frames=goal_frames, push_share=push_share,
                hold=tuple(h for h in hold.split(",") if h and h != "none"), displaced_goal=displaced_goal,
                refine_scale=refine_scale, trunk_size=trunk_size,
                error_data=None if error_data is None else str(error_data), freeze_perception=freeze_perception,
                point_weight=point_weight, position_loss=position_loss, refine_jitter=refine_jitter,
                refine_coords=refine_coords, correction_keypoints=correction_keypoints, film=film,
                relabel=relabel, relabel_push=relabel_push, table_state=table_state, table_state_of=table_state_of,
                release_point=release_point, slot_crop=slot_crop, train_new=train_new,
                slot_share=slot_share, slot_window=slot_window, keep=tuple(k for k in keep.split(",") if k),
            )  # fmt: skip
        _train(
            lambda: train_perception_run(data, out, preset, overrides, options, resume, max_minutes, seed),
            steps, threads, out, _perception_report,
        )  # fmt: skip
        return
    model = {"strides": parse_int_list(conv_strides, "--conv-strides"), "entry": entry, "aux_weight": aux_weight}
    from ohil.train.bc import train_bc_run

    _train(
        lambda: train_bc_run("conditioned", data, out, preset, overrides, model, resume, max_minutes, seed),
        steps, threads, out, _bc_report,
    )  # fmt: skip


@train_app.command("slot")
def train_slot(
    body: Annotated[
        Path, typer.Option(help="A release-point perception body (`train conditioned --release-point`), kept frozen.")
    ],
    scenes: Annotated[Path, typer.Option(help="Training-texture scenes (`ohil generate scenes --split train`).")],
    out: RunOption,
    val_scenes: Annotated[
        Optional[Path],
        typer.Option(help="Validation-texture scenes that choose best.pt (default: the last tenth of --scenes)."),
    ] = None,
    crop: Annotated[
        int, typer.Option(min=2, help="The slot look's crop: image pixels each side of each spot's object middle.")
    ] = 10,
    steps: OptimiserStepsOption = 1500,
    batch_size: Annotated[int, typer.Option(min=1, help="Scenes per step (four spots each).")] = 256,
    lr: LrOption = 1e-3,
    eval_every: EvalEveryOption = 250,
    resume: ResumeOption = False,
    max_minutes: MinutesOption = None,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
) -> None:
    """A release-point body's slot head, trained on fresh scenes' first frames as a slot look beside the
    frozen body; writes the whole body with its new slot head (evaluate it as any perception run)."""
    from ohil.train.loop import LoopConfig
    from ohil.train.slot import SlotConfig
    from ohil.train.slot import train_slot as run

    cfg = SlotConfig(str(body), str(scenes), None if val_scenes is None else str(val_scenes), crop, batch_size)
    loop = LoopConfig.capped(steps, lr, eval_every, seed)
    _train(lambda: run(cfg, loop, out, resume, max_minutes), steps, threads, out, _slot_report)


def _slot_report(summary: dict) -> str:
    last = summary["last"] or {}
    return (
        f"validation: occupied spots missed {last.get('val_slot_missed', float('nan')):.3f}, "
        f"free spots called full {last.get('val_slot_called_full', float('nan')):.3f}"
    )


@train_app.command("verifier")
def train_verifier(
    body: Annotated[Path, typer.Option(help="A told perception body (`train conditioned`), kept frozen.")],
    scenes: Annotated[
        list[Path],
        typer.Option(
            help="Training-texture scene stores: two-container ones (`ohil generate scenes --layout containers`) "
            "for the receptacle, bin or two-container ones for the target; repeat it."
        ),
    ],
    out: RunOption,
    val_scenes: Annotated[
        Optional[list[Path]],
        typer.Option(help="Validation-texture scene stores that choose best.pt (default: the last tenth of --scenes)."),
    ] = None,
    point: Annotated[
        str,
        typer.Option(
            help="What it checks: receptacle (which container a push or a pick names) or target (which of a "
            "pick's objects; the target locator starts from its choice: the body needs one)."
        ),
    ] = "receptacle",
    crop: Annotated[
        Optional[int], typer.Option(min=2, help="Half width of its crop, image pixels (default: 16, a target's 10).")
    ] = None,
    beta: Annotated[float, typer.Option(min=0.0, help="Weight of the map's own logit beside the verifier's.")] = 2.0,
    candidates: Annotated[int, typer.Option(min=1, help="How many map peaks compete.")] = 3,
    steps: OptimiserStepsOption = 3000,
    batch_size: Annotated[int, typer.Option(min=1, help="Scenes per step.")] = 64,
    lr: LrOption = 1e-3,
    eval_every: EvalEveryOption = 500,
    resume: ResumeOption = False,
    max_minutes: MinutesOption = None,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
) -> None:
    """A perception body's receptacle verifier (or, --point target, its target verifier), trained on
    fresh scenes' first frames beside the frozen body; writes the whole body with its verifier
    (evaluate it as any perception run)."""
    from ohil.models.verifier import VerifierConfig
    from ohil.train.loop import LoopConfig
    from ohil.train.verifier import VerifierTrainConfig
    from ohil.train.verifier import train_verifier as run

    with _user_errors():
        cfg = VerifierTrainConfig(
            str(body), [str(s) for s in scenes], [str(s) for s in val_scenes] if val_scenes else None,
            VerifierConfig(crop=crop, candidates=candidates, beta=beta, point=point), batch_size,
        )  # fmt: skip
    loop = LoopConfig.capped(steps, lr, eval_every, seed)
    _train(lambda: run(cfg, loop, out, resume, max_minutes), steps, threads, out, _verifier_report)


def _verifier_report(summary: dict) -> str:
    last = summary["last"] or {}
    return (
        f"validation: the named one told apart at the true centres {last.get('val_true_right', float('nan')):.3f}; "
        f"first frames whose peak is the named one: map's own {last.get('val_map_right', float('nan')):.3f}, "
        f"verifier's choice {last.get('val_choice_right', float('nan')):.3f}"
    )


@train_app.command("locator")
def train_locator(
    body: Annotated[Path, typer.Option(help="A told perception body (`train conditioned`), kept frozen.")],
    scenes: Annotated[
        list[Path],
        typer.Option(help="Training-texture scene stores (`ohil generate scenes`, bin or containers); repeat it."),
    ],
    out: RunOption,
    val_scenes: Annotated[
        Optional[list[Path]],
        typer.Option(help="Validation-texture scene stores that choose best.pt (default: the last tenth of --scenes)."),
    ] = None,
    crop: Annotated[int, typer.Option(min=2, help="Half width of the locator's crop, image pixels.")] = 24,
    passes: Annotated[int, typer.Option(min=1, help="Looks at a first frame, each from the last one's answer.")] = 2,
    point: Annotated[
        str,
        typer.Option(
            help="What it finds: receptacle (a pick's receptacle, before its release rule), target (a pick's "
            "target object, held from the first frame until the fingers first close) or pushed (a push's "
            "receptacle, on every frame; train it on `ohil generate scenes --layout pushes`)."
        ),
    ] = "receptacle",
    steps: OptimiserStepsOption = 3000,
    batch_size: Annotated[int, typer.Option(min=1, help="Scenes per step.")] = 64,
    lr: LrOption = 1e-3,
    eval_every: EvalEveryOption = 500,
    resume: ResumeOption = False,
    max_minutes: MinutesOption = None,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
) -> None:
    """A perception body's locator of a pick's receptacle (or, --point target, its target), trained on
    fresh scenes' first frames beside the frozen body; writes the whole body with its locator (evaluate
    it as any perception run)."""
    from ohil.models.locator import LocatorConfig
    from ohil.train.locator import LocatorTrainConfig
    from ohil.train.locator import train_locator as run
    from ohil.train.loop import LoopConfig

    with _user_errors():
        cfg = LocatorTrainConfig(
            str(body), [str(s) for s in scenes], [str(s) for s in val_scenes] if val_scenes else None,
            LocatorConfig(crop=crop, side=_locator_side(crop), passes=passes, point=point), batch_size,
        )  # fmt: skip
    loop = LoopConfig.capped(steps, lr, eval_every, seed)
    _train(lambda: run(cfg, loop, out, resume, max_minutes), steps, threads, out, _locator_report)


def _locator_side(crop: int) -> int:
    """The locator's crop resampled to about one crop pixel an image pixel (a multiple of 8)."""
    return max(16, 8 * round(2 * crop / 8))


def _locator_report(summary: dict) -> str:
    last = summary["last"] or {}
    nan = float("nan")
    return (
        "validation, the point's median error from the body's own estimate on the validation frames, cm: "
        f"x {last.get('val_x_before_cm', nan):.2f} -> {last.get('val_x_after_cm', nan):.2f}, "
        f"y {last.get('val_y_before_cm', nan):.2f} -> {last.get('val_y_after_cm', nan):.2f} "
        f"(scenes whose estimate is near it: {last.get('val_near', nan):.3f})"
    )


@train_app.command("encoder")
@config_options(BCConfig, BC_OPTIONS)
def train_encoder(
    data: DataOption,
    out: RunOption,
    overrides: dict,
    preset: PresetOption = "default",
    steps: StepsOption = None,
    body: Annotated[
        Path, typer.Option(help="An `ohil train conditioned` (perception) checkpoint or run: the frozen body.")
    ] = Path("checkpoints/perception.pt"),
    embodiment: Annotated[
        str, typer.Option(help="Whose demos the encoder reads in training: robot, demonstrator or both.")
    ] = "both",
    frames: Annotated[int, typer.Option(min=1, help="Frames of the scored (other) demo per pair.")] = 8,
    descriptor_weight: Annotated[
        float, typer.Option(min=0.0, help="Weight of the context's error against the task descriptor (0: none).")
    ] = 1.0,
    demo_frames: Annotated[int, typer.Option(min=2, help="Frames the encoder reads from a demo.")] = 4,
    validation_data: Annotated[
        Optional[Path], typer.Option(help="A store on the validation textures to validate and choose best.pt on.")
    ] = None,
    pool: Annotated[
        str, typer.Option(help="attention, or lstm (an LSTM reads the frames in order: the paper's LSTM baseline).")
    ] = "attention",
    colour_maps: Annotated[
        int,
        typer.Option(
            min=0,
            help="encoder: attention maps per frame that read the colour under them, with a linear path to "
            "the context (0: none).",
        ),
    ] = 0,
    perception_weight: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="Weight of the body's perception loss on the other demo's frames (0: learn from the "
            "descriptor and the look alone, with no pass through the body: fast pre-training).",
        ),
    ] = 1.0,
    permute_colours: Annotated[
        bool,
        typer.Option(
            help="Pre-training only (--perception-weight 0): permute each pair's RGB channels in its demo frames "
            "and its descriptor alike (6x the training colours)."
        ),
    ] = False,
    init: Annotated[
        Optional[Path],
        typer.Option(
            help="An `ohil train encoder` run or checkpoint of the same learner and sizes to start from (e.g. one "
            "pre-trained with --perception-weight 0)."
        ),
    ] = None,
    look_weight: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="encoder: weight of the cross-entropy that teaches the first frame's first two colour maps "
            "to look at the target and the receptacle (needs --colour-maps 2 or more; 0: none).",
        ),
    ] = 0.0,
    learner: Annotated[
        str,
        typer.Option(
            help="encoder (a network reads the demo) or daml (an inner gradient step adapts a learned context: the "
            "paper's method on this body)."
        ),
    ] = "encoder",
    refine_steps: Annotated[
        int,
        typer.Option(
            min=0,
            help="encoder: gradient steps that refine the context on the demo's first frame when it adapts, so "
            "that the body's heat maps peak where the encoder looked (0: none).",
        ),
    ] = 20,
    body_lr_scale: Annotated[
        float,
        typer.Option(
            min=0.0,
            help="The body's perception learns too, at this share of the learning rate (0: the body stays "
            "frozen; the controller always does).",
        ),
    ] = 0.0,
    inner_steps: Annotated[int, typer.Option(min=1, help="daml: inner gradient steps.")] = 1,
    first_order: Annotated[bool, typer.Option(help="daml: drop the inner step's second derivatives.")] = False,
    resume: ResumeOption = False,
    max_minutes: MinutesOption = None,
    seed: SeedOption = 0,
    threads: ThreadsOption = 2,
) -> None:
    """One shot on perceive-then-act: from one demonstration, the body's context (an encoder, or DAML)."""
    from ohil.train.encoder import EncoderOptions, train_encoder_run

    overrides["steps"] = steps
    with _user_errors():
        options = EncoderOptions(
            str(body), embodiment, frames, descriptor_weight, demo_frames,
            None if validation_data is None else str(validation_data), pool, learner, inner_steps, first_order,
            colour_maps=colour_maps, look_weight=look_weight, perception_weight=perception_weight,
            init=None if init is None else str(init), permute_colours=permute_colours,
            body_lr_scale=body_lr_scale, refine_steps=refine_steps,
        )  # fmt: skip
    _train(
        lambda: train_encoder_run(data, out, preset, overrides, options, resume, max_minutes, seed),
        steps, threads, out, _encoder_report,
    )  # fmt: skip


def _encoder_report(summary: dict) -> str:
    last = summary["last"] or {}
    return (
        f"validation perception loss {last.get('val_perception_loss', float('nan')):.4f}, descriptor MSE "
        f"{last.get('val_descriptor_mse', float('nan')):.4f}, target x median "
        f"{last.get('val_object_x_median_cm', float('nan')):.2f} cm"
    )


def _perception_report(summary: dict) -> str:
    last = summary["last"] or {}
    cm = " / ".join(f"{last.get(f'val_object_{c}_median_cm', float('nan')):.2f}" for c in "xyz")
    return f"validation loss {last.get('val_loss', float('nan')):.4f}, target x / y / z median {cm} cm"


@app.command("segment")
def segment_cmd(
    source: Annotated[Path, typer.Argument(help="Compound store (.h5), video file or folder of frames.")],
    phase: Annotated[Path, typer.Option(help="Phase-predictor run folder or checkpoint.")],
    out: Annotated[Path, typer.Option(help="Output folder.")],
    eps: Annotated[
        Optional[float],
        typer.Option(help="Close a segment when the phase passes 1 - eps; default: the checkpoint's calibrated eps."),
    ] = None,
    demo: Annotated[Optional[str], typer.Option(help="In a store: task_000003/demonstrator.")] = None,
    min_tail: Annotated[
        Optional[int],
        typer.Option(help="A final tail shorter than this joins the last segment; default: the calibrated one."),
    ] = None,
) -> None:
    """Cut one video into primitives (Algorithm 1) and write segments, phase plot and strips."""
    from ohil.evaluate.segmentation import segment_to_dir

    if eps is not None and not 0 < eps < 1:
        _fail(f"--eps must be in (0, 1), got {eps}")
    if min_tail is not None and min_tail < 1:
        _fail(f"--min-tail must be at least 1 frame, got {min_tail}")

    with _user_errors():
        summary = segment_to_dir(source, phase, out, eps=eps, demo=demo, min_tail=min_tail)
    typer.echo(f"{len(summary['segments'])} segments {summary['segments']} (eps {summary['eps']}) -> {out}")


@evaluate_app.command("segmentation")
def evaluate_segmentation_cmd(
    demonstrator_phase: Annotated[Path, typer.Option(help="Demonstrator phase-predictor run.")],
    robot_phase: Annotated[Path, typer.Option(help="Robot phase-predictor run.")],
    data: Annotated[list[Path], typer.Option(help="Held-out compound data (repeat per suite).")],
    validation: Annotated[list[Path], typer.Option(help="Validation compound data (for eps).")],
    out: Annotated[Path, typer.Option(help="JSON file to write.")] = Path("results/segmentation.json"),
    primitives: Annotated[Optional[Path], typer.Option(help="Held-out primitive data (phase MSE).")] = None,
    preset: Annotated[str, typer.Option(help="Preset the models were trained at (recorded).")] = "default",
    threads: Annotated[int, typer.Option(help="torch CPU threads.")] = 2,
) -> None:
    """Segmentation quality on held-out compound videos, against a time-only baseline."""

    from ohil.config import save_json
    from ohil.evaluate.segmentation import evaluate_segmentation
    from ohil.provenance import provenance

    _threads(threads)
    origin = provenance(None, preset)
    with _user_errors():
        result = evaluate_segmentation(
            {"demonstrator": demonstrator_phase, "robot": robot_phase}, data, validation, primitives
        )
    save_json(out, {**origin, **result})
    for emb, row in result["embodiments"].items():
        for suite, s in row["suites"].items():
            a, b, c = s["learned"], s["time_only_baseline"], s["uvd_baseline"]
            err = a["mean_boundary_error_frames"]
            typer.echo(
                f"{emb:12s} {suite:20s} right count {a['right_count_share']:5.0%} (eps {a['eps']}; time only "
                f"{b['right_count_share']:4.0%}, UVD-style {c['right_count_share']:4.0%}), mean boundary error "
                f"{'-' if err is None else f'{err:.2f}'} frames"
            )
    typer.echo(f"wrote {out}")


@evaluate_app.command("primitives")
def evaluate_primitives_cmd(
    policy: Annotated[Path, typer.Option(help="DAML run folder or checkpoint.")],
    suite: Annotated[str, typer.Option(help="pick-place or push.")] = "pick-place",
    split: Annotated[
        str, typer.Option(help="Texture split of the subtasks: test (held out), validation or train.")
    ] = "test",
    tasks: Annotated[int, typer.Option(min=1, help="Held-out subtasks.")] = 10,
    trials: Annotated[int, typer.Option(min=1, help="Rollouts per subtask, each from a new placement.")] = 3,
    out: Annotated[Path, typer.Option(help="JSON file to write.")] = Path("results/primitives.json"),
    videos: Annotated[
        Optional[Path], typer.Option(help="Folder for rollout GIFs (of the first --video-tasks tasks).")
    ] = None,
    video_tasks: Annotated[
        int, typer.Option(min=0, help="Tasks with GIFs (and, for a perception, heat-map GIFs).")
    ] = 2,
    preset: Annotated[str, typer.Option(help="Preset the policy was trained at (recorded).")] = "default",
    seed: Annotated[int, typer.Option(min=0, help="Seed of the evaluation subtasks.")] = 0,
    threads: Annotated[int, typer.Option(help="torch CPU threads (with --workers 1).")] = 2,
    workers: Annotated[int, typer.Option(min=1, help="Processes the subtasks are spread over (one thread each).")] = 1,
    hold: Annotated[
        Optional[str],
        typer.Option(
            help="A perception body's estimates held for the episode from its first frame, comma-separated: "
            "goal (a push's), receptacle (a pick's), or none; default: the checkpoint's own."
        ),
    ] = None,
    hold_frames: Annotated[
        Optional[int],
        typer.Option(
            min=1,
            help="A perception body's held estimates are the median of the episode's first this-many frames' "
            "(1: the first frame's); default: the checkpoint's own.",
        ),
    ] = None,
    track: Annotated[
        Optional[float],
        typer.Option(
            min=0.0,
            help="A perception body follows its target and receptacle from frame to frame: each second look "
            "centred by a Gaussian prior of this many image pixels around the last frame's point (0: off); "
            "default: the checkpoint's own.",
        ),
    ] = None,
    push_margin: Annotated[
        Optional[float],
        typer.Option(
            min=0.0,
            help="A perception body aims a push this many cm past its estimated goal, along the push (its "
            "controllers stop where the receptacle's estimate meets the goal); default: the checkpoint's own.",
        ),
    ] = None,
    verify: Annotated[
        Optional[bool],
        typer.Option(
            "--verify/--no-verify",
            help="A perception body with a receptacle verifier (`ohil train verifier`) uses it, or not; default: "
            "the checkpoint's own.",
        ),
    ] = None,
    locate: Annotated[
        Optional[bool],
        typer.Option(
            "--locate/--no-locate",
            help="A perception body with locators (`ohil train locator`) uses them, or not; default: "
            "the checkpoint's own.",
        ),
    ] = None,
    locate_push: Annotated[
        Optional[bool],
        typer.Option(
            "--locate-push/--no-locate-push",
            help="A body locates a push's receptacle, on every frame: with its push locator (`ohil train locator "
            "--point pushed`), else its pick's receptacle locator (default: the checkpoint's own; a push "
            "locator's is on).",
        ),
    ] = None,
    locate_every: Annotated[
        Optional[int],
        typer.Option(
            min=1,
            help="A push's receptacle is located on every N-th frame (the first, then every N-th), the frames "
            "between moved by the last located offset (default: the checkpoint's own, 1).",
        ),
    ] = None,
    settle_steps: Annotated[
        int,
        typer.Option(
            min=0,
            help="Steps a success must hold: the policy acts on after the primitive first counts as done, and "
            "the trial succeeds only if it still is (an object left on a rim falls out).",
        ),
    ] = 25,
    controller: Annotated[
        Optional[Path],
        typer.Option(
            help="An `ohil train oracle` run or checkpoint whose controller acts in place of a perception body's "
            "own (recorded): one perception scored with several controllers, no training."
        ),
    ] = None,
) -> None:
    """One-shot primitive success: adapted from a demonstrator video, a robot demo, or not at all."""

    from ohil.config import save_json
    from ohil.evaluate.primitives import evaluate_primitives
    from ohil.provenance import provenance

    if suite not in ("pick-place", "push"):
        _fail(f"--suite must be pick-place or push, got {suite!r}")
    if split not in ("train", "validation", "test") or tasks < 1 or trials < 1:
        _fail("--split must be train, validation or test; --tasks and --trials at least 1")
    _threads(threads)
    origin = provenance(seed, preset)
    with _user_errors():
        result = evaluate_primitives(
            policy,
            suite,
            tasks,
            trials,
            seed=seed,
            videos=video_tasks,
            video_dir=videos,
            split=split,
            workers=workers,
            hold=None if hold is None else [h for h in hold.split(",") if h and h != "none"],
            track=track,
            settle=settle_steps,
            controller=controller,
            hold_frames=hold_frames,
            push_margin=push_margin,
            verify=verify,
            locate=locate,
            locate_push=locate_push,
            locate_every=locate_every,
        )
    save_json(out, {**origin, **result})
    for row in result["rows"].values():
        if row.get("trials"):
            lo, hi = row["wilson_95"]
            typer.echo(
                f"adapted from {row['adapted_from']:12s} {row['success_rate']:6.1%} [{lo:.2f}, {hi:.2f}] "
                f"of {row['trials']}; failures {row['failures']}"
            )
    typer.echo(f"wrote {out}")


@evaluate_app.command("adaptation")
def evaluate_adaptation_cmd(
    policy: Annotated[list[Path], typer.Option(help="DAML run folder or checkpoint (repeat for several).")],
    out: Annotated[Path, typer.Option(help="JSON file to write (a .md table goes beside it).")],
    suite: Annotated[str, typer.Option(help="pick-place or push.")] = "pick-place",
    split: Annotated[str, typer.Option(help="Texture split of the subtasks: test (held out) or train.")] = "test",
    tasks: Annotated[int, typer.Option(min=1, help="Held-out subtasks (two expert demos each).")] = 6,
    steps: Annotated[str, typer.Option(help="Comma-separated inner-step counts to try.")] = "1,5,20",
    preset: Annotated[str, typer.Option(help="Preset the policies were trained at (recorded).")] = "default",
    seed: Annotated[int, typer.Option(min=0, help="Seed of the subtasks.")] = 0,
    threads: Annotated[int, typer.Option(help="torch CPU threads.")] = 2,
) -> None:
    """What adaptation can carry: open-loop error after adapting on the scored demo itself or another."""

    from ohil.config import atomic_write_text, save_json
    from ohil.evaluate.adaptation import adaptation_capacity, markdown_table
    from ohil.provenance import provenance

    if suite not in ("pick-place", "push") or split not in ("train", "test") or tasks < 1:
        _fail("--suite must be pick-place or push, --split train or test, --tasks at least 1")
    grid = parse_int_list(steps, "--steps")
    if not grid or min(grid) < 0:
        _fail(f"--steps takes non-negative integers such as 1,5,20, got {steps!r}")
    _threads(threads)
    origin = provenance(seed, preset)
    with _user_errors():
        results = [adaptation_capacity(p, suite, tasks, grid, seed, split) for p in policy]
    save_json(out, {**origin, "policies": results})
    table = markdown_table(results)
    atomic_write_text(
        out.with_suffix(".md"), table + f"\nWritten by `{origin['command']}` (revision {origin['git_rev']}).\n"
    )
    typer.echo(table + f"wrote {out} and {out.with_suffix('.md')}")


@evaluate_app.command("compound")
def evaluate_compound_cmd(
    data: Annotated[Path, typer.Option(help="Held-out compound store of one suite.")],
    demonstrator_phase: Annotated[Path, typer.Option(help="Demonstrator phase-predictor run.")],
    robot_phase: Annotated[Path, typer.Option(help="Robot phase-predictor run.")],
    out: Annotated[Path, typer.Option(help="Output folder (results.json, table.md, videos, plots).")],
    policy: Annotated[
        Optional[Path],
        typer.Option(help="The one-shot learner's run or checkpoint (DAML or another): composition, sliding-window."),
    ] = None,
    methods: Annotated[
        str,
        typer.Option(
            help="Comma-separated: composition, sliding-window, lstm, told (the composition told each primitive's "
            "task: an upper bound)."
        ),
    ] = "composition,sliding-window",
    lstm_policy: Annotated[Optional[Path], typer.Option(help="LSTM baseline run (for --methods lstm).")] = None,
    told_policy: Annotated[
        Optional[Path], typer.Option(help="A told learner, `ohil train conditioned` (for --methods told).")
    ] = None,
    demo_embodiment: DemoEmbodimentOption = "demonstrator",
    tasks: Annotated[int, typer.Option(min=1, help="Tasks (one demonstration each).")] = 10,
    trials: Annotated[int, typer.Option(min=1, help="Trials per task from new placements.")] = 3,
    eps: Annotated[
        Optional[float],
        typer.Option(help="Phase threshold 1 - eps for both predictors; default: each checkpoint's calibrated eps."),
    ] = None,
    budget_multiple: Annotated[
        float, typer.Option(min=0.1, help="Step budget per segment: this x predicted length x speed ratio.")
    ] = 3.0,
    push_margin: Annotated[
        Optional[float],
        typer.Option(
            min=0.0,
            help="A perception body aims a container push this many cm past its estimated goal (as `evaluate "
            "primitives --push-margin`); default: each learner's own.",
        ),
    ] = None,
    window: Annotated[int, typer.Option(help="Sliding-window length, unless --validation chooses it.")] = 20,
    validation: Annotated[
        Optional[Path], typer.Option(help="Validation compound store (validation textures): choose the window on it.")
    ] = None,
    windows: Annotated[str, typer.Option(help="Window lengths to try on --validation.")] = "10,20,30,45,60",
    validation_tasks: Annotated[int, typer.Option(min=1, help="Validation tasks per window length.")] = 10,
    workers: Annotated[int, typer.Option(help="Trials in parallel processes.")] = 1,
    preset: Annotated[str, typer.Option(help="Preset the models were trained at (recorded).")] = "default",
    seed: Annotated[int, typer.Option(min=0, help="Seed of the trial placements.")] = 0,
    threads: Annotated[int, typer.Option(help="torch CPU threads (per worker: 1).")] = 2,
) -> None:
    """Compound tasks from one demonstration: Algorithm 1 against the paper's baselines."""
    from ohil.evaluate.compound import METHODS, ModelPaths, Settings, run_evaluation
    from ohil.provenance import provenance

    chosen = [m.strip() for m in methods.split(",") if m.strip()]
    unknown = [m for m in chosen if m not in METHODS]
    if unknown:
        _fail(f"unknown method(s) {unknown}; choose from {list(METHODS)}")
    if demo_embodiment not in EMBODIMENTS:
        _fail(f"--demo-embodiment must be robot or demonstrator, got {demo_embodiment!r}")
    if workers < 1:
        _fail("--workers must be at least 1")
    if eps is not None and not 0 < eps < 1:
        _fail(f"--eps must be in (0, 1), got {eps}")
    grid = parse_int_list(windows, "--windows")
    origin = provenance(seed, preset)
    models = ModelPaths(
        str(policy) if policy else None, str(demonstrator_phase), str(robot_phase),
        str(lstm_policy) if lstm_policy else None,
        str(told_policy) if told_policy else None,
    )  # fmt: skip
    settings = Settings(demo_embodiment, eps, window, seed, budget_multiple, push_margin)
    with _user_errors():
        result = run_evaluation(
            data,
            chosen,
            models,
            settings,
            out,
            origin,
            tasks,
            trials,
            validation,
            grid,
            validation_tasks,
            workers,
            threads,
        )
    if result["window_choice"]:
        choice = result["window_choice"]
        typer.echo(f"sliding window: chose {choice['chosen']} frames on {validation} ({choice['scores']})")
    for m, row in result["methods"].items():
        lo, hi = row["wilson_95"]
        typer.echo(
            f"{result['suite']} {m:15s} {row['success_rate']:6.1%} [{lo:.2f}, {hi:.2f}] failures {row['failures']}"
        )
    typer.echo(f"wrote {out / 'results.json'} and {out / 'table.md'}")


@evaluate_app.command("compound-gifs")
def evaluate_compound_gifs_cmd(
    out: Annotated[
        Path,
        typer.Option(
            help="The --out folder of an `ohil evaluate compound` run: the GIFs go in its videos/, "
            "showcase.json beside its results.json."
        ),
    ],
) -> None:
    """GIFs of each method's first success and first failure in an existing compound evaluation:
    those trials are replayed (each must reproduce its record)."""
    from ohil.config import save_json
    from ohil.evaluate.compound import replay_showcase
    from ohil.provenance import provenance

    with _user_errors():
        shown, evaluation = replay_showcase(out)
    record = {
        **provenance(evaluation.get("seed"), evaluation.get("preset")),
        "results": str(out / "results.json"),
        "evaluation_git_rev": evaluation.get("git_rev"),
        "showcase": shown,
    }
    save_json(out / "showcase.json", record)
    for e in shown:
        tried = ", ".join(
            f"{r['task']} trial {r['trial']} {'matched' if r['matched'] else 'differed'}" for r in e["replays"]
        )
        typer.echo(f"{e['method']} {e['kind']}: {e['gif'] or 'none'} ({tried or 'no such trial'})")
    typer.echo(f"wrote {out / 'showcase.json'}")


@evaluate_app.command("table")
def evaluate_table_cmd(
    results: Annotated[
        list[Path], typer.Argument(help="results.json of `ohil evaluate compound`, or JSON of `... primitives`.")
    ],
    out: Annotated[Path, typer.Option(help="Markdown file to write.")],
) -> None:
    """A paper-style markdown table (Wilson intervals) from several evaluations of one kind."""
    from ohil.config import atomic_write_text
    from ohil.evaluate import compound, primitives
    from ohil.evaluate.tables import load_evaluations

    with _user_errors():
        kind, loaded = load_evaluations(results)
    text = compound.markdown_table(loaded) if kind == "compound" else primitives.markdown_table(loaded)
    revs = sorted({str(r.get("git_rev")) for r in loaded})
    text += f"\nWritten by `ohil evaluate table` from {', '.join(str(p) for p in results)} (revisions {revs}).\n"
    atomic_write_text(out, text)
    typer.echo(text)


def _image_size(text: str) -> tuple[int, int]:
    try:
        parts = [int(v) for v in text.lower().split("x")]
    except ValueError:
        parts = []
    if len(parts) not in (1, 2) or min(parts) < 8:
        _fail(f"--image-size must be N or HxW with sides of at least 8, got {text!r}")
    return (parts[0], parts[-1])


def _run_import(out: Path, seed: int, run) -> None:
    """``run(origin) -> summary`` with one-line errors, then the summary and its config file."""
    from ohil.config import save_json
    from ohil.provenance import provenance

    if out.is_dir():
        _fail(f"{out}: a folder; --out names the .h5 file to write (e.g. {out}/demos.h5)")
    origin = provenance(seed, None)
    with _user_errors():
        summary = run(origin)
    save_json(out.with_name(out.stem + ".config.json"), {**origin, "summary": summary})
    for item in summary.get("skipped", []):
        typer.secho(f"skipped {item['path']}: {item['reason']}", err=True, fg="yellow")
    skipped = len(summary.get("skipped", []))
    typer.echo(
        f"wrote {out}: {summary['demos']} demos of {summary['subtasks']} subtasks ({summary['valid_subtasks']} "
        f"held out for validation), {summary['frames']} frames" + (f"; {skipped} skipped" if skipped else "")
    )


@import_app.command("videos")
def import_videos_cmd(
    root: Annotated[Path, typer.Argument(help="DIR/<subtask>/<demo>.mp4 (or a <demo>/ folder of frames).")],
    out: Annotated[Path, typer.Option(help="Primitive data set to write (.h5).")],
    embodiment: Annotated[str, typer.Option(help="Who is in the videos (videos have no actions).")] = "demonstrator",
    image_size: Annotated[str, typer.Option(help="Model input, N or HxW (centre crop, then area resize).")] = "64",
    valid_fraction: Annotated[float, typer.Option(help="Share of subtasks held out for validation.")] = 0.1,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the validation split.")] = 0,
) -> None:
    """Import a folder of primitive demonstration videos as a data set (phase labels t/T)."""
    from ohil.data.video_import import import_videos

    size = _image_size(image_size)
    _run_import(out, seed, lambda origin: import_videos(root, out, embodiment, size, valid_fraction, seed, origin))


@import_app.command("lerobot")
def import_lerobot_cmd(
    root: Annotated[Path, typer.Argument(help="A local LeRobot v3 data set folder (with meta/info.json).")],
    out: Annotated[Path, typer.Option(help="Primitive data set to write (.h5).")],
    image_size: Annotated[str, typer.Option(help="Model input, N or HxW (centre crop, then area resize).")] = "64",
    camera: Annotated[Optional[str], typer.Option(help="Video feature to read (default: the first).")] = None,
    embodiment: Annotated[
        Optional[str], typer.Option(help="robot or demonstrator (default: robot when actions exist).")
    ] = None,
    valid_fraction: Annotated[
        float,
        typer.Option(help="Share of subtasks held out for validation (only subtasks with >= 2 demos are; 0: none)."),
    ] = 0.1,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the validation split.")] = 0,
    primitive: Annotated[
        Optional[list[str]],
        typer.Option(
            help='"TASK STRING=KIND" (repeatable): the primitive kind of a task string (pick-place or push); '
            "without it the kind is the string's first word if that is a kind, else unknown."
        ),
    ] = None,
) -> None:
    """Import a LeRobot v3 data set, cut at its per-frame subtask_index, as primitive demos."""
    from ohil.data.lerobot_read import import_lerobot

    if embodiment not in (None, "robot", "demonstrator"):
        _fail(f"--embodiment must be robot or demonstrator, got {embodiment!r}")
    mapping = {}
    for item in primitive or []:
        task, sep, kind = item.rpartition("=")
        if not sep or not task.strip():
            _fail(f'--primitive takes "TASK STRING=KIND", got {item!r}')
        mapping[task.strip()] = kind.strip()
    size = _image_size(image_size)
    _run_import(
        out,
        seed,
        lambda origin: import_lerobot(
            root, out, size, camera, embodiment, valid_fraction, seed, origin, primitives=mapping
        ),
    )


@export_app.command("lerobot")
def export_lerobot_cmd(
    path: Annotated[Path, typer.Argument(help="Our primitive or compound data set (.h5).")],
    out: Annotated[Path, typer.Option(help="LeRobot data-set folder to create (must not exist).")],
    embodiment: Annotated[str, typer.Option(help="Export the robot's demos or the demonstrator's.")] = "robot",
    fps: Annotated[
        Optional[int],
        typer.Option(help="Frame rate (default: an imported store's source fps, else the simulator's control rate)."),
    ] = None,
    crf: Annotated[int, typer.Option(help="H.264 quality (0 best, 51 worst).")] = 10,
    pix_fmt: Annotated[
        str,
        typer.Option(
            help="yuv420p (plays everywhere; half-resolution chroma loses ~5/255 per pixel at small frames) or "
            "yuv444p (full chroma; larger files, not every player decodes it: results/video_export.json)."
        ),
    ] = "yuv420p",
) -> None:
    """Write a data set as LeRobot v3.0 (parquet + mp4, per-frame subtask_index)."""
    from ohil.data.lerobot_write import export_lerobot

    if fps is not None and fps < 1:
        _fail(f"--fps must be at least 1, got {fps}")
    if not 0 <= crf <= 51:
        _fail(f"--crf must be in [0, 51] (H.264 quality), got {crf}")

    with _user_errors():
        summary = export_lerobot(path, out, embodiment, fps, crf, pix_fmt)
    typer.echo(
        f"wrote {out}: {summary['episodes']} episodes, {summary['frames']} frames, {summary['tasks']} tasks, "
        f"{summary['subtasks']} subtasks at {summary['fps']} fps"
    )


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)
    except PermissionError as err:
        # Every command writes somewhere the user chose (--out, a run folder, results/).
        where = err.filename or "its output"
        typer.secho(
            f"error: cannot write {where}: permission denied; choose an output path you can write to",
            err=True,
            fg="red",
        )
        sys.exit(2)


if __name__ == "__main__":
    main()
