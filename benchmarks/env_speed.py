"""Environment steps per second with 64x64 rendering: ours against Meta-World, same run.

Usage: ``python benchmarks/env_speed.py --steps 600 --out results/env_speed.json``

Both envs use the same renderer settings (shadows, reflections and multisampling off) and
random actions. Our control step is 10 physics steps of 2.5 ms (Meta-World's is 5), so the
JSON reports simulated seconds per wall second too.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ohil import sim  # selects the GL backend before mujoco is imported
from ohil.config import save_json
from ohil.provenance import provenance


def _ours(steps: int, embodiment: str, render: bool, seed: int) -> dict:
    env = sim.make("order-fulfillment-2", embodiment=embodiment, image_size=(64, 64))
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    env.step(env.action_space.sample(), render=render)  # warm-up: renderer start-up
    start = time.perf_counter()
    for k in range(steps):
        _, _, _, truncated, _ = env.step(rng.uniform(-1, 1, 4), render=render)
        if truncated:
            env.reset(seed=seed + k)
    wall = time.perf_counter() - start
    dt = env.config.frame_skip * env.model.opt.timestep
    env.close()
    return {"steps_per_second": steps / wall, "sim_seconds_per_second": steps * dt / wall, "control_period_s": dt}


def _metaworld(steps: int, render: bool, seed: int) -> dict:
    import metaworld
    import mujoco

    mt1 = metaworld.MT1("pick-place-v3", seed=seed)
    env = mt1.train_classes["pick-place-v3"]()
    env.set_task(mt1.train_tasks[0])
    env.reset(seed=seed)
    m = env.model
    m.light_castshadow[:] = 0
    m.mat_reflectance[:] = 0
    m.vis.quality.offsamples = 0
    renderer = mujoco.Renderer(m, 64, 64) if render else None
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, _, truncated, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        if renderer is not None:
            renderer.update_scene(env.data, camera="corner2")
            renderer.render()
        if truncated:
            env.reset()
    wall = time.perf_counter() - start
    if renderer is not None:
        renderer.close()
    dt = env.frame_skip * m.opt.timestep
    return {"steps_per_second": steps / wall, "sim_seconds_per_second": steps * dt / wall, "control_period_s": dt}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/env_speed.json")
    args = parser.parse_args()
    origin = provenance(args.seed, command=f"python benchmarks/env_speed.py --steps {args.steps} --out {args.out}")
    rows = {
        "ours_order_fulfillment_2_robot_render64": _ours(args.steps, "robot", True, args.seed),
        "ours_order_fulfillment_2_demonstrator_render64": _ours(args.steps, "demonstrator", True, args.seed),
        "ours_order_fulfillment_2_no_render": _ours(args.steps, "robot", False, args.seed),
        "metaworld_pick_place_v3_render64": _metaworld(args.steps, True, args.seed),
        "metaworld_pick_place_v3_no_render": _metaworld(args.steps, False, args.seed),
    }
    ours, mw = rows["ours_order_fulfillment_2_robot_render64"], rows["metaworld_pick_place_v3_render64"]
    result = {
        **origin,
        "steps": args.steps,
        "rows": rows,
        "ratio_steps_per_second_ours_over_metaworld": ours["steps_per_second"] / mw["steps_per_second"],
        "ratio_sim_time_ours_over_metaworld": ours["sim_seconds_per_second"] / mw["sim_seconds_per_second"],
    }
    save_json(args.out, result)
    for name, r in rows.items():
        print(f"{name:48s} {r['steps_per_second']:7.1f} steps/s  {r['sim_seconds_per_second']:5.2f} sim-s/s")
    print(f"ratio (steps/s, ours / Meta-World): {result['ratio_steps_per_second_ours_over_metaworld']:.2f}")


if __name__ == "__main__":
    main()
