"""The control step of perceive-then-act (perception + controller, batch 1, one thread)
against two references in the same run: the end-to-end conditioned network (DAML's) and
the simulator's own step (10 physics steps + a render at the policy's image size), which is
the budget a policy must stay under to keep up.

The step is timed as a rollout takes it: within one episode (``begin_episode``), after its
first frame, so a body that holds points from the first frame (``--hold``) does what it does
at every later step; the first frame of a fresh episode is timed apart (``first_frame``), and
so is a call without an episode memory, which estimates everything every frame
(``every_frame_no_memory``: what this benchmark timed before it took the episode's view), and
so is the episode's step without its constants (``without_episode_constants``: the first
convs read the context and coordinate channels at every frame, as before
:meth:`~ohil.models.perception.Perception.episode_constants`). All
of them and the references are timed in turns, a call of each per round, so that a machine
whose speed drifts during the run moves them alike, and each call follows a simulator step,
as in a rollout (after the step, whose render the caller waits for, the core wakes slowly; a
call that follows another policy's finds it running, which made the first call of each round
look dearer than the others).

Usage: ``python benchmarks/control_step.py --policy checkpoints/perception.pt --out results/control_step.json``
(with ``PYTHONPATH=OLD/src``, the step of an older checkout's code under the same protocol; before
the episode constants existed, ``without_episode_constants`` is the step itself).

Reports the median and 95th percentile in ms, and each as a ratio to the references.
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import numpy as np
import torch

from ohil import sim  # selects the GL backend before mujoco is imported
from ohil.config import save_json
from ohil.provenance import provenance
from timing import summary, times_interleaved


def main() -> None:
    from ohil.learners import MEMORY, begin_episode, load_learner
    from ohil.learners.conditioned import ConditionedConfig, ConditionedPolicy
    from ohil.models.policy import PolicyConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a `train conditioned` (perception) run or checkpoint")
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument(
        "--scene",
        choices=("any", "container-push"),
        default="any",
        help="any: a pick & place reset told a zero descriptor (the timings so far); container-push: the first "
        "two-container push task of the training textures, told its descriptor (where a receptacle verifier acts)",
    )
    ap.add_argument(
        "--locate-every", type=int, help="a push's receptacle located every N frames (default: the body's own)"
    )
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(1)
    learner, _ = load_learner(a.policy)
    if a.locate_every is not None:
        learner.locate_every = a.locate_every
    h, w = learner.image_size
    if a.scene == "any":
        env = sim.make("pick-place", image_size=(h, w))
        obs, _ = env.reset(seed=0)
        params = learner.adapt_to(None, np.zeros(17, np.float32))
    else:
        from ohil.learners.conditioned import task_descriptor

        spec = next(
            s for s in (sim.ENVS["push"](np.random.default_rng(k), "train") for k in range(1000))
            if s.layout == "containers"
        )  # fmt: skip
        env = sim.make("push", image_size=(h, w))
        obs, _ = env.reset(seed=0, options={"task": spec})
        params = learner.adapt_to(None, task_descriptor(spec))
    image = torch.as_tensor(obs["image"]).movedim(-1, 0)[None].float() / 255
    state = torch.as_tensor(obs["state"])[None]
    e2e = ConditionedPolicy(
        ConditionedConfig(
            PolicyConfig(image_size=(h, w), context_dim=17, bias_channels=8, pose_dim=5, strides=(2, 2, 1, 1))
        )
    ).eval()
    e2e_params = e2e.adapt_to(None, np.zeros(17, np.float32))
    rng = np.random.default_rng(0)

    def sim_step():
        env.step(rng.uniform(-1, 1, 4))

    episode, plain = begin_episode(learner, params), begin_episode(learner, params)
    try:
        from ohil.learners.perception import CONSTANTS
    except ImportError:  # an older revision's ohil on the path (PYTHONPATH=OLD/src), timed the same way
        CONSTANTS = None
    if MEMORY in plain and CONSTANTS is not None:
        plain[MEMORY][CONSTANTS] = None
    with torch.no_grad():
        learner.act(episode, image, state)  # the episode's first frame: what it holds, it holds from here
        learner.act(plain, image, state)
        t = times_interleaved(
            {
                "ours": lambda: learner.act(episode, image, state),
                "plain": lambda: learner.act(plain, image, state),
                "first": lambda: learner.act(begin_episode(learner, params), image, state),
                "every_frame": lambda: learner.act(params, image, state),
                "end_to_end": lambda: e2e.act(e2e_params, image, state),
                "sim": sim_step,
            },
            a.repeats,
            before=sim_step,
        )
    env.close()
    ours, first, end_to_end, stepped = t["ours"], t["first"], t["end_to_end"], t["sim"]
    import ohil

    here = Path(__file__).resolve().parents[1]
    source = Path(ohil.__file__).resolve().parents[1]  # the ohil timed: this checkout's, or PYTHONPATH's
    elsewhere = source != here / "src"
    origin = provenance(0, "default")  # git_rev: the timed code's
    result = {
        **provenance(
            0,
            "default",
            (f"PYTHONPATH=<a checkout of {origin['git_rev'][:7]}>/src " if elsewhere else "")
            + f"python benchmarks/control_step.py --policy {a.policy} --out {a.out}"
            + (f" --repeats {a.repeats}" if a.repeats != 300 else "")
            + (f" --scene {a.scene}" if a.scene != "any" else "")
            + (f" --locate-every {a.locate_every}" if a.locate_every is not None else ""),
        ),
        **({"benchmark_git_rev": _rev(here)} if elsewhere else {}),
        "threads": 1,
        "batch": 1,
        "image_size": [h, w],
        "scene": a.scene,
        "perception_and_controller": summary(ours),
        "without_episode_constants": summary(t["plain"]),
        "first_frame": summary(first),
        "every_frame_no_memory": summary(t["every_frame"]),
        "holds": list(getattr(learner, "hold", ())),
        **({"locate_every": learner.locate_every} if hasattr(learner, "locate_every") else {}),
        "end_to_end_conditioned": summary(end_to_end),
        "simulator_step_with_render": summary(stepped),
        "ratio_to_without_episode_constants_median": round(float(np.median(ours) / np.median(t["plain"])), 3),
        "ratio_to_end_to_end_median": round(float(np.median(ours) / np.median(end_to_end)), 3),
        "ratio_to_simulator_step_median": round(float(np.median(ours) / np.median(stepped)), 3),
    }
    save_json(a.out, result)
    print(result)


def _rev(root: Path) -> str:
    """This benchmark's own checkout's commit (git_rev is the timed code's)."""
    out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True)
    return out.stdout.strip() or "unknown"


if __name__ == "__main__":
    main()
