"""How precise must a one-shot context be? The frozen perception body fed the true task
descriptor plus normal noise (``sd`` per entry, on every entry but the push flag, or on one
group of entries), scored offline as ``ohil train encoder`` validates: its loss and median
position errors on the same fixed validation pairs (other robot demos of the validation
subtasks), against the mean training descriptor (what "no adaptation" feeds).

    .venv/bin/python scripts/descriptor_tolerance.py --body checkpoints/perception.pt \
        --data data/default_train_dart.h5 --validation-data data/validation_dart.h5 \
        --out results/descriptor_tolerance.json

This sets the encoder's target: the context error at which the body still does what it does
when told. Writes the JSON (with its command, revision and seed) and a Markdown table beside it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

GROUPS = {
    "all": list(range(16)),
    "object colour": list(range(0, 6)),
    "object shape and size": list(range(6, 10)),
    "receptacle colour": list(range(10, 16)),
}


def main() -> None:
    from ohil.config import BCConfig
    from ohil.data.dataset import PrimitiveDataset
    from ohil.models.images import images_to_tensor
    from ohil.provenance import script_provenance, write_result
    from ohil.train.encoder import EncoderOptions, EncoderTrainable
    from ohil.train.perception import coordinate_errors

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--body", default="checkpoints/perception.pt")
    ap.add_argument("--data", default="data/default_train_dart.h5", help="training store (for the mean descriptor)")
    ap.add_argument("--validation-data", default="data/validation_dart.h5")
    ap.add_argument("--sd", default="0.02,0.05,0.1,0.2")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    origin = script_provenance(a.seed)
    task = EncoderTrainable(
        PrimitiveDataset(a.data),
        BCConfig(steps=1, batch_size=16, shift=0),
        a.seed,
        EncoderOptions(body=a.body, validation_data=a.validation_data),
    )
    batch, perception = task.val_batch, task.model.body.perception
    n, f = batch["image"].shape[:2]
    true = torch.as_tensor(batch["descriptor"])

    def score(context: torch.Tensor) -> dict:
        losses, estimates, truths, pre = [], [], [], []
        for chunk in np.array_split(np.arange(n), max(1, n // 32)):
            images = images_to_tensor(batch["image"][chunk].reshape(-1, *batch["image"].shape[2:]))
            states = torch.as_tensor(batch["state"][chunk].reshape(len(chunk) * f, -1))
            privileged = torch.as_tensor(batch["privileged"][chunk].reshape(len(chunk) * f, -1))
            per_frame = context[chunk].repeat_interleave(f, 0)
            with torch.no_grad():
                seen = perception(images, states, per_frame)  # one pass for the loss and the estimates
                loss, _ = perception.loss_of(seen, per_frame, privileged)
                estimates.append(seen["estimate"])
            losses.append(float(loss) * len(chunk))
            truths.append(privileged)
            pre.append(torch.as_tensor(batch["pre_grasp"][chunk].reshape(-1)))
        errors = coordinate_errors(torch.cat(estimates), torch.cat(truths), torch.cat(pre))
        medians = {what: [round(float(x), 3) for x in np.median(e, 0)] for what, e in errors.items() if len(e)}
        return {"perception_loss": round(sum(losses) / n, 4), "median_error_cm": medians}

    generator = torch.Generator().manual_seed(a.seed)
    rows = [{"context": "true descriptor", "sd": 0.0, **score(true)}]
    rows.append({"context": "mean training descriptor", "sd": None, **score(task.model.mean_context.expand(n, -1))})
    for sd in (float(s) for s in a.sd.split(",")):
        for group, entries in GROUPS.items():
            noise = torch.zeros_like(true)
            noise[:, entries] = torch.randn(n, len(entries), generator=generator) * sd
            rows.append({"context": f"true + noise on {group}", "sd": sd, **score(true + noise)})
    result = {
        **origin,
        "body": a.body,
        "validation_data": a.validation_data,
        "pairs": n,
        "frames_per_pair": f,
        "rows": rows,
    }
    lines = ["| context | sd | perception loss | target x / y / z median (cm) | receptacle x / y (cm) |"]
    lines.append("| --- | --- | --- | --- | --- |")
    for r in rows:
        obj, rec = r["median_error_cm"].get("object", []), r["median_error_cm"].get("receptacle", [])
        lines.append(
            f"| {r['context']} | {'' if r['sd'] is None else r['sd']:} | {r['perception_loss']:.3f} "
            f"| {' / '.join(f'{x:.2f}' for x in obj)} | {' / '.join(f'{x:.2f}' for x in rec)} |"
        )
    print(write_result(a.out, result, "\n".join(lines)))


if __name__ == "__main__":
    main()
