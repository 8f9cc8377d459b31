"""The provenance block credits the revision a run started from."""

from __future__ import annotations

from app.experiments import provenance


def test_the_commit_is_the_one_at_the_start(monkeypatch) -> None:
    head = ["a" * 40]
    monkeypatch.setattr(provenance, "_git_commit", lambda: head[0])
    rec = provenance.RunRecord("eigenservo bench x", sample_s=60.0)
    head[0] = "b" * 40  # the checkout moves on while the bench runs
    block = rec.finish(trials=3)
    assert block["git_commit"] == "a" * 40
    assert block["trials"] == 3 and block["command"] == "eigenservo bench x"
    assert block["loadavg_1min_max"] >= 0.0
