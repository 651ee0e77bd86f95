import pytest

from ohil.sim import rendering


def test_backend_chosen_or_respected():
    import os

    assert os.environ["MUJOCO_GL"] in ("egl", "osmesa", "glfw")


def test_missing_backend_names_the_packages(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(rendering, "_loadable", lambda libs: False)
    with pytest.raises(rendering.RenderingUnavailableError, match="libegl1.*libosmesa6"):
        rendering.select_gl_backend()


def test_user_choice_is_kept(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    assert rendering.select_gl_backend() == "osmesa"
