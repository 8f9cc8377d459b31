"""The learning side of the viewer: scenes, uploads, collecting, training, model files.

:class:`LearnFeatures` is a part of :class:`app.gui.app.App` (mixed into it):
the button handlers (``on_*``, run on viser's threads) read the controls and
submit a job; the jobs (``_job_*``, on the worker thread) call
:mod:`app.experiments` with the configs the CLI builds. The attributes
declared below are the app's, which it shares with this part.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rig.turntable import turntable_circle, visuals_turned

from .files import MODEL_SUFFIXES, FileRefused, FilesFolder
from .learnability_view import report_picture
from .manifold_view import EigenView, manifold_geometry
from .plots import spectrum_series
from .scene_view import EIGEN_ORIGIN, EIGEN_SIZE_M, SceneView, scene_parts
from .uploads import check_uploaded_mesh
from .widgets import DOF_LABELS, Controls, parse_dofs

__all__ = ["LearnFeatures"]

log = logging.getLogger(__name__)


class LearnFeatures:
    """Scene, upload, "Collect learning images", "Train", "Save model", "Load model"."""

    # The app's, shared with this part (see App).
    _lock: threading.RLock
    state: Any
    world: Any
    options: Any
    server: Any
    files: FilesFolder
    controls: Controls
    scene_view: SceneView
    gizmo: Any
    _submit: Any
    _status: Any
    _notify: Any
    _progress_fn: Any
    _publish_world: Any
    _refresh_controls: Any
    frame_view: Any

    # --------------------------------------------------------------------------- scene
    def learn_config(self) -> Any:
        """The :class:`app.experiments.LearnConfig` the controls describe now.

        The scene's defaults (``learn_config_for_scene``: its prefilter and the
        held-out threshold) with the robot, DOFs, ranges, sampling, window, dims
        and cluster of the controls (an empty "Cluster" field: the local process
        pool). ValueError when a control is invalid (an unknown DOF, say).
        """
        from app.experiments.learning import learn_config_for_scene

        with self._lock:
            scene = self.state.scene
            mesh = self.state.mesh_path
        robot = str(self.controls.robot_dropdown.value)
        dofs = parse_dofs(self.controls.dofs_text.value, robot)
        half = tuple(float(self.controls.range_sliders[d].value) * DOF_LABELS[d][1] for d in dofs)
        n = int(self.controls.grid_number.value)
        sampling = str(self.controls.sampling_dropdown.value)
        return learn_config_for_scene(
            scene,
            robot=robot,
            dofs=dofs,
            half_range=half,
            grid=(n,) * len(dofs),
            sampling=sampling,
            samples=int(self.controls.samples_number.value) if sampling != "grid" else None,
            follow_margin_px=int(self.controls.follow_number.value) if sampling != "grid" else 0,
            window_px=int(self.controls.window_number.value),
            dims=int(self.controls.dims_number.value),
            workers=self.options.workers,
            seed=self.options.seed,
            mesh_path=mesh,
            cluster=str(self.controls.cluster_text.value).strip() or None,
        )

    def _world_fits(self, config: Any) -> bool:
        """Whether the world loaded now is the scene and robot of ``config``, rendering its
        window (with the margin a window that follows the object needs)."""
        w = self.world
        return (w is not None and w.config.scene == config.scene and w.config.robot == config.robot
                and w.config.window_px == config.render_window_px)  # fmt: skip

    def _job_load_scene(self, cancel: threading.Event, config: Any = None) -> None:
        """Load the world of ``config`` (a model's or the one to collect with; None: the
        controls')."""
        import rig
        from app.experiments.learning import rig_config

        cfg = self._scene_config() if config is None else config
        if self.world is not None:
            self.world.close()
            self.world = None
        world = rig.World(rig_config(cfg))
        self.world = world
        self.scene_view.set_robot(rig.urdf_path(cfg.robot))
        try:
            self.scene_view.set_scene_parts(_scene_parts(world), world.object_pose())
        except Exception:  # a mesh or texture viser cannot take: show what the camera sees
            log.warning("drawing the scene's meshes failed; showing a decal", exc_info=True)
            cap = world.capture()  # at rest, q = 0: the camera looks straight down
            self.scene_view.set_object_decal(
                cap.rgb, world.camera(), world.metres_per_pixel(), world.object_pose()
            )
        with self._lock:
            self.state.can_track = turntable_circle(world) is not None
        self.scene_view.set_grid_points(None)
        rest = world.rest_pose()  # the desired pose at rest (world)
        self._add_gizmo(rest)
        self._publish_world(world, capture_rgb=True)
        self._status(
            f"Scene **{cfg.scene}** loaded on the **{cfg.robot}**: DOFs {', '.join(cfg.dofs)}. "
            "Next: “Collect learning images”."
        )

    def _scene_config(self) -> Any:
        """The controls' config for loading a scene: with DOFs the robot lacks, or another
        invalid setting, the scene's defaults on the chosen robot (the world only needs
        the scene and the robot; Collect says what is wrong)."""
        try:
            return self.learn_config()
        except ValueError:
            from app.experiments.learning import learn_config_for_scene

            with self._lock:
                scene, mesh = self.state.scene, self.state.mesh_path
            robot = str(self.controls.robot_dropdown.value)
            return learn_config_for_scene(scene, robot=robot, mesh_path=mesh)

    # --------------------------------------------------------------------------- learning
    def on_collect(self) -> bool:
        """ "Collect learning images": acquire the window over the learning grid."""
        try:
            cfg = self.learn_config()
        except ValueError as exc:
            self._notify("Invalid settings", str(exc), error=True)
            return False
        if cfg.cluster is not None:
            return self._submit(
                "Collect learning images", lambda c: self._job_learn_cluster(cfg, c),
                phase="collecting",
            )  # fmt: skip
        return self._submit(
            "Collect learning images", lambda c: self._job_collect(cfg, c), phase="collecting"
        )

    def _job_learn_cluster(self, cfg: Any, cancel: threading.Event) -> None:
        """Acquisition and fit on the cluster of ``cfg.cluster`` (the engine's ``learn``).

        The progress bar follows the cluster: rendered images, then the PCA's
        passes over the chunks; the images come back for the grid view and a
        later "Train" on this machine.
        """
        from app.experiments import learning as L

        if not self._world_fits(cfg):
            self._job_load_scene(cancel, cfg)
        label = {"acquire": "Cluster: images rendered", "fit": "Cluster: PCA passes",
                 "save": "Saving"}  # fmt: skip
        bars = {stage: self._progress_fn(text) for stage, text in label.items()}

        def progress(p: Any) -> None:
            bar = bars.get(p.stage)
            if bar is not None:
                bar(p)

        t0 = time.perf_counter()
        result = L.learn(cfg, keep_images=True, progress=progress, cancel=cancel)
        with self._lock:
            self.state.images = result.images
            self.state.images_config = cfg
        self.set_model(L.LoadedModel(result.model, cfg, None))
        qs = self._show_grid_points(cfg)
        self._status(
            f"Learned **{len(qs)}** images ({'×'.join(map(str, cfg.grid))}, {cfg.window_px} px "
            f"window) and a **{result.model.dims}-D** eigenspace on the cluster `{cfg.cluster}` "
            f"in {time.perf_counter() - t0:.1f} s (rendering {result.acquire_s:.1f} s, PCA "
            f"{result.fit_s:.1f} s). Next: “Position”."
        )

    def _show_grid_points(self, cfg: Any) -> Any:
        """Draw the learning poses' tool positions (world: rest pose + each displacement);
        return the displacements (N, 4) (or (N, 7) with the arm's rotations)."""
        from app.experiments import learning as L

        world = self.world
        rest = world.rest_pose()
        qs = L.to_full_q(L.learning_points(cfg), cfg.dofs)
        self.scene_view.set_grid_points(rest[:3] + qs[:, :3])
        return qs

    def _job_collect(self, cfg: Any, cancel: threading.Event) -> None:
        from app.experiments import learning as L

        if not self._world_fits(cfg):
            self._job_load_scene(cancel, cfg)
        progress = self._progress_fn("Learning images")
        t0 = time.perf_counter()
        images = L.acquire_images(cfg, progress=progress, cancel=cancel)
        elapsed = time.perf_counter() - t0
        with self._lock:
            self.state.images = images
            self.state.images_config = cfg
        self._show_grid_points(cfg)
        if cfg.scattered:  # the Cramer-Rao report differences neighbouring grid images
            learn_text = "no learnability report for scattered poses"
            layout = f"{cfg.samples} Sobol poses"
        else:
            report = L.learnability_of(cfg, images)
            self.controls.learnability_image.image = report_picture(report.to_dict(), cfg)
            learn_text = f"Learnability: {report.describe()}"
            layout = "×".join(map(str, cfg.grid))
        self._status(
            f"Collected **{len(images)}** learning images ({layout}, "
            f"{cfg.window_px} px window) in {elapsed:.1f} s. {learn_text}. Next: “Train”."
        )

    def on_train(self) -> bool:
        """ "Train": fit the eigenspace and the manifold to the collected images."""
        with self._lock:
            images, icfg = self.state.images, self.state.images_config
        if images is None:
            self._notify("Nothing to train on", "Collect learning images first.", error=True)
            return False
        try:
            cfg = self.learn_config()
        except ValueError as exc:
            self._notify("Invalid settings", str(exc), error=True)
            return False
        # Only the eigenspace settings may differ from the collection's.
        cfg = type(cfg)(**{**icfg.__dict__, "dims": cfg.dims, "prefilter": cfg.prefilter})
        return self._submit(
            "Train", lambda c: self._job_train(cfg, images, c), phase="training", cancellable=False
        )

    def _job_train(self, cfg: Any, images: NDArray[np.uint8], cancel: threading.Event) -> None:
        from app.experiments import learning as L

        t0 = time.perf_counter()
        result = L.fit_images(cfg, images)
        loaded = L.LoadedModel(result.model, cfg, None)
        self.set_model(loaded)
        ev = np.asarray(result.model.explained_variance)
        self._status(
            f"Trained a **{result.model.dims}-D** eigenspace on {len(images)} images in "
            f"{time.perf_counter() - t0:.1f} s (explains {100 * float(ev.sum() if ev.size else 0):.1f} % "
            "of the variance). Next: “Position”."
        )

    def set_model(self, loaded: Any) -> None:
        """Adopt a model (worker thread): manifold in the eigenspace view, spectrum plot,
        projection marker, and the 3-D view moved to show them."""
        model = loaded.model
        with self._lock:
            self.state.loaded = loaded
        view = EigenView.fit(model.manifold_points, origin=EIGEN_ORIGIN, size_m=EIGEN_SIZE_M)
        self.controls.show_colour_choices(tuple(loaded.config.dofs))
        self.scene_view.set_manifold(self._manifold_geometry(loaded, view), view, model)
        self.frame_view(animate=True)
        k, frac = spectrum_series(model.eigenvalues)
        self.controls.spectrum_plot.data = (k, frac)
        if self.world is not None:
            self._publish_world(self.world, capture_rgb=True)

    def _manifold_geometry(self, loaded: Any, view: EigenView) -> Any:
        """``loaded``'s manifold in ``view``, coloured as "Colour by" says."""
        dofs = tuple(loaded.config.dofs)
        choice = str(self.controls.colour_dropdown.value)
        return manifold_geometry(
            loaded.model.manifold_points,
            loaded.model.manifold_q,
            view,
            half_range=np.asarray(loaded.config.half_range),
            colour_dof=dofs.index(choice) if choice in dofs else None,
        )

    def _on_colour_change(self) -> None:
        """ "Colour by" changed: recolour the manifold drawn (no job: the markers stay)."""
        with self._lock:
            loaded = self.state.loaded
        view = self.scene_view.eigen.view
        if loaded is not None and view is not None:
            self.scene_view.eigen.recolour(self._manifold_geometry(loaded, view))

    def on_save(self) -> bool:
        """ "Save model": write the model file (``.npz``, with its LearnConfig) in the files folder.

        A refused name (a path, ``..``, a link out of the folder, another
        suffix) is said in the status line and nothing is written.
        """
        try:
            path = self.files.path_for(
                str(self.controls.model_path_text.value), suffixes=MODEL_SUFFIXES
            )
        except FileRefused as exc:
            self._status(f"**Save model** refused: {exc}")
            return False

        def job(cancel: threading.Event) -> None:
            with self._lock:
                loaded = self.state.loaded
            if loaded is None:
                raise ValueError("no model to save: train or load one first")
            self.files.ensure()
            saved = Path(loaded.model.save(path))
            with self._lock:
                self.state.loaded = type(loaded)(loaded.model, loaded.config, saved)
            self._status(f"Saved the model to `{saved.name}` (in `{self.files.root}`).")

        return self._submit("Save model", job, phase="loading", cancellable=False)

    def on_load(self) -> bool:
        """ "Load model": read a model file of the files folder and adopt its scene and settings."""
        try:
            path = self.files.path_for(
                str(self.controls.model_path_text.value), suffixes=MODEL_SUFFIXES, must_exist=True
            )
        except (FileRefused, FileNotFoundError) as exc:
            self._status(f"**Load model** refused: {exc}")
            return False

        def job(cancel: threading.Event) -> None:
            from app.experiments.device_models import refuse_simulating
            from app.experiments.learning import load_model

            loaded = load_model(path)
            refuse_simulating(loaded.model, path.name, "`eigenservo position`")
            cfg = loaded.config
            with self._lock:
                self.state.scene = cfg.scene
                self.state.images = None
                self.state.images_config = None
            self.adopt_model(loaded, cancel)
            self._status(
                f"Loaded `{path.name}`: scene **{cfg.scene}**, {loaded.model.dims}-D eigenspace."
            )

        return self._submit("Load model", job, phase="loading")

    def adopt_model(self, loaded: Any, cancel: threading.Event) -> None:
        """Take a loaded model (worker thread): its scene in the world, its settings in
        the controls, its manifold drawn."""
        cfg = loaded.config
        with self._lock:
            self.state.scene = cfg.scene
            self.state.mesh_path = cfg.mesh_path
        self._apply_config_to_controls(cfg)
        if not self._world_fits(cfg):
            self._job_load_scene(cancel, cfg)
        self.set_model(loaded)

    def _apply_config_to_controls(self, cfg: Any) -> None:
        self.controls.scene_dropdown.value = cfg.scene
        self.controls.robot_dropdown.value = cfg.robot
        self.controls.set_learning(
            tuple(cfg.dofs), tuple(cfg.half_range), int(cfg.grid[0]), cfg.window_px, cfg.dims,
            sampling=cfg.sampling, samples=cfg.samples, follow_px=cfg.follow_margin_px,
        )  # fmt: skip

    def _on_scene_change(self) -> None:
        scene = str(self.controls.scene_dropdown.value)
        if scene == "mesh":
            return  # chosen by an upload, which loads it
        with self._lock:
            if scene == self.state.scene and self.state.mesh_path is None:
                return
            self.state.scene = scene
            self.state.mesh_path = None
            self.state.images = None
            self.state.images_config = None
            loaded = self.state.loaded
            keep = (
                loaded is not None
                and loaded.config.scene == scene
                and loaded.config.robot == str(self.controls.robot_dropdown.value)
            )
            if not keep:
                self.state.loaded = None
        if not keep:
            self.scene_view.set_manifold(None, None)
        self._apply_scene_defaults(scene)
        self._submit("Load scene", self._job_load_scene, phase="loading")

    def _on_robot_change(self) -> None:
        """ "Robot" changed: the scene on the other arm, with the scene's default DOFs."""
        robot = str(self.controls.robot_dropdown.value)
        with self._lock:
            loaded = self.state.loaded
            if self.world is not None and self.world.config.robot == robot:
                return
            self.state.images = None
            self.state.images_config = None
            keep = loaded is not None and loaded.config.robot == robot
            if not keep:
                self.state.loaded = None
        if not keep:
            self.scene_view.set_manifold(None, None)
        try:
            parse_dofs(self.controls.dofs_text.value, robot)
        except ValueError:  # DOFs of the other arm (rx on the SCARA): the scene's defaults
            with self._lock:
                scene = self.state.scene
            self._apply_scene_defaults(scene)
        self._submit("Load scene", self._job_load_scene, phase="loading")

    def _on_dofs_change(self) -> None:
        """ "DOFs" typed: show the range sliders of the DOFs named (a bad list is said at
        "Collect")."""
        try:
            dofs = parse_dofs(
                self.controls.dofs_text.value, str(self.controls.robot_dropdown.value)
            )
        except ValueError:
            return
        self.controls.show_dofs(dofs)

    def _on_sampling_change(self) -> None:
        """ "Sampling": the grid's size or the number of scattered samples, whichever applies."""
        grid = str(self.controls.sampling_dropdown.value) == "grid"
        self.controls.grid_number.visible = grid
        self.controls.samples_number.visible = not grid
        self.controls.follow_number.visible = not grid

    def _apply_scene_defaults(self, scene: str) -> None:
        """Set the learning controls to the paper's defaults for ``scene`` (``rig.scene_defaults``)."""
        import rig

        d = rig.scene_defaults(scene)
        self.controls.set_learning(tuple(d.dofs), tuple(d.half_range), d.grid, d.window_px, d.dims)

    def _on_upload(self) -> None:
        f = self.controls.upload.value
        try:
            path = check_uploaded_mesh(f.name, f.content, self.files)
        except FileRefused as exc:
            self._status(f"**Upload mesh** refused: {exc}")
            raise  # and a notification (App._guarded)
        import rig

        with self._lock:
            self.state.scene = "mesh"
            self.state.mesh_path = str(path)
            self.state.images = None
            self.state.images_config = None
            self.state.loaded = None
        self.scene_view.set_manifold(None, None)
        self.controls.scene_dropdown.options = (*rig.SCENES, "mesh")
        self.controls.scene_dropdown.value = "mesh"  # its update handler ignores "mesh"
        self._apply_scene_defaults("mesh")
        self._submit("Load scene", self._job_load_scene, phase="loading")

    def _add_gizmo(self, rest: NDArray[np.float64]) -> None:
        """A drag handle at the desired pose: dragging it sets the displacement sliders."""
        import viser.transforms as tf

        gizmo = self.server.scene.add_transform_controls(
            "/rig/displacement_gizmo",
            scale=0.08,
            active_axes=(True, True, False),
            disable_sliders=True,
            position=rest[:3] + np.array([0.0, 0.0, 0.005]),
            wxyz=tf.SO3.from_z_radians(float(rest[3])).wxyz,
        )

        @gizmo.on_update
        def _(_event: Any) -> None:
            d = np.asarray(gizmo.position)[:2] - rest[:2]
            from rig.frames import angle_difference_rad

            yaw_world = float(tf.SO3(np.asarray(gizmo.wxyz)).as_rpy_radians().yaw)
            yaw = float(angle_difference_rad(yaw_world, rest[3]))
            values = {"x": d[0] * 1e3, "y": d[1] * 1e3, "theta": math.degrees(yaw)}
            for dof, value in values.items():  # the gizmo moves in the table's plane
                handle = self.controls.disp_sliders[dof]
                handle.value = float(np.clip(round(value, 1), handle.min, handle.max))
            self.controls.random_check.value = False
            self._refresh_controls()

        self.gizmo = gizmo


def _scene_parts(world: Any) -> list[Any]:
    """The rig's bodies to draw (worker thread); those that ride on the turntable are
    found by turning it by 0.5 rad and back."""
    return scene_parts(world.object_visuals(), visuals_turned(world, 0.5), world.object_pose())
