"""The simulated lab: bench, Kinect, MoCap and an object, producing labelled RGB-D samples.

Typical use::

    lab = Lab(LabConfig(object="mug"), seed=0)
    s = lab.sample(np.random.default_rng([0, 17]))
    s.rgb, s.depth_m           # what the Kinect reports (camera frame, NaN = no return)
    s.x_m, s.y_m, s.yaw_deg    # what the MoCap reports (base frame)
    s.T_o2b_true, lab.T_c2b    # the truth

    # The lab's own object (markers, sensor effects) at any pose, e.g. leaning, among distractors
    # kept in place over a whole recording:
    layout = lab.place_distractors(np.random.default_rng(1), keep_out=[(0.5, 0.25, 0.1)])
    s = lab.capture(T_o2b, np.random.default_rng([0, 18]), distractors=layout)

Other cameras (``LabConfig.for_camera("xtion")``: the preset's intrinsics, range and depth
model), per-sample randomisation of the cell (``LabConfig(randomise=RandomisationConfig.
sim2real())``: bench height and tilt, camera pose, object lean, depth model and noise level,
table look, light), real meshes as distractors (``distractors_from=DIR``) and scenes without
the object (``lab.sample(rng, present=False)``) are all in :class:`LabConfig` and
:meth:`Lab.sample`.

and for any other scene (a calibration chessboard with per-face colours, say)::

    frame = lab.render([(board_mesh, T_board2b)])      # bench and floor included
    frame = render_meshes([(board_mesh, T_board2b)], CameraConfig(...), scenery=False)

A :class:`Lab` is a scene, a sensor and a writer:

* the scene: the object and its MoCap markers (``objects``, ``mocap``), where it and the
  clutter stand on the bench (``scene``), and the cell of each sample, its bench, camera,
  light and depth model drawn under the randomisation (``cell``);
* the sensor: ray casting (``render``) and the depth model's effects (``sensor`` for time of
  flight, ``triangulation`` for structured light and active stereo), giving a
  :class:`~posevox.lab.sample.LabSample`;
* the writers: datasets (``generate``), recordings and sessions (``recording``, ``session``).

What defines a lab is its :class:`~posevox.lab.config.LabConfig`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from posevox.errors import ConfigError, InputError
from posevox.frames import T_from_xyz_yaw, check_T, invert, rot_z, yaw_deg_from_T
from posevox.lab.backgrounds import Background, composite, load_backgrounds
from posevox.lab.cell import Cell, cell_depth, draw_cell, scenery_bodies
from posevox.lab.config import LabConfig
from posevox.lab.mocap import marker_mesh, mocap_pose, place_markers
from posevox.lab.objects import load_mesh, make_object
from posevox.lab.randomise import Stance, tilt_on_bench
from posevox.lab.render import Body, Renderer, RenderResult
from posevox.lab.sample import REDRAW_REASONS, DistractorLayout, LabSample
from posevox.lab.scene import (
    distractor_meshes,
    footprint_xy,
    place_distractors,
    sample_upright_pose,
)
from posevox.lab.sensor import NoiseConfig, sensor_rgb
from posevox.lab.snapshot import DepthFn, Frame, render_frame, tof_depth
from posevox.sensing.camera import Intrinsics

__all__ = ["Lab", "mesh_files"]

_N_DISTRACTOR_SHAPES = 8
_MESH_FILES = (".ply", ".obj")


class Lab:
    """The bench, camera, MoCap and object of one :class:`LabConfig`, ready to sample.

    The ray-casting scenes are built once here (object with its markers, bench, floor,
    distractor shapes); each sample only moves them.

    Args:
        cfg: the lab.
        seed: seeds the shapes of the primitive distractors (their placement and colour come
            from each sample's generator).
        nthreads: Open3D ray-casting threads (0 = all cores).

    Raises:
        InputError: an unknown object, a bad mesh file or a distractor folder without meshes
            (named).
        ConfigError: an object too large for the placement area.
    """

    def __init__(self, cfg: LabConfig, seed: int = 0, *, nthreads: int = 0) -> None:
        self.cfg = cfg
        self.object_mesh = make_object(cfg.object)
        self.markers_o = place_markers(
            self.object_mesh, cfg.n_markers, cfg.marker_radius_m,
            layout=cfg.marker_layout, seed=cfg.marker_seed,
        )
        self._object = Body(self.object_mesh, name=cfg.object)
        vertices = np.asarray(self.object_mesh.vertices, dtype=np.float64)
        if cfg.markers:
            spheres = marker_mesh(self.markers_o, cfg.marker_radius_m)
            self._object = Body.from_parts([(self.object_mesh, False), (spheres, True)],
                                           name=cfg.object)
            vertices = np.concatenate([vertices, spheres.vertices])
        self._footprint = footprint_xy(trimesh.Trimesh(vertices)) if cfg.markers else \
            footprint_xy(self.object_mesh)
        # Upright, the object rests on its lowest vertex, as it does in the physics cell and as
        # a leaning one does here: a scan whose frame is not on its resting face (the YCB
        # scans' lowest points lie up to 3 mm below z = 0) stands on the bench, not in it.
        self.rest_z_m = -float(np.asarray(self.object_mesh.vertices)[:, 2].min()) + 0.0
        self._hull_o = np.asarray(trimesh.convex.convex_hull(vertices).vertices, np.float64)
        self.object_radius_m = float(np.linalg.norm(self._footprint, axis=1).max())
        x0, y0, x1, y1 = cfg.placement_area_m
        if 2 * (self.object_radius_m + cfg.bench_margin_m) > min(x1 - x0, y1 - y0):
            raise ConfigError(
                f"{cfg.object}: object reaches {self.object_radius_m:.3f} m from its axis, too "
                f"large for the {x1 - x0:g} x {y1 - y0:g} m placement area at every yaw"
            )
        self._static_bodies = scenery_bodies(cfg)
        self._renderer = Renderer(cfg.camera, cfg.light, self._static_bodies, nthreads=nthreads)
        self._nthreads = nthreads
        self._real_distractors = cfg.distractors_from is not None
        if cfg.distractors_from is not None:
            own = cfg.object if Path(cfg.object).is_file() else None
            shapes = [load_mesh(p) for p in mesh_files(cfg.distractors_from, exclude=own)]
            names = [p.stem for p in mesh_files(cfg.distractors_from, exclude=own)]
        else:
            shapes = distractor_meshes(np.random.default_rng([seed, 1]), _N_DISTRACTOR_SHAPES)
            names = [f"distractor {i}" for i in range(len(shapes))]
        self._distractors = [Body(m, name=n) for m, n in zip(shapes, names)]
        self._distractor_radii = [float(np.linalg.norm(footprint_xy(m), axis=1).max())
                                  for m in shapes]
        self._distractor_hulls = [footprint_xy(m) for m in shapes]
        self._stance = Stance(self.object_mesh) if cfg.randomise.object_tilt_deg > 0 else None
        self._nominal = Cell(renderer=self._renderer, camera=cfg.camera, light=cfg.light,
                               T_bench2b=np.eye(4), depth_model=cfg.depth_model)
        self._backgrounds = [] if cfg.backgrounds_from is None else \
            load_backgrounds(cfg.backgrounds_from, self.T_c2b, self.intrinsics)

    @property
    def T_c2b(self) -> NDArray[np.float64]:
        """(4, 4) the nominal camera pose in the base frame (what dataset.json holds)."""
        return self._renderer.T_c2b.copy()

    @property
    def intrinsics(self) -> Intrinsics:
        """The depth image intrinsics."""
        return self._renderer.intrinsics

    # ------------------------------------------------------------------------------ scenes

    def _object_T(self, x: float, y: float, yaw_deg: float, scene: Cell
                  ) -> NDArray[np.float64]:
        """The object's pose in the base frame standing at (x, y, yaw) on the scene's bench."""
        rc = self.cfg.randomise
        lean = 0.0
        if self._stance is not None and rc.object_tilt_deg > 0:
            limit = 0.5 * self._stance.tip_angle_deg(scene.lean_dir_rad - math.radians(yaw_deg))
            lean = math.radians(scene.lean_u * min(rc.object_tilt_deg, limit))
        if lean == 0.0 and not scene.moved_bench:
            return T_from_xyz_yaw(x, y, self.rest_z_m, np.radians(yaw_deg))
        T_on_bench = tilt_on_bench(self._hull_o, math.radians(yaw_deg), scene.lean_dir_rad, lean)
        T_on_bench[:2, 3] = (x, y)
        return scene.T_bench2b @ T_on_bench

    def _in_view(self, T_o2b: NDArray[np.float64], scene: Cell) -> bool:
        """Whether the whole object (its convex hull) projects inside the image, within range."""
        T_o2c = invert(scene.renderer.T_c2b) @ T_o2b
        P = self._hull_o @ T_o2c[:3, :3].T + T_o2c[:3, 3]
        cam, intr = scene.camera, scene.renderer.intrinsics
        z = P[:, 2]
        if np.any(z < max(cam.min_range_m, 1e-3)) or np.any(z > cam.max_range_m):
            return False
        u, v = intr.project(P).T
        return bool(np.all((u >= -0.5) & (u <= intr.width - 0.5)
                           & (v >= -0.5) & (v <= intr.height - 0.5)))

    # ------------------------------------------------------------------------- distractors

    def place_distractors(
        self,
        rng: np.random.Generator,
        *,
        keep_out: Sequence[tuple[float, float, float]] = (),
        n: int | None = None,
        T_bench2b: ArrayLike | None = None,
        object_pose: tuple[float, float, float] | None = None,
    ) -> DistractorLayout:
        """Draw a distractor layout: shapes, bench positions, yaws and colours.

        Args:
            rng: the generator (shape choice, placement and colour all draw from it).
            keep_out: circles (x_m, y_m, radius_m) on the bench to stay clear of, base frame.
            n: how many (default ``cfg.n_distractors``); fewer stand where the bench is full.
            T_bench2b: (4, 4) the bench's pose (a randomised bench); default the identity.
            object_pose: (x_m, y_m, yaw_deg) of the object, where ``cfg.distractors_near``
                places distractors against its body (else against its ``keep_out`` circle).

        Returns:
            A :class:`DistractorLayout`, to pass to :meth:`capture` or :meth:`sample` for every
            frame that should see the same scene. Primitives are painted a random colour; real
            meshes (``cfg.distractors_from``) keep their own and are drawn without repeats
            while there are enough.
        """
        n = self.cfg.n_distractors if n is None else n
        if not 0 <= n <= 20:
            raise ConfigError(f"n_distractors must be 0-20, got {n}")
        if n == 0:
            return DistractorLayout()
        if self._real_distractors:
            k_all = len(self._distractors)
            choice = rng.choice(k_all, size=n, replace=n > k_all)
        else:
            choice = rng.integers(0, len(self._distractors), n)
        radii = [self._distractor_radii[i] for i in choice]
        bodies, poses, placed_radii = [], [], []
        T_bench = None if T_bench2b is None else check_T(T_bench2b, "T_bench2b")
        near_hull = None
        if object_pose is not None:
            t = np.radians(object_pose[2])
            R = rot_z(t)[:2, :2]
            near_hull = self._footprint @ R.T + np.asarray(object_pose[:2])
        for k, dx, dy, dyaw in place_distractors(
                radii, keep_out, rng, area_m=self.cfg.placement_area_m,
                near=self.cfg.distractors_near, near_hull=near_hull,
                hulls=[self._distractor_hulls[i] for i in choice]):
            body = self._distractors[choice[k]]
            if not self._real_distractors:
                body = body.recoloured(rng.uniform(0.1, 0.9, 3))
            bodies.append(body)
            T = T_from_xyz_yaw(dx, dy, 0.0, np.radians(dyaw))
            poses.append(T if T_bench is None else T_bench @ T)
            placed_radii.append(radii[k])
        return DistractorLayout(tuple(bodies), tuple(poses), tuple(placed_radii))

    # ----------------------------------------------------------------------------- samples

    def sample(
        self,
        rng: np.random.Generator,
        *,
        pose: tuple[float, float, float] | None = None,
        distractors: DistractorLayout | None = None,
        present: bool = True,
    ) -> LabSample:
        """One capture of the object at a random (or given) pose the camera sees.

        A random placement stands upright (or leaning, under ``randomise.object_tilt_deg``)
        inside the placement area; it is drawn again while any part of the object would fall
        outside the image or the camera's range, or while the rendered object has no pixel
        with a depth return (hidden by distractors, every return lost), up to
        ``cfg.max_redraws`` times; :attr:`LabSample.redraws` counts the refusals by reason.

        Args:
            rng: the sample's generator, e.g. ``np.random.default_rng([seed, index])``; the
                pose, distractors, MoCap noise, sensor noise and the randomised cell draw from
                separate children of it, so switching sensor effects leaves the pose and label
                unchanged.
            pose: (x_m, y_m, yaw_deg) of the object on the bench instead of a random one (used
                as given: never redrawn).
            distractors: keep this layout instead of drawing a new one around the object; a
                random pose is then drawn clear of it (a given pose is the caller's to keep
                clear).
            present: False for a scene without the object (its distractors only): the label
                is NaN and ``present`` False.

        Returns:
            A :class:`LabSample`.

        Raises:
            ConfigError: no placement in ``cfg.max_redraws`` draws was seen by the camera.
        """
        r_pose, r_distractors, r_mocap, r_sensor = rng.spawn(4)
        # Children 0-3 are drawn exactly as before randomisation existed: a lab without it
        # writes the same samples, byte for byte.
        scene = self._nominal if not self.cfg.randomise.active else \
            draw_cell(self.cfg, rng.spawn(1)[0], self._renderer, self._nthreads)
        redraws = dict.fromkeys(REDRAW_REASONS, 0)
        bg = None  # a real capture of the cell to render into (its own child: a lab without
        if self._backgrounds:  # backgrounds writes the same samples as before they existed)
            bg = self._backgrounds[int(rng.spawn(1)[0].integers(len(self._backgrounds)))]
        if not present:
            layout = distractors if distractors is not None else self.place_distractors(
                r_distractors, T_bench2b=scene.T_bench2b)
            return self._capture(None, layout, r_mocap, r_sensor, scene, redraws, bg)
        for _ in range(self.cfg.max_redraws):
            if pose is not None:
                x, y, yaw = (float(v) for v in pose)
            else:
                for _ in range(200):
                    x, y, yaw = sample_upright_pose(self._footprint, r_pose,
                                                    self.cfg.bench_margin_m,
                                                    self.cfg.placement_area_m)
                    if (distractors is None or distractors.clear_of(
                            x, y, self.object_radius_m)) and (bg is None or bg.clear_of(
                                self._footprint, x, y, yaw, self.object_radius_m)):
                        break
                else:
                    raise ConfigError(
                        f"{self.cfg.object}: no place on the bench clear of the "
                        f"{len(distractors or ())} distractors"
                        + ("" if bg is None else f" and of the real clutter in {bg.name}")
                    )
            T_o2b = self._object_T(x, y, yaw, scene)
            if pose is None and not self._in_view(T_o2b, scene):
                redraws["out_of_view"] += 1
                continue
            layout = distractors if distractors is not None else self.place_distractors(
                r_distractors, keep_out=[(x, y, self.object_radius_m)],
                T_bench2b=scene.T_bench2b, object_pose=(x, y, yaw))
            s = self._capture(T_o2b, layout, r_mocap, r_sensor, scene, redraws, bg)
            if pose is not None or s.n_object_px > 0:
                return s
            redraws["no_visible_pixel"] += 1
        raise ConfigError(
            f"{self.cfg.object}: the camera saw no placement in {self.cfg.max_redraws} draws "
            f"({redraws['out_of_view']} partly out of view or range, "
            f"{redraws['no_visible_pixel']} without a visible pixel) over the placement area "
            f"{self.cfg.placement_area_m}; check T_c2b, the intrinsics and the workspace"
        )

    def capture(
        self,
        T_o2b: ArrayLike,
        rng: np.random.Generator,
        *,
        distractors: DistractorLayout | None = None,
    ) -> LabSample:
        """One capture of the lab's own object, with its markers, at any pose.

        Unlike :meth:`render`, the object carries its MoCap markers (voids in the depth), the
        sensor effects of the lab's depth model apply, and the MoCap label is fitted as in
        :meth:`sample`; the pose may lean (a tilted object) or float (held in a hand). The cell
        is the nominal one (no randomisation).

        Args:
            T_o2b: (4, 4) the object pose in the base frame, metres; the caller keeps it out of
                the bench and the distractors.
            rng: draws the MoCap and sensor noise.
            distractors: a fixed layout (:meth:`place_distractors`); None = none.

        Returns:
            A :class:`LabSample` (``x_m, y_m, yaw_deg`` from the MoCap fit of ``T_o2b``).
        """
        T = check_T(T_o2b, "T_o2b")
        r_mocap, r_sensor = rng.spawn(2)
        return self._capture(T, distractors or DistractorLayout(), r_mocap, r_sensor,
                             self._nominal, dict.fromkeys(REDRAW_REASONS, 0))

    def _capture(
        self,
        T_o2b: NDArray[np.float64] | None,
        distractors: DistractorLayout,
        r_mocap: np.random.Generator,
        r_sensor: np.random.Generator,
        scene: Cell,
        redraws: dict[str, int],
        background: Background | None = None,
    ) -> LabSample:
        bodies: list[tuple[Body, NDArray[np.float64]]] = []
        if T_o2b is not None:
            bodies.append((self._object, T_o2b))
        bodies += list(zip(distractors.bodies, distractors.T_d2b))
        result = scene.renderer.render(bodies)
        nan4 = np.full((4, 4), np.nan)
        T_fit = mocap_pose(self.markers_o, T_o2b, self.cfg.mocap_noise_m, r_mocap) \
            if T_o2b is not None else nan4
        r_depth, r_rgb = r_sensor.spawn(2)
        cam = scene.camera
        with np.errstate(invalid="ignore"):
            valid = ~result.void & (result.depth_m >= cam.min_range_m) & (
                result.depth_m <= cam.max_range_m)
        exact = np.where(valid, result.depth_m, np.float32(np.nan))
        is_object = (result.body_index == 0) if T_o2b is not None else \
            np.zeros(result.body_index.shape, dtype=bool)
        rgb = sensor_rgb(result, scene.light, self.cfg.noise, r_rgb)
        depth = cell_depth(self.cfg, result, scene, r_depth)
        if background is not None:
            rgb, depth, kept = composite(rgb, depth, exact, result.body_index, background)
            is_object &= kept
            exact = np.where(kept, exact, background.depth_m).astype(np.float32)
        return LabSample(
            rgb=rgb,
            depth_m=depth,
            x_m=float(T_fit[0, 3]),
            y_m=float(T_fit[1, 3]),
            yaw_deg=yaw_deg_from_T(T_fit) if T_o2b is not None else math.nan,
            T_o2b_true=T_o2b if T_o2b is not None else nan4.copy(),
            T_o2b_mocap=T_fit,
            T_c2b=result.T_c2b,
            intrinsics=result.intrinsics,
            object_mask=is_object & ~result.void,
            marker_mask=is_object & result.void,
            depth_exact_m=exact,
            distractors_T=[T.copy() for T in distractors.T_d2b],
            present=T_o2b is not None,
            redraws=dict(redraws),
            T_bench2b=scene.T_bench2b.copy(),
            depth_model=scene.depth_model,
            noise_scale=scene.noise_scale,
        )

    def render(
        self,
        meshes_with_poses: Sequence[tuple[trimesh.Trimesh, ArrayLike]],
        *,
        noise: bool = False,
        rng: np.random.Generator | None = None,
        supersample: int = 1,
    ) -> Frame:
        """Render any coloured meshes at any poses on this lab's bench, through its camera.

        Args:
            meshes_with_poses: ``(mesh, T_x2b)`` pairs (see :func:`render_meshes`); the lab's
                own object is not drawn unless passed here, and then without its markers
                (:meth:`capture` draws it as the lab sees it).
            noise: apply this lab's sensor effects (its depth model, drawn from ``rng``);
                False = exact.
            rng: generator for the noise (default seed 0).
            supersample: odd k; colour averaged over k x k rays per pixel.

        Returns:
            A :class:`Frame`; ``body_index`` k is the k-th mesh, -2 the bench or floor.
        """
        cfg = self.cfg
        bodies = [(Body(m, name=f"mesh {k}"), T) for k, (m, T) in enumerate(meshes_with_poses)]
        depth: DepthFn = tof_depth(cfg.camera, NoiseConfig.off())
        if noise:
            def depth(result: RenderResult, r: np.random.Generator) -> NDArray[np.float32]:
                return cell_depth(cfg, result, self._nominal, r)
        return render_frame(bodies, cfg.camera, cfg.light, self._static_bodies,
                       cfg.noise if noise else NoiseConfig.off(), depth,
                       rng or np.random.default_rng(0), supersample, self._nthreads,
                       renderer=self._renderer)


def mesh_files(folder: str | Path, *, exclude: str | Path | None = None) -> list[Path]:
    """The PLY and OBJ meshes of a folder (sorted by name), without ``exclude``.

    Raises:
        InputError: the folder is missing or holds no mesh (other than ``exclude``).
    """
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"{d}: no such folder of distractor meshes")
    skip = Path(exclude).resolve() if exclude is not None else None
    files = sorted(p for p in d.iterdir()
                   if p.is_file() and p.suffix.lower() in _MESH_FILES and p.resolve() != skip)
    if not files:
        other = " other than the object's own" if skip is not None and skip.parent == d.resolve() \
            else ""
        raise InputError(f"{d}: holds no PLY or OBJ mesh{other} to draw distractors from")
    return files
