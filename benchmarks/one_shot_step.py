"""One meta-training step of each one-shot learner on the perception body, in the same run:
the demo encoder (a forward pass gives the context; also with 4 colour maps, and its
pre-training step alone, without the body), DAML's inner step on the context in
first order and in second order, against the body's own told step (the perception's loss
on the same frames with the true descriptor, no demo at all) as the reference.

Usage: ``python benchmarks/one_shot_step.py --body checkpoints/perception.pt --out results/one_shot_step.json``

The batch is the default preset's (16 pairs: 4 frames of a demo, 8 frames of another robot demo
scored), drawn at random (the cost does not depend on the pixels). Reports the median and
95th percentile in ms over ``--repeats`` steps (forward and backward, no optimiser), on
``--threads`` threads, and each as a ratio to the reference.
"""

from __future__ import annotations

import argparse
import shlex
import sys

import numpy as np
import torch

from ohil.config import save_json
from ohil.provenance import provenance
from timing import summary, times


def main() -> None:
    from ohil.learners import load_learner
    from ohil.learners.daml_body import DAMLBodyConfig, DAMLBodyPolicy
    from ohil.learners.encoder import DemoEncoderPolicy, EncoderLearnerConfig
    from ohil.models.demo_encoder import DemoEncoderConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--body", required=True, help="a `train conditioned` (perception) run or checkpoint")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    body, _ = load_learner(a.body)
    h, w = body.image_size
    b, k, f = 16, 4, 8
    c = body.config.controller
    demo = torch.rand(b, k, 3, h, w)
    demo_states, demo_actions = torch.rand(b, k, c.state_dim), torch.rand(b, k, c.action_dim)
    robot = torch.arange(b) % 2 == 0  # half robot demos, half videos
    images, states = torch.rand(b * f, 3, h, w), torch.rand(b * f, c.state_dim)
    privileged = torch.rand(b * f, 8) * 0.2
    privileged[:, 7] = 0
    descriptor = torch.rand(b, 17)

    encoder = DemoEncoderPolicy(EncoderLearnerConfig(body.config, DemoEncoderConfig(image_size=(h, w), frames=k)))
    colour = DemoEncoderPolicy(
        EncoderLearnerConfig(body.config, DemoEncoderConfig(image_size=(h, w), frames=k, colour_maps=4))
    )
    colour_alone = colour.encoder
    daml = DAMLBodyPolicy(DAMLBodyConfig(body.config, demo_frames=k))
    for m in (encoder, colour, daml):
        m.body.load_state_dict(body.state_dict())
        m.body.requires_grad_(False)

    def told():
        loss, _ = body.perception.loss(images, states, descriptor.repeat_interleave(f, 0), privileged)
        loss.backward()

    def step(model, create_graph=True):
        def run():
            ctx = model.contexts(demo, demo_states, demo_actions, robot, create_graph=create_graph)
            loss, _ = model.body.perception.loss(images, states, ctx.repeat_interleave(f, 0), privileged)
            loss.backward()

        return run

    def pretrain():  # --perception-weight 0: the encoder alone, on the descriptor
        ((colour_alone(demo) - descriptor) ** 2).mean().backward()

    rows = {
        "told_perception_step": times(told, a.repeats, warmup=3),
        "demo_encoder_step": times(step(encoder), a.repeats, warmup=3),
        "demo_encoder_colour_maps_step": times(step(colour), a.repeats, warmup=3),
        "demo_encoder_colour_maps_pretrain_step": times(pretrain, a.repeats, warmup=3),
        "daml_first_order_step": times(step(daml, False), a.repeats, warmup=3),
        "daml_second_order_step": times(step(daml, True), a.repeats, warmup=3),
    }
    ref = float(np.median(rows["told_perception_step"]))
    result = {
        **provenance(0, "default", "python " + shlex.join(["benchmarks/one_shot_step.py", *sys.argv[1:]])),
        "threads": a.threads,
        "pairs": b,
        "demo_frames": k,
        "scored_frames_per_pair": f,
        "refine": body.config.perception.refine,
        **{
            name: {**summary(ms), "ratio_to_told_median": round(float(np.median(ms)) / ref, 3)}
            for name, ms in rows.items()
        },
    }
    result["daml_second_to_first_order"] = round(
        float(np.median(rows["daml_second_order_step"]) / np.median(rows["daml_first_order_step"])), 3
    )
    save_json(a.out, result)
    print(result)


if __name__ == "__main__":
    main()
