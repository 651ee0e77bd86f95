"""Procedural texture bank: 40 pattern families x 150 variants, each made from its id.

A texture id is ``family * VARIANTS_PER_FAMILY + variant``. Families differ in pattern
(stripes, checkers, dots, noise, gradients, ...); variants of a family differ in colours,
scale and phase. Everything is a pure function of the id, so a data set only needs to
store ids. Three splits live in ``texture_split.json`` beside this file: ``test`` (held
out: 3 whole families plus 20% of the variants of every other family), ``validation``
(carved from what is left: 3 more whole families plus 10% of the variants of every other
family; every pilot and choice is judged on it) and ``train`` (the rest).
:func:`make_split` regenerates the file and a test checks the two agree.
"""

from __future__ import annotations

import colorsys
import json
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np

from ohil.errors import UserError

VARIANTS_PER_FAMILY = 150
TEXTURE_SIZE = 32
SPLIT_FILE = Path(__file__).with_name("texture_split.json")
HELD_OUT_FAMILIES = 3
HELD_OUT_VARIANT_FRACTION = 0.2
VALIDATION_FAMILIES = 3
VALIDATION_VARIANT_FRACTION = 0.1
SPLIT_SEED = 20190301
SPLITS = ("train", "validation", "test")

Pattern = Callable[[np.ndarray, np.ndarray, np.random.Generator, float], np.ndarray]
"""(u, v, rng, scale) -> values in [0, 1] (or a small integer index), u, v in [0, 1)."""


def _noise(u: np.ndarray, v: np.ndarray, rng: np.random.Generator, cells: int) -> np.ndarray:
    """Smooth value noise, bilinearly interpolated from a random ``cells`` x ``cells`` grid."""
    grid = rng.random((cells + 1, cells + 1))
    x, y = u * cells, v * cells
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    fx, fy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    a, b = grid[y0, x0], grid[y0, x0 + 1]
    c, d = grid[y0 + 1, x0], grid[y0 + 1, x0 + 1]
    return (a * (1 - fx) + b * fx) * (1 - fy) + (c * (1 - fx) + d * fx) * fy


def _stripes(angle: float, duty: float = 0.5) -> Pattern:
    def f(u, v, rng, scale):
        t = np.cos(angle) * u + np.sin(angle) * v
        return ((t * scale + rng.random()) % 1.0 < duty).astype(float)

    return f


def _checker(rotated: bool) -> Pattern:
    def f(u, v, rng, scale):
        a, b = (u + v, u - v) if rotated else (u, v)
        phase = rng.random(2)
        return (np.floor(a * scale / 2 + phase[0]) + np.floor(b * scale / 2 + phase[1])) % 2

    return f


def _dots(hexagonal: bool, radius: float = 0.3) -> Pattern:
    def f(u, v, rng, scale):
        n = max(2, round(scale / 2))
        y = v * n + rng.random()
        x = u * n + (0.5 * (np.floor(y) % 2) if hexagonal else 0.0)
        dx, dy = x % 1 - 0.5, y % 1 - 0.5
        return (dx * dx + dy * dy < radius * radius).astype(float)

    return f


def _rings(u, v, rng, scale):
    c = 0.3 + 0.4 * rng.random(2)
    return ((np.hypot(u - c[0], v - c[1]) * scale + rng.random()) % 1.0 < 0.5).astype(float)


def _radial_gradient(u, v, rng, scale):
    c = 0.3 + 0.4 * rng.random(2)
    return np.clip(np.hypot(u - c[0], v - c[1]) * 1.6, 0, 1)


def _linear_gradient(angle: float) -> Pattern:
    def f(u, v, rng, scale):
        t = np.cos(angle) * (u - 0.5) + np.sin(angle) * (v - 0.5)
        return np.clip(t * (1.0 + 0.2 * rng.random()) + 0.5, 0, 1)

    return f


def _value_noise(u, v, rng, scale):
    return _noise(u, v, rng, max(2, round(scale / 2)))


def _voronoi(u, v, rng, scale):
    n = max(3, round(scale))
    pts = rng.random((n, 2))
    d = np.stack([np.hypot(u - p[0], v - p[1]) for p in pts])
    return (np.argmin(d, axis=0) % 3).astype(float) / 2.0


def _grid_lines(u, v, rng, scale):
    ph = rng.random(2)
    return (((u * scale + ph[0]) % 1 < 0.2) | ((v * scale + ph[1]) % 1 < 0.2)).astype(float)


def _plaid(u, v, rng, scale):
    ph = rng.random(2)
    a = ((u * scale + ph[0]) % 1 < 0.35).astype(float)
    b = ((v * scale + ph[1]) % 1 < 0.35).astype(float)
    return (a + b) / 2.0


def _waves(u, v, rng, scale):
    return 0.5 + 0.5 * np.sin(2 * np.pi * (v * scale + 0.15 * np.sin(2 * np.pi * u * 2) + rng.random()))


def _zigzag(u, v, rng, scale):
    tri = np.abs((u * scale) % 1 - 0.5)
    return ((v * scale + tri + rng.random()) % 1 < 0.5).astype(float)


def _sawtooth(u, v, rng, scale):
    return (u * scale + rng.random()) % 1.0


def _crosses(u, v, rng, scale):
    n = max(2, round(scale / 2))
    x, y = (u * n + rng.random()) % 1 - 0.5, (v * n + rng.random()) % 1 - 0.5
    return (((np.abs(x) < 0.1) & (np.abs(y) < 0.35)) | ((np.abs(y) < 0.1) & (np.abs(x) < 0.35))).astype(float)


def _spiral(u, v, rng, scale):
    x, y = u - 0.5, v - 0.5
    t = np.arctan2(y, x) / (2 * np.pi) + np.hypot(x, y) * scale * 0.5
    return ((t + rng.random()) % 1 < 0.5).astype(float)


def _bricks(u, v, rng, scale):
    n = max(2, round(scale / 2))
    y = v * n + rng.random()
    x = u * n / 2 + 0.5 * (np.floor(y) % 2)
    return (((y % 1) > 0.15) & ((x % 1) > 0.08)).astype(float)


def _three_stripes(u, v, rng, scale):
    return np.floor((v * scale / 1.5 + rng.random()) % 3) / 2.0


def _quadrants(u, v, rng, scale):
    c = 0.35 + 0.3 * rng.random(2)
    return ((u > c[0]).astype(float) + (v > c[1]).astype(float)) / 2.0


def _bullseye(u, v, rng, scale):
    return (np.hypot(u - 0.5, v - 0.5) < 0.2 + 0.15 * rng.random()).astype(float)


def _frame(u, v, rng, scale):
    w = 0.1 + 0.12 * rng.random()
    return ((u < w) | (u > 1 - w) | (v < w) | (v > 1 - w)).astype(float)


def _star(u, v, rng, scale):
    k = 3 + int(rng.integers(0, 5))
    ang = np.arctan2(v - 0.5, u - 0.5)
    return (np.hypot(u - 0.5, v - 0.5) < 0.25 + 0.12 * np.cos(k * ang + rng.random() * 6)).astype(float)


def _marble(u, v, rng, scale):
    n = _noise(u, v, rng, 4)
    return 0.5 + 0.5 * np.sin(2 * np.pi * (u * scale * 0.5 + 2.0 * n))


def _speckle(u, v, rng, scale):
    return (rng.random(u.shape) < 0.35).astype(float)


def _wood(u, v, rng, scale):
    n = _noise(u, v, rng, 3)
    return ((np.hypot(u - 0.1, v + 0.3) * scale + 1.5 * n) % 1.0 < 0.5).astype(float)


def _posterized(u, v, rng, scale):
    return np.floor(np.clip(u * 0.7 + v * 0.3 + 0.1 * rng.random(), 0, 0.999) * 4) / 3.0


def _checker_dots(u, v, rng, scale):
    n = max(2, round(scale / 2))
    x, y = u * n + rng.random(), v * n
    cell = (np.floor(x) + np.floor(y)) % 2
    dot = np.hypot(x % 1 - 0.5, y % 1 - 0.5) < 0.25
    return np.where(dot, 1 - cell, cell)


def _houndstooth(u, v, rng, scale):
    n = max(2, round(scale / 2))
    x, y = (u * n + rng.random()) % 1, (v * n) % 1
    return (((x < 0.5) & (y < 0.5)) | ((x + y) % 1 < 0.25)).astype(float)


def _scales(u, v, rng, scale):
    n = max(2, round(scale / 2))
    y = v * n
    x = u * n + 0.5 * (np.floor(y) % 2) + rng.random()
    return (np.hypot(x % 1 - 0.5, y % 1) < 0.5).astype(float)


def _moire(u, v, rng, scale):
    c = rng.random(4)
    a = np.hypot(u - c[0], v - c[1]) * scale
    b = np.hypot(u - c[2], v - c[3]) * scale
    return (np.sin(2 * np.pi * a) * np.sin(2 * np.pi * b) > 0).astype(float)


def _halves(u, v, rng, scale):
    angle = rng.random() * np.pi
    return ((np.cos(angle) * (u - 0.5) + np.sin(angle) * (v - 0.5)) > 0).astype(float)


def _triangles(u, v, rng, scale):
    n = max(2, round(scale / 2))
    x, y = (u * n + rng.random()) % 1, (v * n) % 1
    return (y > x).astype(float)


def _diamonds(u, v, rng, scale):
    n = max(2, round(scale / 2))
    x, y = (u * n + rng.random()) % 1 - 0.5, (v * n) % 1 - 0.5
    return (np.abs(x) + np.abs(y) < 0.3).astype(float)


FAMILIES: dict[str, Pattern] = {
    "stripes-horizontal": _stripes(np.pi / 2),
    "stripes-vertical": _stripes(0.0),
    "stripes-diagonal": _stripes(np.pi / 4),
    "stripes-antidiagonal": _stripes(3 * np.pi / 4),
    "stripes-thin": _stripes(np.pi / 2, duty=0.2),
    "checkers": _checker(rotated=False),
    "checkers-diagonal": _checker(rotated=True),
    "dots-grid": _dots(hexagonal=False),
    "dots-hexagonal": _dots(hexagonal=True),
    "dots-large": _dots(hexagonal=False, radius=0.45),
    "rings": _rings,
    "gradient-radial": _radial_gradient,
    "gradient-horizontal": _linear_gradient(0.0),
    "gradient-vertical": _linear_gradient(np.pi / 2),
    "gradient-diagonal": _linear_gradient(np.pi / 4),
    "noise": _value_noise,
    "voronoi": _voronoi,
    "grid-lines": _grid_lines,
    "plaid": _plaid,
    "waves": _waves,
    "zigzag": _zigzag,
    "sawtooth": _sawtooth,
    "crosses": _crosses,
    "spiral": _spiral,
    "bricks": _bricks,
    "stripes-three-colour": _three_stripes,
    "quadrants": _quadrants,
    "bullseye": _bullseye,
    "frame": _frame,
    "star": _star,
    "marble": _marble,
    "speckle": _speckle,
    "wood": _wood,
    "posterized": _posterized,
    "checker-dots": _checker_dots,
    "houndstooth": _houndstooth,
    "scales": _scales,
    "moire": _moire,
    "halves": _halves,
    "triangles": _triangles,
    "diamonds": _diamonds,
}
FAMILY_NAMES: tuple[str, ...] = tuple(FAMILIES)
NUM_TEXTURES = len(FAMILIES) * VARIANTS_PER_FAMILY


def family_of(texture_id: int) -> int:
    """The family index of a texture id."""
    return check_texture_id(texture_id) // VARIANTS_PER_FAMILY


def check_texture_id(texture_id: int) -> int:
    if not 0 <= int(texture_id) < NUM_TEXTURES:
        raise UserError(f"texture id {texture_id} is outside [0, {NUM_TEXTURES}); ids come from the bank")
    return int(texture_id)


def _palette(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` colours (RGB in [0, 1]) with well-separated hues and values."""
    hue0 = rng.random()
    colours = []
    for k in range(n):
        hue = (hue0 + k / n + 0.08 * rng.normal()) % 1.0
        sat = 0.45 + 0.55 * rng.random()
        val = (0.35 + 0.3 * rng.random()) if k % 2 else (0.7 + 0.3 * rng.random())
        colours.append(colorsys.hsv_to_rgb(hue, sat, val))
    return np.asarray(colours)


@cache
def texture(texture_id: int, size: int = TEXTURE_SIZE) -> np.ndarray:
    """The texture with this id as a ``(size, size, 3)`` uint8 RGB image (read-only)."""
    texture_id = check_texture_id(texture_id)
    family = texture_id // VARIANTS_PER_FAMILY
    rng = np.random.default_rng([SPLIT_SEED, texture_id])
    pattern = FAMILIES[FAMILY_NAMES[family]]
    scale = float(rng.uniform(2.0, 6.0))
    colours = _palette(rng, 3)
    v, u = np.meshgrid(np.arange(size) / size, np.arange(size) / size, indexing="ij")
    t = np.clip(pattern(u, v, rng, scale), 0.0, 1.0)
    # Map t in [0, 1] piecewise-linearly through the three colours.
    lo = np.clip(t * 2, 0, 1)[..., None]
    hi = np.clip(t * 2 - 1, 0, 1)[..., None]
    rgb = colours[0] * (1 - lo) + colours[1] * lo * (1 - hi) + colours[2] * hi
    out = np.round(rgb * 255).astype(np.uint8)
    out.setflags(write=False)
    return out


def make_split(seed: int = SPLIT_SEED) -> dict:
    """The three splits: the held-out ``test`` textures (whole families and, for the others,
    20% of their variants), then ``validation`` carved from the rest the same way (its own
    draws, so the test split does not depend on it)."""
    rng = np.random.default_rng(seed)
    n_fam = len(FAMILY_NAMES)
    held_families = sorted(int(f) for f in rng.choice(n_fam, HELD_OUT_FAMILIES, replace=False))
    n_held = round(HELD_OUT_VARIANT_FRACTION * VARIANTS_PER_FAMILY)
    held_variants = {
        FAMILY_NAMES[f]: sorted(int(v) for v in rng.choice(VARIANTS_PER_FAMILY, n_held, replace=False))
        for f in range(n_fam)
    }
    vrng = np.random.default_rng([seed, 1])
    free = [f for f in range(n_fam) if f not in held_families]
    val_families = sorted(int(f) for f in vrng.choice(free, VALIDATION_FAMILIES, replace=False))
    n_val = round(VALIDATION_VARIANT_FRACTION * VARIANTS_PER_FAMILY)
    val_variants = {}
    for f in range(n_fam):
        left = [v for v in range(VARIANTS_PER_FAMILY) if v not in set(held_variants[FAMILY_NAMES[f]])]
        val_variants[FAMILY_NAMES[f]] = sorted(int(v) for v in vrng.choice(left, n_val, replace=False))
    return {
        "seed": seed,
        "variants_per_family": VARIANTS_PER_FAMILY,
        "families": list(FAMILY_NAMES),
        "held_out_families": [FAMILY_NAMES[f] for f in held_families],
        "held_out_variants": held_variants,
        "validation_families": [FAMILY_NAMES[f] for f in val_families],
        "validation_variants": val_variants,
    }


@cache
def split_ids() -> dict[str, tuple[int, ...]]:
    """Texture ids of the ``train``, ``validation`` and ``test`` (held-out) splits, from the
    committed file."""
    try:
        spec = json.loads(SPLIT_FILE.read_text())
        spec["validation_families"], spec["validation_variants"]  # noqa: B018 - present since the validation split
    except (OSError, json.JSONDecodeError, KeyError) as err:
        raise RuntimeError(
            f"cannot read the texture split {SPLIT_FILE}: {err!r}; restore it from git or run "
            "`python -m ohil.sim.textures` to regenerate it"
        ) from err
    if spec["families"] != list(FAMILY_NAMES) or spec["variants_per_family"] != VARIANTS_PER_FAMILY:
        raise RuntimeError(f"{SPLIT_FILE} was made for another texture bank; regenerate it")
    held_families = {FAMILY_NAMES.index(name) for name in spec["held_out_families"]}
    val_families = {FAMILY_NAMES.index(name) for name in spec["validation_families"]}
    out = {s: [] for s in SPLITS}
    for f, name in enumerate(FAMILY_NAMES):
        held, val = set(spec["held_out_variants"][name]), set(spec["validation_variants"][name])
        for variant in range(VARIANTS_PER_FAMILY):
            tid = f * VARIANTS_PER_FAMILY + variant
            if f in held_families or variant in held:
                out["test"].append(tid)
            elif f in val_families or variant in val:
                out["validation"].append(tid)
            else:
                out["train"].append(tid)
    return {s: tuple(v) for s, v in out.items()}


def split_of(texture_id: int) -> str:
    """``"train"``, ``"validation"`` or ``"test"`` for a texture id."""
    return _split_map()[check_texture_id(texture_id)]


@cache
def _split_map() -> dict[int, str]:
    return {t: s for s, ids in split_ids().items() for t in ids}


if __name__ == "__main__":
    SPLIT_FILE.write_text(json.dumps(make_split(), indent=1) + "\n")
    print(f"wrote {SPLIT_FILE}")
