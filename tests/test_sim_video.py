"""The GIF ground checker (sim.video.checker_ground) is visual only: same physics, same depth image, no new
body; and it is visible: the rendered ground alternates between the two check shades where the world grid
says it should, on the ground plane and on terrain box tops alike."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from sim.cassie_sim import CassieSim
from sim.terrain import Terrain
from sim.video import BOX_TINT, GifRecorder, box_texture, checker_ground


def _top_down(sim, half: float = 2.0, n: int = 81, height: float = 3.0) -> np.ndarray:
    """(n, n, 3) RGB looking straight down at the origin from ``height`` m, image x = world x, image up =
    world y, the ground (z = 0) spanning ``half`` m either side of the centre."""
    p = sim.p
    view = p.computeViewMatrix([0.0, 0.0, height], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    fov = 2 * np.degrees(np.arctan(half / height))
    proj = p.computeProjectionMatrixFOV(fov, 1.0, 0.05, 20.0)
    img = p.getCameraImage(n, n, viewMatrix=view, projectionMatrix=proj, renderer=pb.ER_TINY_RENDERER,
                           flags=pb.ER_NO_SEGMENTATION_MASK)
    return np.reshape(np.asarray(img[2], dtype=np.uint8), (n, n, 4))[:, :, :3]


def _pixel(xy, half=2.0, n=81, height=3.0, z=0.0):
    """Pixel (row, col) of the point ``xy`` at height ``z`` in :func:`_top_down` (pinhole projection)."""
    scale = (n / 2) / (half * (height - z) / height)
    return int(round(n / 2 - 0.5 - xy[1] * scale)), int(round(n / 2 - 0.5 + xy[0] * scale))


def _parity(c, square=0.5):
    return int((np.floor(c[0] / square) + np.floor(c[1] / square)) % 2)


def test_box_texture_layout():
    """Side colour outside the top-face block; inside, texel centres take the parity of their world point."""
    rect = (0.6, 2.6, -1.0, 1.0)
    img = box_texture(rect, 0.5, light=(200, 200, 200), dark=(50, 60, 70), side=(10, 20, 30))
    h, w = img.shape[:2]
    bh, bw = h // 4, w // 4
    assert h == 4 * bh and w == 4 * bw and bw >= 4 * 1 and bh >= 4
    assert (img[: 3 * bh] == (10, 20, 30)).all() and (img[:, : 3 * bw] == (10, 20, 30)).all()
    rng = np.random.default_rng(0)
    for r, c in zip(rng.integers(0, bh, 50), rng.integers(0, bw, 50)):
        x = rect[0] + (c + 0.5) / bw * (rect[1] - rect[0])
        y = rect[2] + (r + 0.5) / bh * (rect[3] - rect[2])
        expect = (50, 60, 70) if _parity((x, y)) == 0 else (200, 200, 200)
        assert tuple(img[3 * bh + r, 3 * bw + c]) == expect
    big = box_texture((-60, 60, -60, 60), 0.5, (1, 1, 1), (0, 0, 0), (9, 9, 9))
    assert big.shape == (960, 960, 3)  # the ground: one texel per check (240 checks), block within 256
    for bad in (dict(rect=(1, 0, 0, 1)), dict(square=0.0), dict(light=(300, 0, 0))):
        kwargs = dict(rect=rect, square=0.5, light=(1, 1, 1), dark=(0, 0, 0), side=(0, 0, 0)) | bad
        with pytest.raises(ValueError):
            box_texture(**kwargs)


@pytest.mark.parametrize(
    "terrain",
    [Terrain.flat(), Terrain.steps(start=0.6), Terrain.potholes(seed=0, walkway=(-2.0, 4.0, -1.0, 1.0))],
    ids=["flat", "steps", "potholes"],
)
def test_checker_is_visual_only(terrain):
    """Two sims from the same reset, one checkered: identical states after 300 ticks under the same torques
    (contact included: it starts in double support on the ground), identical depth images, no new body;
    every terrain body textured; a second call is a no-op."""
    rng = np.random.default_rng(0)
    torques = rng.normal(0.0, 5.0, (300, 10))
    with CassieSim(terrain) as plain, CassieSim(terrain) as checked:
        plain.reset()
        checked.reset()
        n_bodies = checked.p.getNumBodies()
        assert checker_ground(checked, square=0.5) == 1 + len(terrain.boxes)
        assert checked.p.getNumBodies() == n_bodies
        assert checker_ground(checked, square=0.25) == 1 + len(terrain.boxes)
        np.testing.assert_array_equal(plain.depth_image().depth, checked.depth_image().depth)
        for tau in torques:
            plain.step(tau)
            checked.step(tau)
        for a, b in zip(plain.state(), checked.state()):
            np.testing.assert_array_equal(a, b)
        assert plain.contact_forces()["left"].force == pytest.approx(checked.contact_forces()["left"].force)
        np.testing.assert_array_equal(plain.depth_image().depth, checked.depth_image().depth)


def test_checker_visible_on_the_world_grid():
    """Top-down render: the check centres of one parity of the world grid (square 0.5 m, a corner at the
    origin) all have the dark shade, the other parity the light one; without the checker one colour."""
    with CassieSim(Terrain.flat()) as sim:
        sim.reset()
        sim.p.removeBody(sim.robot)  # the ground only
        plain = _top_down(sim).astype(float)
        checker_ground(sim, square=0.5, light=(220, 220, 220), dark=(90, 90, 90))
        img = _top_down(sim).astype(float)
    centres = [(0.25 + 0.5 * i, 0.25 + 0.5 * j) for i in range(-3, 3) for j in range(-3, 3)]
    even = np.array([img[_pixel(c)].mean() for c in centres if _parity(c) == 0])
    odd = np.array([img[_pixel(c)].mean() for c in centres if _parity(c) == 1])
    assert len(even) == len(odd) == 18
    assert np.ptp(even) < 10 and np.ptp(odd) < 10  # each parity one shade ...
    assert odd.mean() > even.mean() + 80  # ... light on odd, dark on even (220 vs 90, under lighting)
    assert np.ptp([plain[_pixel(c)].mean() for c in centres]) < 10


def test_checker_on_box_tops_continues_the_grid():
    """A 5 cm step from x = 0.5 m (a terrain box): its top shows the same world grid with the ground's
    parity (light on odd), tinted towards the box colour (darker than the ground's light checks)."""
    with CassieSim(Terrain.steps(heights=(0.05,), start=0.5, width=2.0)) as sim:
        sim.reset()
        sim.p.removeBody(sim.robot)
        checker_ground(sim, square=0.5, light=(230, 230, 230), dark=(100, 100, 100))
        img = _top_down(sim, half=2.0).astype(float)
    ground = [(-0.25 - 0.5 * i, -0.75 + 0.5 * j) for i in range(3) for j in range(4)]
    box = [(0.75 + 0.5 * i, -0.75 + 0.5 * j) for i in range(2) for j in range(4)]
    g = {k: np.array([img[_pixel(c)].mean() for c in ground if _parity(c) == k]) for k in (0, 1)}
    b = {k: np.array([img[_pixel(c, z=0.05)].mean() for c in box if _parity(c) == k]) for k in (0, 1)}
    assert g[1].mean() > g[0].mean() + 80 and b[1].mean() > b[0].mean() + 30
    assert max(np.ptp(v) for v in (*g.values(), *b.values())) < 10
    assert 0 < BOX_TINT < 1 and b[1].mean() < g[1].mean() - 10  # tinted: the step stays visible


def test_recorder_checker_option():
    with CassieSim(Terrain.flat()) as sim:
        sim.reset()
        assert GifRecorder(sim, checker=None).checkered == 0
        rec = GifRecorder(sim, fps=20, width=80, height=60)
        assert rec.checkered == 1
        rec.capture(force=True)
        assert rec.frames[0].shape == (60, 80, 3)
