"""Extrinsic-calibration noise (report Fig. 5): z error of image points vs noise variance.

A pelvis depth camera (PyBullet TinyRenderer, p.DIRECT) images a box terrain (ground, a step, a pothole,
blocks). The valid pixels are deprojected to camera-frame points; i.i.d. zero-mean Gaussian noise of
increasing variance is added to the three translation components, or separately to the three roll-pitch-yaw
angles, of the extrinsics; the |z error| of the points in the body frame relative to the nominal transform is
summarized by its median and quartiles per variance. A second figure shows the image and the height map /
steppable cells the foothold planner builds from it (the perception pipeline on the same image).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from perception import (  # noqa: E402
    Extrinsics,
    FootholdPlanner,
    FootholdPlannerConfig,
    HeightMapConfig,
    PinholeCamera,
    opengl_view_matrix,
)
from perception.calibration import KINDS, calibration_noise_errors, summarize  # noqa: E402
from perception.synthetic import Box, body_pose, pothole, render_depth, terrain_height  # noqa: E402
from perception.transforms import transform_points  # noqa: E402
from srbd.experiments.common import experiment_main  # noqa: E402

NAME = "calibration_noise"
#: ``sim``: sim.CassieSim's pelvis camera over the terrain, the robot standing (its own legs may be in view);
#: ``pybullet``: the terrain alone in a bare PyBullet scene; ``analytic``: numpy ray casting (no PyBullet).
RENDERERS = ("sim", "pybullet", "analytic")


@dataclasses.dataclass(frozen=True)
class Config:
    """Camera, terrain and noise levels. Variances in m^2 (translation) and rad^2 (rotation)."""

    width: int = 64
    height: int = 48
    fov_y_deg: float = 60.0
    near: float = 0.05
    far: float = 5.0
    pelvis_height: float = 1.0
    camera_pitch_down_deg: float = 50.0
    camera_offset: tuple[float, ...] = (0.1, 0.0, 0.0)
    variances: tuple[float, ...] = (0.0, 0.001, 0.002, 0.003, 0.004, 0.005, 0.006, 0.007, 0.008, 0.009, 0.01)
    samples: int = 2000
    check_std: float = 0.02
    renderer: str = "sim"

    def __post_init__(self):
        if self.renderer not in RENDERERS:
            raise ValueError(f"renderer must be one of {RENDERERS}, got {self.renderer!r}")
        if self.samples < 1 or len(self.variances) < 2 or min(self.variances) < 0:
            raise ValueError("need samples >= 1 and at least two non-negative variances")
        if len(self.camera_offset) != 3:
            raise ValueError(f"camera_offset must have 3 components, got {self.camera_offset}")

    @classmethod
    def quick(cls) -> Config:
        return cls(width=32, height=24, variances=(0.0, 0.001, 0.004, 0.01), samples=40)


def terrain() -> tuple[Box, ...]:
    """Ground with a 10 cm deep pothole, a 5 cm step up and two blocks, all within 2.5 m ahead."""
    return pothole((0.6, 0.15), 0.2, 0.10) + (
        Box((1.0, -3.0, -1.0), (4.0, 3.0, 0.05)),
        Box((1.4, -0.6, 0.0), (1.7, -0.3, 0.25)),
        Box((1.8, 0.2, 0.0), (2.1, 0.6, 0.15)),
    )


def sim_terrain(boxes):
    """The same terrain as a :class:`sim.terrain.Terrain` (plane = lowest box top; boxes clipped to 20 m)."""
    from sim.terrain import Terrain

    tops = [b.hi[2] for b in boxes]
    floor = int(np.argmin(tops))
    rows = [(max(b.lo[0], -20.0), min(b.hi[0], 20.0), max(b.lo[1], -20.0), min(b.hi[1], 20.0), b.hi[2])
            for i, b in enumerate(boxes) if i != floor]
    return Terrain(plane_height=float(tops[floor]), boxes=np.array(rows).reshape(-1, 5),
                   name="calibration_noise")


def render_sim_depth(camera: PinholeCamera, extrinsics: Extrinsics, boxes):
    """(depth, world_from_pelvis) from ``sim.CassieSim.depth_image()``, Cassie standing at the origin."""
    from sim import CassieSim, SimConfig

    with CassieSim(sim_terrain(boxes), config=SimConfig(camera=camera, camera_extrinsics=extrinsics)) as s:
        s.reset()
        frame = s.depth_image()
    return frame.depth, frame.world_from_pelvis


def render_pybullet_depth(camera: PinholeCamera, world_from_camera: np.ndarray, boxes) -> np.ndarray:
    """(H, W) metric depth of ``boxes`` rendered by PyBullet's TinyRenderer in a private p.DIRECT client.

    Boxes are clipped to a 20 m square (and 1 m below their top) so the ground is finite.
    """
    import pybullet as p

    cid = p.connect(p.DIRECT)
    try:
        for b in boxes:
            lo = np.maximum(b.lo, [-10.0, -10.0, b.hi[2] - 1.0])
            hi = np.minimum(b.hi, [10.0, 10.0, np.inf])
            shape = p.createVisualShape(p.GEOM_BOX, halfExtents=((hi - lo) / 2).tolist(), physicsClientId=cid)
            p.createMultiBody(0, -1, shape, basePosition=((hi + lo) / 2).tolist(), physicsClientId=cid)
        img = p.getCameraImage(camera.width, camera.height, viewMatrix=opengl_view_matrix(world_from_camera),
                               projectionMatrix=camera.opengl_projection_matrix(),
                               renderer=p.ER_TINY_RENDERER, physicsClientId=cid)
        return camera.depth_from_buffer(np.reshape(img[3], camera.shape))
    finally:
        p.disconnect(cid)


def run(config: Config, out: Path, seed: int, progress: bool = True) -> dict:
    out = Path(out)
    rng = np.random.default_rng(seed)
    camera = PinholeCamera.from_fov(config.width, config.height, config.fov_y_deg, config.near, config.far)
    extrinsics = Extrinsics.forward_looking(np.deg2rad(config.camera_pitch_down_deg), config.camera_offset)
    boxes = terrain()
    if config.renderer == "sim":  # the pelvis pose is the standing robot's, not config.pelvis_height
        depth, pose = render_sim_depth(camera, extrinsics, boxes)
        world_from_camera = pose @ extrinsics.matrix()
    else:
        pose = body_pose((0.0, 0.0, config.pelvis_height))
        world_from_camera = pose @ extrinsics.matrix()
        if config.renderer == "pybullet":
            depth = render_pybullet_depth(camera, world_from_camera, boxes)
        else:
            depth = render_depth(camera, world_from_camera, boxes)
    analytic = render_depth(camera, world_from_camera, boxes)  # terrain only (no robot)
    valid = depth < camera.far * (1 - 1e-6)
    points_cam = camera.rays()[valid] * depth[valid][:, None]

    summaries, raw_errors = {}, {}
    variances = np.asarray(config.variances, dtype=float)
    check_var = config.check_std ** 2
    with tqdm(total=2 * (len(variances) + 1), desc=NAME, disable=not progress) as bar:
        for kind in KINDS:
            errs = calibration_noise_errors(points_cam, extrinsics, None, variances, kind, config.samples,
                                            rng)
            summaries[kind] = summarize(errs)
            raw_errors[kind] = errs
            bar.update(len(variances))
            # the report's claim at 0.02 m / 0.02 rad, read as a standard deviation and as a variance
            check_levels = [check_var, config.check_std]
            check = calibration_noise_errors(points_cam, extrinsics, None, check_levels, kind, config.samples,
                                             rng)
            summaries[kind]["check"] = summarize(check)
            bar.update(1)

    # the perception pipeline on the same image
    # (a map large enough to show the whole view; the planner's default map is smaller and looks 0.4 m ahead)
    wide = HeightMapConfig(extent=(2.4, 1.6), offset=(1.2, 0.0))
    planner = FootholdPlanner(FootholdPlannerConfig(height_map=wide, max_depth=camera.far))
    pmap = planner.update(depth, camera, extrinsics, pose, stance_foot_height=0.0)
    hm = pmap.height_map
    xs, ys = hm.centers()
    truth = terrain_height(boxes, np.column_stack([xs.ravel(), ys.ravel()])).reshape(hm.shape)
    measured = hm.counts > 0
    hmap_err = np.abs(hm.heights - truth)[measured]
    world_pts = transform_points(world_from_camera, points_cam)

    _plot_fig5(variances, summaries, out / f"{NAME}.png")
    _plot_pipeline(depth, hm, pmap.steppable, world_pts, out / f"{NAME}_pipeline.png")

    def rows(kind):
        s = summaries[kind]
        return {"median_m": s["median"], "q25_m": s["q25"], "q75_m": s["q75"], "mean_m": s["mean"]}

    # is the median linear in the variance (the report's words) or in the standard deviation? Least-squares
    # lines through the origin, and their R^2
    slope, r2 = {}, {}
    for kind in KINDS:
        med = summaries[kind]["median"]
        fits = {}
        for name, x in (("variance", variances), ("std", np.sqrt(variances))):
            k = float(np.sum(x * med) / np.sum(x * x))
            fits[name] = float(1 - np.sum((med - k * x) ** 2) / np.sum((med - med.mean()) ** 2))
            if name == "std":
                slope[kind] = k
        r2[kind] = fits
    return {
        "image_source": config.renderer,
        "points": int(len(points_cam)),
        "mean_point_range_m": float(np.linalg.norm(points_cam, axis=1).mean()),
        "pelvis_height_m": float(pose[2, 3]),
        "render_vs_analytic_depth_median_err_m": float(np.median(np.abs(depth - analytic))),
        "render_vs_analytic_depth_max_err_m": float(np.abs(depth - analytic).max()),
        "pixels_differing_from_terrain_over_1cm": int(np.sum(np.abs(depth - analytic) > 0.01)),
        "variances": variances,
        "translation": rows("translation"),
        "rotation": rows("rotation"),
        "median_err_per_std": slope,
        "linear_fit_r2": r2,
        "check_std": config.check_std,
        "check_translation_median_m": float(summaries["translation"]["check"]["median"][0]),
        "check_translation_q75_m": float(summaries["translation"]["check"]["q75"][0]),
        "check_rotation_median_m": float(summaries["rotation"]["check"]["median"][0]),
        "check_rotation_q75_m": float(summaries["rotation"]["check"]["q75"][0]),
        "check_as_variance_translation_median_m": float(summaries["translation"]["check"]["median"][1]),
        "check_as_variance_rotation_median_m": float(summaries["rotation"]["check"]["median"][1]),
        "heightmap_median_abs_err_m": float(np.median(hmap_err)) if len(hmap_err) else None,
        "heightmap_known_fraction": float(np.isfinite(hm.heights).mean()),
        "steppable_fraction": float(pmap.steppable.mean()),
    }


def _plot_fig5(variances, summaries, path: Path) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    colors = {"translation": "tab:blue", "rotation": "tab:orange"}
    units = {"translation": "m$^2$", "rotation": "rad$^2$"}
    for kind in KINDS:
        s = summaries[kind]
        for ax, x in zip(axes, (variances, np.sqrt(variances))):
            ax.plot(x, 100 * s["median"], color=colors[kind], label=f"{kind} noise ({units[kind]})")
            ax.fill_between(x, 100 * s["q25"], 100 * s["q75"], color=colors[kind], alpha=0.25)
    axes[0].set_xlabel("calibration noise variance (m$^2$ or rad$^2$)")
    axes[1].set_xlabel("calibration noise standard deviation (m or rad)")
    for ax in axes:
        ax.set_ylabel("|z error| of image points (cm)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("Extrinsic noise vs z error: median (line), 25-75 % (band)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plot_pipeline(depth, hm, steppable, world_pts, path: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    im = axes[0].imshow(depth, cmap="viridis")
    axes[0].set_title("depth image (m)")
    fig.colorbar(im, ax=axes[0])
    ny, nx = hm.shape
    extent = [hm.origin[0], hm.origin[0] + nx * hm.cell_size, hm.origin[1], hm.origin[1] + ny * hm.cell_size]
    im = axes[1].imshow(hm.heights, origin="lower", extent=extent, cmap="terrain")
    axes[1].set_title("height map (m), world x-y")
    fig.colorbar(im, ax=axes[1])
    axes[2].imshow(np.where(np.isfinite(hm.heights), steppable.astype(float), np.nan), origin="lower",
                   extent=extent, cmap="RdYlGn", vmin=0, vmax=1)
    axes[2].set_title("steppable (green) / not (red) / unknown (white)")
    for ax in axes[1:]:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    return experiment_main(NAME, Config, run, argv, doc=__doc__)


if __name__ == "__main__":
    main()
