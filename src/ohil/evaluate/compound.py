"""Compound-task evaluation: one demonstration per task, K trials from new placements.

For every compound task in a compound store, each method watches the stored
demonstration (robot or demonstrator) and acts in a fresh placement of the same objects:

- ``composition``: Algorithm 1 (:func:`ohil.compose.compose`) with the DAML policy;
- ``sliding-window``: the paper's baseline, DAML adapted on every fixed-length window of
  the demo (one window length, chosen on validation data: :func:`choose_window`);
- ``lstm``: Algorithm 1's segmentation and switching, with the LSTM meta-learner in place
  of DAML (the paper's LSTM baseline).

Trials run in worker processes with ``workers > 1`` (each loads the models once); the
results do not depend on the worker count (each trial's placement comes from its own seed).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from concurrent.futures import as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from ohil.compose import BudgetRule, Composer, compose, sliding_window
from ohil.data import store
from ohil.errors import UserError
from ohil.evaluate.rollout import StageWatch, matching_env_options, policy_action, wilson
from ohil.learners import begin_episode
from ohil.parallel import worker_pool
from ohil.progress import tqdm
from ohil.seeds import derive_seed

METHODS = ("composition", "sliding-window", "lstm", "told")
TRIAL_STREAM = 11
WINDOWS = (10, 20, 30, 45, 60)
"""The sliding window's lengths (demo frames) tried on validation tasks: the fixed grid every
report states."""


@dataclass(frozen=True)
class ModelPaths:
    """Paths of the trained models a compound evaluation uses."""

    policy: str | None
    """The one-shot learner (DAML or another) of ``composition`` and ``sliding-window``."""
    demonstrator_phase: str
    robot_phase: str
    lstm: str | None = None
    told: str | None = None
    """A told learner (``ohil train conditioned``, reads the task): the ``told`` method's, an
    upper bound that is handed each primitive's task descriptor in order instead of adapting."""


@dataclass(frozen=True)
class Settings:
    demo_embodiment: str = "demonstrator"
    eps: float | None = None
    """Phase threshold 1 - eps for both predictors; None: each predictor's calibrated eps."""
    window: int = 20
    seed: int = 0
    budget_multiple: float = 3.0
    """Per-segment step budget: this many times the predicted segment's length, scaled by
    the embodiments' speed ratio (:class:`ohil.compose.BudgetRule`)."""
    push_margin: float | None = None
    """A perception body's push margin, cm (``ohil evaluate primitives --push-margin``: a
    container's goal aimed past its spot); None: each learner's own."""


class _Watched:
    """Wraps the env so every step updates the failure bookkeeping of the current primitive."""

    def __init__(self, env):
        self.env = env
        self.watches = [StageWatch() for _ in env.task.primitives]

    def step(self, action):
        out = self.env.step(action)
        k = min(out[-1]["primitive_index"], len(self.watches) - 1)
        self.watches[k].update(self.env, self.env.task.primitives[k])
        return out


def failure_stage(env, watched: _Watched, result, n_true: int) -> str | None:
    """None on success, else where it went wrong: segmentation, switch, reach, grasp, ..."""
    info = result.infos[-1] if result.infos else {"success": False, "primitive_index": 0}
    if info["success"]:
        return None
    if result.segments and len(result.segments) != n_true and result.demo_phases.size:
        return "segmentation"
    k = min(info["primitive_index"], n_true - 1)
    if k < len(result.switched_by_phase) and not result.switched_by_phase[k] and env.primitive_done(k):
        return "switch"
    return watched.watches[k].failure(env, env.task.primitives[k], False) or "switch"


# ------------------------------------------------------------------ per-process context
class _Context:
    """ModelPaths, env and demos of one process, loaded once. ``make_env=False`` loads and
    checks the models and the store only (what the main process does before its workers)."""

    def __init__(self, models: ModelPaths, data: str, threads: int, make_env: bool = True):
        from ohil import sim
        from ohil.learners import load_learner
        from ohil.models.phase import load_phase_predictor

        self.key = (models, data, threads)  # what it was loaded from
        torch.set_num_threads(threads)
        loaded = {"daml": load_learner(models.policy)} if models.policy else {}
        if models.lstm:
            loaded["lstm"] = load_learner(models.lstm)
        if models.told:
            loaded["told"] = load_learner(models.told)
            if "task" not in loaded["told"][0].reads:
                raise UserError(
                    f"--told-policy {models.told}: a {loaded['told'][0].kind!r} learner, which is not told the task; "
                    "pass an `ohil train conditioned` run"
                )
        self.learners = {k: learner for k, (learner, _) in loaded.items()}
        self.phases = {
            "demonstrator": load_phase_predictor(models.demonstrator_phase),
            "robot": load_phase_predictor(models.robot_phase),
        }
        self.composers = {k: Composer(learner, self.phases) for k, learner in self.learners.items()}
        self.data = data
        with store.open_store(data, kind="compound") as f:
            first = next(iter(f["data"].values()))
            self.suite = str(first.attrs["suite"])
            split = str(store.root_attr(f, "texture_split"))
            data_env = store.root_attr(f, "env_config")
        trained = {str(ckpt["path"]): ckpt["config"]["task"].get("env_config") for _, ckpt in loaded.values()}
        phases = {str(p.checkpoint_path): p.env_config for p in self.phases.values()}
        # Render once, at the data's (the policy's) size; the phase predictors read it area-resized.
        options = matching_env_options(data_env, {**trained, **phases}, data, resized=phases)
        self.env = sim.make(self.suite, texture_split=split, **options) if make_env else None
        self.entries: dict[str, tuple] = {}
        self.adapted: dict[tuple, object] = {}

    def budget(self, demo_embodiment: str, multiple: float) -> BudgetRule:
        return BudgetRule.of_phases(self.phases["robot"], self.phases[demo_embodiment], multiple)

    def entry(self, name: str, demo_embodiment: str):
        """What the robot is given for a task: its specification (objects to place) and the
        demonstration (frames; a robot demo also has states and actions). No boundaries."""
        key = (name, demo_embodiment)
        if key not in self.entries:
            with store.open_store(self.data, kind="compound") as f:
                g = f["data"][name]
                d = g[demo_embodiment]
                demo = {"image": d["obs/image"][()]}
                if "actions" in d:
                    demo["action"], demo["state"] = d["actions"][()], d["obs/state"][()]
                self.entries[key] = (store.task_from_json(g.attrs["task"]), demo)
        return self.entries[key]

    def truth(self, name: str, demo_embodiment: str) -> list[tuple[int, int]]:
        """The demonstration's true primitive segments: for scoring only, never for acting."""
        with store.open_store(self.data, kind="compound") as f:
            return [tuple(b) for b in json.loads(f["data"][name][demo_embodiment].attrs["boundaries"])]

    def adapter(self, learner_key: str, name: str, demo_embodiment: str, demo: dict):
        """adapt(start, end) -> policy for demo frames [start, end), cached across trials."""
        if self.learners[learner_key].needs_actions and demo_embodiment != "robot":
            raise UserError("this policy adapts with BC on actions: evaluate it from --demo robot")
        return self.composers[learner_key].adapter(demo, self.adapted, (learner_key, name, demo_embodiment))

    def told_adapter(self, spec):
        """adapt(start, end) -> the told learner's policy for the next segment: the k-th call
        (composition adapts once per segment, in order) is told the descriptor of the task's
        k-th primitive (its last one for any segment beyond). The evaluator hands it
        :func:`~ohil.learners.conditioned.task_descriptor` only, as on the ladder's told rung."""
        from ohil.learners.conditioned import task_descriptor

        learner = self.learners["told"]
        calls = itertools.count()

        def adapt(start: int, end: int):
            k = min(next(calls), len(spec.primitives) - 1)
            params = begin_episode(learner, learner.adapt_to(None, task_descriptor(spec, k)))
            return lambda obs: policy_action(learner, params, obs)

        return adapt


_CTX: _Context | None = None


def _init(models: ModelPaths, data: str, threads: int) -> None:
    global _CTX
    _CTX = _Context(models, data, threads)


def run_trial(ctx: _Context, name: str, ti: int, method: str, k: int, s: Settings, video: str | None) -> dict:
    """One trial of one method on one task; returns its record (and writes its GIF if asked)."""
    from ohil.evaluate.primitives import set_body_options
    from ohil.video import write_frames

    for learner in ctx.learners.values():
        set_body_options(learner, {"push_margin_cm": s.push_margin})
    spec, demo = ctx.entry(name, s.demo_embodiment)
    budget = ctx.budget(s.demo_embodiment, s.budget_multiple)
    env = ctx.env
    obs, _ = env.reset(seed=derive_seed(s.seed, TRIAL_STREAM, ti, k), options={"task": spec})
    watched = _Watched(env)
    demo_eps = robot_eps = None
    with torch.no_grad():
        if method == "sliding-window":
            adapt = ctx.adapter("daml", name, s.demo_embodiment, demo)
            result = sliding_window(watched, obs, len(demo["image"]), s.window, adapt, budget=budget)
        else:
            if method == "told":
                adapt = ctx.told_adapter(spec)
            else:
                adapt = ctx.adapter("daml" if method == "composition" else "lstm", name, s.demo_embodiment, demo)
            demo_phase, robot_phase = ctx.phases[s.demo_embodiment], ctx.phases["robot"]
            demo_eps = demo_phase.eps if s.eps is None else s.eps
            robot_eps = robot_phase.eps if s.eps is None else s.eps
            result = compose(
                watched, obs, demo["image"], demo_phase, robot_phase, adapt, demo_eps, budget, robot_eps=robot_eps
            )
    true_segments = ctx.truth(name, s.demo_embodiment)  # scoring starts here
    info = result.infos[-1] if result.infos else {"primitive_index": 0}
    n = len(true_segments)
    if video:
        write_frames(video, np.asarray(result.frames))
    return {
        "task": name,
        "trial": k,
        "success": bool(result.success),
        "progress": 1.0 if result.success else min(int(info["primitive_index"]), n) / n,
        "failure": failure_stage(env, watched, result, n),
        "segments": result.segments if method != "sliding-window" else None,
        "demo_eps": demo_eps if method != "sliding-window" else None,
        "demo_min_tail": int(getattr(ctx.phases[s.demo_embodiment], "min_tail", 1))
        if method != "sliding-window"
        else None,
        "robot_eps": robot_eps if method != "sliding-window" else None,
        "true_segments": true_segments,
        "demo_phases": [round(float(p), 4) for p in result.demo_phases] if method != "sliding-window" else None,
        "switch_steps": result.switch_steps,
        "switched_by_phase": result.switched_by_phase,
        "budget_hits": result.budget_hits,
        "budget_speed_ratio": budget.speed_ratio,
        "steps": len(result.infos),
    }


def _trial(args) -> tuple[int, dict]:
    i, name, ti, method, k, settings, video = args
    return i, run_trial(_CTX, name, ti, method, k, settings, video)


def _run_all(data: Path, models: ModelPaths, items: list, workers: int, desc: str, threads: int) -> list[dict]:
    out: list[dict | None] = [None] * len(items)
    bar = tqdm(total=len(items), desc=desc, unit="trial")
    if workers <= 1:
        _init(models, str(data), threads)
        for item in items:
            i, rec = _trial(item)
            out[i] = rec
            bar.update()
    else:
        # loaded here first, so that a bad checkpoint or store fails in one line before any
        # worker starts (an error in a worker's initializer only breaks the pool)
        _Context(models, str(data), 1, make_env=False)
        with worker_pool(workers, _init, (models, str(data), 1)) as pool:
            for fut in as_completed([pool.submit(_trial, item) for item in items]):
                i, rec = fut.result()
                out[i] = rec
                bar.update()
    bar.close()
    return out


def summarise(records: list[dict]) -> dict:
    n, s = len(records), sum(t["success"] for t in records)
    failures: dict[str, int] = {}
    for t in records:
        if t["failure"]:
            failures[t["failure"]] = failures.get(t["failure"], 0) + 1
    return {
        "trials": n,
        "successes": s,
        "success_rate": s / n if n else None,
        "wilson_95": wilson(s, n),
        "mean_progress": float(np.mean([t["progress"] for t in records])) if records else None,
        "failures": dict(sorted(failures.items())),
        "phase_switches": sum(sum(t["switched_by_phase"]) for t in records),
        "budget_switches": sum(t["budget_hits"] for t in records),
    }


def _first_tasks(path: Path, names: list[str], tasks: int, option: str) -> list[str]:
    """The first ``tasks`` task names of a store; refused if it holds fewer (never silently fewer)."""
    if tasks > len(names):
        n = len(names)
        raise UserError(
            f"{path} holds {n} task{'s' if n != 1 else ''}; pass {option} {n} (or generate more with "
            "`ohil generate compound --count`)"
        )
    return names[:tasks]


def evaluate_compound(
    data: Path,
    methods: list[str],
    models: ModelPaths,
    tasks: int,
    trials: int,
    settings: Settings,
    out_dir: Path | None = None,
    videos: bool = True,
    workers: int = 1,
    threads: int = 2,
) -> dict:
    """Every method on the first ``tasks`` tasks of ``data``, ``trials`` placements each; with
    ``out_dir`` and ``videos``, a GIF of each method's first success and first failure
    (:func:`record_showcase`)."""
    from ohil.evaluate.segmentation import plot_segmentation
    from ohil.segment import Segmentation

    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise UserError(f"unknown method(s) {unknown}; choose from {list(METHODS)}")
    if "lstm" in methods and not models.lstm:
        raise UserError("--methods lstm needs --lstm-policy (a run of `ohil train lstm`)")
    if {"composition", "sliding-window"} & set(methods) and not models.policy:
        raise UserError("--methods composition and sliding-window need --policy (a one-shot learner's run)")
    if "told" in methods and not models.told:
        raise UserError("--methods told needs --told-policy (a run of `ohil train conditioned`)")
    with store.open_store(data, kind="compound") as f:
        names = _first_tasks(data, sorted(f["data"]), tasks, "--tasks")
        suite = str(f["data"][names[0]].attrs["suite"])
        split = str(store.root_attr(f, "texture_split"))
    items = []
    for m in methods:
        for ti, name in enumerate(names):
            for k in range(trials):
                items.append((len(items), name, ti, m, k, settings, None))
    records = _run_all(data, models, items, workers, f"evaluate {suite}", threads)
    rows = {}
    for m in methods:
        recs = [r for r, item in zip(records, items, strict=True) if item[3] == m]
        rows[m] = {**summarise(recs), "per_trial": recs}
    showcase = None
    if out_dir is not None and videos:
        showcase = record_showcase(
            data, models, settings, names, rows, Path(out_dir) / "videos", replay_threads(workers, threads)
        )
    if out_dir is not None and "composition" in methods:
        seg_dir = Path(out_dir) / "segmentation"
        seg_dir.mkdir(parents=True, exist_ok=True)
        for r in rows["composition"]["per_trial"]:
            if r["trial"] == 0:
                result = Segmentation([tuple(s) for s in r["segments"]], np.asarray(r["demo_phases"]), r["demo_eps"])
                title = f"{suite} {r['task']} ({settings.demo_embodiment} demo, eps {r['demo_eps']})"
                plot_segmentation(
                    result, r["true_segments"], seg_dir / f"{r['task']}_{settings.demo_embodiment}.png", title
                )
    return {
        "suite": suite,
        "data": str(data),
        "split": split,
        "demo_embodiment": settings.demo_embodiment,
        "tasks": len(names),
        "trials_per_task": trials,
        **asdict(settings),
        "models": asdict(models),
        "workers": workers,
        "threads": replay_threads(workers, threads),
        "methods": rows,
        "showcase": showcase,
    }


# ------------------------------------------------------------------ a success and a failure, on video
SHOWCASE_TRIES = 3
"""Candidates tried per kind (success, failure) when a replay does not reproduce its record."""


def replay_threads(workers: int, threads: int) -> int:
    """The torch threads each trial of an evaluation ran with (workers run one thread each)."""
    return 1 if workers > 1 else threads


def _same_outcome(a: dict, b: dict) -> bool:
    return all(a[key] == b[key] for key in ("success", "failure", "progress", "steps"))


def record_showcase(
    data: Path, models: ModelPaths, settings: Settings, tasks: list[str], rows: dict, video_dir: Path, threads: int
) -> list[dict]:
    """Per method, a GIF of its first successful trial and of its first failed one.

    ``tasks`` are the evaluated task names in order (a trial's seed is its task's index). The
    chosen trials run once more, recording frames, with the threads they first ran with;
    each placement comes from its own seed, so a replay reproduces its record (success,
    failure stage, progress and steps are compared). A replay that does not is not kept and
    the next candidate of its kind is tried (up to :data:`SHOWCASE_TRIES`). Returns what was
    written, one entry per method and kind (``gif`` None where no trial of that kind exists).
    """
    if _CTX is None or _CTX.key != (models, str(data), threads):  # else a serial evaluation has just loaded it
        _init(models, str(data), threads)
    index = {name: ti for ti, name in enumerate(tasks)}
    shown = []
    for m, row in rows.items():
        for kind, wanted in (("success", True), ("failure", False)):
            candidates = [t for t in row["per_trial"] if t["success"] is wanted][:SHOWCASE_TRIES]
            entry = {
                "method": m,
                "kind": kind,
                "gif": None,
                "task": None,
                "trial": None,
                "failure": None,
                "replays": [],
            }
            for t in candidates:
                path = (
                    video_dir / f"{_CTX.suite}_{settings.demo_embodiment}_{m}_{kind}_{t['task']}_trial{t['trial']}.gif"
                )
                again = run_trial(_CTX, t["task"], index[t["task"]], m, t["trial"], settings, str(path))
                matched = _same_outcome(t, again)
                entry["replays"].append({"task": t["task"], "trial": t["trial"], "matched": matched})
                if matched:
                    entry.update(gif=path.name, task=t["task"], trial=t["trial"], failure=t["failure"])
                    break
                path.unlink(missing_ok=True)
            shown.append(entry)
    return shown


def replay_showcase(results_dir: Path) -> tuple[list[dict], dict]:
    """``ohil evaluate compound-gifs``: the success and failure GIFs of an existing evaluation
    (its ``results.json``), replayed with the models, data and settings it records. Returns
    what was written and the evaluation's record (the CLI saves ``showcase.json`` beside it)."""
    results_path = Path(results_dir) / "results.json"
    try:
        result = json.loads(results_path.read_text())
        models = ModelPaths(**result["models"])
        settings = Settings(**{f.name: result.get(f.name, f.default) for f in dataclasses.fields(Settings)})
        rows, data = result["methods"], Path(result["data"])
        threads = result["threads"] if "threads" in result else _threads_of(result["command"])
    except FileNotFoundError:
        raise UserError(f"{results_path} does not exist; pass the --out folder of `ohil evaluate compound`") from None
    except (json.JSONDecodeError, KeyError, TypeError) as err:
        raise UserError(f"{results_path} is not the results.json of `ohil evaluate compound` ({err})") from None
    if not data.exists():
        raise UserError(
            f"{results_path} was made from {data}, which is missing here; run from the folder the evaluation ran "
            "in, or regenerate that store with the `ohil generate compound` command that made it"
        )
    tasks = list(dict.fromkeys(t["task"] for row in rows.values() for t in row["per_trial"]))
    return record_showcase(data, models, settings, tasks, rows, Path(results_dir) / "videos", threads), result


def _threads_of(command: str) -> int:
    """The threads per trial of an evaluation that predates recording them, from its command."""
    words = command.split()

    def option(name: str, default: int) -> int:
        return int(words[words.index(name) + 1]) if name in words[:-1] else default

    return replay_threads(option("--workers", 1), option("--threads", 2))


def choose_window(
    validation: Path,
    models: ModelPaths,
    settings: Settings,
    windows: tuple[int, ...] = WINDOWS,
    tasks: int = 5,
    trials: int = 1,
    workers: int = 1,
    threads: int = 2,
) -> dict:
    """The sliding-window length with the best validation success (ties: mean progress, then shorter)."""
    with store.open_store(validation, kind="compound") as f:
        split = str(store.root_attr(f, "texture_split"))
        if split == "test":
            raise UserError(f"{validation}: held-out (test) textures; choose the window on a --split validation set")
        names = _first_tasks(validation, sorted(f["data"]), tasks, "--validation-tasks")
    items = []
    for w in windows:
        s = dataclasses.replace(settings, window=w, seed=settings.seed + 1)
        for ti, name in enumerate(names):
            for k in range(trials):
                items.append((len(items), name, ti, "sliding-window", k, s, None))
    records = _run_all(validation, models, items, workers, "choose window", threads)
    scores = {}
    for w in windows:
        recs = [r for r, item in zip(records, items, strict=True) if item[5].window == w]
        row = summarise(recs)
        scores[str(w)] = {k: row[k] for k in ("trials", "successes", "success_rate", "mean_progress")}
    best = max(windows, key=lambda w: (scores[str(w)]["success_rate"], scores[str(w)]["mean_progress"], -w))
    return {
        "validation": str(validation),
        "tasks": len(names),
        "trials_per_task": trials,
        "scores": scores,
        "chosen": int(best),
    }


def run_evaluation(
    data: Path,
    methods: list[str],
    models: ModelPaths,
    settings: Settings,
    out_dir: Path,
    origin: dict,
    tasks: int = 10,
    trials: int = 3,
    validation: Path | None = None,
    windows: tuple[int, ...] = WINDOWS,
    validation_tasks: int = 5,
    workers: int = 1,
    threads: int = 2,
) -> dict:
    """``ohil evaluate compound``: the sliding window's length chosen on ``validation`` (when
    given and that method is asked for; else ``settings.window``), every method on ``data``,
    and ``results.json`` (with ``origin``, the run's provenance) and ``table.md`` written
    atomically in ``out_dir``. Returns what ``results.json`` holds."""
    from ohil.config import atomic_write_text, save_json

    window_choice = None
    if validation is not None and "sliding-window" in methods:
        window_choice = choose_window(validation, models, settings, windows, validation_tasks, 1, workers, threads)
        settings = dataclasses.replace(settings, window=window_choice["chosen"])
    result = evaluate_compound(data, methods, models, tasks, trials, settings, out_dir, True, workers, threads)
    result = {**origin, **result, "window_choice": window_choice}
    save_json(Path(out_dir) / "results.json", result)
    atomic_write_text(Path(out_dir) / "table.md", markdown_table([result]))
    return result


# ------------------------------------------------------------------ tables
METHOD_LABELS = {
    "composition": "Ours (composition)",
    "sliding-window": "Sliding window",
    "lstm": "LSTM meta-learner",
    "told": "Composition, told each primitive's task (upper bound, not one-shot)",
}


def _cell(row: dict) -> str:
    lo, hi = row["wilson_95"]
    return f"{row['success_rate']:.1%} [{lo:.0%}, {hi:.0%}] ({row['successes']}/{row['trials']})"


def markdown_table(results: list[dict]) -> str:
    """Methods as rows, suite x demonstration as columns (the layout of the paper's Tables 1 and 2)."""
    columns = [(r["suite"], r["demo_embodiment"]) for r in results]
    methods = [m for m in METHODS if any(m in r["methods"] for r in results)]
    head = "| method | " + " | ".join(f"{s} ({d} demo)" for s, d in columns) + " |"
    lines = [head, "|" + " --- |" * (len(columns) + 1)]
    for m in methods:
        cells = [_cell(r["methods"][m]) if m in r["methods"] else "n/a" for r in results]
        lines.append(f"| {METHOD_LABELS[m]} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Success rate, 95% Wilson interval, (successes/trials). Failure stages of the unsuccessful trials:")
    lines.append("")
    for r in results:
        for m in methods:
            if m in r["methods"]:
                row = r["methods"][m]
                text = ", ".join(f"{k} {v}" for k, v in row["failures"].items()) or "none"
                switches = ""
                if m != "sliding-window":
                    switches = (
                        f"; switches by the phase predictor / by the step budget: "
                        f"{row['phase_switches']} / {row['budget_switches']}"
                    )
                lines.append(f"- {r['suite']} ({r['demo_embodiment']} demo), {METHOD_LABELS[m]}: {text}{switches}")
    return "\n".join(lines) + "\n"
