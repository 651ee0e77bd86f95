"""A perception body whose receptacle (and so a container push's displaced goal) is read from its
first look, the second look kept for the target object alone: a copy of the checkpoint with
``refine_points`` 1 in place of 2, the weights unchanged (the second look's crops of the first
point are the same; the correction reads the first look's receptacle point where it read the
second's). A pilot of where a bin's receptacle bias comes from, for `ohil evaluate primitives`.

    .venv/bin/python scripts/receptacle_first_look.py checkpoints/perception_slot.pt runs/slot_receptacle_first_look.pt
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ohil.checkpoints import atomic_save, load_checkpoint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", help="a perception body (`ohil train conditioned`) whose second look has 2 points")
    ap.add_argument("out")
    a = ap.parse_args()
    ckpt = load_checkpoint(a.checkpoint, "perception")
    perception = ckpt["config"]["task"]["model"]["perception"]
    if perception.get("refine_points") != 2:
        raise SystemExit(f"{a.checkpoint}: its second look has {perception.get('refine_points')} points, not 2")
    perception["refine_points"] = 1
    ckpt["config"]["task"]["receptacle_first_look_of"] = {"checkpoint": a.checkpoint, "sha256": ckpt.pop("sha256")}
    atomic_save(ckpt, Path(a.out))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
