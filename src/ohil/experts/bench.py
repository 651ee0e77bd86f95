"""How reliable the scripted experts are: success rate and length per env, embodiment, split.

Episodes run without rendering. Training-texture episodes use seeds ``seed + k`` and
held-out ones ``seed + TEST_SEED_OFFSET + k`` (disjoint ranges, so the two columns are
independent placements), for k in ``range(episodes)``; workers change nothing.
"""

from __future__ import annotations

import itertools
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from ohil.config import EMBODIMENTS, TEXTURE_SPLITS
from ohil.progress import tqdm

TEST_SEED_OFFSET = 1_000_000


def _run(job: tuple[str, str, str, int]) -> tuple[str, str, str, int, bool, list[int], dict]:
    from ohil import sim
    from ohil.experts import run_expert

    name, embodiment, split, seed = job
    env = sim.cached_make(name, embodiment=embodiment, texture_split=split)
    ep = run_expert(env, seed=seed, render=False)
    lengths = [b - a for a, b in ep.boundaries]
    failure = {k: ep.info[k] for k in ("primitive_index", "primitive_success", "wrong_objects")}
    return name, embodiment, split, seed, ep.success, lengths, failure


def bench_experts(envs: list[str], episodes: int, seed: int = 0, workers: int = 1) -> dict:
    """Run every expert ``episodes`` times; return per-(env, embodiment, split) statistics."""
    jobs = [
        (name, embodiment, split, seed + k + (TEST_SEED_OFFSET if split == "test" else 0))
        for name, embodiment, split in itertools.product(envs, EMBODIMENTS, TEXTURE_SPLITS)
        for k in range(episodes)
    ]
    results = []
    with tqdm(total=len(jobs), desc="expert episodes", unit="ep") as bar:
        if workers > 1:
            with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                for r in pool.map(_run, jobs, chunksize=8):
                    results.append(r)
                    bar.update()
        else:
            for job in jobs:
                results.append(_run(job))
                bar.update()
    rows = []
    for name, embodiment, split in itertools.product(envs, EMBODIMENTS, TEXTURE_SPLITS):
        mine = [r for r in results if r[:3] == (name, embodiment, split)]
        ok = [r for r in mine if r[4]]
        lengths = np.array([sum(r[5]) for r in ok]) if ok else np.zeros(1)
        per_primitive = np.array([r[5] for r in ok]) if ok else np.zeros((1, 1))
        rows.append(
            {
                "env": name,
                "embodiment": embodiment,
                "texture_split": split,
                "episodes": len(mine),
                "success_rate": len(ok) / len(mine),
                "mean_length": float(lengths.mean()),
                "min_length": int(lengths.min()),
                "max_length": int(lengths.max()),
                "mean_primitive_lengths": [float(x) for x in per_primitive.mean(axis=0)],
                "cv_primitive_lengths": [
                    float(x) for x in per_primitive.std(axis=0) / np.maximum(per_primitive.mean(axis=0), 1e-9)
                ],
                "failed_seeds": [{"seed": r[3], **r[6]} for r in mine if not r[4]],
            }
        )
    return {"episodes_per_cell": episodes, "rows": rows}
