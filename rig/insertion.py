"""Peg-in-hole and chip-in-socket insertion in pybullet physics, at sub-millimetre clearances.

The paper verifies its positioning by doing the task (a peg into the hole of
the hole-slot object; a chip into its holder on the circuit board).  This
module is the physics of that task; the experiment that positions first and
then inserts is ``app.experiments.insertion``.

Geometry that resolves fine clearances
--------------------------------------
pybullet gives every collision shape a margin of 1 mm by default, and a
triangle mesh (the rendered hole-slot OBJ) or a convex hull carries that
margin *outside* its surface, which makes a 0.1 mm clearance meaningless.
The receptacles here are therefore built only from box primitives, whose
margin Bullet keeps *inside* the box (the faces are exact, only edges and
corners are rounded by the margin), and every margin is set to
:data:`COLLISION_MARGIN_M` (1 um; at 10 um the rounded edges of part and bore
let a part overlapping the bore by up to ~10 um slide in):

* the round hole: a ring of ``segments`` boxes whose inner faces form a
  regular polygon with inscribed radius = the hole's radius (the boxes are
  wider than a polygon side, overlapping their neighbours; a face beyond its
  side lies outside the polygon, so the hole stays exact and the ring has no
  gaps).  A straight peg offset towards a corner goes in up to
  clearance / cos(pi / segments), 0.9 % more at 24 segments.  The 45 degree
  chamfer is a staircase of such rings inside the cone (steps of at most
  :data:`CHAMFER_STEP_M`), four plates make the top face and a box the bottom.
  Only axis-aligned faces: boxes tilted to the cone's slope gave wrong contact
  depths (a peg 0.9 mm off the axis stopped 0.5 mm too low);
* the socket: four wall boxes around a rectangular pocket, its floor a box,
  plates for the holder's top face.

The part (a cylinder primitive, or a box for the chip) is a body of its own
with the same small margin, held by a slider constraint along world z (the
SCARA's quill; x and y held) and pulled down by a force-capped point
constraint whose set point descends at the insertion speed (see
:class:`InsertionConfig`); its orientation is held by a very large rotational
inertia (:data:`ROTATIONAL_INERTIA_KG_M2`).  It is not a link on a prismatic
joint because pybullet keeps a link's shape at the 1 mm default margin.
Through the bore's mouth the set point slows to :data:`SLOW_SPEED_M_S`: a part
overlapping the edge by less than a step's travel would otherwise be pushed
sideways into the bore instead of being stopped.

Effective clearance, measured: :func:`effective_clearance` bisects the
largest lateral offset of a straight part that still goes in (lateral
rigidity: the hand is position-controlled, only z is compliant, so an offset
beyond the clearance cannot slide in).  The bench (``eigenservo bench
insertion``) reports it against the nominal clearance.

Outcomes (:data:`Outcome`): ``success`` (the tip reached the bottom within
the depth tolerance and the peak contact force stayed under the limit),
``jam`` (stalled inside the bore short of the bottom, wedged, or pushed to the
bottom only by a contact force above the limit: pybullet lets a rigid
interference deep in the bore yield as penetration, and the force gives it
away),
``miss`` (stalled at the mouth: on the rim or the chamfer), ``top_face``
(stalled on the top face beside the opening) and ``no_contact`` (the stroke
ended without touching anything).

Frames: object frame as in ``rig.scenes`` (origin at the object's centre on
the table, z up); the part's *tip frame* is at the centre of its bottom face,
z along the part's axis (up).  Metres, newtons, seconds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from .bullet import pybullet as p
from .frames import pose_from_matrix, rot_z

__all__ = [
    "COLLISION_MARGIN_M",
    "INSERTION_SCENES",
    "ClearanceMeasurement",
    "InsertionCell",
    "InsertionConfig",
    "InsertionResult",
    "InsertionTask",
    "Outcome",
    "effective_clearance",
    "insertion_task",
    "tilted",
]

COLLISION_MARGIN_M = 1e-6
Outcome = Literal["success", "jam", "miss", "top_face", "no_contact"]
OUTCOMES: tuple[str, ...] = ("success", "jam", "miss", "top_face", "no_contact")
PartShape = Literal["cylinder", "box"]

# the hole-slot's hole as rig.scenes cuts it: 20 mm deep (a 40 mm cylinder centred on
# the top face) with a 1.2 mm x 45 deg chamfer
HOLE_DEPTH_M = 0.020
HOLE_CHAMFER_M = 0.0012
PEG_LENGTH_M = 0.040
# the chip's holder on the pcb (collision only: the camera's scene is not changed, so the
# learned images stay those of rig.scenes): a 12 x 12 mm package, 2.5 mm thick, into a
# 2 mm deep pocket; the holder stands at this place on the board (object frame)
CHIP_HALF_M = (0.006, 0.006)
CHIP_HEIGHT_M = 0.0025
SOCKET_DEPTH_M = 0.002
SOCKET_XY_M = (-0.030, 0.020)
SOCKET_HOLDER_HALF_M = 0.020  # the holder: a 40 x 40 mm block, its rim 2 mm above the board
INSERTION_SCENES = ("hole-slot", "pcb")
# the hand holds the part's orientation: pybullet's slider constraint on a body holds only
# its position across the axis, so the part's rotational inertia is made so large that
# contact torques (< 1 N m) turn it by less than 1e-6 rad over a whole insertion
ROTATIONAL_INERTIA_KG_M2 = 1e6
# contacts are made within this distance (pybullet's default, 2 cm, would make a manifold
# with every wall box around the part at every step); it must exceed a step's travel
CONTACT_THRESHOLD_M = 1e-4
SLOW_ZONE_M = 2e-4  # half width of the slow zone around the bore's mouth
SLOW_SPEED_M_S = 2e-3  # speed through it (2 um per 1 ms step)
CHAMFER_STEP_M = 4e-4  # the chamfer's staircase: steps of at most this, radial and vertical


@dataclass(frozen=True)
class InsertionTask:
    """A part and the receptacle it goes into, in the object frame.

    Attributes
    ----------
    name : "peg" or "chip"
    shape : "cylinder" (round hole) or "box" (rectangular socket)
    centre_xy_m : (2,) receptacle axis in the object frame [m]
    top_z_m : z of the top face around the opening (the socket's rim) [m]
    depth_m : from ``top_z_m`` down to the bottom [m]
    opening_m : the opening: (radius,) of the hole or (hx, hy) half extents of the pocket
    part_m : the part: (radius,) or (hx, hy) [m]; opening minus part = the clearance
    part_height_m : the part's length along its axis [m]
    chamfer_m : 45 degree lead-in at the mouth (0: none) [m]
    top_half_extents_m : (hx, hy) of the flat top face around the receptacle [m]
    top_centre_xy_m : (2,) centre of that top face [m]
    clearance_m : nominal radial (per side) clearance [m]
    """

    name: str
    shape: PartShape
    centre_xy_m: tuple[float, float]
    top_z_m: float
    depth_m: float
    opening_m: tuple[float, ...]
    part_m: tuple[float, ...]
    part_height_m: float
    chamfer_m: float
    top_half_extents_m: tuple[float, float]
    top_centre_xy_m: tuple[float, float]
    clearance_m: float

    @property
    def mouth_m(self) -> tuple[float, ...]:
        """The opening at the top face, chamfer included (radius or half extents) [m]."""
        return tuple(v + self.chamfer_m for v in self.opening_m)


def insertion_task(scene: str, seed: int, clearance_m: float) -> InsertionTask:
    """The paper's insertion task on ``scene`` with radial clearance ``clearance_m``.

    ``hole-slot``: a peg into the object's hole (the hole as ``rig.scenes`` cuts
    it for that seed; the peg's radius is the hole's minus the clearance).
    ``pcb``: a 12 x 12 mm chip into a holder on the board (the pocket is the chip
    plus the clearance on each side).

    Raises
    ------
    ValueError
        For a scene without a hole or holder, or a clearance that is not
        positive and below 2 mm.
    """
    if not (math.isfinite(clearance_m) and 0.0 < clearance_m <= 0.002):
        raise ValueError(
            f"clearance must be positive and at most 2 mm, got {clearance_m * 1e3:g} mm"
        )
    if scene == "hole-slot":
        from .scenes import BLOCK, hole_slot_features

        f = hole_slot_features(seed)  # the rendered mesh's own numbers
        r = float(f["hole_r"])
        return InsertionTask(
            name="peg",
            shape="cylinder",
            centre_xy_m=(float(f["hole_x"]), float(f["hole_y"])),
            top_z_m=BLOCK[2],
            depth_m=HOLE_DEPTH_M,
            opening_m=(r,),
            part_m=(r - clearance_m,),
            part_height_m=PEG_LENGTH_M,
            chamfer_m=HOLE_CHAMFER_M,
            top_half_extents_m=(BLOCK[0] / 2, BLOCK[1] / 2),
            top_centre_xy_m=(0.0, 0.0),
            clearance_m=clearance_m,
        )
    if scene == "pcb":
        from .scenes import PCB_SIZE

        return InsertionTask(
            name="chip",
            shape="box",
            centre_xy_m=SOCKET_XY_M,
            top_z_m=PCB_SIZE[2] + SOCKET_DEPTH_M,
            depth_m=SOCKET_DEPTH_M,
            opening_m=(CHIP_HALF_M[0] + clearance_m, CHIP_HALF_M[1] + clearance_m),
            part_m=CHIP_HALF_M,
            part_height_m=CHIP_HEIGHT_M,
            chamfer_m=0.0,
            top_half_extents_m=(SOCKET_HOLDER_HALF_M, SOCKET_HOLDER_HALF_M),
            top_centre_xy_m=SOCKET_XY_M,
            clearance_m=clearance_m,
        )
    raise ValueError(
        f"scene {scene!r} has no hole or holder to insert into; "
        f"insertion needs one of {', '.join(INSERTION_SCENES)}"
    )


@dataclass(frozen=True)
class InsertionConfig:
    """The compliant, force-limited insertion and the outcome thresholds.

    The part moves down along world z at ``speed_m_s`` on a joint whose motor
    force is capped at ``push_force_n`` (force-limited, so it stalls on an
    obstacle instead of crushing through); x, y and the orientation are held
    rigidly (a position-controlled SCARA is stiff sideways).

    Attributes
    ----------
    speed_m_s : descent speed [m/s]
    push_force_n : the joint's force cap [N]
    force_limit_n : success needs the peak contact force on the part at most this [N]
    depth_tolerance_m : success needs the tip within this of the bottom [m]
    start_gap_m : the tip starts this far above the top face [m]
    friction : Coulomb friction coefficient part / receptacle (machined steel)
    part_mass_kg : the part's mass [kg]
    time_step_s : physics step [s]
    stall_s : stalled when the joint moved less than 1 % of the speed for this long [s]
    entry_m : a stall deeper than the chamfer plus this is inside the bore (a jam) [m]
    segments : boxes in the ring of a round hole
    """

    speed_m_s: float = 0.04
    push_force_n: float = 10.0
    force_limit_n: float = 30.0
    depth_tolerance_m: float = 2e-4
    start_gap_m: float = 1e-3
    friction: float = 0.3
    part_mass_kg: float = 0.02
    time_step_s: float = 1.0 / 1000.0
    stall_s: float = 0.05
    entry_m: float = 5e-4
    segments: int = 24

    def __post_init__(self) -> None:
        for name in ("speed_m_s", "push_force_n", "force_limit_n", "part_mass_kg", "time_step_s",
                     "stall_s", "depth_tolerance_m", "entry_m"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive, got {v!r}")
        if not (math.isfinite(self.start_gap_m) and self.start_gap_m >= 0):
            raise ValueError(f"start_gap_m must be >= 0, got {self.start_gap_m!r}")
        if not 0.0 <= self.friction <= 2.0:
            raise ValueError(f"friction must be in [0, 2], got {self.friction!r}")
        if not 8 <= self.segments <= 256:
            raise ValueError(f"segments must be in 8..256, got {self.segments!r}")


@dataclass(frozen=True)
class InsertionResult:
    """One insertion.

    Attributes
    ----------
    outcome : Outcome
    depth_m : the tip's final depth below the top face (the bottom is at ``task.depth_m``) [m]
    lateral_offset_m : (2,) the tip centre's offset from the receptacle axis at the start,
        object frame [m]
    peak_force_n : largest magnitude of the total contact force on the part [N]
    peak_lateral_force_n : largest horizontal component of it [N]
    sim_time_s : simulated duration [s]
    wall_s : wall-clock time of the simulation [s]
    times_s : (T,) sample times of the trajectory [s]
    descent_m : (T,) how far the part had moved down at those times [m]
    forces_n : (T,) total contact force magnitude at those times [N]
    """

    outcome: Outcome
    depth_m: float
    lateral_offset_m: tuple[float, float]
    peak_force_n: float
    peak_lateral_force_n: float
    sim_time_s: float
    wall_s: float
    times_s: NDArray[np.float64] = field(repr=False)
    descent_m: NDArray[np.float64] = field(repr=False)
    forces_n: NDArray[np.float64] = field(repr=False)

    @property
    def success(self) -> bool:
        return self.outcome == "success"


def tilted(axis_angle_rad: float, tilt_rad: float) -> NDArray[np.float64]:
    """(3, 3) rotation by ``tilt_rad`` about the horizontal axis at ``axis_angle_rad`` from x
    (a part bent in the gripper)."""
    a = np.array([math.cos(axis_angle_rad), math.sin(axis_angle_rad), 0.0])
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(tilt_rad) * K + (1 - math.cos(tilt_rad)) * (K @ K)


@dataclass(frozen=True)
class _Box:
    half: tuple[float, float, float]
    T_object_box: NDArray[np.float64]
    role: str  # "bore", "chamfer", "top", "bottom", "wall"


def _box(half, centre, R=None, role="top") -> _Box:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = centre
    return _Box(tuple(float(h) for h in half), T, role)  # type: ignore[arg-type]


def _chamfer_steps(chamfer_m: float) -> int:
    return max(1, math.ceil(chamfer_m / CHAMFER_STEP_M - 1e-9)) if chamfer_m > 0 else 1


def _round_hole_boxes(task: InsertionTask, segments: int) -> Iterator[_Box]:
    cx, cy = task.centre_xy_m
    (R,) = task.opening_m
    ch = task.chamfer_m
    top, bottom = task.top_z_m, task.top_z_m - task.depth_m
    radial = 0.008  # radial extent of the ring's boxes
    r_out = R + ch + radial
    # wide enough to close the ring at its outer radius (see the module docstring)
    half_w = (r_out + 1e-3) * math.tan(math.pi / segments)
    # the chamfer as a staircase of rings inside the cone: ring k's inner face is at
    # R + k * step and reaches up to the cone at that radius (axis-aligned boxes only:
    # tilted boxes gave pybullet's box contacts wrong depths, see the module docstring)
    n = _chamfer_steps(ch)
    step = ch / n
    for k in range(n):
        r_k = R + k * step
        z_top = top - (n - 1 - k) * step if ch > 0 else top
        h = (z_top - bottom) / 2
        role = "bore" if k == 0 else "chamfer"
        for j in range(segments):
            Rz = rot_z(2 * math.pi * j / segments)
            u = Rz[:, 0]  # outward radial direction
            yield _box((radial / 2, half_w, h),
                       [cx, cy, 0] + u * (r_k + radial / 2) + [0, 0, bottom + h], Rz, role)  # fmt: skip
    # bottom of the hole
    yield _box((r_out, r_out, 0.002), [cx, cy, bottom - 0.002], None, "bottom")
    # the top face: plates around a square cut-out inside the top ring's outer radius
    yield from _top_plates(task, (R + ch - step + radial) / math.sqrt(2) * 0.98)


def _top_plates(task: InsertionTask, a: float | tuple[float, float]) -> Iterator[_Box]:
    """Four plates making the top face around a rectangular cut-out of half sides ``a``."""
    ax, ay = (a, a) if isinstance(a, float) else a
    cx, cy = task.centre_xy_m
    tx, ty = task.top_centre_xy_m
    hx, hy = task.top_half_extents_m
    x0, x1, y0, y1 = tx - hx, tx + hx, ty - hy, ty + hy
    th = 0.002
    z = task.top_z_m - th / 2
    for xa, xb, ya, yb in (
        (x0, cx - ax, y0, y1),  # left of the cut-out, full height
        (cx + ax, x1, y0, y1),  # right
        (cx - ax, cx + ax, y0, cy - ay),  # below
        (cx - ax, cx + ax, cy + ay, y1),  # above
    ):
        if xb - xa > 1e-6 and yb - ya > 1e-6:
            yield _box(((xb - xa) / 2, (yb - ya) / 2, th / 2), [(xa + xb) / 2, (ya + yb) / 2, z])


def _socket_boxes(task: InsertionTask) -> Iterator[_Box]:
    cx, cy = task.centre_xy_m
    ox, oy = task.opening_m
    bottom = task.top_z_m - task.depth_m
    w = 0.003  # wall thickness
    h = task.depth_m / 2
    zc = bottom + h
    for centre, half in (
        ((cx - ox - w / 2, cy), (w / 2, oy + w, h)),
        ((cx + ox + w / 2, cy), (w / 2, oy + w, h)),
        ((cx, cy - oy - w / 2), (ox, w / 2, h)),
        ((cx, cy + oy + w / 2), (ox, w / 2, h)),
    ):
        yield _box(half, [*centre, zc], None, "wall")
    yield _box((ox + w, oy + w, 0.001), [cx, cy, bottom - 0.001], None, "bottom")
    # the holder's top face around the walls, out to its edges
    yield from _top_plates(task, (ox + w, oy + w))


class InsertionCell:
    """A pybullet DIRECT client holding one receptacle; :meth:`insert` runs one insertion.

    Parameters
    ----------
    task : InsertionTask
    T_world_object : (4, 4) array
        Where the object stands in the world (``rig.World.object_pose``).
    config : InsertionConfig, optional

    Use as a context manager (or call :meth:`close`).  The receptacle is built
    once; every :meth:`insert` builds a fresh part.
    """

    def __init__(
        self,
        task: InsertionTask,
        T_world_object: NDArray[np.float64],
        config: InsertionConfig | None = None,
    ) -> None:
        self.task = task
        self.config = config or InsertionConfig()
        self.T_world_object = np.asarray(T_world_object, float).reshape(4, 4)
        self._cid = p.connect(p.DIRECT)
        try:
            p.setGravity(0, 0, -9.81, physicsClientId=self._cid)
            p.setPhysicsEngineParameter(
                fixedTimeStep=self.config.time_step_s,
                numSolverIterations=50,
                contactBreakingThreshold=CONTACT_THRESHOLD_M,
                physicsClientId=self._cid,
            )
            boxes = (
                list(_round_hole_boxes(task, self.config.segments))
                if task.shape == "cylinder"
                else list(_socket_boxes(task))
            )
            self._static: dict[int, str] = {}
            for b in boxes:
                self._static[self._add_static(b)] = b.role
            self._part: tuple[int, int, int] | None = None
        except BaseException:
            p.disconnect(self._cid)
            raise

    def _add_static(self, b: _Box) -> int:
        cid = self._cid
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=b.half, physicsClientId=cid)
        pos, xyzw = pose_from_matrix(self.T_world_object @ b.T_object_box)
        body = p.createMultiBody(0, shape, -1, pos.tolist(), xyzw.tolist(), physicsClientId=cid)
        p.changeDynamics(body, -1, collisionMargin=COLLISION_MARGIN_M,
                         lateralFriction=self.config.friction, physicsClientId=cid)  # fmt: skip
        return body

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if self._cid >= 0:
            try:
                p.disconnect(self._cid)
            except p.error:
                pass
            self._cid = -1

    def __enter__(self) -> InsertionCell:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ geometry
    def T_world_entry(self, *, yaw_rad: float = 0.0) -> NDArray[np.float64]:
        """(4, 4) the ideal start tip frame: on the receptacle's axis, ``start_gap_m`` above
        the top face, turned by ``yaw_rad`` about the vertical from the object's axes."""
        T = np.eye(4)
        T[:3, :3] = rot_z(yaw_rad)
        cx, cy = self.task.centre_xy_m
        T[:3, 3] = [cx, cy, self.task.top_z_m + self.config.start_gap_m]
        return self.T_world_object @ T

    def _build_part(self, T_world_tip: NDArray[np.float64]) -> tuple[int, int, int]:
        """The part as a free body (its origin at its centre), a prismatic constraint along
        world z that holds x, y and the orientation, and the force-capped drive.

        Returns (body, guide constraint, drive constraint).  The part is a body of its
        own, not a link on a joint: pybullet keeps a link's shape at its 1 mm default
        margin (changeDynamics does not reach it), a base shape takes the small one.
        """
        cid, task = self._cid, self.task
        hz = task.part_height_m / 2
        if task.shape == "cylinder":
            shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=task.part_m[0],
                                           height=task.part_height_m, physicsClientId=cid)  # fmt: skip
        else:
            shape = p.createCollisionShape(
                p.GEOM_BOX, halfExtents=[task.part_m[0], task.part_m[1], hz], physicsClientId=cid
            )
        T_centre = T_world_tip.copy()
        T_centre[:3, 3] = T_world_tip[:3, 3] + T_world_tip[:3, :3] @ [0.0, 0.0, hz]
        pos, xyzw = pose_from_matrix(T_centre)
        body = p.createMultiBody(self.config.part_mass_kg, shape, -1, pos.tolist(),
                                 xyzw.tolist(), physicsClientId=cid)  # fmt: skip
        p.changeDynamics(body, -1, collisionMargin=COLLISION_MARGIN_M,
                         lateralFriction=self.config.friction, linearDamping=0.0,
                         angularDamping=0.0, localInertiaDiagonal=[ROTATIONAL_INERTIA_KG_M2] * 3,
                         physicsClientId=cid)  # fmt: skip
        # the guide: slides along world z (in the part's frame: R^T z), orientation held
        R = T_world_tip[:3, :3]
        _, q_world_in_part = pose_from_matrix(np.block([[R.T, np.zeros((3, 1))], [0, 0, 0, 1]]))
        guide = p.createConstraint(
            body, -1, -1, -1, p.JOINT_PRISMATIC, (R.T @ [0.0, 0.0, 1.0]).tolist(), [0, 0, 0],
            pos.tolist(), parentFrameOrientation=q_world_in_part.tolist(), physicsClientId=cid,
        )  # fmt: skip
        p.changeConstraint(guide, maxForce=1e5, physicsClientId=cid)
        # the drive: pulls the part's centre towards a set point moving down, at most the
        # push force (a force-limited position servo on the quill)
        drive = p.createConstraint(body, -1, -1, -1, p.JOINT_POINT2POINT, [0, 0, 0], [0, 0, 0],
                                   pos.tolist(), physicsClientId=cid)  # fmt: skip
        p.changeConstraint(drive, maxForce=self.config.push_force_n, physicsClientId=cid)
        return body, guide, drive

    def _contact_force(self, body: int) -> tuple[float, float, bool]:
        """(|F|, |F_horizontal|, any contact) of the total contact force on the part."""
        F = np.zeros(3)
        touching = False
        for c in p.getContactPoints(bodyA=body, physicsClientId=self._cid):
            if c[8] > 1e-4:  # a speculative point at a distance, not a contact
                continue
            touching = True
            # contactNormalOnB points from B to A: the force on A (the part) along it
            F += c[9] * np.asarray(c[7]) + c[10] * np.asarray(c[11]) + c[12] * np.asarray(c[13])
        return float(np.linalg.norm(F)), float(np.hypot(F[0], F[1])), touching

    # ------------------------------------------------------------------ the insertion
    def insert(self, T_world_tip: NDArray[np.float64]) -> InsertionResult:
        """Insert the part from tip pose ``T_world_tip`` (4, 4) straight down along world z.

        The tip frame's z axis is the part's axis (up); a tilted axis is a part
        bent in the gripper.  The part travels at most the gap to the top face
        plus the depth plus 2 mm.
        """
        if self._cid < 0:
            raise RuntimeError("this InsertionCell is closed")
        cfg, task, cid = self.config, self.task, self._cid
        T_world_tip = np.asarray(T_world_tip, float).reshape(4, 4)
        t0 = time.perf_counter()
        self._remove_part()
        body, _guide, drive = self._part = self._build_part(T_world_tip)
        start = np.asarray(p.getBasePositionAndOrientation(body, physicsClientId=cid)[0])
        T_obj_tip = np.linalg.inv(self.T_world_object) @ T_world_tip
        z_tip0 = float(T_obj_tip[2, 3])  # in the object frame
        # the lowest point of the part's bottom face (a tilted part touches first there)
        lowest0 = z_tip0 - self._tilt_drop(T_obj_tip)
        stroke = max(0.0, lowest0 - task.top_z_m) + task.depth_m + 0.002
        # slow through the mouth of the exact bore: a part overlapping its edge by less
        # than one step's travel would be pushed sideways into it rather than stopped
        entry = lowest0 - (task.top_z_m - self._bore_entry_depth())  # descent at the entry
        slow = (entry - SLOW_ZONE_M, entry + SLOW_ZONE_M)
        dt = cfg.time_step_s
        n_stall = max(1, round(cfg.stall_s / dt))
        times, descent, forces = [0.0], [0.0], [0.0]
        peak, peak_lat, touched = 0.0, 0.0, False
        still, s_prev, t, f = 0, 0.0, 0.0, 0.0
        set_point = 0.0
        t_max = 1.5 * stroke / cfg.speed_m_s + 2 * SLOW_ZONE_M / SLOW_SPEED_M_S + 0.2
        sample_every = max(1, round(0.01 / dt))
        i = 0
        while t < t_max:
            speed = SLOW_SPEED_M_S if slow[0] <= set_point <= slow[1] else cfg.speed_m_s
            set_point = min(set_point + speed * dt, stroke)
            p.changeConstraint(drive, jointChildPivot=(start - [0.0, 0.0, set_point]).tolist(),
                               maxForce=cfg.push_force_n, physicsClientId=cid)  # fmt: skip
            p.stepSimulation(physicsClientId=cid)
            t += dt
            i += 1
            s = float(start[2] - p.getBasePositionAndOrientation(body, physicsClientId=cid)[0][2])
            f, f_lat, touching = self._contact_force(body)
            touched |= touching
            peak, peak_lat = max(peak, f), max(peak_lat, f_lat)
            still = still + 1 if abs(s - s_prev) < 0.01 * speed * dt else 0
            s_prev = s
            if i % sample_every == 0:
                times.append(t)
                descent.append(s)
                forces.append(f)
            if s >= stroke - 1e-6 or (touching and still >= n_stall):
                break
        times.append(t)
        descent.append(s_prev)
        forces.append(f)
        lowest = lowest0 - s_prev
        depth = task.top_z_m - lowest
        lateral = (
            float(T_obj_tip[0, 3] - task.centre_xy_m[0]),
            float(T_obj_tip[1, 3] - task.centre_xy_m[1]),
        )
        outcome = self._classify(depth, lateral, peak, touched)
        return InsertionResult(
            outcome=outcome, depth_m=depth, lateral_offset_m=lateral, peak_force_n=peak,
            peak_lateral_force_n=peak_lat, sim_time_s=t, wall_s=time.perf_counter() - t0,
            times_s=np.array(times), descent_m=np.array(descent), forces_n=np.array(forces),
        )  # fmt: skip

    def _remove_part(self) -> None:
        if self._part is not None:
            body, guide, drive = self._part
            p.removeConstraint(drive, physicsClientId=self._cid)
            p.removeConstraint(guide, physicsClientId=self._cid)
            p.removeBody(body, physicsClientId=self._cid)
            self._part = None

    def _bore_entry_depth(self) -> float:
        """Depth below the top face where the exact opening (no chamfer) begins [m]."""
        ch = self.task.chamfer_m
        if ch <= 0:
            return 0.0
        n = _chamfer_steps(ch)
        return (n - 1) * ch / n

    def _tilt_drop(self, T_obj_tip: NDArray[np.float64]) -> float:
        """How far the lowest point of the part's bottom face lies below the tip centre [m]."""
        a = T_obj_tip[:3, 2]  # the part's axis
        if self.task.shape == "cylinder":
            return float(self.task.part_m[0] * math.hypot(a[0], a[1]))
        hx, hy = self.task.part_m
        R = T_obj_tip[:3, :3]
        return float(max(-(R @ [sx * hx, sy * hy, 0.0])[2] for sx in (-1, 1) for sy in (-1, 1)))

    def _classify(
        self, depth: float, lateral: tuple[float, float], peak: float, touched: bool
    ) -> Outcome:
        task, cfg = self.task, self.config
        if depth >= task.depth_m - cfg.depth_tolerance_m:
            # forced to the bottom past the force limit: wedged on the way (pybullet lets a
            # rigid interference yield as penetration; the force gives it away)
            return "success" if peak <= cfg.force_limit_n else "jam"
        if not touched:
            return "no_contact"
        if depth > task.chamfer_m + cfg.entry_m:
            return "jam"
        # stalled at the top: on the mouth if the part overlaps the opening, else beside it
        mouth, part = task.mouth_m, task.part_m
        if task.shape == "cylinder":
            over = math.hypot(*lateral) < mouth[0] + part[0]
        else:
            over = abs(lateral[0]) < mouth[0] + part[0] and abs(lateral[1]) < mouth[1] + part[1]
        return "miss" if over else "top_face"


@dataclass(frozen=True)
class ClearanceMeasurement:
    """The effective clearance of a task, measured by bisection.

    Attributes
    ----------
    nominal_m : the task's nominal clearance [m]
    effective_m : (D,) largest lateral offset that still went in, per direction [m]
    directions_rad : (D,) the offset directions (object frame, from +x)
    resolution_m : the bisection's final bracket width [m]
    """

    nominal_m: float
    effective_m: tuple[float, ...]
    directions_rad: tuple[float, ...]
    resolution_m: float


def effective_clearance(
    task: InsertionTask,
    *,
    config: InsertionConfig | None = None,
    directions_rad: tuple[float, ...] = (0.0, math.pi / 24, math.pi / 4, 2.0),
    resolution_m: float = 2e-6,
) -> ClearanceMeasurement:
    """Bisect the largest lateral offset of a straight part that still goes in.

    For each direction, offsets in [0, nominal + 0.5 mm] are bisected on the
    outcome of a real insertion (success or not) until the bracket is
    ``resolution_m`` wide; the lower end is reported.  A centred part that does
    not go in gives 0.  The object stands at the origin of the world.
    """
    with InsertionCell(task, np.eye(4), config) as cell:
        T0 = cell.T_world_entry()
        out = []
        for d in directions_rad:
            u = np.array([math.cos(d), math.sin(d), 0.0])

            def goes_in(e: float, u: NDArray[np.float64] = u) -> bool:
                T = T0.copy()
                T[:3, 3] += e * u
                return cell.insert(T).success

            lo, hi = 0.0, task.clearance_m + 5e-4
            if not goes_in(lo):
                out.append(0.0)
                continue
            while hi - lo > resolution_m:
                mid = (lo + hi) / 2
                lo, hi = (mid, hi) if goes_in(mid) else (lo, mid)
            out.append(lo)
    return ClearanceMeasurement(task.clearance_m, tuple(out), tuple(directions_rad), resolution_m)
