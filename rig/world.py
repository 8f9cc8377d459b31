"""The simulated hand-eye rig: one pybullet DIRECT client with robot, camera, light and object.

Frames: world = robot base, z up, table top z = 0. ``q`` is the camera's
displacement from the desired pose at rest over named DOFs
(``rig.displacement``): x, y, z along the world axes [m], theta about world +z
through the tool point [rad] and, on the six-axis arm, rx, ry, rz about the
camera's own axes [rad]. The SCARA's full q is (x, y, z, theta), the arm's
(x, y, z, theta, rx, ry, rz). The camera is a pinhole beside the gripper
looking down (``rig.camera``); the light sits on the hand on the other side of
the gripper and its direction is set from the hand pose every frame.

Why one module of ~600 lines: :class:`World` is one object over one pybullet
client; its methods (move, render, light, exposure, turntable) share that
client's state and its body ids, and the helpers it needs live elsewhere
(``rig.camera``, ``rig.displacement``, ``rig.robots``).
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import camera as cam
from . import robot, robots
from .bullet import pybullet as p
from .config import AUTO_EXPOSURE_LIMITS, RigConfig, scene_defaults
from .displacement import Twist, decompose, named_q, twist_for
from .frames import (
    angle_difference_rad,
    matrix_from_pose,
    pose_from_matrix,
    rot_z,
    xyzw_to_wxyz,
)
from .scenes import SceneBuild, build_scene

__all__ = ["Capture", "World"]

T = TypeVar("T")

# Camera optical centre relative to the tool point, in the tool-yaw frame [m].
CAM_REL_TOOL = robot.CAMERA_OFFSET + np.array([0.0, 0.0, robot.TOOL_DROP])
# Hand light relative to the tool point, in the tool-yaw frame [m].
LIGHT_REL_TOOL = robot.LIGHT_OFFSET + np.array([0.0, 0.0, robot.TOOL_DROP])
CONTROL_DT = 1.0 / 240.0
_R_WRIST_CAMERA = robots.T_TOOL_CAMERA[:3, :3]  # rpy (pi, 0, 0)
# squared light-to-surface distance at the window centre at q = 0 (falloff 1 there) [m^2]
_FALLOFF_R0 = float(
    np.sum((LIGHT_REL_TOOL - CAM_REL_TOOL - np.array([0.0, 0.0, cam.WORKING_DISTANCE])) ** 2)
)


@dataclass(frozen=True)
class Capture:
    """One camera frame.

    window : (H, W) uint8, the fixed window (the visual input).
    rgb : (Hf, Wf, 3) uint8, the full camera image for display.
    window_box : (u0, v0, width, height) of the (first) window in ``rgb`` pixels.
    hand_q : (n,) true displacement when captured (:meth:`World.hand_q`).
    time : simulated time [s].
    window_boxes : every window's box in ``rgb`` pixels (several windows are stacked
        top to bottom in ``window``, in this order).
    """

    window: NDArray[np.uint8]
    rgb: NDArray[np.uint8]
    window_box: tuple[float, float, float, float]
    hand_q: NDArray[np.float64]
    time: float
    window_boxes: tuple[tuple[float, float, float, float], ...] = ()


def _locked(method: Callable[..., T]) -> Callable[..., T]:
    @functools.wraps(method)
    def wrapper(self: World, *args: Any, **kwargs: Any) -> T:
        with self._lock:
            return method(self, *args, **kwargs)

    return wrapper


def _seed_ints(values: NDArray[np.float64]) -> list[int]:
    return [int(v) & 0xFFFFFFFFFFFFFFFF for v in np.rint(values * 1e9).astype(np.int64)]


class World:
    """A simulated hand-eye rig for one scene (see module docstring for frames).

    Use as a context manager. Any thread may use it, one call at a time (a lock
    serialises the calls that touch the pybullet client).
    """

    def __init__(self, config: RigConfig | None = None) -> None:
        self.config = config if config is not None else RigConfig()
        self.defaults = scene_defaults(self.config.scene)
        # one pybullet client must not be driven by two threads at once: public methods
        # that touch it hold this lock (any thread may use the World, one at a time)
        self._lock = threading.RLock()
        self._cid = p.connect(p.DIRECT)
        try:
            self._build()
        except BaseException:
            p.disconnect(self._cid)
            raise

    # ------------------------------------------------------------ construction
    def _build(self) -> None:
        c = self.config
        cid = self._cid
        self._scene: SceneBuild = build_scene(
            cid, c.scene, c.seed, c.mesh_path, c.texture_path, c.mesh_scale, c.on_turntable,
            texture_scale=c.texture_scale,
            texture_blur_m=c.texture_prefilter_px * cam.PIXEL_FOOTPRINT,
        )  # fmt: skip
        self.urdf_path = robots.urdf_path(c.robot)
        self._robot = p.loadURDF(str(self.urdf_path), useFixedBase=True, physicsClientId=cid)
        names = {
            p.getJointInfo(self._robot, j, physicsClientId=cid)[1].decode(): j
            for j in range(p.getNumJoints(self._robot, physicsClientId=cid))
        }
        self._textures = dict(self._scene.textures)
        # bodies left out of window renders (never visible in the window; saves shading passes)
        self._hide = [*self._scene.hidden_in_window, self._robot]
        if self.config.empty:  # the window must see the bare table
            self._hide = [self._robot]
        self._home = {
            b: p.getBasePositionAndOrientation(b, physicsClientId=cid) for b in self._hide
        }
        # desired pose: the window centre looks at the scene's look point from WORKING_DISTANCE
        look = (self._scene.T_world_object @ np.append(self._scene.look_point, 1.0))[:3]
        self._look_world0 = look
        self._yaw_des = float(
            np.arctan2(self._scene.T_world_object[1, 0], self._scene.T_world_object[0, 0])
        )
        cam_world = look + np.array([0.0, 0.0, cam.WORKING_DISTANCE])
        tool = cam_world - rot_z(self._yaw_des) @ CAM_REL_TOOL
        self._pose_des = np.array([*tool, self._yaw_des])
        self._kin = robots.kinematics(c.robot, tool, self._yaw_des)
        self._joint_idx = [names[n] for n in self._kin.joint_names]
        self._angle = 0.0  # turntable angle [rad]
        self.turntable_speed_rad_s = 0.0
        self.time = 0.0
        self._frame = 0  # window() calls, for temporal_noise
        self._last_exposure = float(c.exposure)  # of the last window()
        self._apply_object()  # place bodies attached to the object (turntable mark)
        j0 = self._kin.joints_for(np.zeros(len(self.q_names)), None)
        self._ctrl = self._controller(j0)
        self._apply_joints()
        # window geometry: centred on the principal point (or the configured centres),
        # rendered supersampled; several windows are stacked top to bottom
        centres = c.window_centers_px or (None,)
        self._wins = [cam.window_geometry(ctr, c.window_px, c.supersample) for ctr in centres]
        self._window_box_sensor = self._wins[0].box_sensor
        self._K_full = cam.SENSOR.scaled(c.full_image_scale)
        self._proj_full = cam.gl_projection(self._K_full)
        self._ambient = self._scene.ambient if c.ambient is None else c.ambient
        self._corner_rays = np.concatenate([g.corner_rays for g in self._wins])  # camera frame

    # ------------------------------------------------------------ lifecycle
    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if self._cid is not None and self._cid >= 0:
            try:
                p.disconnect(self._cid)
            except p.error:
                pass
            self._cid = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _check_thread(self) -> None:
        if self._cid < 0:
            raise RuntimeError("this World is closed")

    def _controller(self, joints: NDArray[np.float64]) -> robot.JointController:
        return robot.JointController.at(
            joints, max_vel=self._kin.max_vel, max_acc=self._kin.max_acc
        )

    # ------------------------------------------------------------ q conventions
    @property
    def robot(self) -> str:
        """The robot carrying the camera (``RigConfig.robot``)."""
        return self._kin.name

    @property
    def q_names(self) -> tuple[str, ...]:
        """The robot's displacement names, the entries of its full q:
        ("x", "y", "z", "theta") on the SCARA, all of ``rig.DOF_NAMES`` on the arm."""
        return self._kin.dofs

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The robot's joints, in the URDF's names and the controller's order."""
        return self._kin.joint_names

    @property
    def dofs(self) -> tuple[str, ...]:
        """The scene's learning dofs, e.g. ("x", "y") or ("x", "y", "theta")."""
        return self.defaults.dofs

    def full_q(
        self, q: ArrayLike | Mapping[str, float], dofs: Sequence[str] | None = None
    ) -> NDArray[np.float64]:
        """The robot's full q (over :attr:`q_names`) of a displacement given by name.

        ``q`` is a mapping DOF name -> value [m or rad], or an array over
        ``dofs``; without ``dofs`` an array may be over :attr:`q_names`, over
        all of ``rig.DOF_NAMES``, over (x, y, z, theta) or over the scene's
        :attr:`dofs`.  Names not given are zero (``rig.displacement.named_q``).

        Raises
        ------
        ValueError
            For a name the robot does not have (a nonzero rx on the SCARA), a
            wrong length or a value that is not finite.
        """
        return named_q(q, self.q_names, robot=self.robot, dofs=dofs, scene_dofs=self.dofs)

    def _q_with_error(self, q: NDArray[np.float64]) -> NDArray[np.float64]:
        r = self.config.repeatability_m
        if r <= 0:
            return q
        rng = np.random.default_rng([self.config.seed, 77, *_seed_ints(q)])
        e = rng.uniform(-r, r, len(q))
        e[3:] *= 1.0 / 0.4  # angular error ~ r over the 0.4 m arm
        if len(q) > 4:
            e[3] = 0.0  # the arm's orientation error is carried by rx, ry, rz
        return q + e

    def _joints_for(
        self, q: NDArray[np.float64], near: NDArray[np.float64] | None
    ) -> NDArray[np.float64]:
        return self._kin.joints_for(q, near)

    # ------------------------------------------------------------ motion
    @_locked
    def move_to(
        self, q: ArrayLike | Mapping[str, float], *, teleport: bool = True, timeout_s: float = 10.0
    ) -> None:
        """Move the camera to displacement ``q`` (see :meth:`full_q`: an array or a mapping
        DOF name -> value).

        ``teleport=True`` resets the joints exactly (learning acquisition);
        otherwise the joint controller drives there at finite speed, advancing
        :attr:`time` (and the turntable) until it arrives.

        Raises
        ------
        rig.Unreachable
            When q lies outside the workspace or joint limits.
        """
        self._check_thread()
        qf = self._q_with_error(self.full_q(q))
        # a teleport is history-free (wrist roll wrapped); a driven move avoids wrist flips
        near = None if teleport else self._ctrl.position
        joints = self._joints_for(qf, near)
        if teleport:
            self._ctrl = self._controller(joints)
            self._apply_joints()
            return
        self._ctrl.target = joints
        t_end = self.time + timeout_s
        while not self._ctrl.settled and self.time < t_end:
            self.step(CONTROL_DT)

    @_locked
    def set_target(self, q: ArrayLike | Mapping[str, float]) -> None:
        """Set the joint controller's reference to displacement ``q``; :meth:`step` drives there."""
        self._check_thread()
        qf = self._q_with_error(self.full_q(q))
        self._ctrl.target = self._joints_for(qf, self._ctrl.target)

    @_locked
    def step(self, dt: float) -> None:
        """Advance simulated time by ``dt`` [s]: the joints track the target, the turntable turns."""
        self._check_thread()
        if not (np.isfinite(dt) and dt >= 0):
            raise ValueError(f"dt must be a non-negative time in seconds, got {dt!r}")
        n = max(1, int(np.ceil(dt / CONTROL_DT - 1e-9)))
        h = dt / n
        for _ in range(n):
            self._ctrl.step(h)
        self._angle += self.turntable_speed_rad_s * dt
        self.time += dt
        self._apply_joints()
        self._apply_object()

    @property
    def turntable_angle(self) -> float:
        """Turntable rotation from rest [rad] (0 for scenes without a turntable)."""
        return self._angle

    @_locked
    def set_turntable_angle(self, angle: float) -> None:
        """Place the turntable at ``angle`` [rad] from rest (no effect without a turntable)."""
        self._check_thread()
        if self._scene.turntable_center is None:
            return
        self._angle = float(angle)
        self._apply_object()

    def _apply_joints(self) -> None:
        for j, val in zip(self._joint_idx, self._ctrl.position, strict=True):
            p.resetJointState(self._robot, j, float(val), physicsClientId=self._cid)

    def _T_turn(self) -> NDArray[np.float64]:
        T = np.eye(4)
        c = self._scene.turntable_center
        if c is None:
            return T
        T[:3, :3] = rot_z(self._angle)
        T[:3, 3] = c - T[:3, :3] @ c
        return T

    def _apply_object(self) -> None:
        if self.config.empty:
            far = (0.0, 0.0, -50.0)
            bodies = [self._scene.body, *(b for b, _ in self._scene.extra_bodies)]
            if self._scene.turntable_body is not None:
                bodies.append(self._scene.turntable_body)
            for b in bodies:
                p.resetBasePositionAndOrientation(b, far, (0, 0, 0, 1), physicsClientId=self._cid)
            return
        if self._scene.turntable_center is None:
            self._angle = 0.0
            return
        T_turn = self._T_turn()
        T_obj = T_turn @ self._scene.T_world_object
        pos, xyzw = pose_from_matrix(T_obj)
        p.resetBasePositionAndOrientation(
            self._scene.body, pos.tolist(), xyzw.tolist(), physicsClientId=self._cid
        )
        for b, T_ob in self._scene.extra_bodies:
            pos, xyzw = pose_from_matrix(T_obj @ T_ob)
            p.resetBasePositionAndOrientation(
                b, pos.tolist(), xyzw.tolist(), physicsClientId=self._cid
            )
        if self._scene.turntable_body is not None:
            c = self._scene.turntable_center
            pos, xyzw = pose_from_matrix(
                T_turn @ matrix_from_pose([c[0], c[1], (c[2] + 0.005) / 2], [0, 0, 0, 1])
            )
            p.resetBasePositionAndOrientation(
                self._scene.turntable_body, pos.tolist(), xyzw.tolist(), physicsClientId=self._cid
            )

    # ------------------------------------------------------------ state
    def joint_positions(self) -> dict[str, float]:
        """Joint name -> position [rad or m], in the URDF's joint names."""
        return {
            n: float(v) for n, v in zip(self._kin.joint_names, self._ctrl.position, strict=True)
        }

    def tool_pose(self) -> NDArray[np.float64]:
        """(4,) true tool pose (x, y, z [m], yaw [rad] of the tool's x axis about world +z)."""
        return self._kin.tool_pose(self._ctrl.position)

    def rest_pose(self) -> NDArray[np.float64]:
        """(4,) the desired tool pose at rest (x, y, z [m], yaw [rad]) in the world: where
        the tool is at q = 0 with the turntable at rest, for every robot."""
        return self._pose_des.copy()

    def T_world_tool(self) -> NDArray[np.float64]:
        """(4, 4) true tool frame in the world (z up at the desired pose), from the joints."""
        return self._kin.T_world_tool(self._ctrl.position)

    def _twist(self, dofs: Sequence[str] | None) -> Twist:
        return twist_for(tuple(self.dofs if dofs is None else dofs))

    def hand_q(self, dofs: Sequence[str] | None = None) -> NDArray[np.float64]:
        """True displacement from the desired pose at rest, over :attr:`q_names`.

        On the arm, theta and rz both turn the camera about the vertical: the
        rotation is read into theta when ``dofs`` (default: the scene's) has
        theta and not rz, otherwise into rx, ry, rz with theta = 0.
        """
        return self._kin.hand_q(self._ctrl.position, self._twist(dofs))

    def target_q(self) -> NDArray[np.float64]:
        """Where the desired pose is now, as a displacement from its rest (the turntable
        moves it), over :attr:`q_names`."""
        T = self._T_turn()
        p_now = T[:3, :3] @ self._pose_des[:3] + T[:3, 3]
        out = np.zeros(len(self.q_names))
        out[:4] = [*(p_now - self._pose_des[:3]), self._angle]
        return out

    def relative_q(self, dofs: Sequence[str] | None = None) -> NDArray[np.float64]:
        """Displacement from the current desired pose, in that pose's (rotated) frame,
        over :attr:`q_names` (``dofs`` as in :meth:`hand_q`)."""
        if isinstance(self._kin, robots.Arm6Kinematics):
            T_rel = np.linalg.inv(self._T_turn()) @ self._T_world_camera()
            k = self._kin
            return decompose(T_rel, k.T_world_camera0, k.pivot, twist=self._twist(dofs))
        t = self.target_q()
        h = self.hand_q()
        xyz = rot_z(-t[3]) @ (h[:3] - t[:3])
        th = float(angle_difference_rad(h[3], t[3]))
        return np.array([*xyz, th])

    def object_pose(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """T_world_object now: (position (3,) [m], wxyz (4,))."""
        pos, xyzw = pose_from_matrix(self._T_turn() @ self._scene.T_world_object)
        return pos, xyzw_to_wxyz(xyzw)

    @_locked
    def object_visuals(self) -> list[dict[str, Any]]:
        """The scene's bodies for a viewer: dicts with ``mesh`` (OBJ path or None for a
        primitive), ``texture`` (path or None), ``rgba``, ``position`` (3,) [m], ``wxyz`` (4,)
        and, for primitives, ``box_half_extents`` or ``cylinder`` (radius, length) [m]."""
        self._check_thread()
        out = []
        for b in range(p.getNumBodies(physicsClientId=self._cid)):
            uid = p.getBodyUniqueId(b, physicsClientId=self._cid)
            if uid == self._robot:
                continue
            pos, xyzw = p.getBasePositionAndOrientation(uid, physicsClientId=self._cid)
            for vd in p.getVisualShapeData(
                uid, flags=p.VISUAL_SHAPE_DATA_TEXTURE_UNIQUE_IDS, physicsClientId=self._cid
            ):
                geom, dims, fname = vd[2], vd[3], vd[4].decode()
                item: dict[str, Any] = {
                    "body": uid,
                    "mesh": fname if geom == p.GEOM_MESH else None,
                    "texture": self._textures.get(uid),
                    "rgba": tuple(vd[7]),
                    "position": np.array(pos),
                    "wxyz": xyzw_to_wxyz(xyzw),
                }
                if geom == p.GEOM_BOX:
                    item["box_half_extents"] = tuple(d / 2 for d in dims)
                elif geom == p.GEOM_CYLINDER:
                    item["cylinder"] = (dims[1], dims[0])
                out.append(item)
        return out

    def _T_world_camera(self) -> NDArray[np.float64]:
        T_wt = self.T_world_tool()
        R = T_wt[:3, :3]
        T = np.eye(4)
        T[:3, :3] = R @ _R_WRIST_CAMERA
        T[:3, 3] = T_wt[:3, 3] + R @ CAM_REL_TOOL
        return T

    def camera(self) -> cam.CameraState:
        """The camera now: T_world_camera (OpenCV frame) and full-sensor intrinsics."""
        pos, xyzw = pose_from_matrix(self._T_world_camera())
        K = cam.SENSOR
        return cam.CameraState(pos, xyzw_to_wxyz(xyzw), K.fx, K.fy, K.cx, K.cy, K.width, K.height)

    @property
    def ambient(self) -> float:
        """The ambient light coefficient in use (the scene's own unless ``RigConfig.ambient``)."""
        return float(self._ambient)

    def metres_per_pixel(self) -> float:
        """Window pixel footprint on the object plane at q = 0 [m/px] (for baselines only)."""
        return cam.WORKING_DISTANCE / cam.SENSOR.fx

    # ------------------------------------------------------------ rendering
    def _light(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        T_wt = self.T_world_tool()
        light = T_wt[:3, 3] + T_wt[:3, :3] @ LIGHT_REL_TOOL
        # direction from the object's reference point (the q = 0 look point, moved by the
        # turntable) towards the hand light: changes as the hand moves, as a point source would
        T = self._T_turn()
        ref = T[:3, :3] @ self._look_world0 + T[:3, 3]
        d = light - ref
        d /= np.linalg.norm(d)
        tilt = np.radians(self.config.light_tilt_deg)
        if tilt:
            # Rodrigues rotation about the horizontal axis perpendicular to d
            k = np.cross(d, [0.0, 0.0, 1.0])
            k = k / np.linalg.norm(k) if np.linalg.norm(k) > 1e-9 else np.array([1.0, 0.0, 0.0])
            d = d * np.cos(tilt) + np.cross(k, d) * np.sin(tilt) + k * (k @ d) * (1 - np.cos(tilt))
        return d, light

    def _show(self, shown: bool) -> None:
        for b in self._hide:
            pos, quat = self._home[b] if shown else ((0.0, 0.0, -50.0), (0.0, 0.0, 0.0, 1.0))
            p.resetBasePositionAndOrientation(b, pos, quat, physicsClientId=self._cid)
        if shown:
            self._apply_object()

    def _window_on_object(self) -> bool:
        """Whether the window's footprint lies inside the object's flat top face now."""
        half = self._scene.top_half_extents
        if half is None or self.config.empty:
            return False
        pos, _ = p.getBasePositionAndOrientation(self._scene.body, physicsClientId=self._cid)
        if pos[2] < -1.0:  # the object was taken away (e.g. by a subclass)
            return False
        T_oc = np.linalg.inv(self._T_turn() @ self._scene.T_world_object) @ self._T_world_camera()
        z_top = self._scene.look_point[2]
        if T_oc[2, 3] <= z_top:
            return False
        rays = self._corner_rays @ T_oc[:3, :3].T
        t = (z_top - T_oc[2, 3]) / rays[:, 2]
        if np.any(t <= 0):
            return False
        xy = T_oc[:2, 3] + t[:, None] * rays[:, :2]
        margin = 1e-3
        return bool(np.all(np.abs(xy) < np.array(half) - margin))

    @_locked
    def windows_on_object(self) -> list[bool]:
        """Per window: whether its footprint lies inside the object's flat top face now.

        False for every window when the scene does not say where its top face is.
        """
        self._check_thread()
        rays = self._corner_rays
        out = []
        for i in range(len(self._wins)):
            self._corner_rays = rays[4 * i : 4 * i + 4]
            try:
                out.append(self._window_on_object())
            finally:
                self._corner_rays = rays
        return out

    @_locked
    def top_face_mask(self) -> NDArray[np.bool_]:
        """Per window pixel, ``config.window_shape``: whether its ray meets the object's flat
        top face now (1 mm inside its edges; a cavity in the face counts as face).

        All False when the scene does not say where its top face is (a user mesh).
        """
        self._check_thread()
        half = self._scene.top_half_extents
        out = np.zeros(self.config.window_shape, dtype=bool)
        if half is None or self.config.empty:
            return out
        T_oc = np.linalg.inv(self._T_turn() @ self._scene.T_world_object) @ self._T_world_camera()
        z_top = self._scene.look_point[2]
        if T_oc[2, 3] <= z_top:
            return out
        w = self.config.window_px
        for i, g in enumerate(self._wins):
            rays = np.stack([g.ray_u, g.ray_v, np.ones_like(g.ray_u)], -1) @ T_oc[:3, :3].T
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (z_top - T_oc[2, 3]) / rays[..., 2]
            xy = T_oc[:2, 3] + t[..., None] * rays[..., :2]
            inside = np.all(np.abs(xy) < np.array(half) - 1e-3, axis=-1) & (t > 0)
            out[i * w : (i + 1) * w] = inside
        return out

    def _render(
        self, width: int, height: int, proj: list[float], *, window: bool
    ) -> NDArray[np.uint8]:
        # the bodies under the object are left out only when the window cannot see them
        window = window and self._window_on_object()
        if window:
            self._show(False)
        try:
            return self._render_now(width, height, proj)
        finally:
            if window:
                self._show(True)

    def _render_now(self, width: int, height: int, proj: list[float]) -> NDArray[np.uint8]:
        light_dir, _ = self._light()
        _, _, rgba, _, _ = p.getCameraImage(
            width,
            height,
            cam.gl_view(self._T_world_camera()),
            proj,
            lightDirection=light_dir.tolist(),
            lightColor=[1.0, 1.0, 1.0],
            lightDistance=0.5,
            shadow=0,  # TinyRenderer draws no shadows for this projection; cavities are baked
            lightAmbientCoeff=self._ambient,
            lightDiffuseCoeff=self._scene.diffuse,
            lightSpecularCoeff=self._scene.specular,
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self._cid,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]

    def _falloff(self, geom: cam.WindowGeometry) -> NDArray[np.float64]:
        """Inverse-square irradiance of the hand light over a window, 1 at q = 0's centre.

        The pixel's point on the object plane is ``p = depth (u, v, 1)`` in the camera frame
        (``depth``: the camera's height over the object), and for the camera's rotation R
        ``|R p + t - light|^2 = |p + R^T (t - light)|^2``: a term per column plus a term per
        row, an outer sum over the window instead of a (w, w, 3) array per frame.
        """
        T = self._T_world_camera()
        _, light = self._light()
        depth = T[2, 3] - self._look_world0[2]
        a = T[:3, :3].T @ (T[:3, 3] - light)
        cols = (depth * geom.ray_u[0] + a[0]) ** 2 + (depth + a[2]) ** 2
        rows = (depth * geom.ray_v[:, 0] + a[1]) ** 2
        return _FALLOFF_R0 / (rows[:, None] + cols[None, :])

    def _window_radiance(self) -> NDArray[np.float64]:
        out = []
        for geom in self._wins:
            K = geom.K
            rgb = self._render(K.width, K.height, geom.proj, window=True)
            grey = rgb @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
            rad = cam.area_average(grey, self.config.supersample)  # a new float64 array
            rad /= 255.0
            if self.config.falloff:
                rad *= self._falloff(geom)
            out.append(rad)
        return out[0] if len(out) == 1 else np.concatenate(out, axis=0)

    def _rng(self) -> np.random.Generator | None:
        if not self.config.noise:
            return None
        state = np.append(self._kin.noise_state(self._ctrl.position), self._angle)
        if self.config.temporal_noise:
            self._frame += 1
            state = np.append(state, self._frame * 1e-9)
        seed = self.config.seed if self.config.noise_seed is None else self.config.noise_seed
        return np.random.default_rng([seed, 1234, *_seed_ints(state)])

    @_locked
    def window(self) -> NDArray[np.uint8]:
        """The camera window now: ``config.window_shape`` uint8 grey, noisy like a sensor.

        (window_px, window_px) for one window; several windows are stacked top to bottom.

        Deterministic: the same joints, turntable angle and seed give the same image.
        """
        self._check_thread()
        c = self.config
        radiance = self._window_radiance()
        exposure = c.exposure
        if c.auto_exposure:
            # meter the pre-noise signal of this very frame, like a camera's AE (one shot)
            exposure *= cam.auto_exposure(
                radiance * c.gain,
                target=c.auto_exposure_target,
                percentile=c.auto_exposure_percentile,
                limits=AUTO_EXPOSURE_LIMITS,
                step_ev=c.auto_exposure_step_ev,
            )
        self._last_exposure = float(exposure)
        return cam.sensor_image(radiance, gain=c.gain, exposure=exposure, rng=self._rng())

    @_locked
    def window_depth(self) -> NDArray[np.float64]:
        """Depth [m] along the optical axis of every window pixel now, ``config.window_shape``.

        The renderer's depth buffer, linearised and area-averaged like the image:
        ground truth that photometric servoing needs (its interaction matrix) and
        the eigenspace does not.
        """
        self._check_thread()
        hide = self._window_on_object()
        if hide:
            self._show(False)
        try:
            out = []
            for geom in self._wins:
                K = geom.K
                _, _, _, buf, _ = p.getCameraImage(
                    K.width, K.height, cam.gl_view(self._T_world_camera()), geom.proj,
                    renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK,
                    physicsClientId=self._cid,
                )  # fmt: skip
                d = np.asarray(buf, dtype=np.float64).reshape(K.height, K.width)
                z = cam.FAR * cam.NEAR / (cam.FAR - (cam.FAR - cam.NEAR) * d)
                out.append(cam.area_average(z, self.config.supersample))
        finally:
            if hide:
                self._show(True)
        return out[0] if len(out) == 1 else np.concatenate(out, axis=0)

    def window_intrinsics(self) -> tuple[cam.Intrinsics, ...]:
        """Each window's pinhole intrinsics at window resolution [px], in stacking order.

        Pixel (row i, column j) of a window has its centre at (j + 0.5, i + 0.5).
        """
        return tuple(cam.SENSOR.crop(*(int(v) for v in g.box_sensor)) for g in self._wins)

    @property
    def last_exposure(self) -> float:
        """The exposure multiplier of the last :meth:`window` (``RigConfig.exposure`` before any)."""
        return self._last_exposure

    @_locked
    def capture(self) -> Capture:
        """The window plus the full RGB camera image (at ``full_image_scale``) for display."""
        win = self.window()
        K = self._K_full
        rgb = self._render(K.width, K.height, self._proj_full, window=False)
        s = self.config.full_image_scale
        boxes = tuple(
            (u0 * s, v0 * s, w * s, h * s) for u0, v0, w, h in (g.box_sensor for g in self._wins)
        )
        return Capture(win, np.ascontiguousarray(rgb), boxes[0], self.hand_q(), self.time, boxes)
