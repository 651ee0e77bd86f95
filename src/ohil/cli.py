"""The ``ohil`` command line. It parses arguments and calls library functions, nothing more."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Optional

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="One-shot hierarchical imitation learning.")
bench_app = typer.Typer(no_args_is_help=True, help="Measure the benchmark's parts.")
app.add_typer(bench_app, name="bench")


def _fail(message: str) -> None:
    typer.secho(f"error: {message}", err=True, fg="red")
    raise typer.Exit(2)


def _render_episode(env_name: str, embodiment: str, seed: int, out: Path, size: int, split: str) -> dict:
    from ohil import sim
    from ohil.experts import run_expert
    from ohil.video import write_frames

    env = sim.make(env_name, embodiment=embodiment, image_size=(size, size), texture_split=split)
    try:
        ep = run_expert(env, seed=seed)
    finally:
        env.close()
    write_frames(out, ep.images)
    return {
        "env": env_name,
        "embodiment": embodiment,
        "seed": seed,
        "success": ep.success,
        "frames": len(ep.images),
        "boundaries": ep.boundaries,
        "out": str(out),
    }


@app.command()
def render(
    env: Annotated[str, typer.Option(help="Env name, e.g. order-fulfillment-2 (see `ohil envs`).")],
    out: Annotated[Path, typer.Option(help="Output file: .gif, .mp4 or .png (a strip of frames).")],
    embodiment: Annotated[str, typer.Option(help="robot or demonstrator.")] = "robot",
    seed: Annotated[int, typer.Option(help="Episode seed (task, placement and expert).")] = 0,
    size: Annotated[int, typer.Option(help="Square image size in pixels.")] = 128,
    split: Annotated[str, typer.Option(help="Texture split: train or test.")] = "train",
) -> None:
    """Render one scripted expert episode so a person can look at a task."""
    try:
        info = _render_episode(env, embodiment, seed, out, size, split)
    except ValueError as err:
        _fail(str(err))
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
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/quickstart"),
    seed: Annotated[int, typer.Option(help="Episode seed.")] = 0,
) -> None:
    """For now: render an expert episode of order-fulfillment-2 by both embodiments to GIFs.

    The full pipeline (data, phase predictors, DAML, composition) replaces this as it lands.
    """
    from ohil.config import get_preset, save_json
    from ohil.provenance import provenance

    preset = get_preset("quickstart")
    out.mkdir(parents=True, exist_ok=True)
    episodes = []
    for embodiment in ("robot", "demonstrator"):
        path = out / f"order-fulfillment-2_{embodiment}.gif"
        episodes.append(_render_episode("order-fulfillment-2", embodiment, seed, path, 128, "train"))
        typer.echo(f"wrote {path} ({episodes[-1]['frames']} frames, success={episodes[-1]['success']})")
    save_json(out / "config.json", {**provenance(seed, preset.name), "config": preset, "episodes": episodes})


@bench_app.command("experts")
def bench_experts_cmd(
    out: Annotated[Path, typer.Option(help="JSON file to write.")] = Path("results/experts.json"),
    episodes: Annotated[int, typer.Option(help="Episodes per env, embodiment and texture split.")] = 50,
    seed: Annotated[int, typer.Option(help="First episode seed.")] = 0,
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


def main() -> None:
    try:
        app()
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()
