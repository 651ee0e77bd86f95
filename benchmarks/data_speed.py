"""Data throughput: frames generated per second with 1 and 2 workers, and batches per second
from the samplers, written to ``results/data_speed.json``.

Usage: ``python benchmarks/data_speed.py --subtasks 8 --out results/data_speed.json``

Generation uses the ``quickstart`` preset's 64x64 env with ``--subtasks`` subtasks of 2 demos
per embodiment; both worker counts make the same data, in the same run.
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path

from ohil.config import DataConfig, get_preset, save_json, to_dict
from ohil.data import generate as gen
from ohil.data.dataset import MetaBatchSampler, PhaseBatchSampler, PrimitiveDataset
from ohil.provenance import provenance


def _generate(out: Path, subtasks: int, workers: int, seed: int) -> dict:
    p = get_preset("quickstart")
    p = dataclasses.replace(p, data=DataConfig(subtasks - subtasks // 4, max(1, subtasks // 4), 2, 1))
    job = gen.Job("primitives", to_dict(p.env), p.data.demos_per_subtask, "train")
    units = gen.primitive_units(p, "train", seed)
    start = time.perf_counter()
    summary = gen.generate(units, job, out, {"seed": seed}, workers=workers)
    wall = time.perf_counter() - start
    return {
        "workers": workers,
        "frames": summary["frames"],
        "seconds": wall,
        "frames_per_second": summary["frames"] / wall,
    }


def _rate(fn, n: int) -> float:
    fn()  # warm-up: opens the file
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subtasks", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/data_speed.json")
    args = parser.parse_args()
    origin = provenance(
        args.seed, "quickstart", f"python benchmarks/data_speed.py --subtasks {args.subtasks} --out {args.out}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        one = _generate(Path(tmp) / "w1.h5", args.subtasks, 1, args.seed)
        two = _generate(Path(tmp) / "w2.h5", args.subtasks, 2, args.seed)
        loader = {}
        for cache in (False, True):
            ds = PrimitiveDataset(Path(tmp) / "w1.h5", cache=cache)
            meta = MetaBatchSampler(ds, batch_size=15, demo_embodiment="demonstrator", frames=20, seed=args.seed)
            phase = PhaseBatchSampler(ds, "robot", batch_size=8, seed=args.seed)
            if cache:  # fill the cache first: this row is the steady state
                for name in ds.demos:
                    ds.read(name)
            tag = "cached" if cache else "from disk"
            loader[f"meta_batches_per_second, {tag} (15 subtasks x 2 demos x 20 frames, 64x64)"] = _rate(
                meta.sample, 30
            )
            loader[f"phase_batches_per_second, {tag} (8 whole demos, 64x64)"] = _rate(phase.sample, 30)
    result = {
        **origin,
        "generation": [one, two],
        "speedup_2_workers": two["frames_per_second"] / one["frames_per_second"],
        "loader": loader,
    }
    save_json(args.out, result)
    print(f"generation: {one['frames_per_second']:.0f} frames/s (1 worker), {two['frames_per_second']:.0f} (2 workers)")
    for k, v in loader.items():
        print(f"{k}: {v:.1f}")


if __name__ == "__main__":
    main()
