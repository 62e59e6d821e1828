"""perception.regions against brute-force recomputation on synthetic maps with a pothole and a step."""

import numpy as np
import pytest
from scipy import ndimage

from perception.heightmap import HeightMap
from perception.planner import PlannerMap
from perception.regions import foot_kernel_cells, grow_box, safe_centre_mask, safe_region

CELL = 0.02


def _map(heights: np.ndarray, steppable: np.ndarray) -> PlannerMap:
    hm = HeightMap(heights, np.ones(heights.shape, np.int64), np.array([0.0, -0.6]), CELL)
    return PlannerMap(hm, heights, steppable, np.zeros_like(heights), (-1.0, 1.0), None, None)


def _terrain():
    """1.6 x 1.2 m: a 0.25 m pothole 5 cm deep at (0.8, 0.0) and a 5 cm step up from x = 1.3 m; the cells
    within 4 cm of the hole's rim and the step's edge not steppable (as gradient and erosion make them)."""
    ny, nx = 60, 80
    x = (np.arange(nx) + 0.5) * CELL
    y = -0.6 + (np.arange(ny) + 0.5) * CELL
    X, Y = np.meshgrid(x, y)
    hole = (np.abs(X - 0.8) < 0.125) & (np.abs(Y) < 0.125)
    h = np.where(hole, -0.05, 0.0) + np.where(X > 1.3, 0.05, 0.0)
    floor = (np.abs(X - 0.8) < 0.085) & (np.abs(Y) < 0.085)
    near_rim = (np.abs(X - 0.8) < 0.165) & (np.abs(Y) < 0.165) & ~floor
    steppable = ~near_rim & (np.abs(X - 1.3) > 0.04)
    return _map(h, steppable), X, Y


def _brute_safe(pmap, half_length, half_width, yaw, tol):
    hm = pmap.height_map
    X, Y = hm.centers()
    out = np.zeros(hm.shape, bool)
    c, s = np.cos(yaw), np.sin(yaw)
    half = 0.5 * CELL + 1e-9
    for iy in range(hm.shape[0]):
        for ix in range(hm.shape[1]):
            dx, dy = X - X[iy, ix], Y - Y[iy, ix]
            cover = ((np.abs(c * dx + s * dy) <= half_length + half)
                     & (np.abs(-s * dx + c * dy) <= half_width + half))
            # the foot must stay on the map: count covered cells against the kernel's size
            if cover.sum() != foot_kernel_cells(half_length, half_width, yaw, CELL).sum():
                continue
            hs = hm.heights[cover]
            out[iy, ix] = pmap.steppable[cover].all() and np.ptp(hs) < tol
    return out


def test_kernel_is_the_rasterized_rectangle():
    k = foot_kernel_cells(0.1, 0.03, 0.0, CELL)
    assert k.shape[0] == k.shape[1] and k.shape[0] % 2 == 1
    rows, cols = np.nonzero(k)
    assert np.ptp(cols) + 1 == 11 and np.ptp(rows) + 1 == 5 and k.sum() == 55  # |x| <= 0.11, |y| <= 0.04
    np.testing.assert_array_equal(foot_kernel_cells(0.1, 0.03, np.pi / 2, CELL), k.T)
    with pytest.raises(ValueError):
        foot_kernel_cells(0.1, 0.03, 0.0, 0.0)


@pytest.mark.parametrize("yaw", [0.0, 0.4])
def test_safe_mask_equals_brute_force(yaw):
    pmap, X, Y = _terrain()
    mask = safe_centre_mask(pmap, 0.1, 0.03, yaw)
    np.testing.assert_array_equal(mask, _brute_safe(pmap, 0.1, 0.03, yaw, 0.01))
    # the hole's 25 cm floor is wider than the foot, minus the rim: some centres inside are safe at yaw 0
    assert mask.any() and not mask[np.abs(X - 1.3) < 0.05].any()


def test_grow_box_is_safe_and_maximal():
    pmap, X, Y = _terrain()
    mask = safe_centre_mask(pmap, 0.1, 0.03, 0.0)
    rng = np.random.default_rng(0)
    seeds = np.argwhere(mask)
    for iy, ix in seeds[rng.choice(len(seeds), 20, replace=False)]:
        y0, y1, x0, x1 = grow_box(mask, int(iy), int(ix), 5)
        assert mask[y0 : y1 + 1, x0 : x1 + 1].all() and y0 <= iy <= y1 and x0 <= ix <= x1
        ny, nx = mask.shape
        if y0 > 0 and iy - y0 < 5:
            assert not mask[y0 - 1, x0 : x1 + 1].all()  # could have grown
        if y1 < ny - 1 and y1 - iy < 5:
            assert not mask[y1 + 1, x0 : x1 + 1].all()
        if x0 > 0 and ix - x0 < 5:
            assert not mask[y0 : y1 + 1, x0 - 1].all()
        if x1 < nx - 1 and x1 - ix < 5:
            assert not mask[y0 : y1 + 1, x1 + 1].all()
    with pytest.raises(ValueError):
        grow_box(mask, 30, 40, 5)  # the centre of the hole's rim area is not safe


def test_safe_region_moves_to_the_nearest_safe_cell():
    pmap, X, Y = _terrain()
    mask = safe_centre_mask(pmap, 0.1, 0.03, 0.0)
    # a foothold on the hole's rim: moved to the nearest safe cell (brute force), box all safe
    want = np.array([0.66, 0.05])
    r = safe_region(pmap, want, mask, max_half_size=0.1)
    d = np.hypot(X[mask] - want[0], Y[mask] - want[1])
    assert r.moved and r.distance == pytest.approx(d.min(), abs=1e-9)
    hm = pmap.height_map
    gx = np.arange(r.lo[0], r.hi[0] + 1e-9, CELL)
    gy = np.arange(r.lo[1], r.hi[1] + 1e-9, CELL)
    pts = np.stack(np.meshgrid(gx, gy), -1).reshape(-1, 2)
    iy, ix, inside = hm.cell_index(pts)
    assert inside.all() and mask[iy, ix].all()
    assert np.ptp(hm.heights[iy, ix]) < 0.01 and r.centre[2] == pytest.approx(hm.heights[iy[0], ix[0]])
    assert r.contains(r.centre) and np.all(r.hi - r.lo <= 0.2 + 1e-9)
    # a safe foothold stays where it is, inside its box
    ok = safe_region(pmap, np.array([0.3, -0.3]), mask)
    assert not ok.moved and ok.distance == 0.0 and ok.contains([0.3, -0.3])
    # out of reach of any safe cell / nothing safe
    assert safe_region(pmap, want, mask, max_move=0.01) is None
    assert safe_region(pmap, want, np.zeros_like(mask)) is None


def _placements(mask, half_length, half_width, yaw):
    """Every placement of the foot rectangle (rasterized as :func:`foot_kernel_cells`) at heading ``yaw``
    that lies wholly in ``mask`` and on the grid, by enumeration: ``(iy, ix)`` of its centre cell and the
    ``(cy, cx)`` index arrays of the cells it covers."""
    ny, nx = mask.shape
    kernel = foot_kernel_cells(half_length, half_width, yaw, CELL).astype(bool)
    r = kernel.shape[0] // 2
    dy, dx = np.nonzero(kernel)
    dy, dx = dy - r, dx - r
    for iy in range(ny):
        for ix in range(nx):
            cy, cx = iy + dy, ix + dx
            if cy.min() >= 0 and cx.min() >= 0 and cy.max() < ny and cx.max() < nx and mask[cy, cx].all():
                yield iy, ix, cy, cx


def _brute_fit(mask, half_length, half_width, headings):
    """Cells of ``mask`` under some foot rectangle that lies wholly in ``mask`` and on the grid, at one of
    the headings ``k pi / headings``, by enumerating every placement (:func:`_placements`)."""
    out = np.zeros_like(mask)
    for k in range(headings):
        for _, _, cy, cx in _placements(mask, half_length, half_width, k * np.pi / headings):
            out[cy, cx] = True
    return out & mask


@pytest.mark.parametrize("seed", [0, 1])
def test_foot_fit_mask_equals_brute_force(seed):
    """``perception.heightmap.foot_fit_mask`` against every placement of the rotated foot: on random
    blobs and a pothole too small for the foot, whose floor it removes while the walkway stays."""
    from perception.heightmap import foot_fit_mask

    rng = np.random.default_rng(seed)
    pmap, X, Y = _terrain()
    mask = pmap.steppable & (rng.random(pmap.steppable.shape) > 0.02)  # pepper: small holes everywhere
    fit = foot_fit_mask(mask, 0.12, 0.03, CELL, headings=4)
    np.testing.assert_array_equal(fit, _brute_fit(mask, 0.12, 0.03, 4))
    floor = (np.abs(X - 0.8) < 0.085) & (np.abs(Y) < 0.085)
    assert pmap.steppable[floor].all() and not fit[floor].any()  # 16 cm of floor: no 24 cm foot
    far = (np.abs(X - 0.8) > 0.4) & (np.abs(X - 1.3) > 0.2) & (X > 0.2) & (np.abs(Y) < 0.4)
    assert fit[far].mean() > 0.5  # the pepper removes some, but the walkway mostly stays


@pytest.mark.parametrize("seed", [0, 1])
def test_foot_holding_regions_against_labelled_regions_and_every_placement(seed):
    """``perception.heightmap.foot_holding_regions`` against scipy's labelling of the 8-connected regions and
    every placement of the foot: a region stays whole when one placement fits in it, else it goes. On the
    peppered walkway with the 17 cm floor of a 25 cm pothole: the floor goes, the walkway stays with its
    cells by the rim. An 18 x 40 cm floor holds the ±9 cm foot across the heading only."""
    from perception.heightmap import foot_holding_regions

    def brute(mask, half_length, yaw):
        labels, _ = ndimage.label(mask, structure=np.ones((3, 3)))
        keep = {int(labels[iy, ix]) for iy, ix, _, _ in _placements(mask, half_length, 0.03, yaw)}
        return np.isin(labels, sorted(keep)) & mask

    rng = np.random.default_rng(seed)
    pmap, X, Y = _terrain()
    mask = pmap.steppable & (rng.random(pmap.steppable.shape) > 0.02)
    for yaw in (0.0, 0.4):
        regions = foot_holding_regions(mask, 0.12, 0.03, yaw, CELL)
        np.testing.assert_array_equal(regions, brute(mask, 0.12, yaw))
    floor = (np.abs(X - 0.8) < 0.085) & (np.abs(Y) < 0.085)
    assert mask[floor].any() and not regions[floor].any()
    by_rim = mask & ~floor & (np.abs(X - 0.8) < 0.2) & (np.abs(Y) < 0.2)
    assert by_rim.any() and regions[by_rim].all()  # foot_fit_mask drops some of these, this keeps them
    long_floor = (np.abs(X - 0.8) < 0.09) & (np.abs(Y) < 0.2)
    for yaw, holds in ((0.0, False), (np.pi / 2, True)):
        regions = foot_holding_regions(long_floor, 0.09, 0.03, yaw, CELL)
        np.testing.assert_array_equal(regions, brute(long_floor, 0.09, yaw))
        assert regions[long_floor].all() == holds and regions[long_floor].any() == holds


def test_steppable_mask_with_foot_fit_drops_a_small_floor_only():
    """``SteppabilityConfig.fit_half_length``: the only cells it removes from the steppable mask of a
    synthetic map with a 25 cm hole, 5 cm deep, are the hole's floor (the walkway is unchanged)."""
    from perception.heightmap import SteppabilityConfig, steppable_mask

    ny, nx = 60, 80
    X, Y = np.meshgrid((np.arange(nx) + 0.5) * CELL, -0.6 + (np.arange(ny) + 0.5) * CELL)
    hole = (np.abs(X - 0.8) < 0.125) & (np.abs(Y) < 0.125)
    hm = HeightMap(np.where(hole, -0.05, 0.0), np.ones((ny, nx), np.int64), np.array([0.0, -0.6]), CELL)
    plain, _ = steppable_mask(hm, (-0.25, 0.25), SteppabilityConfig())
    fit = SteppabilityConfig(fit_half_length=0.12, fit_half_width=0.03)
    fitted, _ = steppable_mask(hm, (-0.25, 0.25), fit)
    assert plain[hole].any() and not fitted[hole].any()
    np.testing.assert_array_equal(fitted[~hole], plain[~hole])
    with pytest.raises(ValueError, match="fit_headings"):
        SteppabilityConfig(fit_headings=0)
