import json

import pytest

from ohil.config import PRESETS, DataConfig, EnvConfig, get_preset, save_json


def test_four_presets_exist():
    assert set(PRESETS) == {"tiny", "quickstart", "default", "paper"}
    assert get_preset("paper").data.pick_place_subtasks == 1800
    assert get_preset("paper").data.demos_per_subtask == 8


def test_unknown_preset_names_choices():
    with pytest.raises(ValueError, match="unknown preset 'huge'.*default"):
        get_preset("huge")


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"image_size": (8, 64)}, "image_size"),
        ({"image_size": (64,)}, "image_size"),
        ({"embodiment": "alien"}, "embodiment"),
        ({"texture_split": "val"}, "texture split"),
        ({"frame_skip": 0}, "positive"),
    ],
)
def test_env_config_rejects_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        EnvConfig(**kwargs)


def test_data_config_needs_two_demos():
    with pytest.raises(ValueError, match="demos_per_subtask"):
        DataConfig(demos_per_subtask=1)


def test_save_json_is_atomic_and_roundtrips(tmp_path):
    path = tmp_path / "sub" / "config.json"
    save_json(path, get_preset("tiny"))
    data = json.loads(path.read_text())
    assert data["name"] == "tiny" and data["env"]["image_size"] == [32, 32]
    assert [p.name for p in path.parent.iterdir()] == ["config.json"]  # no temp file left
