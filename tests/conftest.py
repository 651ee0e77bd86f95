"""Shared fixtures. Rendering runs headless (``ohil.sim`` picks EGL or OSMesa)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def sim():
    from ohil import sim as sim_module

    return sim_module
