"""What each LeRobot video export costs: file size and colour error, yuv420p against yuv444p.

Usage: ``python benchmarks/video_export.py --out results/video_export.json``

One expert pick & place episode at 64x64, encoded by our LeRobot writer at crf 0 and 10 in
each chroma layout, decoded back; the error is the mean absolute difference per channel
(0-255). Sizes are reported as ratios to yuv420p at the same crf.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ohil import sim
from ohil.config import save_json
from ohil.data.lerobot_write import PIX_FMTS, LeRobotEpisode, write_lerobot
from ohil.experts import run_expert
from ohil.provenance import provenance
from ohil.video import read_frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    env = sim.make("pick-place", image_size=(64, 64))
    ep = run_expert(env, seed=0)
    env.close()
    episode = LeRobotEpisode(ep.images, "pick and place", ["pick and place"] * len(ep.images), ep.states, ep.actions)
    rows, work = [], Path(tempfile.mkdtemp())
    for crf in (0, 10):
        for fmt in PIX_FMTS:
            out = work / f"{fmt}_{crf}"
            write_lerobot([episode], out, fps=40, crf=crf, pix_fmt=fmt)
            video = next((out / "videos").rglob("*.mp4"))
            err = np.abs(read_frames(video).astype(float) - ep.images).mean(axis=(0, 1, 2))
            rows.append(
                {"pix_fmt": fmt, "crf": crf, "bytes": os.path.getsize(video), "error_rgb": err.round(2).tolist()}
            )
    shutil.rmtree(work)
    for r in rows:
        base = next(b for b in rows if b["crf"] == r["crf"] and b["pix_fmt"] == "yuv420p")
        r["size_ratio_to_yuv420p"] = round(r["bytes"] / base["bytes"], 2)
    result = {**provenance(0, None, f"python benchmarks/video_export.py --out {a.out}"), "frames": len(ep.images),
              "image_size": [64, 64], "rows": rows}  # fmt: skip
    save_json(a.out, result)
    print(result)


if __name__ == "__main__":
    main()
