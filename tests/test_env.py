import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ohil.sim import ENVS, tasks
from ohil.sim.textures import split_ids


def test_registry_and_errors(sim):
    assert {
        "pick-place",
        "push",
        "order-fulfillment-1",
        "order-fulfillment-2",
        "order-fulfillment-3",
        "serving-same",
        "serving-different",
    } <= set(sim.ENVS)
    with pytest.raises(ValueError, match="unknown env 'pick-n-place'"):
        sim.make("pick-n-place")
    with pytest.raises(ValueError, match="image_size"):
        sim.make("push", image_size=(4, 4))
    with pytest.raises(ValueError, match="embodiment"):
        sim.make("push", embodiment="human")
    with pytest.raises(ValueError, match="bad option"):
        sim.make("push", colour="red")


@pytest.mark.parametrize("name", list(ENVS))
def test_check_env_passes(sim, name):
    env = sim.make(name, image_size=(32, 32))
    check_env(env, skip_render_check=False)
    env.close()


def test_same_seed_same_observations(sim):
    def run(seed):
        env = sim.make("order-fulfillment-2", embodiment="demonstrator")
        obs, _ = env.reset(seed=seed)
        frames, states = [obs["image"]], [obs["state"]]
        rng = np.random.default_rng(0)
        for _ in range(8):
            obs, *_ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
            frames.append(obs["image"])
            states.append(obs["state"])
        env.close()
        return np.stack(frames), np.stack(states)

    f1, s1 = run(5)
    f2, s2 = run(5)
    f3, _ = run(6)
    np.testing.assert_array_equal(f1, f2)
    np.testing.assert_array_equal(s1, s2)
    assert not np.array_equal(f1[0], f3[0])


def test_observations_fit_spaces(sim):
    env = sim.make("serving-same", image_size=(48, 80))
    obs, info = env.reset(seed=1)
    assert obs["image"].shape == (48, 80, 3) and obs["image"].dtype == np.uint8
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert set(info) >= {"success", "primitive_index", "primitive_success", "wrong_objects"}
    assert info["num_primitives"] == 2 and info["success"] is False
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    env.close()


@pytest.mark.parametrize("embodiment", ["robot", "demonstrator"])
def test_frames_are_upright(sim, embodiment):
    """Lifting an object straight up must move it up the image (lower row index)."""
    import mujoco

    env = sim.make("pick-place", embodiment=embodiment, image_size=(64, 64))
    env.reset(seed=0)
    env._set_object(0, (0.6, 0.3, 0.03), 0.0)  # park it: the empty scene
    mujoco.mj_forward(env.model, env.data)
    empty = env.render_image((64, 64)).astype(int)
    rows = []
    for z in (0.03, 0.2):
        env._set_object(0, (0.1, 0.55, z), 0.0)
        mujoco.mj_forward(env.model, env.data)
        diff = np.abs(env.render_image((64, 64)).astype(int) - empty).sum(-1) > 40
        assert diff.sum() > 10, "the object is not visible"
        rows.append(np.nonzero(diff)[0].mean())
    assert rows[1] < rows[0] - 3
    # The table fills the middle of the frame: its rows are wood-coloured (red > blue).
    img = empty[12:36]
    assert (img[..., 0] > img[..., 2]).mean() > 0.7
    env.close()


def test_demonstrator_shows_no_sawyer(sim):
    """No pixel of a demonstrator frame shows a Sawyer geom; a robot frame shows many
    (and its red links: more red pixels than the demonstrator's frame)."""
    from ohil.sim import scene

    robot = sim.make("push")
    demo = sim.make("push", embodiment="demonstrator")
    a, _ = robot.reset(seed=2)
    b, _ = demo.reset(seed=2)

    def sawyer_pixels(env):
        seg = env.segmentation((64, 64))
        return int(np.isin(seg, np.nonzero(env.model.geom_group == scene.ROBOT_GROUP)[0]).sum())

    assert sawyer_pixels(robot) > 20 and sawyer_pixels(demo) == 0
    red = lambda im: ((im[..., 0] > 120) & (im[..., 1] < 50) & (im[..., 2] < 50)).sum()  # noqa: E731
    assert red(a["image"]) > red(b["image"]) + 5
    robot.close()
    demo.close()


@pytest.mark.parametrize("name", ["pick-place", "push", "order-fulfillment-3", "serving-same"])
def test_held_out_textures_never_in_training_tasks(name, sim):
    sampler = sim.ENVS[name]
    train, test = set(split_ids()["train"]), set(split_ids()["test"])
    rng = np.random.default_rng(0)
    for _ in range(200):
        spec = sampler(rng, "train")
        used = {o.texture for o in spec.objects} | set(spec.receptacle_textures)
        assert used <= train
        spec = sampler(rng, "test")
        assert {o.texture for o in spec.objects} | set(spec.receptacle_textures) <= test


def test_a_task_can_be_reset_to_new_placements(sim):
    env = sim.make("order-fulfillment-1")
    env.reset(seed=0)
    task, first = env.task, env.placement
    env.reset(seed=1, options={"task": task})
    assert env.task is task
    assert not np.allclose(env.placement.objects, first.objects)
    env.close()


def test_task_specs_validate():
    obj = tasks.ObjectSpec("box", (0.02, 0.02, 0.02), 0)
    with pytest.raises(ValueError, match="shape"):
        tasks.ObjectSpec("sphere", (0.02, 0.02, 0.02), 0)
    with pytest.raises(ValueError, match="not part of"):
        tasks.TaskSpec("bin", (obj,), (tasks.Primitive("push", "container0"),), (0, 1, 2))
    with pytest.raises(ValueError, match="names an object"):
        tasks.Primitive("pick-place", "bin")


def _views(sim, camera: str, embodiment: str, seeds: range):
    from ohil.sim.visibility import object_views

    env = sim.make("pick-place", embodiment=embodiment, camera=camera, image_size=(64, 64))
    views = []
    for seed in seeds:
        env.reset(seed=seed)
        views += object_views(env)
    env.close()
    return views


@pytest.mark.parametrize("embodiment", ["robot", "demonstrator"])
def test_default_camera_shows_every_object(sim, embodiment):
    """At the start of a primitive the arm (or the hand) hides more than half of an object
    for at most 5% of objects, and every object is at least 5 px across at 64x64: measured
    from segmentation renders with and without the embodiment (``sim.visibility``)."""
    assert sim.EnvConfig().camera == "far"
    views = _views(sim, "far", embodiment, range(40))
    assert len(views) > 100
    hidden = np.array([v.hidden for v in views])
    assert (hidden > 0.5).mean() <= 0.05
    assert min(v.extent for v in views) >= 5
    assert all(v.full_pixels > 0 for v in views), "an object lies outside the frame"


def test_visibility_measure_sees_the_old_cameras_occlusion(sim):
    """The same measure on the first sessions' ``front`` camera finds what the issue
    measured there (the Sawyer hides more than half of an object for over 20% of them):
    the test above can fail."""
    views = _views(sim, "front", "robot", range(40))
    assert (np.array([v.hidden for v in views]) > 0.5).mean() > 0.2


def test_unknown_camera_is_refused(sim):
    with pytest.raises(ValueError, match="unknown camera 'top'"):
        sim.make("push", camera="top")
