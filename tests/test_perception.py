"""perception: camera convention, extrinsics, height map, steppability, foothold queries, calibration noise.

Oracles: analytic ray casting of box terrains (perception.synthetic) and their exact height function,
brute-force per-cell quantiles and nearest cells, full 4x4 transforms, PyBullet's own renderer.
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perception import (
    Extrinsics,
    FootholdPlanner,
    FootholdPlannerConfig,
    HeightMapConfig,
    NoFootholdError,
    PinholeCamera,
    SteppabilityConfig,
    as_transform,
    transform_points,
)
from perception.calibration import calibration_noise_errors, summarize
from perception.heightmap import reduce_cells, terrain_gradient
from perception.synthetic import (
    Box,
    body_pose,
    flat,
    look_at_pose,
    pothole,
    render_depth,
    step,
    terrain_height,
)

CAM = PinholeCamera.from_fov(64, 48, 60.0, 0.05, 5.0)
EXTR = Extrinsics.forward_looking(np.deg2rad(50.0), (0.1, 0.0, 0.0))
POSE = body_pose((0.0, 0.0, 1.0))


def _depth(boxes, cam=CAM, pose=POSE, extr=EXTR):
    return render_depth(cam, pose @ extr.matrix(), boxes)


def _safe_cells(hm, boxes, margin):
    """Cells whose whole neighbourhood of radius ``margin`` (m) has one terrain height (away from edges)."""
    xs, ys = hm.centers()
    xy = np.column_stack([xs.ravel(), ys.ravel()])
    h0 = terrain_height(boxes, xy)
    same = np.ones(len(xy), bool)
    for dx in (-margin, 0, margin):
        for dy in (-margin, 0, margin):
            same &= terrain_height(boxes, xy + [dx, dy]) == h0
    return same.reshape(hm.shape), h0.reshape(hm.shape)


# -- camera ------------------------------------------------------------------------------------------------


def test_axis_convention_optical():
    cam = PinholeCamera.from_fov(5, 3, 60.0)  # odd sizes: pixel (2, 1) is the principal point
    depth = np.full(cam.shape, 2.0)
    pts = cam.deproject(depth).reshape(3, 5, 3)
    np.testing.assert_allclose(pts[1, 2], [0.0, 0.0, 2.0])  # straight ahead: +z
    assert pts[1, 3, 0] > 0 and abs(pts[1, 3, 1]) < 1e-12  # right of centre: +x
    assert pts[2, 2, 1] > 0 and abs(pts[2, 2, 0]) < 1e-12  # below centre: +y
    np.testing.assert_allclose(pts[..., 2], 2.0)  # depth is z, not ray length
    # tan(fov/2) = (H/2) / fy
    assert cam.fy == pytest.approx(1.5 / np.tan(np.deg2rad(30.0)))


def test_deproject_project_roundtrip_and_bad_shape():
    cam = PinholeCamera(8, 6, 7.0, 9.0, 3.2, 2.1, 0.1, 10.0)
    depth = np.random.default_rng(0).uniform(0.5, 3.0, cam.shape)
    pts = cam.deproject(depth)
    uv = cam.project(pts)
    vv, uu = np.mgrid[0:6, 0:8]
    np.testing.assert_allclose(uv, np.column_stack([uu.ravel(), vv.ravel()]), atol=1e-12)
    with pytest.raises(ValueError, match="shape"):
        cam.deproject(np.ones((5, 8)))
    with pytest.raises(ValueError):
        PinholeCamera(8, 6, -1.0, 1.0, 0, 0)
    with pytest.raises(ValueError):
        PinholeCamera(8, 6, 1.0, 1.0, 0, 0, near=2.0, far=1.0)


def test_depth_buffer_and_projection_matrix_against_opengl_pipeline():
    """Project camera points with the 4x4 OpenGL matrix (ideal rasterizer, pixel-centre sampling) and
    recover pixel coordinates and metric depth from NDC and the depth buffer."""
    cam = PinholeCamera(40, 30, 35.0, 33.0, 18.3, 16.1, 0.05, 5.0)
    P = np.array(cam.opengl_projection_matrix(sample_offset=(0.5, 0.5))).reshape(4, 4, order="F")
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-0.5, 0.5, 50), rng.uniform(-0.5, 0.5, 50), rng.uniform(0.3, 4.0, 50)])
    gl = pts * [1.0, -1.0, -1.0]  # optical -> OpenGL camera axes
    clip = np.column_stack([gl, np.ones(50)]) @ P.T
    ndc = clip[:, :3] / clip[:, 3:]
    u = (ndc[:, 0] + 1) / 2 * cam.width - 0.5
    v = (1 - ndc[:, 1]) / 2 * cam.height - 0.5
    np.testing.assert_allclose(np.column_stack([u, v]), cam.project(pts), atol=1e-9)
    buf = (ndc[:, 2] + 1) / 2
    np.testing.assert_allclose(cam.depth_from_buffer(buf), pts[:, 2], rtol=1e-9)
    np.testing.assert_allclose(cam.depth_from_buffer([0.0, 1.0]), [cam.near, cam.far])
    np.testing.assert_allclose(cam.buffer_from_depth(cam.depth_from_buffer(buf)), buf, atol=1e-12)


def test_pybullet_render_matches_camera_model():
    """PyBullet's TinyRenderer with our projection/view matrices gives exactly the analytic depth."""
    pytest.importorskip("pybullet")
    from srbd.experiments.calibration_noise import render_pybullet_depth, terrain

    boxes = terrain()
    cam = PinholeCamera(48, 36, 40.0, 42.0, 22.0, 18.5, 0.05, 5.0)  # off-centre principal point too
    pose = body_pose((0.05, -0.1, 0.95), (0.05, 0.1, 0.3))
    T = pose @ EXTR.matrix()
    rendered = render_pybullet_depth(cam, T, boxes)
    analytic = render_depth(cam, T, boxes)
    assert np.abs(rendered - analytic).max() < 1e-4


# -- transforms --------------------------------------------------------------------------------------------


def test_extrinsics_matrix_is_extrinsic_xyz():
    rpy = (0.3, -0.4, 1.2)
    ex = Extrinsics(rpy, (0.1, 0.2, 0.3))
    Rx, Ry, Rz = (Rotation.from_rotvec(a * np.eye(3)[i]).as_matrix() for i, a in enumerate(rpy))
    T = ex.matrix()
    np.testing.assert_allclose(T[:3, :3], Rz @ Ry @ Rx, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.2, 0.3])
    back = Extrinsics.from_matrix(T)
    np.testing.assert_allclose(back.matrix(), T, atol=1e-12)
    with pytest.raises(ValueError):
        Extrinsics((0.0, 0.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError):
        Extrinsics((0.0, np.nan, 0.0), (0.0, 0.0, 0.0))


def test_forward_looking_camera_axes():
    a = np.deg2rad(50.0)
    R = EXTR.matrix()[:3, :3]
    np.testing.assert_allclose(R[:, 2], [np.cos(a), 0.0, -np.sin(a)], atol=1e-12)  # optical axis forward-down
    np.testing.assert_allclose(R[:, 0], [0.0, -1.0, 0.0], atol=1e-12)  # image right = body right (-y)


def test_as_transform_forms_agree_and_reject_bad():
    quat = Rotation.from_euler("xyz", [0.1, 0.2, 0.3]).as_quat()
    T = as_transform(((1.0, 2.0, 3.0), quat))
    T2 = as_transform(((1.0, 2.0, 3.0), Rotation.from_quat(quat).as_matrix()))
    np.testing.assert_allclose(T, T2)
    np.testing.assert_allclose(as_transform(T), T)
    pts = np.random.default_rng(2).normal(size=(5, 3))
    np.testing.assert_allclose(transform_points(T, pts), (T @ np.column_stack([pts, np.ones(5)]).T).T[:, :3])
    with pytest.raises(ValueError):
        as_transform(np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError, match="rigid"):
        as_transform(bad)


# -- height map --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("quantile", [0.5, 0.9, 0.0, 1.0])
def test_reduce_cells_equals_per_cell_quantile(quantile):
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(-0.1, 0.5, 3000), rng.uniform(-0.1, 0.3, 3000), rng.normal(size=3000)])
    origin, cell, shape = np.array([0.0, 0.0]), 0.05, (5, 8)
    heights, counts = reduce_cells(pts, origin, shape, cell, quantile)
    ij = np.floor((pts[:, :2] - origin) / cell).astype(int)
    for iy in range(shape[0]):
        for ix in range(shape[1]):
            z = pts[(ij[:, 0] == ix) & (ij[:, 1] == iy), 2]
            assert counts[iy, ix] == len(z)
            if len(z):
                assert heights[iy, ix] == pytest.approx(np.quantile(z, quantile), abs=1e-12)
            else:
                assert np.isnan(heights[iy, ix])


def test_flat_ground_heights_exact_and_query_returns_ground():
    ground = 0.12
    planner = FootholdPlanner()
    pose = body_pose((0.0, 0.0, 1.0 + ground))
    m = planner.update(_depth(flat(ground), pose=pose), CAM, EXTR, pose)
    hm = m.height_map
    known = np.isfinite(hm.heights)
    assert known.sum() > 500
    np.testing.assert_allclose(hm.heights[known], ground, atol=1e-9)
    assert m.steppable.any()
    iy, ix = np.argwhere(m.steppable)[len(np.argwhere(m.steppable)) // 2]
    xy = hm.cell_center(iy, ix) + 0.003
    fh = planner.query(xy)
    assert fh.ok and not fh.moved and fh.status == "ok"
    np.testing.assert_allclose(fh.xyz, [xy[0], xy[1], ground], atol=1e-9)
    assert planner.height(xy) == pytest.approx(ground, abs=1e-9)
    np.testing.assert_allclose(planner.height(np.array([xy, xy])), ground, atol=1e-9)
    assert np.isnan(planner.height((50.0, 50.0)))
    assert planner.height((50.0, 50.0), default=-1.0) == -1.0
    assert planner.height(float(xy[0]), float(xy[1])) == pytest.approx(ground, abs=1e-9)  # MPC's (x, y) form
    assert FootholdPlanner().height(0.0, 0.0, default=0.5) == 0.5


def test_step_heights_and_edge_not_steppable():
    x_edge, rise = 0.7, 0.05
    boxes = step(x_edge, rise)
    planner = FootholdPlanner()
    m = planner.update(_depth(boxes), CAM, EXTR, POSE, stance_foot_height=0.0)
    hm = m.height_map
    cell = hm.cell_size
    safe, truth = _safe_cells(hm, boxes, 1.5 * cell)
    measured = hm.counts > 0
    check = safe & measured
    assert check.sum() > 200
    np.testing.assert_allclose(hm.heights[check], truth[check], atol=1e-9)
    xs, _ = hm.centers()
    near_edge = np.abs(xs - x_edge) < cell
    assert near_edge.any() and not m.steppable[near_edge].any()
    # the edge's gradient is far above the threshold; away from it the ground is steppable on both levels
    assert np.nanmin(m.gradient[near_edge]) > planner.config.steppability.max_slope
    assert m.steppable[xs < x_edge - 0.1].any() and m.steppable[xs > x_edge + 0.1].any()
    # a query just before the edge moves back onto the lower level, away from the edge by the foot radius
    fh = planner.query((x_edge - 0.01, 0.0))
    assert fh.moved and fh.ok
    assert fh.xyz[0] < x_edge - planner.config.steppability.foot_radius + cell
    assert fh.xyz[2] == pytest.approx(0.0, abs=1e-9)


def test_gradient_of_a_ramp_is_its_slope():
    cell, slope = 0.02, 0.3
    xs, ys = np.meshgrid(np.arange(20) * cell, np.arange(15) * cell)
    h = slope * xs + 0.1
    grad = terrain_gradient(h, cell)
    np.testing.assert_allclose(grad[1:-1, 1:-1], slope, rtol=1e-9)
    h2 = h.copy()
    h2[7, 7] = np.nan
    g2 = terrain_gradient(h2, cell)
    assert np.isnan(g2[6:9, 6:9]).all() and np.isfinite(g2[3, 3])


def test_pothole_query_moves_to_nearest_safe_cell():
    center, size = (0.6, 0.1), 0.16
    boxes = pothole(center, size, 0.3)  # 30 cm deep: out of reach (step_down 0.25 m)
    planner = FootholdPlanner()
    m = planner.update(_depth(boxes), CAM, EXTR, POSE, stance_foot_height=0.0)
    hm = m.height_map
    assert not planner.is_steppable([center])[0]  # its floor is occluded (unknown) or out of reach
    fh = planner.query(center)
    assert fh.ok and fh.moved and fh.status == "moved"
    # outside the hole by at least the foot radius, on ground height
    half = size / 2
    assert max(abs(fh.xyz[0] - center[0]), abs(fh.xyz[1] - center[1])) > half
    assert terrain_height(boxes, fh.xyz[:2])[0] == 0.0 and fh.xyz[2] == pytest.approx(0.0, abs=1e-9)
    # nearest: brute force over steppable cell centres from the query's cell centre
    iy, ix, _ = hm.cell_index(np.array([center]))
    q = hm.cell_center(iy[0], ix[0])
    sy, sx = np.nonzero(m.steppable)
    best = np.min(np.hypot(*(hm.cell_center(sy, sx) - q).T))
    assert np.hypot(*(fh.xyz[:2] - q)) == pytest.approx(best, abs=1e-9)
    assert fh.distance == pytest.approx(np.hypot(*(fh.xyz[:2] - np.asarray(center))))


def test_shallow_narrow_pothole_is_not_steppable_because_of_foot_size():
    """A 10 cm hole, 8 cm deep (in reach): its floor is flat but narrower than the foot."""
    boxes = pothole((0.6, 0.0), 0.10, 0.08)
    planner = FootholdPlanner()
    m = planner.update(_depth(boxes), CAM, EXTR, POSE, stance_foot_height=0.0)
    xs, ys = m.height_map.centers()
    inside = (np.abs(xs - 0.6) < 0.05) & (np.abs(ys) < 0.05)
    assert not m.steppable[inside].any()
    assert planner.query((0.6, 0.0)).moved


def test_no_steppable_cell_in_range_is_reported():
    planner = FootholdPlanner(FootholdPlannerConfig(max_move=0.2))
    assert planner.query((0.0, 0.0)).status == "no_map"
    planner.update(_depth(flat(0.0)), CAM, EXTR, POSE, stance_foot_height=1.0)  # ground out of reach
    fh = planner.query((0.6, 0.0))
    assert not fh.ok and fh.status == "no_steppable" and np.isnan(fh.xyz[2])
    with pytest.raises(NoFootholdError):
        fh.require()
    with pytest.raises(NoFootholdError):
        planner.query((0.6, 0.0), strict=True)
    # reachable map, query farther than max_move from every steppable cell
    planner.update(_depth(flat(0.0)), CAM, EXTR, POSE, stance_foot_height=0.0)
    assert planner.query((0.6, 0.0)).ok
    far = planner.query((5.0, 5.0))
    assert far.status == "no_steppable" and far.distance > 0.2


def test_off_map_query_moves_onto_map():
    planner = FootholdPlanner(FootholdPlannerConfig(max_move=1.0))
    m = planner.update(_depth(flat(0.0)), CAM, EXTR, POSE, stance_foot_height=0.0)
    hm = m.height_map
    xy = np.array([hm.origin[0] - 0.05, 0.0])  # just behind the map
    fh = planner.query(xy)
    assert fh.moved and fh.ok
    sy, sx = np.nonzero(m.steppable)
    best = np.min(np.hypot(*(hm.cell_center(sy, sx) - xy).T))
    assert fh.distance == pytest.approx(best, abs=1e-12)


@pytest.mark.parametrize(
    "bad",
    [np.zeros((0, 0)), np.full(CAM.shape, np.nan), np.ones((10, 10)), np.full(CAM.shape, CAM.far),
     np.full(CAM.shape, -1.0)],
    ids=["empty", "all-nan", "wrong-shape", "nothing-hit", "negative"],
)
def test_bad_depth_raises_and_keeps_map(bad):
    planner = FootholdPlanner()
    before = planner.update(_depth(flat(0.0)), CAM, EXTR, POSE)
    heights = before.height_map.heights.copy()
    with pytest.raises(ValueError):
        planner.update(bad, CAM, EXTR, POSE)
    assert planner.map is before
    np.testing.assert_array_equal(planner.map.height_map.heights, heights)
    assert planner.query((0.6, 0.0)).ok


def test_self_filter_drops_robot_points():
    """A 'foot' box in front of the camera: as an ignore mask or an exclusion sphere it leaves no trace."""
    foot = Box((0.55, -0.05, 0.0), (0.65, 0.05, 0.08))
    boxes = flat(0.0) + (foot,)
    depth = _depth(boxes)
    clean = _depth(flat(0.0))
    xs_q = np.array([[0.6, 0.0]])
    assert FootholdPlanner().update(depth, CAM, EXTR, POSE).height_map.height_at(xs_q)[0] > 0.05
    mask = np.abs(depth - clean) > 1e-9
    by_mask = FootholdPlanner().update(depth, CAM, EXTR, POSE, ignore=mask).height_map
    by_sphere = FootholdPlanner().update(depth, CAM, EXTR, POSE, exclude=[((0.6, 0.0, 0.04), 0.1)]).height_map
    for hm in (by_mask, by_sphere):
        known = np.isfinite(hm.heights)
        np.testing.assert_allclose(hm.heights[known], 0.0, atol=1e-9)  # ground only (the shadow is unknown)
    with pytest.raises(ValueError, match="ignore"):
        FootholdPlanner().update(depth, CAM, EXTR, POSE, ignore=np.zeros((2, 2), bool))


def test_bad_pose_and_stance_raise():
    planner = FootholdPlanner()
    depth = _depth(flat(0.0))
    with pytest.raises(ValueError):
        planner.update(depth, CAM, EXTR, np.eye(3))
    with pytest.raises(ValueError):
        planner.update(depth, CAM, EXTR, POSE, stance_foot_height=np.nan)
    with pytest.raises(ValueError):
        planner.update(depth, CAM, (0, 0, 0), POSE)
    assert planner.map is None


def test_body_pose_as_position_quaternion_gives_same_map():
    pose = body_pose((0.2, -0.1, 1.0), (0.0, 0.0, 0.4))
    depth = _depth(step(0.9, 0.05), pose=pose)
    a = FootholdPlanner().update(depth, CAM, EXTR, pose).height_map
    quat = Rotation.from_matrix(pose[:3, :3]).as_quat()
    b = FootholdPlanner().update(depth, CAM, EXTR, (pose[:3, 3], quat)).height_map
    np.testing.assert_allclose(a.origin, b.origin)
    np.testing.assert_allclose(a.heights, b.heights, atol=1e-9, equal_nan=True)


def test_fusion_keeps_cells_the_new_image_does_not_see():
    boxes = step(1.0, 0.05)
    grid = HeightMapConfig(extent=(2.0, 1.2), offset=(0.5, 0.0), fill_distance=0.0)
    planner = FootholdPlanner(FootholdPlannerConfig(height_map=grid))
    first = planner.update(_depth(boxes), CAM, EXTR, POSE).height_map
    pose2 = body_pose((0.3, 0.0, 1.0))  # walked 0.3 m: the camera no longer sees x < ~0.58 m
    fresh = FootholdPlanner(planner.config).update(_depth(boxes, pose=pose2), CAM, EXTR, pose2).height_map
    fused = planner.update(_depth(boxes, pose=pose2), CAM, EXTR, pose2).height_map
    remembered = np.isfinite(fused.heights) & ~np.isfinite(fresh.heights)
    assert remembered.sum() > 50
    xs, ys = fused.centers()
    pts = np.column_stack([xs[remembered], ys[remembered]])
    np.testing.assert_allclose(fused.heights[remembered], first.height_at(pts), atol=1e-12)
    safe, truth = _safe_cells(fused, boxes, 1.5 * fused.cell_size)
    check = remembered & safe
    assert check.sum() > 50
    np.testing.assert_allclose(fused.heights[check], truth[check], atol=1e-9)


def test_assume_flat_prior_under_the_robot():
    planner = FootholdPlanner()
    assert planner.query((0.0, 0.1)).status == "no_map"
    planner.assume_flat((0.0, 0.0), 0.02, 0.4)
    fh = planner.query((0.0, 0.1))
    assert fh.status == "ok" and fh.xyz[2] == pytest.approx(0.02)
    # an image of a step: measured cells replace the prior, the prior stays where the camera cannot see
    m = planner.update(_depth(step(0.7, 0.05)), CAM, EXTR, POSE, stance_foot_height=0.02)
    assert planner.query((0.0, 0.1)).xyz[2] == pytest.approx(0.02)
    assert planner.height((0.9, 0.0)) == pytest.approx(0.05, abs=1e-9)
    assert planner.height((0.5, 0.0)) == pytest.approx(0.0, abs=1e-9)
    assert m.height_map.counts[m.height_map.cell_index(np.array([[0.0, 0.1]]))[:2]][0] == 0
    with pytest.raises(ValueError):
        planner.assume_flat((0.0, np.nan), 0.0, 0.4)


def test_config_validation():
    with pytest.raises(ValueError):
        HeightMapConfig(cell_size=0.0)
    with pytest.raises(ValueError):
        HeightMapConfig(quantile=1.5)
    with pytest.raises(ValueError):
        SteppabilityConfig(leg_min=1.2, leg_max=1.0)
    with pytest.raises(ValueError):
        FootholdPlannerConfig(max_move=-1.0)


# -- calibration noise -------------------------------------------------------------------------------------


def _points():
    depth = _depth(step(1.0, 0.05))
    return CAM.deproject(depth)[(depth < CAM.far).ravel()]


@pytest.mark.parametrize("kind", ["translation", "rotation"])
def test_zero_noise_gives_zero_error(kind):
    errs = calibration_noise_errors(_points(), EXTR, POSE, [0.0], kind, samples=5)
    assert len(errs) == 1 and np.all(errs[0] == 0.0)


@pytest.mark.parametrize("kind", ["translation", "rotation"])
def test_median_error_grows_with_variance(kind):
    variances = [1e-4, 1e-3, 4e-3, 1e-2]
    errs = calibration_noise_errors(_points(), EXTR, None, variances, kind, samples=300,
                                    rng=np.random.default_rng(4))
    s = summarize(errs)
    assert np.all(np.diff(s["median"]) > 0)
    assert np.all(s["q25"] <= s["median"]) and np.all(s["median"] <= s["q75"])


def test_translation_error_median_is_half_normal():
    """z error from translation noise is |N(0, var)| for every point: median 0.6745 sigma."""
    var = 4e-4
    e = calibration_noise_errors(_points()[:10], EXTR, None, [var], "translation", samples=20000,
                                 rng=np.random.default_rng(5))[0]
    assert np.median(e) == pytest.approx(0.67449 * np.sqrt(var), rel=0.03)


@pytest.mark.parametrize("kind", ["translation", "rotation"])
def test_noise_errors_equal_full_transform_recomputation(kind):
    pts = _points()[::37]
    pose = body_pose((0.3, 0.2, 1.0), (0.1, -0.05, 0.7))
    var, samples = 1e-3, 4
    errs = calibration_noise_errors(pts, EXTR, pose, [var], kind, samples, rng=np.random.default_rng(6))[0]
    noise = np.random.default_rng(6).normal(0.0, np.sqrt(var), size=(samples, 3))
    nominal = transform_points(pose @ EXTR.matrix(), pts)[:, 2]
    expected = []
    for d in noise:
        ex = EXTR.perturbed(d_translation=d) if kind == "translation" else EXTR.perturbed(d_rpy=d)
        expected.append(np.abs(transform_points(pose @ ex.matrix(), pts)[:, 2] - nominal))
    np.testing.assert_allclose(errs, np.concatenate(expected), atol=1e-12)


def test_calibration_rejects_bad_input():
    with pytest.raises(ValueError, match="kind"):
        calibration_noise_errors(_points(), EXTR, None, [1e-3], "scale")
    with pytest.raises(ValueError):
        calibration_noise_errors(_points(), EXTR, None, [-1.0])
    with pytest.raises(ValueError):
        calibration_noise_errors(np.full((4, 3), np.nan), EXTR, None, [1e-3])


def test_look_at_pose_is_optical():
    T = look_at_pose((0.0, 0.0, 1.0), (1.0, 0.0, 1.0))
    np.testing.assert_allclose(T[:3, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 0], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)
    assert isinstance(Box((0, 0, 0), (1, 1, 1)).center, np.ndarray)


# -- the experiment ----------------------------------------------------------------------------------------


def test_calibration_noise_experiment_quick_is_reproducible(tmp_path):
    pytest.importorskip("pybullet")
    import json

    from srbd.experiments import calibration_noise as exp
    from srbd.experiments.common import to_jsonable

    rec = exp.main(["--quick", "--out", str(tmp_path / "a"), "--no-progress", "--seed", "3"])
    m = rec["metrics"]
    assert m["image_source"] == "sim"
    assert (tmp_path / "a" / "calibration_noise.png").exists()
    assert json.loads((tmp_path / "a" / "calibration_noise.json").read_text())["seed"] == 3
    assert m["render_vs_analytic_depth_median_err_m"] < 1e-4  # the sim's camera sees the terrain we built
    assert m["heightmap_median_abs_err_m"] < 1e-3
    for kind in ("translation", "rotation"):
        med = np.asarray(m[kind]["median_m"])
        assert med[0] == 0.0 and np.all(np.diff(med) > 0)
    again = exp.main(["--quick", "--out", str(tmp_path / "b"), "--no-progress", "--seed", "3"])["metrics"]
    assert to_jsonable(again) == to_jsonable(m)


def test_planner_on_sim_camera_over_potholes():
    """sim.CassieSim's pelvis camera -> planner: ground heights match the terrain's truth, a query in the
    pothole moves to the walkway."""
    sim = pytest.importorskip("sim")
    Terrain = sim.Terrain
    hole = (0.7, 0.0, 0.2, 0.2)
    terrain = Terrain.potholes(holes=[hole], depth=0.3)
    with sim.CassieSim(terrain, config=sim.SimConfig(camera=CAM, camera_extrinsics=EXTR)) as s:
        s.reset()
        frame = s.depth_image()
    planner = FootholdPlanner()
    m = planner.update(frame.depth, frame.camera, frame.extrinsics, frame.world_from_pelvis,
                       stance_foot_height=0.0)
    hm = m.height_map
    xs, ys = hm.centers()
    truth = terrain.height(xs, ys)
    away = ((np.abs(xs - hole[0]) > 0.15) | (np.abs(ys - hole[1]) > 0.15)) & (hm.counts > 0)
    assert away.sum() > 200
    assert np.median(np.abs(hm.heights[away] - truth[away])) < 1e-4
    fh = planner.query(hole[:2])
    assert fh.ok and fh.moved and terrain.height(fh.xyz[0], fh.xyz[1]) == 0.0
    assert fh.xyz[2] == pytest.approx(0.0, abs=1e-3)


def test_map_follows_body_heading():
    """The grid centre is the body position plus the offset rotated by the body's yaw."""
    cfg = FootholdPlannerConfig(height_map=HeightMapConfig(extent=(1.0, 1.0), offset=(0.5, 0.0)))
    pose = body_pose((1.0, 2.0, 1.0), (0.0, 0.0, np.pi / 2))  # facing +y
    hm = FootholdPlanner(cfg).update(_depth(flat(0.0), pose=pose), CAM, EXTR, pose).height_map
    center = hm.origin + 0.5 * hm.cell_size * np.array(hm.shape[::-1])
    np.testing.assert_allclose(center, [1.0, 2.5], atol=hm.cell_size)
    xs, ys = hm.centers()
    known = np.isfinite(hm.heights)
    assert ys[known].min() > 2.0  # the camera looks along +y: nothing measured behind the body


def test_terrain_hazard_is_the_obstacle_not_the_map_edge():
    """``terrain_hazard``: the rim of a hole (a 5 cm drop, 25 cm square, within reach) is a hazard and its
    flat floor and the flat ground are not; the foot-disc erosion marks the map's edge not steppable, the
    hazard does not (analytic: Sobel's 3x3 stencil sees the step only within one cell of the edge)."""
    from perception.heightmap import terrain_hazard

    planner = FootholdPlanner()
    pmap = planner.assume_flat((0.5, 0.0), 0.0, radius=3.0)
    hm = pmap.height_map
    X, Y = hm.centers()
    hole = (np.abs(X - 0.6) < 0.125) & (np.abs(Y) < 0.125)
    pmap = planner._publish(np.where(hole, -0.05, 0.0), hm.counts, hm.origin, pmap.reach)
    hazard = planner.hazard()
    assert np.array_equal(hazard, terrain_hazard(pmap.height_map, pmap.gradient, pmap.reach,
                                                 planner.config.steppability))
    h = np.pad(np.where(hole, -0.05, 0.0), 1, mode="edge")
    ny, nx = hm.heights.shape
    shifted = [h[1 + dy:1 + dy + ny, 1 + dx:1 + dx + nx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    side = [shifted[k] for k in (1, 3, 5, 7)]  # the 4 neighbours
    centre = shifted[4]
    assert hazard[np.any([s != centre for s in side], axis=0)].all()  # a neighbour across the edge
    assert not hazard[np.all([s == centre for s in shifted], axis=0)].any()  # floor and ground a cell away
    edge = np.zeros((ny, nx), bool)
    edge[:2, :] = edge[-2:, :] = edge[:, :2] = edge[:, -2:] = True
    assert not pmap.steppable[edge].any() and not hazard[edge].any()
    assert FootholdPlanner().hazard() is None
