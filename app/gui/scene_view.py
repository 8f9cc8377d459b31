"""The 3-D scene: the rig (robot, table, object, turntable, camera, hand light, desired pose)
and, beside it, the eigenspace view (manifold surface, learning points, current projection).

Only viser calls here; what to draw comes from the rig through a
:class:`ViewFrame`. Frames of reference are the rig's world frame (robot base,
z up, metres); quaternions are viser's ``wxyz`` (converted by ``rig.frames``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .eigen_scene import EigenScene
from .manifold_view import EigenView, ManifoldGeometry

__all__ = ["EIGEN_ORIGIN", "ScenePart", "SceneView", "ViewFrame", "load_part_mesh", "scene_parts"]

#: Where the eigenspace view stands, beside the rig (world frame) [m].
EIGEN_ORIGIN = (0.98, 0.3, 0.3)
EIGEN_SIZE_M = 0.35
#: Longest side of a texture sent to the browser [px] (the rig's are up to 3072 px).
MAX_TEXTURE_PX = 1024


@dataclass(frozen=True)
class ScenePart:
    """One body of the rig's scene, as the viewer draws it.

    Attributes
    ----------
    name : str
        Scene-node name (unique within the scene).
    moves : bool
        It rides with the object (on the turntable): then ``T`` is
        T_object_part, else T_world_part.
    T : (4, 4) float64
        Its pose (see ``moves``) [m].
    rgba : (4,) float
        Colour in [0, 1] (multiplies the texture, as in the rig).
    mesh : str or None
        OBJ file, or None for a primitive.
    texture : str or None
        Texture image of the mesh.
    box_half_extents : (3,) or None
        Half extents [m] of a box primitive.
    cylinder : (radius, length) or None
        A cylinder primitive about its +z axis [m].
    """

    name: str
    moves: bool
    T: NDArray[np.float64]
    rgba: tuple[float, float, float, float]
    mesh: str | None = None
    texture: str | None = None
    box_half_extents: tuple[float, float, float] | None = None
    cylinder: tuple[float, float] | None = None


def _T(position: Any, wxyz: Any) -> NDArray[np.float64]:
    import viser.transforms as tf

    return np.asarray(
        tf.SE3.from_rotation_and_translation(
            tf.SO3(np.asarray(wxyz, dtype=np.float64)), np.asarray(position, dtype=np.float64)
        ).as_matrix(),
        dtype=np.float64,
    )


def scene_parts(
    visuals: list[dict[str, Any]],
    visuals_turned: list[dict[str, Any]],
    object_pose: tuple[NDArray[np.float64], NDArray[np.float64]],
    *,
    tol_m: float = 1e-7,
) -> list[ScenePart]:
    """The parts to draw from ``rig.World.object_visuals()``.

    Parameters
    ----------
    visuals : list of dict
        ``world.object_visuals()`` now (world frame).
    visuals_turned : list of dict
        The same with the turntable turned (same order): a body whose pose
        changed rides with the object, and is drawn in the object's frame
        (its pose relative to the object is constant); the others are static.
    object_pose : (position (3,), wxyz (4,))
        T_world_object at the time of ``visuals``.
    tol_m : float
        Pose change [m, and quaternion units] below which a body counts as static.

    Returns
    -------
    list of ScenePart
    """
    if len(visuals) != len(visuals_turned):
        raise ValueError(f"visual lists differ in length ({len(visuals)} vs {len(visuals_turned)})")
    T_world_object = _T(*object_pose)
    T_object_world = np.linalg.inv(T_world_object)
    out = []
    for k, (v, w) in enumerate(zip(visuals, visuals_turned, strict=True)):
        T_world_part = _T(v["position"], v["wxyz"])
        moves = not np.allclose(T_world_part, _T(w["position"], w["wxyz"]), atol=tol_m)
        mesh = v.get("mesh")
        stem = Path(mesh).stem if mesh else ("box" if v.get("box_half_extents") else "cylinder")
        out.append(
            ScenePart(
                name=f"{k}-{stem}",
                moves=moves,
                T=T_object_world @ T_world_part if moves else T_world_part,
                rgba=tuple(float(c) for c in v["rgba"]),  # type: ignore[arg-type]
                mesh=mesh,
                texture=v.get("texture"),
                box_half_extents=v.get("box_half_extents"),
                cylinder=v.get("cylinder"),
            )
        )
    return out


_MESH_CACHE: dict[tuple[str, float, str | None, float], Any] = {}


def load_part_mesh(mesh_path: str, texture_path: str | None, rgba: Any = (1, 1, 1, 1)) -> Any:
    """A ``trimesh.Trimesh`` of a rig OBJ, textured (texture at most MAX_TEXTURE_PX a side)
    or coloured by ``rgba``; cached by file and modification time."""
    import trimesh

    path = Path(mesh_path)
    tex = Path(texture_path) if texture_path else None
    key = (
        str(path),
        path.stat().st_mtime,
        str(tex) if tex else None,
        tex.stat().st_mtime if tex else 0.0,
    )
    if key in _MESH_CACHE:
        return _MESH_CACHE[key]
    mesh: Any = trimesh.load(str(path), force="mesh", process=False)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{path} holds no triangle mesh")
    uv = getattr(mesh.visual, "uv", None)
    if tex is not None and uv is not None and len(uv) == len(mesh.vertices):
        import cv2
        from PIL import Image

        img = cv2.imread(str(tex), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"cannot read the texture {tex}")
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        scale = MAX_TEXTURE_PX / max(img.shape[:2])
        if scale < 1:
            img = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        # The rig multiplies the texture by the body's colour.
        img = np.clip(img * np.asarray(rgba, dtype=np.float64)[:3], 0, 255).astype(np.uint8)
        material = trimesh.visual.material.PBRMaterial(
            baseColorTexture=Image.fromarray(img), metallicFactor=0.0, roughnessFactor=0.8
        )
        mesh.visual = trimesh.visual.TextureVisuals(uv=np.asarray(uv), material=material)
    else:
        c = (np.clip(np.asarray(rgba, dtype=np.float64), 0, 1) * 255).astype(np.uint8)
        mesh.visual = trimesh.visual.ColorVisuals(
            mesh, face_colors=np.tile(c, (len(mesh.faces), 1))
        )
    _MESH_CACHE[key] = mesh
    return mesh


@dataclass(frozen=True)
class ViewFrame:
    """One state of the rig to draw. Fields left None are left as they are.

    joints : dict name -> position (rad or m), for the URDF
    desired_pose : (4,) the desired pose now (x, y, z [m], yaw [rad]) in the world: its
        rest pose moved by the turntable
    camera : rig CameraState (T_world_camera, OpenCV frame; intrinsics of the full sensor)
    rgb : (Hf, Wf, 3) uint8 full camera image; window_box : (u0, v0, w, h) [px] of the window in it
    window : (H, W) uint8, the fixed window the model sees
    object_pose : (position (3,), wxyz (4,)) of the object
    """

    joints: dict[str, float] | None = None
    desired_pose: NDArray[np.float64] | None = None
    camera: Any = None
    rgb: NDArray[np.uint8] | None = None
    window_box: tuple[int, int, int, int] | None = None
    window: NDArray[np.uint8] | None = None
    object_pose: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    @classmethod
    def of_world(
        cls,
        world: Any,
        window: NDArray[np.uint8] | None,
        *,
        rgb: NDArray[np.uint8] | None = None,
        window_box: tuple[int, int, int, int] | None = None,
    ) -> ViewFrame:
        """The frame that draws ``world`` (a ``rig.World``) as it is now, with ``window``."""
        return cls(
            joints=world.joint_positions(),
            # the target's x, y, z and turn (an arm's rx, ry, rz of it are 0)
            desired_pose=world.rest_pose() + np.asarray(world.target_q())[:4],
            camera=world.camera(),
            rgb=rgb,
            window_box=window_box,
            window=window,
            object_pose=world.object_pose(),
        )


class _JointPoser:
    """Pose the URDF's moving links directly: one message per joint that moved.

    ``ViserUrdf.update_cfg`` recomputes every link through yourdfpy's scene
    graph and writes position and orientation of every joint frame (fixed ones
    too), about 5 ms of Python per frame holding the GIL that the control loop
    needs. Here a revolute joint's frame gets ``wxyz = q_origin * exp(axis q)``
    and a prismatic one's ``position = t_origin + R_origin axis q`` (URDF joint
    semantics), only when the joint moved by more than ``tol``. The first call
    goes through ``update_cfg``, which also places the fixed joints' frames.
    """

    def __init__(
        self, robot: Any, joints: list[tuple[Any, str, NDArray[np.float64], NDArray[np.float64]]]
    ) -> None:
        import viser.transforms as tf

        self._tf = tf
        self._robot = robot
        # (frame handle, type, T_parent_joint origin (4, 4), unit axis (3,)) per actuated joint
        self._joints = joints
        self._last: NDArray[np.float64] | None = None

    @classmethod
    def of(cls, robot: Any, model: Any) -> _JointPoser | None:
        """The poser of a ``ViserUrdf`` built from ``model``; None if its internals differ
        from viser 1.x's (then ``update_cfg`` is used)."""
        frames = getattr(robot, "_joint_frames", None)
        joints = getattr(robot, "_joint_map_values", None)
        if frames is None or joints is None or len(frames) != len(joints):
            return None
        by_name = {j.name: (j, f) for j, f in zip(joints, frames, strict=True)}
        out = []
        for name in model.actuated_joint_names:
            joint, frame = by_name[name]
            if joint.type not in ("revolute", "continuous", "prismatic") or joint.mimic:
                return None
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, np.float64)
            axis = np.asarray(joint.axis if joint.axis is not None else (1, 0, 0), np.float64)
            out.append((frame, str(joint.type), origin, axis / np.linalg.norm(axis)))
        return cls(robot, out)

    def update(self, cfg: NDArray[np.float64], tol: float = 1e-6) -> None:
        """Pose the links for joint positions ``cfg`` (actuated joints' order) [rad or m]."""
        if self._last is None:
            # The first time, every frame (the fixed joints' too) through viser's own path.
            self._robot.update_cfg(cfg)
            self._last = np.array(cfg, dtype=np.float64)
            return
        tf = self._tf
        for i, (frame, kind, origin, axis) in enumerate(self._joints):
            q = float(cfg[i])
            if abs(q - float(self._last[i])) <= tol:
                continue
            if kind == "prismatic":
                frame.position = origin[:3, 3] + origin[:3, :3] @ (axis * q)
            else:
                R = tf.SO3.from_matrix(origin[:3, :3]) @ tf.SO3.exp(axis * q)
                frame.wxyz = R.wxyz
        self._last = np.array(cfg, dtype=np.float64)


def yaw_wxyz(theta: float) -> tuple[float, float, float, float]:
    """viser ``wxyz`` quaternion of a rotation by ``theta`` [rad] about +z."""
    return (float(np.cos(theta / 2)), 0.0, 0.0, float(np.sin(theta / 2)))


@dataclass(frozen=True)
class _DrawnRobot:
    """A robot drawn from its URDF: viser's ``ViserUrdf``, its joint names and poser."""

    urdf_path: Any
    root: Any  # its own frame under /rig/robot, named by the URDF file
    urdf: Any  # viser.extras.ViserUrdf under ``root``
    joint_names: tuple[str, ...]
    poser: _JointPoser | None

    @classmethod
    def load(cls, server: Any, urdf_path: Any) -> _DrawnRobot:
        import yourdfpy
        from viser.extras import ViserUrdf

        model = yourdfpy.URDF.load(str(urdf_path))
        root = server.scene.add_frame(f"/rig/robot/{Path(str(urdf_path)).stem}", show_axes=False)
        urdf = ViserUrdf(server, model, root_node_name=root.name)
        names = tuple(urdf.get_actuated_joint_names())
        return cls(urdf_path, root, urdf, names, _JointPoser.of(urdf, model))

    def remove(self) -> None:
        # The root alone: removing it removes every link under it (``ViserUrdf.remove``
        # removes each link after its parent, which viser warns about).
        self.root.remove()


class SceneView:
    """Owns the scene nodes; every method may be called from any single thread at a time."""

    def __init__(self, server: Any, urdf_path: Any, *, shadows: bool = False) -> None:
        self.server = server
        scene = server.scene
        scene.set_up_direction("+z")
        # viser's default lights cast shadows: a shadow pass per light and frame, which a
        # browser without a GPU (software WebGL) pays on the control loop's CPU.
        scene.configure_default_lights(enabled=True, cast_shadow=shadows)
        # Default lights plus the full environment map wash the textures out (the table's
        # grey 0.52 showed near white): a dimmer environment keeps the rig's colours.
        scene.configure_environment_map("warehouse", environment_intensity=0.35)
        scene.add_grid(
            "/ground",
            width=2.0,
            height=2.0,
            cell_size=0.1,
            section_size=0.5,
            position=(0.3, 0.0, -0.021),
        )
        # The table, the object and the turntable come from the rig (set_scene_parts).
        self._static_nodes: list[Any] = []
        scene.add_frame("/rig/robot", show_axes=False)
        self._robot: _DrawnRobot | None = None
        self.set_robot(urdf_path)
        self.object_frame = scene.add_frame("/rig/object", show_axes=False)
        self._object_nodes: list[Any] = []
        self.turntable: Any = None
        self.frustum: Any = None
        self.light: Any = None
        self.desired = scene.add_frame(
            "/rig/desired", axes_length=0.04, axes_radius=0.002, origin_radius=0.004
        )
        self.grid_points: Any = None
        self._camera_intr: tuple[float, float] | None = None
        self.eigen = EigenScene(server, origin=EIGEN_ORIGIN, size_m=EIGEN_SIZE_M)

    # ---- rig ---------------------------------------------------------------------------
    def set_robot(self, urdf_path: Any) -> None:
        """Draw the robot of ``urdf_path`` (replacing the one drawn, if another)."""
        old = self._robot
        if old is not None and str(urdf_path) == str(old.urdf_path):
            return
        if old is not None:
            old.remove()
        # One assignment: the view thread's update sees the old robot or the new one whole.
        self._robot = _DrawnRobot.load(self.server, urdf_path)

    @property
    def urdf_path(self) -> Any:
        """The URDF of the robot drawn."""
        return None if self._robot is None else self._robot.urdf_path

    @property
    def robot(self) -> Any:
        """The robot drawn (a ``viser.extras.ViserUrdf``), or None."""
        return None if self._robot is None else self._robot.urdf

    def set_scene_parts(
        self,
        parts: list[ScenePart],
        object_pose: tuple[NDArray[np.float64], NDArray[np.float64]],
    ) -> None:
        """Replace the scene's bodies (table, object, turntable...) by ``parts``.

        Moving parts hang under the object's frame ``/rig/object`` (set to
        ``object_pose``, then moved by :meth:`update`), static ones under
        ``/rig/static``. Meshes go through viser's trimesh support (a GLB);
        boxes and cylinders are viser primitives.
        """
        import viser.transforms as tf

        for node in self._object_nodes + self._static_nodes:
            node.remove()
        self._object_nodes, self._static_nodes = [], []
        scene = self.server.scene
        for part in parts:
            root = "/rig/object" if part.moves else "/rig/static"
            name = f"{root}/{part.name}"
            T = np.asarray(part.T, dtype=np.float64)
            pose = {"wxyz": tf.SO3.from_matrix(T[:3, :3]).wxyz, "position": T[:3, 3]}
            rgb = tuple(round(255 * min(1.0, max(0.0, c))) for c in part.rgba[:3])
            if part.mesh is not None:
                mesh = load_part_mesh(part.mesh, part.texture, part.rgba)
                node = scene.add_mesh_trimesh(
                    name, mesh, cast_shadow=False, receive_shadow=False, **pose
                )
            elif part.box_half_extents is not None:
                dims = tuple(2.0 * h for h in part.box_half_extents)
                node = scene.add_box(name, color=rgb, dimensions=dims, **pose)
            elif part.cylinder is not None:
                radius, length = part.cylinder
                node = scene.add_cylinder(name, radius=radius, height=length, color=rgb, **pose)
            else:
                continue
            (self._object_nodes if part.moves else self._static_nodes).append(node)
        pos, wxyz = object_pose
        self.object_frame.position = np.asarray(pos)
        self.object_frame.wxyz = np.asarray(wxyz)

    def set_object_meshes(self, meshes: list[tuple[str, Any, NDArray[np.float64]]]) -> None:
        """Replace the object: (name, trimesh.Trimesh, T_object_part (4, 4)) parts."""
        import viser.transforms as tf

        for node in self._object_nodes:
            node.remove()
        self._object_nodes = []
        for name, mesh, T in meshes:
            R = tf.SO3.from_matrix(np.asarray(T)[:3, :3])
            self._object_nodes.append(
                self.server.scene.add_mesh_trimesh(
                    f"/rig/object/{name}", mesh, wxyz=R.wxyz, position=np.asarray(T)[:3, 3]
                )
            )

    def set_object_decal(
        self,
        rgb: NDArray[np.uint8],
        camera: Any,
        metres_per_pixel: float,
        object_pose: tuple[NDArray[np.float64], NDArray[np.float64]],
    ) -> None:
        """Show the object by what the hand camera sees of it at the desired pose.

        The camera looks straight down at q = 0, so its image maps onto the
        object's top plane at ``metres_per_pixel`` (working distance / focal
        length): the image is laid there, at the sensor's footprint, and
        rides with the object (the turntable moves it).

        Parameters
        ----------
        rgb : (Hf, Wf, 3) uint8, full camera image at q = 0
        camera : CameraState at q = 0 (T_world_camera, OpenCV frame; full-sensor intrinsics)
        metres_per_pixel : float, sensor pixel footprint on the object plane [m/px]
        object_pose : (position, wxyz) of the object when the image was taken
        """
        import viser.transforms as tf

        for node in self._object_nodes:
            node.remove()
        T_world_camera = tf.SE3.from_rotation_and_translation(
            tf.SO3(np.asarray(camera.wxyz, dtype=np.float64)),
            np.asarray(camera.position, dtype=np.float64),
        )
        depth = metres_per_pixel * float(camera.fx)  # working distance [m]
        # Image centre on the plane: the ray through the sensor centre; the image's
        # top row lies towards camera -y, and it faces the camera (-z): rotate pi about x.
        u_off = (camera.width / 2 - camera.cx) * metres_per_pixel
        v_off = (camera.height / 2 - camera.cy) * metres_per_pixel
        T_camera_decal = tf.SE3.from_rotation_and_translation(
            tf.SO3.from_x_radians(np.pi), np.array([u_off, v_off, depth - 5e-4])
        )
        pos, wxyz = object_pose
        T_world_object = tf.SE3.from_rotation_and_translation(
            tf.SO3(np.asarray(wxyz, dtype=np.float64)), np.asarray(pos, dtype=np.float64)
        )
        T_object_decal = T_world_object.inverse() @ T_world_camera @ T_camera_decal
        self._object_nodes = [
            self.server.scene.add_image(
                "/rig/object/seen_by_camera",
                np.ascontiguousarray(rgb),
                render_width=camera.width * metres_per_pixel,
                render_height=camera.height * metres_per_pixel,
                format="jpeg",
                wxyz=T_object_decal.rotation().wxyz,
                position=T_object_decal.translation(),
            )
        ]
        self.object_frame.position = np.asarray(pos)
        self.object_frame.wxyz = np.asarray(wxyz)

    def set_turntable(self, center: NDArray[np.float64] | None, radius_m: float = 0.2) -> None:
        """Show the turntable (a disc about +z at ``center``), or hide it when None."""
        if self.turntable is not None:
            self.turntable.remove()
            self.turntable = None
        if center is not None:
            c = np.asarray(center, dtype=np.float64)
            self.turntable = self.server.scene.add_cylinder(
                "/rig/turntable",
                radius=radius_m,
                height=0.01,
                color=(70, 72, 80),
                position=(c[0], c[1], c[2] - 0.005),
            )

    def set_grid_points(self, points_world: NDArray[np.float64] | None) -> None:
        """The learning grid's tool positions (N, 3) [m], or None to hide them."""
        if self.grid_points is not None:
            self.grid_points.remove()
            self.grid_points = None
        if points_world is not None and len(points_world):
            self.grid_points = self.server.scene.add_point_cloud(
                "/rig/learning_grid",
                points=np.asarray(points_world, dtype=np.float32),
                colors=(255, 140, 0),
                point_size=0.0025,
                point_shape="circle",
            )

    def update(self, frame: ViewFrame, *, live_image: NDArray[np.uint8] | None = None) -> None:
        """Draw a rig state (see :class:`ViewFrame`)."""
        robot = self._robot
        if frame.joints is not None and robot is not None:
            cfg = np.array([frame.joints.get(n, 0.0) for n in robot.joint_names], dtype=np.float64)
            if robot.poser is not None:
                robot.poser.update(cfg)
            else:
                robot.urdf.update_cfg(cfg)
        if frame.desired_pose is not None:
            d = np.asarray(frame.desired_pose)
            self.desired.position = d[:3]
            self.desired.wxyz = yaw_wxyz(float(d[3]))
        if frame.object_pose is not None:
            pos, wxyz = frame.object_pose
            self.object_frame.position = np.asarray(pos)
            self.object_frame.wxyz = np.asarray(wxyz)
        if frame.camera is not None:
            self._update_camera(frame.camera, live_image)
        elif live_image is not None and self.frustum is not None:
            self.frustum.image = live_image

    def _update_camera(self, cam: Any, image: NDArray[np.uint8] | None) -> None:
        fov = 2.0 * float(np.arctan2(cam.height / 2.0, cam.fy))
        aspect = cam.width / cam.height
        if self.frustum is None or self._camera_intr != (fov, aspect):
            if self.frustum is not None:
                self.frustum.remove()
            self.frustum = self.server.scene.add_camera_frustum(
                "/rig/camera",
                fov=fov,
                aspect=aspect,
                scale=0.06,
                color=(30, 120, 220),
                thickness=0.0012,
            )
            # The hand light: a spot light on the camera, along its optical axis (+z, OpenCV frame).
            self.light = self.server.scene.add_light_spot(
                "/rig/camera/hand_light",
                color=(255, 250, 235),
                intensity=0.04,  # three.js candela, decay 2: ~0.45 at the 0.3 m working distance
                distance=1.0,
                angle=0.7,
                penumbra=0.5,
                direction=(0.0, 0.0, 1.0),
            )
            self.server.scene.add_icosphere(
                "/rig/camera/hand_light_bulb", radius=0.006, color=(255, 230, 120)
            )
            self._camera_intr = (fov, aspect)
        self.frustum.position = np.asarray(cam.position)
        self.frustum.wxyz = np.asarray(cam.wxyz)
        if image is not None:
            self.frustum.image = image

    # ---- eigenspace (drawn by EigenScene) ----------------------------------------------------
    @property
    def eigen_view(self) -> EigenView | None:
        return self.eigen.view

    def set_manifold(
        self, geometry: ManifoldGeometry | None, view: EigenView | None, model: Any = None
    ) -> None:
        """Draw (or with None, clear) the manifold; see :meth:`EigenScene.set_manifold`."""
        self.eigen.set_manifold(geometry, view, model)

    def set_projection(self, f: NDArray[np.float64]) -> None:
        """Move the current-projection marker; see :meth:`EigenScene.set_projection`."""
        self.eigen.set_projection(f)
