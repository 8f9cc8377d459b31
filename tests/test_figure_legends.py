"""The figures place their legends in a fixed corner (matplotlib's "best" search is slow on a
thousand trials and warns when it takes over a second, which the test suite turns into an
error on a loaded machine)."""

from __future__ import annotations

import matplotlib.legend
import pytest

from app.cli import main


def test_the_position_histogram_legend_needs_no_search(tmp_path, monkeypatch) -> None:
    def searched(*args, **kwargs):
        raise AssertionError('a legend with loc="best"')

    monkeypatch.setattr(matplotlib.legend.Legend, "_find_best_position", searched)
    model = tmp_path / "m.npz"
    learn = ["learn", "--scene", "pcb", "--range", "1mm,1mm", "--grid", "5,5", "--window", "48",
             "--dims", "6", "--workers", "1", "--out", str(model), "--quiet",
             "--run-dir", str(tmp_path / "learn")]  # fmt: skip
    assert main(learn) == 0
    run = tmp_path / "pos"
    assert main(["position", "--model", str(model), "--trials", "3", "--workers", "1",
                 "--quiet", "--run-dir", str(run)]) == 0  # fmt: skip
    assert (run / "errors.png").is_file()
    # the check itself bites: a legend left to "best" searches
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], label="a")
    ax.legend()
    with pytest.raises(AssertionError, match="best"):
        fig.savefig(tmp_path / "best.png")
    plt.close(fig)
