"""One DAML meta-training step: our ``adapt`` / ``meta_objective`` against a straightforward
re-implementation (a hand-written functional forward pass per task and a plain
``torch.autograd.grad`` inner step), same network and batch, same run; and the policy's
per-step inference latency with cached adapted weights, against the control period.

``ours_context_second_order`` is the new method's step (``train daml --adapt context``: a
context-only second-order inner step with the bc loss, 16x16 feature maps) on the same frames,
against today's end-to-end second-order step (``ours_second_order``), in the same run.

Usage: ``python benchmarks/meta_speed.py --preset default --out results/meta_speed.json``
"""

from __future__ import annotations

import argparse
import resource
import time

import torch
from torch.nn import functional as F

from ohil.config import get_preset, save_json
from ohil.meta.adapt import AdaptConfig, Demo, meta_objective
from ohil.meta.learner import MetaLearner, MetaLearnerConfig
from ohil.models.policy import AdaptationLossConfig, PolicyConfig, spatial_soft_argmax
from ohil.provenance import provenance


def _forward(p: dict, cfg: PolicyConfig, images, states, inner: bool):
    """The policy written out by hand over a parameter dict (the pre-torch.func way)."""
    n, _, h, w = images.shape
    x = torch.cat([images, p["image_bias"].expand(-1, h, w).unsqueeze(0).expand(n, -1, -1, -1)], 1)
    for i in range(cfg.conv_layers):
        x = F.conv2d(x, p[f"convs.{i}.weight"], p[f"convs.{i}.bias"], stride=2, padding=cfg.kernel // 2)
        x = F.relu(F.group_norm(x, 1, p[f"norms.{i}.weight"], p[f"norms.{i}.bias"]))
    z = torch.cat(
        [
            spatial_soft_argmax(x),
            states if states is not None else images.new_zeros(n, cfg.state_dim),
            p["fc_bias"].expand(n, -1),
        ],
        1,
    )
    for i in range(cfg.fc_layers):
        z = F.relu(F.linear(z, p[f"fcs.{i}.weight"], p[f"fcs.{i}.bias"]))
    pre = "inner_" if inner else ""
    return (
        z,
        F.linear(z, p[f"{pre}action_head.weight"], p[f"{pre}action_head.bias"]),
        F.linear(z, p[f"{pre}pose_head.weight"], p[f"{pre}pose_head.bias"]),
    )


def _straightforward(learner: MetaLearner, tasks, alpha: float):
    cfg = learner.config.policy
    theta = dict(learner.policy.named_parameters())
    psi = dict(learner.adaptation_loss.named_parameters())
    total = 0.0
    for inner, outer in tasks:
        _, a, q = _forward(theta, cfg, inner.images, None, inner=True)
        inner_loss = F.linear(torch.cat([a, q], -1), psi["head.weight"], psi["head.bias"]).pow(2).mean()
        names = list(theta)
        grads = torch.autograd.grad(inner_loss, [theta[k] for k in names], create_graph=True, allow_unused=True)
        adapted = {
            k: theta[k] - alpha * g.clamp(-10, 10) if g is not None else theta[k]
            for k, g in zip(names, grads, strict=True)
        }
        _, a, q = _forward(adapted, cfg, outer.images, outer.states, inner=False)
        total = total + F.mse_loss(a, outer.actions) + 0.1 * F.mse_loss(q, outer.states[-1:].expand_as(q))
    return total / len(tasks)


def _time(fn, repeats: int) -> float:
    fn()
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - start) / repeats


def _setup(preset: str):
    p = get_preset(preset)
    d = p.daml
    cfg = MetaLearnerConfig(
        PolicyConfig(image_size=p.env.image_size), AdaptationLossConfig("linear"), AdaptConfig(alpha=d.alpha)
    )
    torch.manual_seed(0)
    learner = MetaLearner(cfg)
    h, w = p.env.image_size
    tasks = [
        (
            Demo(torch.rand(d.frames, 3, h, w)),
            Demo(torch.rand(d.frames, 3, h, w), torch.rand(d.frames, 4), torch.rand(d.frames, 4)),
        )
        for _ in range(d.meta_batch)
    ]
    return p, learner, tasks


def _context_setup(preset: str, tasks):
    """The new method's learner: context-only second-order steps (``--adapt context``, bc
    inner loss on robot demos, 16x16 maps), on the same frames with robot inner demos."""
    from ohil.learners.conditioned import DESCRIPTOR_DIM

    p = get_preset(preset)
    h, w = p.env.image_size
    policy = PolicyConfig(
        image_size=(h, w), strides=(2, 2, 1, 1), context_dim=DESCRIPTOR_DIM, bias_channels=8, context_param=True
    )
    cfg = MetaLearnerConfig(policy, AdaptationLossConfig("bc"), AdaptConfig(alpha=1.0, steps=1, only=("context",)))
    torch.manual_seed(0)
    learner = MetaLearner(cfg)
    robot_tasks = [(Demo(o.images, o.states, o.actions), o) for _, o in tasks]
    return learner, robot_tasks


def _variant(args: tuple[str, str, int, int]) -> dict:
    """Time one variant in a fresh process, so its peak memory is its own."""
    name, preset, repeats, threads = args
    torch.set_num_threads(threads)
    p, learner, tasks = _setup(preset)
    theta, psi = learner.params()
    alpha = p.daml.alpha

    if name == "ours_context_second_order":
        learner, tasks = _context_setup(preset, tasks)
        theta, psi = learner.params()

    def run():
        if name == "ours_context_second_order":
            value, _ = meta_objective(learner.policy, learner.adaptation_loss, theta, psi, tasks, learner.config.adapt)
        elif name == "straightforward_second_order":
            value = _straightforward(learner, tasks, alpha)
        else:
            c = AdaptConfig(alpha=alpha, first_order=name == "ours_first_order")
            value, _ = meta_objective(learner.policy, learner.adaptation_loss, theta, psi, tasks, c)
        value.backward()

    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    seconds = _time(run, repeats)
    return {
        "seconds_per_meta_step": seconds,
        "peak_memory_mb": (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024,
    }


def main() -> None:
    import multiprocessing

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="default")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", default="results/meta_speed.json")
    args = parser.parse_args()
    origin = provenance(0, args.preset, f"python benchmarks/meta_speed.py --preset {args.preset} --out {args.out}")
    names = ("ours_second_order", "straightforward_second_order", "ours_first_order", "ours_context_second_order")
    ctx = multiprocessing.get_context("spawn")
    rows = {}
    for name in names:
        with ctx.Pool(1) as pool:
            rows[name] = pool.apply(_variant, ((name, args.preset, args.repeats, args.threads),))
    torch.set_num_threads(args.threads)
    p, learner, tasks = _setup(args.preset)
    adapted = learner.adapt_to(tasks[0][0])
    h, w = p.env.image_size
    image, state = torch.rand(1, 3, h, w), torch.rand(1, 4)
    latency = _time(lambda: learner.act(adapted, image, state), 50)
    control = p.env.frame_skip * 0.0025
    ours, theirs = rows["ours_second_order"], rows["straightforward_second_order"]
    result = {
        **origin,
        "meta_batch": p.daml.meta_batch,
        "frames_per_demo": p.daml.frames,
        "image_size": list(p.env.image_size),
        "threads": args.threads,
        "parameters": sum(t.numel() for t in learner.policy.parameters()),
        "rows": rows,
        "time_ratio_ours_over_straightforward": ours["seconds_per_meta_step"] / theirs["seconds_per_meta_step"],
        "memory_ratio_ours_over_straightforward": ours["peak_memory_mb"] / max(theirs["peak_memory_mb"], 1e-9),
        "time_ratio_context_over_end_to_end_second_order": rows["ours_context_second_order"]["seconds_per_meta_step"]
        / ours["seconds_per_meta_step"],
        "policy_step_latency_s": latency,
        "control_period_s": control,
        "latency_over_control_period": latency / control,
    }
    save_json(args.out, result)
    for k, v in rows.items():
        print(f"{k:30s} {v['seconds_per_meta_step'] * 1000:8.1f} ms/meta-step  peak +{v['peak_memory_mb']:.0f} MB")
    print(f"policy step {latency * 1000:.2f} ms (control period {control * 1000:.1f} ms)")


if __name__ == "__main__":
    main()
