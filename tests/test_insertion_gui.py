"""The viewer's "Insert" button: after positioning, the part goes in and the outcome is shown."""

from __future__ import annotations

from app.gui.app import App


def test_insert_after_positioning_shows_the_outcome(app: App) -> None:
    assert not app.availability().enabled("Insert")  # no model yet
    assert app.on_collect()
    assert app.wait_idle(60)
    assert app.on_train()
    assert app.wait_idle(60)
    app.controls.random_check.value = False  # start at q = 0: the chip is over its holder
    assert app.on_position()
    assert app.wait_idle(60)
    assert app.availability().enabled("Insert")  # pcb has a holder
    assert not app.controls.buttons["Insert"].disabled
    q_before = app.world.hand_q()
    assert app.on_insert()
    assert app.wait_idle(60)
    assert not app.state.errors, app.state.errors
    text = app.controls.status_md.content
    assert "Insert the chip at 0.1 mm clearance" in text and "peak force" in text, text
    # the tiny model positions to well within 0.1 mm from q = 0
    assert "**inserted**" in text, text
    # inserting does not move the hand (the approach is the part's, drawn in the scene)
    assert (app.world.hand_q() == q_before).all()
