"""The layers import in one direction only: app on eigenspace and rig, never back (docs/contracts.md).

Each check runs in a fresh interpreter in which the forbidden packages are
made unimportable, then imports the layer and every one of its modules.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

BLOCKER = textwrap.dedent(
    """
    import importlib, importlib.abc, pkgutil, sys

    BLOCKED = set({blocked!r})

    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"layer violation: {{name}} imported")
            return None

    sys.meta_path.insert(0, Block())
    pkg = importlib.import_module({layer!r})
    for info in pkgutil.walk_packages(pkg.__path__, prefix=pkg.__name__ + "."):
        if info.name.endswith("__main__"):
            continue
        importlib.import_module(info.name)
    print("ok")
    """
)


@pytest.mark.parametrize(
    ("layer", "blocked"),
    [
        ("eigenspace", ["pybullet", "viser", "cv2", "rig", "app", "trimesh"]),
        ("rig", ["viser", "eigenspace", "app"]),
    ],
)
def test_layer_imports_point_down(layer: str, blocked: list[str]) -> None:
    code = BLOCKER.format(layer=layer, blocked=blocked)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().endswith("ok")
