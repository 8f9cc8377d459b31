"""The viewer's "Cluster" field: its value reaches learning, the progress bar follows the cluster."""

from __future__ import annotations

import time

import pytest

from app.gui.app import App


def test_cluster_field_reaches_the_learn_config_and_bad_values_are_refused(app: App) -> None:
    assert app.learn_config().cluster is None  # empty field: the local process pool
    app.controls.cluster_text.value = " local:2 "
    assert app.learn_config().cluster == "local:2"
    app.controls.cluster_text.value = "local:zero"
    assert not app.on_collect()  # refused before any job runs
    assert app.state.images is None and app.state.phase == "idle"


@pytest.mark.slow
def test_collect_on_a_local_cluster_learns_and_shows_the_clusters_progress(app: App) -> None:
    seen: list[str] = []
    bar = app.controls.progress_md
    app.controls.cluster_text.value = "local:2"
    assert app.on_collect()
    # what the progress line says while the job runs (sampled; the job updates it in steps)
    deadline = time.monotonic() + 300
    while not app.wait_idle(0.05):
        text = str(bar.content)
        if not seen or seen[-1] != text:
            seen.append(text)
        assert time.monotonic() < deadline, "learning on the local cluster did not finish"
    assert not app.state.errors, app.state.errors
    loaded = app.state.loaded
    assert loaded is not None and loaded.model.dims == 4
    assert loaded.config.cluster == "local:2"
    assert app.state.images is not None and app.state.images.shape == (25, 32, 32)
    assert any(t.startswith("Cluster: images rendered") for t in seen), seen
    assert any(t.startswith("Cluster: PCA passes") for t in seen), seen
    assert "on the cluster `local:2`" in app.controls.status_md.content
