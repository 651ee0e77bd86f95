"""One-shot primitive success: adapt once from one demo, roll out from new placements.

Three rows per suite: adapted from a demonstrator video, adapted from a robot demo, and no
adaptation (theta as meta-trained). Held-out subtasks use held-out textures and seeds from
their own stream, disjoint from every training seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ohil.errors import UserError
from ohil.evaluate.rollout import StageWatch, action_names, demo_tensors, open_loop_error, policy_action, wilson
from ohil.learners import begin_episode
from ohil.progress import tqdm
from ohil.seeds import derive_seed

EVAL_STREAM = 7
ROWS = ("demonstrator", "robot", "none")


def row_plan(learner) -> dict[str, str | None]:
    """Which rows a learner has: row -> None (run it) or the reason it does not apply."""
    if "privileged_state" in learner.reads:
        told = "reads the privileged state, not a demonstration"
        return {"demonstrator": told, "robot": None, "none": told}
    if "task" in learner.reads:
        return {
            "demonstrator": "told the task: the same descriptor as the robot demo's row",
            "robot": None,
            "none": None,
        }
    return {
        "demonstrator": "this policy adapts with BC on a demo's actions" if learner.needs_actions else None,
        "robot": None,
        "none": None,
    }


def env_options(ckpt: dict, split: str) -> dict:
    """Env options for evaluating a checkpoint: the camera, image size and control of its
    training data (recorded in the checkpoint), never the defaults."""
    from ohil.learners import env_config_of

    cfg = dict(env_config_of(ckpt))
    cfg.pop("render_size", None)
    cfg.pop("embodiment", None)
    cfg["texture_split"] = split
    return cfg


def release_point(learner) -> bool:
    """Whether ``learner``'s positions give a pick's release point, not the receptacle's centre
    (``privileged_state(release=True)``): what it reads, or what its perception estimates."""
    return bool(getattr(learner, "release_point", False))


def _privileged(learner, env):
    return env.privileged_state(release=release_point(learner)) if "privileged_state" in learner.reads else None


def one_shot_demo(env, seed: int, spec):
    """An expert demonstration of ``spec`` to adapt on; refused if the expert itself failed."""
    from ohil.experts import run_expert

    episode = run_expert(env, seed, options={"task": spec})
    if not episode.success:
        raise RuntimeError(
            f"the {env.config.embodiment} expert failed its own demonstration of {spec.name} (seed {seed}); "
            "a one-shot trial needs a successful demo: report this seed as an expert bug"
        )
    return episode


_WORKER: dict = {}


def swap_controller(learner, path) -> dict:
    """Put the controller of an ``ohil train oracle`` checkpoint (or of a perceive-then-act
    one) in place of a perception body's own, to score one perception with several
    controllers without training; ``path`` may name several, comma-separated, which then act
    as one (:class:`~ohil.learners.oracle.ControllerEnsemble`, the mean of their actions).
    Returns where it came from. Refused for a learner without a body or a controller of other
    sizes."""
    from ohil.learners import load_learner
    from ohil.learners.oracle import ControllerEnsemble

    body = getattr(learner, "body", learner)
    if not hasattr(body, "controller") or not hasattr(body, "perception"):
        raise UserError(f"--controller applies to the perception body's learners; {learner.kind!r} has no controller")
    own = body.controller.config
    sizes = ("state_dim", "privileged_dim", "action_dim")
    members, sources = [], []
    for one in str(path).split(","):
        oracle, ckpt = load_learner(one)
        if oracle.kind == "perception":  # a perceive-then-act run: its controller (or its ensemble's members)
            oracle = oracle.controller
        ensemble = isinstance(oracle, ControllerEnsemble)
        parts = list(oracle.members) if ensemble else [oracle]
        if not ensemble and oracle.kind != "oracle-state":
            raise UserError(
                f"--controller {one}: a {oracle.kind!r} checkpoint; pass an `ohil train oracle` or `ohil train "
                "conditioned` one"
            )
        if any(getattr(own, k) != getattr(oracle.config, k) for k in sizes):
            raise UserError(
                f"--controller {one}: its state / position / action sizes differ from the body's; pass an oracle "
                "trained on the same kind of data"
            )
        if own.release_point != oracle.config.release_point:
            said = {True: "a pick's release point", False: "the receptacle's centre"}
            raise UserError(
                f"--controller {one}: it reads {said[oracle.config.release_point]} where the body's perception "
                f"gives {said[own.release_point]}; pass controllers trained alike (`ohil train oracle "
                "--release-point` or without)"
            )
        members += parts
        sources.append({"path": str(ckpt["path"]), "sha256": ckpt["sha256"], "step": ckpt["step"]})
    body.controller = members[0] if len(members) == 1 else ControllerEnsemble(members)
    body.config.controller = members[0].config
    body.config.controllers = len(members)
    return sources[0] if len(sources) == 1 and len(members) == 1 else {"ensemble": sources}


BODY_OPTIONS = {
    "hold": ("--hold", "holds nothing"),
    "hold_frames": ("--hold-frames", "holds nothing"),
    "track_sd": ("--track", "tracks nothing"),
    "push_margin_cm": ("--push-margin", "has no push goal to move"),
    "verify": ("--verify/--no-verify", "has no receptacle verifier"),
    "locate": ("--locate/--no-locate", "has no receptacle locator"),
    "locate_push": ("--locate-push/--no-locate-push", "has no receptacle locator"),
    "locate_every": ("--locate-every", "has no receptacle locator"),
}
"""The perception body's rollout settings an evaluation may override: the learner's attribute,
the option that sets it and what a learner without it lacks (for the error)."""


def has_verifier(learner) -> bool:
    """Whether a learner's perception body carries a verifier (``ohil train verifier``), of the
    receptacle or of the target."""
    body = getattr(learner, "body", learner)
    return any(getattr(body, name, None) is not None for name in ("verifier", "target_verifier"))


def has_locator(learner) -> bool:
    """Whether a learner's perception body carries a locator (``ohil train locator``)."""
    body = getattr(learner, "body", learner)
    return any(getattr(body, k, None) is not None for k in ("locator", "target_locator", "push_locator"))


def set_body_options(learner, options: dict) -> None:
    """Set each of ``options`` (attribute names of :data:`BODY_OPTIONS`; a None value keeps the
    checkpoint's own) on ``learner``; refused in one line for a learner that has no such setting."""
    for name, value in options.items():
        if value is None:
            continue
        flag, lacks = BODY_OPTIONS[name]
        if not hasattr(learner, name):
            raise UserError(f"{flag} applies to the perception body's learners; {learner.kind!r} {lacks}")
        setattr(learner, name, value)


def _worker_init(
    policy_run, suite: str, split: str, threads: int, envs: bool = True, controller=None, body: dict | None = None
) -> None:
    """Load the learner and (with ``envs``) make the envs, once per process; ``controller`` (an
    oracle checkpoint, or None) replaces a body's controller, and ``body`` (names of
    :data:`BODY_OPTIONS` to values, None for the checkpoint's own) sets its rollout settings."""
    from ohil import sim
    from ohil.learners import load_learner

    torch.set_num_threads(threads)
    learner, ckpt = load_learner(policy_run)
    swapped = swap_controller(learner, controller) if controller is not None else None
    set_body_options(learner, body or {})
    options = env_options(ckpt, split)
    made = {e: sim.make(suite, embodiment=e, **options) for e in ("robot", "demonstrator")} if envs else {}
    _WORKER.update(learner=learner, ckpt=ckpt, options=options, envs=made, suite=suite, split=split, controller=swapped)


SETTLE_STEPS = 25
"""Steps a success must hold (0.5 s of simulated time): after the first step at which the
primitive counts as done, the policy keeps acting this long and the trial succeeds only if
it is still done then. An object released on a receptacle's rim counts as inside for a step
and then falls out; a compound task, which runs on after each primitive, would lose it."""


def _task_job(args) -> dict:
    i, seed, trials, video_dir, videos, settle = args
    return evaluate_task(_WORKER, i, seed, trials, video_dir, videos, settle)


def evaluate_task(
    ctx: dict, i: int, seed: int, trials: int, video_dir, videos: int, settle: int = SETTLE_STEPS
) -> dict:
    """Every row's trials of held-out subtask ``i``: ``{"results": row -> trials, "references": demos}``.
    A success must hold for ``settle`` steps (:data:`SETTLE_STEPS`)."""
    from ohil import sim
    from ohil.experts import run_expert
    from ohil.learners.conditioned import task_descriptor
    from ohil.video import write_frames

    learner, envs, suite, split = ctx["learner"], ctx["envs"], ctx["suite"], ctx["split"]
    robot_env = envs["robot"]
    plan = row_plan(learner)
    task_seed = derive_seed(seed, EVAL_STREAM, i)
    spec = sim.ENVS[suite](np.random.default_rng(task_seed), split)
    demos = {e: one_shot_demo(envs[e], derive_seed(task_seed, 1, k), spec) for k, e in enumerate(envs)}
    # A told rung gets the task's appearance descriptor, computed here: never the spec itself.
    told = task_descriptor(spec) if "task" in learner.reads else None
    params = {
        "demonstrator": None
        if plan["demonstrator"]
        else learner.adapt_to(demo_tensors(demos["demonstrator"], False), told),
        "robot": learner.adapt_to(demo_tensors(demos["robot"], True), told),
        "none": None if plan["none"] else learner.unadapted(),
    }
    budget = 3 * max(len(d.images) for d in demos.values())
    # The robot expert from each trial's own placement: the actions the rollout should take,
    # for the open-loop error (which separates "which object" from closed-loop control).
    release = release_point(learner)
    episodes = [
        run_expert(robot_env, derive_seed(task_seed, 2, k), options={"task": spec}, release=release)
        for k in range(trials)
    ]
    references = [demo_tensors(ep, True) for ep in episodes]
    privileged = [torch.as_tensor(ep.privileged) if "privileged_state" in learner.reads else None for ep in episodes]
    with_video = video_dir is not None and i < videos
    if with_video:
        traces = {
            row: learner.act(p, references[0].images, references[0].states, privileged[0]).numpy()
            for row, p in params.items()
            if p is not None
        }
        plot_action_traces(
            references[0].actions.numpy(),
            traces,
            Path(video_dir) / f"{suite}_task{i:02d}_actions.png",
            f"{suite} task {i} ({len(spec.objects)} objects): actions on trial 0's placement, no rollout",
        )
    explains = hasattr(learner, "explain")
    results = {row: [] for row in ROWS}
    for row in ROWS:
        for k in range(trials):
            if params[row] is None:
                continue
            open_loop = open_loop_error(learner, params[row], references[k], privileged=privileged[k])
            obs, info = robot_env.reset(seed=derive_seed(task_seed, 2, k), options={"task": spec})
            episode = begin_episode(learner, params[row])  # a fresh memory for each rollout
            primitive = spec.primitives[0]
            watch, frames, seen = StageWatch(), [obs["image"]], []
            done_at, step = None, 0  # the first step the primitive counted as done
            while step < budget or (done_at is not None and step < done_at + settle):
                with torch.no_grad():
                    if explains:  # what the perception saw, scored against the truth (never acted on)
                        out = learner.explain(episode, *observation_tensors(obs))
                        action = out["action"][0].numpy()
                        seen.append(_seen(out, robot_env.privileged_state(release=release), action))
                    else:
                        action = policy_action(learner, episode, obs, _privileged(learner, robot_env))
                obs, _, _, truncated, info = robot_env.step(action)
                watch.update(robot_env, primitive)
                frames.append(obs["image"])
                step += 1
                if done_at is None and info["success"]:
                    done_at = step
                if truncated or (done_at is not None and step >= done_at + settle):
                    break
            record = {
                "task": i,
                "trial": k,
                "receptacle": primitive.receptacle,
                "success": bool(info["success"]),
                "failure": watch.failure(robot_env, primitive, info["success"]),
                "steps": len(frames) - 1,
                "done_at": done_at,
                "lost_after_done": bool(done_at is not None and not info["success"]),
                "open_loop_mse": [round(float(v), 6) for v in open_loop],
            }
            if seen:
                record["perception"] = perception_errors(seen)
            results[row].append(record)
            if with_video and k == 0:
                write_frames(Path(video_dir) / f"{suite}_task{i:02d}_{row}.gif", np.asarray(frames))
                if seen:
                    from ohil.evaluate.perception_video import write_perception_gif, write_understanding_png

                    write_perception_gif(
                        Path(video_dir) / f"{suite}_task{i:02d}_{row}_perception.gif", frames, seen, learner
                    )
                    if not learner.reads and row in demos:  # a one-shot learner: what it took from the demo
                        write_understanding_png(
                            Path(video_dir) / f"{suite}_task{i:02d}_{row}_understood.png",
                            demos[row].images, frames[0], seen[0], learner,
                        )  # fmt: skip
    return {"results": results, "references": [r.actions for r in references]}


def observation_tensors(obs) -> tuple[torch.Tensor, torch.Tensor]:
    from ohil.models.images import images_to_tensor

    return images_to_tensor(obs["image"])[None], torch.as_tensor(obs["state"])[None]


def _seen(out: dict, truth: np.ndarray, action: np.ndarray) -> dict:
    seen = {
        "estimate": out["estimate"][0].numpy(),
        "truth": truth,
        "heatmaps": torch.softmax(out["logits"][0].flatten(1), -1).reshape(out["logits"][0].shape).numpy(),
        "grip": float(action[-1]),
    }
    if "crop_centres" in out:
        seen["crop_centres"] = out["crop_centres"][0].numpy()
    return seen


def perception_errors(seen: list[dict]) -> dict:
    """One rollout's perception errors (cm) per coordinate: the median absolute error and the
    episode's bias (the mean signed error) of the target (frames before the first gripper
    close: the reach), the receptacle (the frames after it: carry and release, or every frame
    of a push) and the goal (pushes)."""
    est = np.stack([s["estimate"] for s in seen])
    truth = np.stack([s["truth"] for s in seen])
    err = (est[:, :7] - truth[:, :7]) * 100
    push = truth[0, 7] > 0.5
    closes = np.nonzero([s["grip"] > 0 for s in seen])[0]
    first = int(closes[0]) if len(closes) and not push else len(seen)
    parts = {"receptacle": (err[first:, 3:5] if not push else err[:, 3:5])}
    if push:
        parts["goal"] = err[:, 5:7]
    else:
        parts["object"] = err[:first, 0:3]
    out = {}
    for name, e in parts.items():
        if len(e):
            out[name] = {
                "frames": len(e),
                "median_abs_cm": np.median(np.abs(e), 0).round(3).tolist(),
                "bias_cm": e.mean(0).round(3).tolist(),
            }
    return out


def summarise_perception(trials: list[dict]) -> dict | None:
    """Per coordinate over a row's trials: the median of the per-frame median errors, and the
    median and 90th percentile of the per-episode |bias| (cm)."""
    found = [t["perception"] for t in trials if "perception" in t]
    if not found:
        return None
    out = {}
    for name, coords in (("object", "xyz"), ("receptacle", "xy"), ("goal", "xy")):
        rows = [p[name] for p in found if name in p]
        if not rows:
            continue
        med = np.array([r["median_abs_cm"] for r in rows])
        bias = np.abs(np.array([r["bias_cm"] for r in rows]))
        out[name] = {
            c: {
                "median_abs_cm": round(float(np.median(med[:, d])), 3),
                "bias_median_cm": round(float(np.median(bias[:, d])), 3),
                "bias_p90_cm": round(float(np.percentile(bias[:, d], 90)), 3),
            }
            for d, c in enumerate(coords)
        }
        out[name]["episodes"] = len(rows)
    return out


def evaluate_primitives(
    policy_run,
    suite: str,
    tasks: int,
    trials: int,
    seed: int = 0,
    videos: int = 2,
    video_dir: Path | None = None,
    split: str = "test",
    workers: int = 1,
    hold: list[str] | None = None,
    track: float | None = None,
    settle: int = SETTLE_STEPS,
    controller=None,
    hold_frames: int | None = None,
    push_margin: float | None = None,
    verify: bool | None = None,
    locate: bool | None = None,
    locate_push: bool | None = None,
    locate_every: int | None = None,
) -> dict:
    """Every row's success over ``tasks`` held-out subtasks x ``trials`` placements; with
    ``workers > 1`` the subtasks are spread over processes (one torch thread each). ``hold``
    overrides what a perception body holds for the episode, ``hold_frames`` from how many first
    frames, ``track`` how it follows its points and ``push_margin`` how far past its goal a push
    aims, in cm, ``verify`` and ``locate`` whether a body's receptacle verifier and locator are
    used, ``locate_push`` whether the locator moves a push's receptacle too and ``locate_every``
    on every how-many-th frame (None: the checkpoint's own); ``controller`` (an ``ohil train oracle`` checkpoint)
    acts in place of the body's own controller. A success must hold for ``settle`` steps
    after the primitive first counts as done."""
    if settle < 0:
        raise UserError(f"--settle-steps must be >= 0, got {settle}")
    from ohil.parallel import worker_pool

    jobs = [(i, seed, trials, video_dir, videos, settle) for i in range(tasks)]
    outs: list[dict] = []
    bar = tqdm(total=tasks, desc=f"evaluate {suite}", unit="task")
    body = {
        "hold": hold,
        "hold_frames": hold_frames,
        "track_sd": track,
        "push_margin_cm": push_margin,
        "verify": verify,
        "locate": locate,
        "locate_push": locate_push,
        "locate_every": locate_every,
    }
    if workers <= 1:
        _worker_init(policy_run, suite, split, torch.get_num_threads(), controller=controller, body=body)
        for job in jobs:
            outs.append(_task_job(job))
            bar.update()
    else:
        # the learner, for the summary, loaded here first: a bad checkpoint or --controller fails
        # in one line before any worker starts
        _worker_init(policy_run, suite, split, 1, envs=False, controller=controller, body=body)
        init = (policy_run, suite, split, 1, True, controller, body)
        with worker_pool(workers, _worker_init, init) as pool:
            for out in pool.map(_task_job, jobs):  # in task order
                outs.append(out)
                bar.update()
    bar.close()
    learner, ckpt, options = _WORKER["learner"], _WORKER["ckpt"], _WORKER["options"]
    plan = row_plan(learner)
    results = {row: [t for o in outs for t in o["results"][row]] for row in ROWS}
    all_actions = [a for o in outs for a in o["references"]]
    rows = {}
    for row, trials_ in results.items():
        if plan[row]:
            rows[row] = {"adapted_from": row, "not_applicable": plan[row]}
            continue
        n, s = len(trials_), sum(t["success"] for t in trials_)
        lost = sum(t["lost_after_done"] for t in trials_)
        breakdown = {}
        for t in trials_:
            if t["failure"]:
                breakdown[t["failure"]] = breakdown.get(t["failure"], 0) + 1
        rows[row] = {
            "adapted_from": row,
            "trials": n,
            "successes": s,
            "success_rate": s / n if n else None,
            "wilson_95": wilson(s, n),
            "failures": breakdown,
            "lost_after_done": lost,
            "open_loop_mse_per_action_dim": np.mean([t["open_loop_mse"] for t in trials_], 0).round(6).tolist()
            if trials_
            else None,
            "per_trial": trials_,
        }
        perception = summarise_perception(trials_)
        if perception is not None:
            rows[row]["perception"] = perception
    for env in _WORKER["envs"].values():
        env.close()
    return {
        "suite": suite,
        "split": split,
        "tasks": tasks,
        "trials_per_task": trials,
        "settle_steps": settle,
        "checkpoint": learner.checkpoint_path,
        "checkpoint_sha256": ckpt["sha256"],
        "learner": learner.kind,
        **({"refine_steps": learner.config.refine_steps} if hasattr(learner.config, "refine_steps") else {}),
        "reads": sorted(learner.reads),
        **({"hold": list(learner.hold)} if hasattr(learner, "hold") else {}),
        **({"hold_frames": learner.hold_frames} if hasattr(learner, "hold_frames") else {}),
        **({"track_sd": learner.track_sd} if hasattr(learner, "track_sd") else {}),
        **({"push_margin_cm": learner.push_margin_cm} if getattr(learner, "push_margin_cm", 0) else {}),
        **({"verify": learner.verify} if has_verifier(learner) else {}),
        **({"locate": learner.locate, "locate_push": learner.locate_push} if has_locator(learner) else {}),
        **({"locate_every": learner.locate_every} if getattr(learner, "locate_every", 1) > 1 else {}),
        **({"controller": _WORKER["controller"]} if _WORKER["controller"] is not None else {}),
        "env_config": options,
        "training_step": ckpt["step"],
        "chance_level_pick_place": "about 1 / number of objects (3-5 here)",
        "open_loop_mse": "per action dimension, the row's actions against the robot expert's from each "
        "trial's placement (no rollout): the lateral dimensions show whether the target was identified",
        "expert_action_variance_per_dim": torch.cat(all_actions).var(0, unbiased=False).round(decimals=6).tolist(),
        "rows": rows,
    }


def plot_action_traces(expert: np.ndarray, traces: dict[str, np.ndarray], path: Path, title: str) -> None:
    """One panel per action dimension: the expert's actions and each row's, frame by frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dims = expert.shape[1]
    names = action_names(dims)
    fig, axes = plt.subplots(1, dims, figsize=(3.2 * dims, 2.6), dpi=100, squeeze=False)
    for d, ax in enumerate(axes[0]):
        ax.plot(expert[:, d], color="black", lw=2, label="expert")
        for row, style in (("robot", "tab:blue"), ("demonstrator", "tab:green"), ("none", "tab:red")):
            if row in traces:
                ax.plot(
                    traces[row][:, d],
                    color=style,
                    lw=1.2,
                    ls="--" if row == "none" else "-",
                    label="no adaptation" if row == "none" else f"adapted from {row}",
                )
        ax.set_title(names[d], fontsize=9)
        ax.set_xlabel("frame", fontsize=8)
        ax.set_ylim(-1.1, 1.1)
    axes[0][0].legend(fontsize=6)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)


def controller_label(result: dict) -> str:
    """What a row's ``--controller`` put in place of the body's own ('' for none)."""
    c = result.get("controller")
    if not c:
        return ""
    if "ensemble" in c:
        return " + the mean of " + ", ".join(Path(m["path"]).name for m in c["ensemble"])
    return " + " + Path(c["path"]).name


def options_label(result: dict) -> str:
    """What a row's rollout settings changed from a body's defaults ('' for none): the held
    frames, the track prior, the push margin, as their ``ohil evaluate primitives`` options."""
    parts = []
    if result.get("hold_frames", 1) != 1:
        parts.append(f"--hold-frames {result['hold_frames']}")
    if result.get("track_sd"):
        parts.append(f"--track {result['track_sd']:g}")
    if result.get("push_margin_cm"):
        parts.append(f"--push-margin {result['push_margin_cm']:g}")
    if result.get("verify") is False:
        parts.append("--no-verify")
    if result.get("locate") is False:
        parts.append("--no-locate")
    if result.get("locate_push"):
        parts.append("--locate-push")
    if result.get("locate_every", 1) > 1:
        parts.append(f"--locate-every {result['locate_every']}")
    return f" ({', '.join(parts)})" if parts else ""


def markdown_table(results: list[dict], labels: list[str] | None = None) -> str:
    """One row per evaluation: success [95% Wilson] of each adaptation source, and failure
    stages; where one checkpoint was evaluated on one suite and split at several seeds, a
    pooled row follows (the trials summed, their interval recomputed)."""

    def cell(row: dict) -> str:
        if not row.get("trials"):
            return "n/a"
        lo, hi = row["wilson_95"]
        return f"{row['success_rate']:.1%} [{lo:.1%}, {hi:.1%}] ({row['successes']}/{row['trials']})"

    def mse(row: dict) -> str:
        values = row.get("open_loop_mse_per_action_dim")
        return "-" if not values else " ".join(f"{v:.3f}" for v in values)

    def pooled(rows: list[dict]) -> dict:
        if any(not r.get("trials") for r in rows):
            return rows[0]
        n, s = sum(r["trials"] for r in rows), sum(r["successes"] for r in rows)
        failures: dict[str, int] = {}
        for r in rows:
            for k, v in r.get("failures", {}).items():
                failures[k] = failures.get(k, 0) + v
        return {"trials": n, "successes": s, "success_rate": s / n, "wilson_95": wilson(s, n), "failures": failures}

    lines = [
        "| policy | learner (reads) | suite | split, seed, success rule | step | adapted from demonstrator video "
        "| adapted from robot demo | no adaptation | failures (adapted from robot demo) "
        "| open-loop MSE per action dim, robot demo / none |",
        "|" + " --- |" * 10,
    ]
    # One checkpoint's rows pool over seeds; a file of the same name trained anew (another step
    # count) is another checkpoint.
    groups: dict[tuple, list[int]] = {}
    for i, r in enumerate(results):
        key = (
            r["checkpoint"], r.get("training_step"), r.get("suite"), r.get("split"), r.get("settle_steps", 0),
            controller_label(r), options_label(r),
        )  # fmt: skip
        groups.setdefault(key, []).append(i)

    def rule(r) -> str:  # when a trial counted as a success (rows before the settle rule: at once)
        return f"held {r['settle_steps']} steps" if r.get("settle_steps") else "first success"

    def line(label, r, rows, where):
        fails = ", ".join(
            f"{k} {v}" for k, v in sorted(rows["robot"].get("failures", {}).items(), key=lambda kv: -kv[1])
        )
        learner = r.get("learner", "daml") + (f" ({', '.join(r['reads'])})" if r.get("reads") else "")
        return (
            f"| {label} | {learner} | {r.get('suite', '?')} | {where} | {r['training_step']} "
            f"| {cell(rows['demonstrator'])} | {cell(rows['robot'])} | {cell(rows['none'])} | {fails or 'none'} "
            f"| {mse(rows['robot'])} / {mse(rows['none'])} |"
        )

    def label_of(i: int) -> str:
        r = results[i]
        return labels[i] if labels else Path(r["checkpoint"]).name + controller_label(r) + options_label(r)

    for members in groups.values():
        for i in members:
            r = results[i]
            lines.append(line(label_of(i), r, r["rows"], f"{r.get('split', '?')}, {r.get('seed', '?')}, {rule(r)}"))
        if len(members) > 1:
            r = results[members[0]]
            label = label_of(members[0])
            rows = {k: pooled([results[i]["rows"][k] for i in members]) for k in ROWS}
            for k in ROWS:
                rows[k].setdefault("open_loop_mse_per_action_dim", None)
            seeds = ", ".join(str(results[i].get("seed", "?")) for i in members)
            lines.append(line(f"**{label}**", r, rows, f"{r.get('split', '?')}, **pooled (seeds {seeds})**, {rule(r)}"))
    return "\n".join(lines) + "\n"
