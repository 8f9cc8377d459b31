"""Insertion physics (rig.insertion): the outcomes against known geometry, and the clearance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.insertion import (
    InsertionCell,
    effective_clearance,
    insertion_task,
    tilted,
)

CLEARANCE_M = 1e-4


@pytest.fixture(scope="module")
def hole():
    task = insertion_task("hole-slot", 0, CLEARANCE_M)
    with InsertionCell(task, np.eye(4)) as cell:
        yield cell


@pytest.fixture(scope="module")
def socket():
    task = insertion_task("pcb", 0, CLEARANCE_M)
    with InsertionCell(task, np.eye(4)) as cell:
        yield cell


def _offset(cell: InsertionCell, dx: float, dy: float = 0.0) -> np.ndarray:
    T = cell.T_world_entry()
    T[:2, 3] += (dx, dy)
    return T


def test_centred_peg_goes_in(hole):
    r = hole.insert(hole.T_world_entry())
    assert r.outcome == "success"
    assert abs(r.depth_m - hole.task.depth_m) < hole.config.depth_tolerance_m
    # at the bottom the part presses with the drive's force, not more
    assert hole.config.push_force_n * 0.9 < r.peak_force_n <= hole.config.force_limit_n


def test_peg_offset_beyond_the_clearance_is_a_miss(hole):
    # 20 um more than the clearance: the peg's rim lands on the bore's edge
    r = hole.insert(_offset(hole, CLEARANCE_M + 2e-5))
    assert r.outcome == "miss"
    assert r.depth_m < hole.task.chamfer_m + hole.config.entry_m
    # and just inside it goes in
    assert hole.insert(_offset(hole, 0.0, -(CLEARANCE_M - 1e-5))).outcome == "success"


def test_peg_beside_the_hole_lands_on_the_top_face(hole):
    r = hole.insert(_offset(hole, 0.0, 0.016))
    assert r.outcome == "top_face"
    assert abs(r.depth_m) < 1e-4


def test_tilted_peg_jams(hole):
    T = hole.T_world_entry()
    T[:3, :3] = tilted(0.3, math.radians(3.0))
    r = hole.insert(T)
    assert r.outcome == "jam"
    # it entered the bore and stuck well short of the bottom
    assert hole.task.chamfer_m < r.depth_m < hole.task.depth_m - 1e-3


def test_chip_into_its_socket(socket):
    assert socket.insert(socket.T_world_entry()).outcome == "success"
    assert socket.insert(_offset(socket, 0.0, CLEARANCE_M + 2e-5)).outcome == "miss"
    assert socket.insert(_offset(socket, 0.019, 0.0)).outcome == "top_face"


def test_effective_clearance_is_the_nominal_one():
    task = insertion_task("hole-slot", 0, CLEARANCE_M)
    m = effective_clearance(task, directions_rad=(0.0,), resolution_m=4e-6)
    (e,) = m.effective_m
    # the bisection's bracket plus the contact's few-um slop
    assert CLEARANCE_M - m.resolution_m <= e <= CLEARANCE_M + 5e-6


def test_the_task_follows_the_rendered_hole():
    from rig.scenes import BLOCK, hole_slot_features

    f = hole_slot_features(3)
    task = insertion_task("hole-slot", 3, 5e-5)
    assert task.centre_xy_m == pytest.approx((f["hole_x"], f["hole_y"]))
    assert task.opening_m[0] - task.part_m[0] == pytest.approx(5e-5)
    assert task.top_z_m == BLOCK[2]


@pytest.mark.parametrize(
    ("scene", "clearance", "match"),
    [
        ("socket", 1e-4, "no hole"),
        ("hole-slot", -1e-4, "positive"),
        ("pcb", 0.0, "positive"),
        ("pcb", float("nan"), "positive"),
    ],
)
def test_bad_tasks_are_refused(scene, clearance, match):
    with pytest.raises(ValueError, match=match):
        insertion_task(scene, 0, clearance)
