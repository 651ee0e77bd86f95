"""Where DAML's inner step takes the context: the adaptation gradient of a ``daml-perception``
checkpoint against the direction the context needs, on validation-texture demos.

For demo pairs of validation subtasks (robot demos, then demonstrator videos), the inner
loss's gradient at the learned initial context is compared with the step that would reach
the subtask's descriptor (what the told rung is handed): the cosine between the two, the
share of entries whose signs agree, and the medians of each size. Then plain gradient
descent on the inner loss, at the learned step sizes and at larger ones, for up to 8 steps:
the descriptor MSE after each, against the MSE of the initial context. Scoring only.

    .venv/bin/python scripts/daml_inner_step.py --policy checkpoints/one_shot_daml.pt \
        --data data/validation_dart.h5 --out results/daml_inner_step.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ohil.config import atomic_write_text, save_json
from ohil.data.dataset import PrimitiveDataset
from ohil.learners import load_learner
from ohil.models.images import images_to_tensor
from ohil.provenance import script_provenance
from ohil.train.encoder import PairStore

SCALES = (1.0, 3.0, 10.0)
"""Step sizes tried, as multiples of the learned per-entry sizes."""
STEPS = 8


def measure(model, batch: dict) -> dict:
    n = len(batch["demo"])
    demo = images_to_tensor(batch["demo"].reshape(-1, *batch["demo"].shape[2:]))
    demo = demo.reshape(n, -1, *demo.shape[1:])
    args = tuple(torch.as_tensor(batch[k]) for k in ("demo_state", "demo_action", "demo_robot"))
    true = torch.as_tensor(batch["descriptor"])
    start = model.context0.detach().expand(n, -1).clone()
    clip = model.config.clip
    alpha = model.log_alpha.exp().detach()

    def grad_at(context):
        context = context.detach().requires_grad_(True)
        (g,) = torch.autograd.grad(model.inner_loss(context, demo, *args), context)
        return g

    g = grad_at(start)
    needed = true - start
    cos = torch.nn.functional.cosine_similarity(-g, needed, dim=1)
    descent = {}
    for scale in SCALES:
        context, mse = start, []
        for _ in range(STEPS):
            context = context - scale * alpha * grad_at(context).clamp(-clip, clip)
            mse.append(round(float(((context - true) ** 2).mean()), 4))
        descent[f"{scale:g}x"] = mse
    return {
        "pairs": n,
        "learned_step_size_median": float(alpha.median()),
        "gradient_abs_median": float(g.abs().median()),
        "needed_abs_median": float(needed.abs().median()),
        "first_step_abs_median": float((alpha * g.clamp(-clip, clip)).abs().median()),
        "cosine_median": float(cos.median()),
        "cosine_mean": float(cos.mean()),
        "sign_agreement": float(((-g).sign() == needed.sign()).float().mean()),
        "start_mse": round(float((needed**2).mean()), 4),
        "descent_mse_by_step": descent,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", type=Path, required=True, help="a daml-perception checkpoint or run")
    ap.add_argument("--data", type=Path, required=True, help="a primitive store on validation textures")
    ap.add_argument("--pairs", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    model, _ = load_learner(str(args.policy))
    if model.kind != "daml-perception":
        raise SystemExit(
            f"--policy {args.policy}: a {model.kind!r} checkpoint; pass a `train encoder --learner daml` one"
        )
    store = PairStore(PrimitiveDataset(args.data), ("train", "valid"), model.config.demo_frames)
    rows = {}
    for emb in ("robot", "demonstrator"):
        rows[emb] = measure(model, store.pairs(np.random.default_rng([args.seed, 0]), args.pairs, emb, 1))
    save_json(
        args.out, {**script_provenance(args.seed), "policy": str(args.policy), "data": str(args.data), "rows": rows}
    )
    scales = list(rows["robot"]["descent_mse_by_step"])
    lines = [
        "| demo | pairs | cosine(-gradient, needed), median / mean | signs agree | first step / needed, median "
        "| descriptor MSE at the start | "
        + " | ".join(f"MSE after 1 / 2 / 4 / 8 steps at {k} the learned sizes" for k in scales)
        + " |",
        "| --- " * (6 + len(scales)) + "|",
    ]
    for emb, r in rows.items():
        descent = " | ".join(" / ".join(str(v[i]) for i in (0, 1, 3, 7)) for v in r["descent_mse_by_step"].values())
        lines.append(
            f"| {emb} | {r['pairs']} | {r['cosine_median']:.3f} / {r['cosine_mean']:.3f} | {r['sign_agreement']:.0%} | "
            f"{r['first_step_abs_median']:.4f} / {r['needed_abs_median']:.3f} | {r['start_mse']} | {descent} |"
        )
    text = "\n".join(lines) + f"\n\nWritten by `{script_provenance(args.seed)['command']}`.\n"
    atomic_write_text(args.out.with_suffix(".md"), text)
    print(text)


if __name__ == "__main__":
    main()
