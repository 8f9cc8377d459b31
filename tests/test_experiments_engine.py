"""End-to-end engine tests on small grids: learn -> position / track, against the rig's ground truth."""

import dataclasses
import math
import threading

import numpy as np
import pytest

import rig
from app import experiments as ex
from app.experiments.config import LearnConfig, PositionConfig, TrackConfig
from app.experiments.errors import ConfigError

# +-1 mm at 0.25 mm steps in a 64 px window: small enough to learn in a few seconds
PCB = LearnConfig(scene="pcb", dofs=("x", "y"), half_range=(0.001, 0.001), grid=(9, 9),
                  window_px=64, dims=8, workers=1)  # fmt: skip
SOCKET = LearnConfig(scene="socket", dofs=("x", "y", "theta"),
                     half_range=(0.0015, 0.0015, math.radians(1.5)), grid=(7, 7, 7),
                     window_px=48, dims=8, workers=2)  # fmt: skip


@pytest.fixture(scope="module")
def pcb_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("models") / "pcb.npz"
    events = []
    res = ex.learn(PCB, out=path, progress=events.append)
    return res, ex.load_model(path), events


@pytest.fixture(scope="module")
def socket_model(tmp_path_factory):
    path = tmp_path_factory.mktemp("models") / "socket.npz"
    ex.learn(SOCKET, out=path)
    return ex.load_model(path)


def test_learn_saves_the_config_in_the_model(pcb_model):
    res, loaded, events = pcb_model
    assert loaded.config == PCB
    assert loaded.model.grid_shape == (9, 9)
    assert loaded.model.dims == 8
    assert res.acquire_s > 0 and res.fit_s > 0
    stages = [e.stage for e in events]
    assert stages[0] == "acquire" and "fit" in stages and stages[-1] == "save"
    acq = [e.done for e in events if e.stage == "acquire"]
    assert acq == sorted(acq) and acq[-1] == 81


def test_learned_grid_is_c_order_over_the_axes():
    pts = ex.grid_points(PCB)
    assert pts.shape == (81, 2)
    np.testing.assert_allclose(pts[1] - pts[0], [0.0, 0.00025])  # last DOF fastest
    np.testing.assert_allclose(pts[-1], [0.001, 0.001])


def test_single_shot_recovers_known_displacements(pcb_model):
    _, loaded, _ = pcb_model
    pr = ex.position(loaded, PositionConfig(trials=24, workers=1, seed=3))
    js = pr.to_json()
    assert js["trials"] == 24 and len(js["errors"]) == 24
    assert js["out_of_range"] <= 4
    # sub-pixel: window pixels are 0.25 mm; the grid step is 0.25 mm
    assert js["translation_error_mm"]["median"] < 0.05
    assert js["translation_error_mm"]["p95"] < 0.1
    for r in pr.acted:
        assert r.iterations == 1
        # the error is what is left of the start displacement after one move
        assert r.translation_error_m < 0.1 * np.linalg.norm(r.q_start[:2]) + 5e-5


def test_closed_loop_converges_below_single_shot(pcb_model):
    _, loaded, _ = pcb_model
    single = ex.position(loaded, PositionConfig(trials=16, workers=1, seed=5))
    closed = ex.position(
        loaded, PositionConfig(trials=16, workers=1, seed=5, mode="closed_loop", max_iterations=4)
    )
    s, c = single.translation_errors_mm, closed.translation_errors_mm
    assert np.median(c) < np.median(s)
    assert np.median(c) < 0.02
    assert max(r.iterations for r in closed.records) > 1


def test_closed_loop_coarse_to_fine(pcb_model):
    _, loaded, _ = pcb_model
    sharp = ex.fit_images(dataclasses.replace(PCB, dims=10), ex.acquire_images(PCB))
    both = dataclasses.replace(loaded, fine=sharp.model)
    pr = ex.position(both, PositionConfig(trials=6, workers=1, seed=5, mode="closed_loop"))
    assert pr.to_json()["coarse_to_fine"] is True
    assert np.median(pr.translation_errors_mm) < 0.02
    single = ex.position(both, PositionConfig(trials=2, workers=1))
    assert single.to_json()["coarse_to_fine"] is False  # the fine model is for closed loop only


def test_out_of_range_displacement_is_flagged_and_not_acted_on(pcb_model):
    _, loaded, _ = pcb_model
    import rig

    cfg = PositionConfig(trials=1, workers=1)
    with rig.World(ex.learning.rig_config(loaded.config)) as world:
        far = np.array([0.004, -0.003, 0.0, 0.0])  # 4x the learned half-range
        rec = ex.run_trial(world, loaded.model, loaded.config, cfg, 0, q_start=far)
    assert rec.out_of_range
    assert rec.iterations == 0
    np.testing.assert_allclose(rec.q_end, far, atol=1e-9)  # the robot did not move


def test_held_out_renders_set_the_threshold(pcb_model, tmp_path):
    """threshold_images: 1.5 x the largest d of renders between the samples; still flags far q."""
    import rig

    cfg = dataclasses.replace(PCB, threshold_images=12, prefilter="gaussian")
    pts = ex.learning.held_out_points(cfg)
    assert pts.shape == (12, 2) and np.all(np.abs(pts) <= 0.9 * 0.001 + 1e-15)
    assert np.array_equal(pts, ex.learning.held_out_points(cfg))  # seeded
    grid = ex.learning.grid_points(cfg)
    assert np.min(np.linalg.norm(pts[:, None] - grid[None], axis=-1)) > 1e-6  # off the grid
    images = ex.learning.acquire_images(cfg)
    held = ex.learning.acquire_held_out(cfg)
    res = ex.learning.fit_images(cfg, images, held_out=held, out=tmp_path / "m.npz")
    plain = ex.learning.fit_images(dataclasses.replace(cfg, threshold_images=0), images).model
    # recomputed independently: the same fit, then d of each held-out render
    d = [plain.locate(im).distance for im in held]
    assert res.model.threshold == pytest.approx(1.5 * max(d), rel=1e-9)
    assert res.model.threshold != pytest.approx(plain.threshold)  # not the spacing heuristic
    # rendered by fit_images itself when not given, identically
    again = ex.learning.fit_images(cfg, images).model
    assert again.threshold == pytest.approx(res.model.threshold, rel=1e-12)
    loaded = ex.load_model(tmp_path / "m.npz")
    assert loaded.config.threshold_images == 12
    assert loaded.model.threshold == pytest.approx(res.model.threshold)
    with rig.World(ex.learning.rig_config(cfg)) as world:
        far = np.array([0.004, -0.003, 0.0, 0.0])
        rec = ex.run_trial(world, loaded.model, cfg, PositionConfig(workers=1), 0, q_start=far)
    assert rec.out_of_range and rec.iterations == 0
    with pytest.raises(ConfigError, match="threshold_images"):
        dataclasses.replace(cfg, threshold_images=5)


def test_auto_exposure_model_is_not_thrown_by_a_brighter_light(pcb_model):
    """Learned with auto-exposure, a 4x brighter light moves the exposure, not the estimate."""
    import rig

    cfg = dataclasses.replace(PCB, auto_exposure=True)
    model = ex.learning.fit_images(cfg, ex.learning.acquire_images(cfg)).model
    q = np.array([0.0004, -0.0003])
    full = ex.learning.to_full_q(q, cfg.dofs)
    est = []
    for gain in (1.0, 4.0):
        rcfg = dataclasses.replace(ex.learning.rig_config(cfg), gain=gain)
        with rig.World(rcfg) as world:
            world.move_to(full)
            loc = model.locate(world.window())
            est.append(loc.q)
            assert loc.in_range
            if gain == 4.0:
                assert world.last_exposure < 0.5  # the camera stopped down
    np.testing.assert_allclose(est[1], est[0], atol=2e-5)  # within 20 um of the nominal estimate
    np.testing.assert_allclose(est[0], q, atol=1e-4)


def test_position_results_do_not_depend_on_the_worker_pool(pcb_model):
    _, loaded, _ = pcb_model
    one = ex.position(loaded, PositionConfig(trials=6, workers=1, seed=9))
    two = ex.position(loaded, PositionConfig(trials=6, workers=2, seed=9))
    np.testing.assert_allclose(one.translation_errors_mm, two.translation_errors_mm, atol=1e-9)
    assert [r.index for r in two.records] == list(range(6))


def test_cancel_stops_positioning(pcb_model):
    _, loaded, _ = pcb_model
    cancel = threading.Event()
    seen = []

    def progress(p):
        seen.append(p.done)
        if p.done >= 2:
            cancel.set()

    with pytest.raises(ex.Cancelled):
        ex.position(loaded, PositionConfig(trials=50, workers=1), progress=progress, cancel=cancel)
    assert max(seen) < 50


def test_trial_steps_are_reported(pcb_model):
    _, loaded, _ = pcb_model
    steps = []
    ex.position(
        loaded, PositionConfig(trials=3, workers=1, mode="closed_loop"), on_step=steps.append
    )
    assert {s.trial for s in steps} == {0, 1, 2}
    assert all(isinstance(s, ex.TrialStep) and s.q_true.shape == (4,) for s in steps)


def test_tracking_follows_the_turntable(socket_model):
    frames = []
    tr = ex.track(
        socket_model,
        # 1.65 cm/s at the socket's centre (0.12 m from the axis) = 1 cm/s at the hand's
        # desired pose (73 mm from it)
        TrackConfig(speed_m_s=0.0165, duration_s=1.5, settle_s=0.5),
        on_step=frames.append,
    )
    js = tr.to_json()
    travelled = np.linalg.norm(tr.desired[-1, :2] - tr.desired[0, :2])
    assert travelled > 0.01  # the object really moved ~15 mm ...
    # ... and was never lost once the law had learned its velocity (in the first few
    # frames the lag can leave the +-1.5 mm box: 0-3 lost frames over noise seeds 1-30)
    assert not tr.lost[tr.t_s >= 0.5].any() and js["lost_frames"] <= 4
    # ... and the hand stayed on it: over noise seeds 1-30 the max error after settling was
    # 0.06-0.49 mm (median 0.10), the rms 0.02-0.18 mm.  A law that amplifies estimate
    # noise lets the hand jitter about the object (0.7-1.3 mm max, 0.3-0.5 mm rms).
    assert js["max_distance_error_mm"] < 0.8
    assert js["rms_distance_error_mm"] < 0.3
    assert len(frames) == js["frames"] == 45
    assert frames[3].window is not None and frames[3].window.dtype == np.uint8
    assert all(f.rejected_fraction is None for f in frames)  # plain locate: no outlier mask
    for key in ("t_s", "desired_x_mm", "actual_x_mm", "estimate_x_mm", "distance", "error_mm"):
        assert len(js["series"][key]) == 45
    assert js["cycle_ms"]["median"] > 0
    # per-axis errors after settling: |x|, |y| <= the distance error, |theta| as rotation_error
    ax = js["axis_error"]
    assert set(ax) == {"x", "y", "theta"}
    assert max(ax["x"]["max"], ax["y"]["max"]) <= js["translation_error_mm"]["max"] + 1e-12
    assert ax["theta"] == js["rotation_error_deg"]
    assert js["translation_error_mm"]["max"] == pytest.approx(js["max_distance_error_mm"])


def test_robust_tracking_reports_the_rejected_fraction_per_frame(socket_model):
    frames = []
    tr = ex.track(
        socket_model,
        TrackConfig(speed_m_s=0.005, duration_s=0.3, settle_s=0.1, robust=True),
        on_step=frames.append,
    )
    fr = [f.rejected_fraction for f in frames]
    assert len(fr) == 9 and all(isinstance(v, float) and 0.0 <= v <= 1.0 for v in fr)
    np.testing.assert_array_equal(fr, tr.rejected_fraction)  # the event matches the record


def test_pid_lags_more_than_the_predictive_law(socket_model):
    cfg = TrackConfig(speed_m_s=0.0165, duration_s=1.5, settle_s=0.5)  # 1 cm/s at the hand
    pid = ex.track(socket_model, dataclasses.replace(cfg, controller="pid"))
    kal = ex.track(socket_model, cfg)
    # PID "goes where it was seen": it lags by v x (delay + 1 frame) = 0.67 mm at 1 cm/s
    lag_pid = np.mean(pid.error_m[pid.t_s >= 0.5])
    lag_kal = np.mean(kal.error_m[kal.t_s >= 0.5])
    assert lag_pid > 0.5e-3
    assert lag_pid > 1.3 * lag_kal


def test_lost_object_makes_the_robot_hold(socket_model):
    # a threshold only the exact learning image at q = 0 (frame 0, d = 0) can meet:
    # every later frame is lost and the robot holds at the start
    tr = ex.track(socket_model, TrackConfig(speed_m_s=0.01, duration_s=0.5, lost_distance=1e-12))
    js = tr.to_json()
    assert js["lost_frames"] == js["frames"] - 1
    assert not tr.lost[0] and tr.lost[1:].all()
    np.testing.assert_allclose(tr.actual[:, :2], 0.0, atol=1e-4)
    assert js["max_distance_error_mm"] > 1.0  # the object went away


def test_tracking_stops_cleanly_when_the_object_leaves_the_arms_reach(socket_model, monkeypatch):
    # The turntable can carry the object out of the workspace in a long run: the
    # run must end with what it recorded and say why, not raise out of the loop.
    calls = {"n": 0}
    real = rig.World.set_target

    def set_target(self, q):
        calls["n"] += 1
        if calls["n"] > 20:
            raise rig.Unreachable("target beyond the elbow's reach (test)")
        return real(self, q)

    monkeypatch.setattr(rig.World, "set_target", set_target)
    tr = ex.track(socket_model, TrackConfig(speed_m_s=0.01, duration_s=1.5, settle_s=0.2))
    js = tr.to_json()
    assert 0 < js["frames"] < 45
    assert "reach" in js["stop_reason"]
    assert js["lost_frames"] == 0


def test_tracking_needs_a_turntable(pcb_model):
    _, loaded, _ = pcb_model
    with pytest.raises(ex.ModelMismatch, match="turntable"):
        ex.track(loaded, TrackConfig(duration_s=0.2))
