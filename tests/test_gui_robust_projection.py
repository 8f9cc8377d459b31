"""The "Robust projection" checkbox: sets ``robust`` on Position, the trials and tracking."""

from __future__ import annotations

from gui_harness import collect_and_train

from app.gui.app import App


def test_robust_checkbox_sets_the_flag_of_position_and_trials(app: App) -> None:
    assert app.controls.robust_check.label == "Robust projection"
    assert app.controls.robust_check.value is False
    collect_and_train(app)
    assert app.on_position()
    assert app.wait_idle(60)
    assert app.last_position_config.robust is False
    assert "robust:" not in app.controls.status_md.content

    app.controls.robust_check.value = True
    assert app.on_position()
    assert app.wait_idle(60)
    assert not app.state.errors, app.state.errors
    assert app.last_position_config.robust is True
    assert "robust: " in app.controls.status_md.content, app.controls.status_md.content

    assert app.on_batch()
    assert app.wait_idle(120)
    assert not app.state.errors, app.state.errors
    report = app.state.batch_json
    assert report is not None and report["config"]["robust"] is True
    assert "rejected_fraction" in report
    assert "of the window rejected" in app.controls.summary_md.content or (
        "no pixels rejected" in app.controls.summary_md.content
    )


def test_robust_checkbox_sets_the_flag_of_tracking(app: App, monkeypatch) -> None:
    import app.experiments.tracking as track_mod
    from app.experiments.events import Cancelled

    collect_and_train(app)
    seen = []

    def fake_track(loaded, config, **kwargs):  # the pcb has no turntable: stop at once
        seen.append(config)
        raise Cancelled("test")

    monkeypatch.setattr(track_mod, "track", fake_track)
    monkeypatch.setattr(track_mod, "turntable_radius_m", lambda world: 0.05)
    app.controls.robust_check.value = True
    assert app.on_start_tracking()
    assert app.wait_idle(60)
    assert [c.robust for c in seen] == [True]
    assert app.last_track_config.robust is True
