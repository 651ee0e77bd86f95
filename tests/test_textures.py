import numpy as np

from ohil.sim import textures as T


def test_bank_size_and_determinism():
    assert len(T.FAMILY_NAMES) >= 37 and T.VARIANTS_PER_FAMILY >= 150
    a = T.texture(1234)
    T.texture.cache_clear()
    b = T.texture(1234)
    assert a.shape == (T.TEXTURE_SIZE, T.TEXTURE_SIZE, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)


def test_committed_split_matches_generator():
    import json

    assert json.loads(T.SPLIT_FILE.read_text()) == T.make_split()


def test_split_holds_out_whole_families_and_a_fifth_of_the_rest():
    ids = T.split_ids()
    train, test = set(ids["train"]) | set(ids["validation"]), set(ids["test"])
    assert not train & test and len(train | test) == T.NUM_TEXTURES
    fams_test_only = [f for f in range(len(T.FAMILY_NAMES)) if not any(T.family_of(t) == f for t in train)]
    assert len(fams_test_only) == T.HELD_OUT_FAMILIES
    for f in range(len(T.FAMILY_NAMES)):
        if f in fams_test_only:
            continue
        held = sum(1 for t in test if T.family_of(t) == f)
        assert held == round(0.2 * T.VARIANTS_PER_FAMILY)
    assert T.split_of(ids["test"][0]) == "test" and T.split_of(ids["train"][0]) == "train"


def test_textures_are_told_apart_at_low_resolution():
    rng = np.random.default_rng(0)
    ids = rng.choice(T.NUM_TEXTURES, 150, replace=False)
    # What an object shows at 64x64 is a few pixels: compare 4x4 block means.
    small = np.stack([T.texture(int(i)).reshape(4, 8, 4, 8, 3).mean(axis=(1, 3)) for i in ids]).reshape(len(ids), -1)
    d = np.abs(small[:, None] - small[None]).mean(-1) + np.eye(len(ids)) * 1e9
    assert d.min() > 3.0, "two textures look alike at low resolution"


def test_bad_texture_id():
    import pytest

    with pytest.raises(ValueError, match="texture id"):
        T.texture(T.NUM_TEXTURES)


def test_validation_split_is_carved_from_training_and_leaves_test_alone():
    ids = T.split_ids()
    train, val, test = (set(ids[s]) for s in T.SPLITS)
    assert not train & val and not train & test and not val & test
    assert len(train | val | test) == T.NUM_TEXTURES
    families = {s: {T.family_of(t) for t in ids[s]} for s in T.SPLITS}
    val_only = families["validation"] - families["train"]
    assert len(val_only) == T.VALIDATION_FAMILIES
    for f in range(len(T.FAMILY_NAMES)):
        if f in val_only or f not in families["train"]:  # whole validation or test families
            continue
        assert sum(T.family_of(t) == f for t in val) == round(T.VALIDATION_VARIANT_FRACTION * T.VARIANTS_PER_FAMILY)
    assert T.split_of(ids["validation"][0]) == "validation"


def test_validation_tasks_use_only_validation_textures():
    import numpy as np

    from ohil import sim

    ids = set(T.split_ids()["validation"])
    for name in ("pick-place", "push", "order-fulfillment-2"):
        spec = sim.ENVS[name](np.random.default_rng(3), "validation")
        used = {o.texture for o in spec.objects} | set(spec.receptacle_textures)
        assert used <= ids
