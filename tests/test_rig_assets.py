"""The rig's generated-asset writers: OBJ text (trimesh's exporter) and the atomic writer."""

from __future__ import annotations

import io

import numpy as np
import pytest
import trimesh

from rig.assets import atomic_write, obj_text, planar_uv


def _box() -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=(0.02, 0.01, 0.004))
    m.unmerge_vertices()
    return m


def test_obj_text_keeps_geometry_uvs_and_flat_normals():
    m = _box()
    uv = planar_uv(m.vertices, -0.01, -0.005, 0.02, 0.01)
    text = obj_text(m, uv, drop_bottom=False)
    assert "mtllib" not in text and "usemtl" not in text
    back = trimesh.load(io.StringIO(text), file_type="obj", process=False)
    assert isinstance(back, trimesh.Trimesh)
    assert len(back.faces) == 12
    assert np.allclose(back.vertices, m.vertices, atol=1e-7)
    assert np.allclose(back.visual.uv, uv, atol=1e-7)
    vn = np.array(
        [[float(v) for v in ln.split()[1:]] for ln in text.splitlines() if ln.startswith("vn ")]
    )
    # every vertex belongs to one face: its normal is that face's
    assert np.allclose(vn[m.faces[:, 0]], m.face_normals, atol=1e-6)


def test_obj_text_drops_the_faces_looking_down():
    m = _box()
    text = obj_text(m, None)
    faces = [ln for ln in text.splitlines() if ln.startswith("f ")]
    assert len(faces) == 10  # the two bottom triangles are gone
    assert not any(ln.startswith("vt ") for ln in text.splitlines())


def test_atomic_write_leaves_no_partial_file(tmp_path):
    path = tmp_path / "a.txt"
    atomic_write(path, lambda p: p.write_text("whole"))
    assert path.read_text() == "whole"

    def fail(p):
        p.write_text("half")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        atomic_write(path, fail)
    assert path.read_text() == "whole"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.txt"]
