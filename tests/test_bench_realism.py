"""The realistic bench's effects, each by a known answer or an invariant: the pendulum's period, the bounce's ringing,
the two-node heat balance's steady state, the creep spectrum, ageing, specimens, the camera's lens and ruler, the
profiles, and the paper's observations within their stated ranges."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, ws

from pipeline.bench import build_bench, specimen_overrides
from pipeline.bench import thermal as heat
from pipeline.bench.camera import CameraParams
from pipeline.bench.load import G, LoadParams, _propagator, load_motion
from pipeline.bench.materials.nylon import NylonActuator, creep_spectrum
from pipeline.bench.protocols import Schedule
from pipeline.bench.simulate import simulate
from pipeline.config import TrackSection, parse_params

DT = 1 / 30


def _calm(actuator):
    return dataclasses.replace(actuator, variability=dataclasses.replace(
        actuator.variability, ambient_drift_k=0.0, gain_jitter=0.0, convection_jitter=0.0, air_current_jitter=0.0))


def _crossings(x: np.ndarray, dt: float) -> np.ndarray:
    """Times of upward zero crossings (linear interpolation)."""
    idx = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    return (idx + x[idx] / (x[idx] - x[idx + 1])) * dt


def test_the_load_swings_at_the_pendulum_period_and_rings_down_slowly() -> None:
    p = LoadParams(draught_accel_mm_s2=0.0, untwist_gain=0.0, vertical_accel_mm_s2=0.0)
    motion = load_motion(np.zeros(30 * 120), DT, p, np.random.default_rng(3))  # started by its initial velocity
    period = np.diff(_crossings(motion.x_mm, DT)).mean()
    assert period == pytest.approx(2 * math.pi * math.sqrt(p.thread_length_mm / 1000 / G), rel=0.01)
    peaks = np.abs(motion.x_mm).reshape(-1, 30 * 10).max(axis=1)  # every 10 s
    decay = math.exp(-p.pendulum_damping * 2 * math.pi / period * 10)  # e^{−ζω·10 s}
    assert peaks[5] / peaks[4] == pytest.approx(decay, rel=0.05)
    assert np.abs(motion.y_mm).max() < 1e-3  # a swing of ~0.1 mm lifts the weight by nanometres


def test_the_bounce_propagator_is_exact_for_a_stiff_mode_at_the_frame_rate() -> None:
    omega, zeta = 2 * math.pi * 7.0, 0.05  # 44 rad/s against a 33 ms step: Euler would blow up
    a, _ = _propagator(omega, zeta, DT)
    state, xs = np.array([1.0, 0.0]), []
    for _ in range(60):
        state = a @ state
        xs.append(state[0])
    t = DT * np.arange(1, 61)
    wd = omega * math.sqrt(1 - zeta**2)
    exact = np.exp(-zeta * omega * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    np.testing.assert_allclose(xs, exact, atol=1e-12)


def test_two_node_steady_state_is_the_one_node_one_and_the_core_lags_a_fast_step() -> None:
    act, _ = build_bench("nylon")
    act = _calm(act)
    assert act.thermal.core_fraction > 0
    run = simulate(act, Schedule(np.array([2.0]), np.array([900.0])), DT, np.random.default_rng(0))
    steady = heat.steady_temperature_c(act.thermal, 2.0)
    assert run.temperature_c[-1] == pytest.approx(steady, abs=0.05)  # the surface balances the losses
    assert run.core_c is not None and run.core_c[-1] == pytest.approx(run.temperature_c[-1], abs=0.01)  # no heat source
    rising = slice(int(2 / DT), int(10 / DT))
    assert np.all(run.core_c[rising] < run.temperature_c[rising])  # heated from the surface: the core lags
    one_node = dataclasses.replace(act, thermal=dataclasses.replace(act.thermal, core_fraction=0.0))
    flat = simulate(one_node, Schedule(np.array([2.0]), np.array([900.0])), DT, np.random.default_rng(0))
    assert flat.temperature_c[-1] == pytest.approx(run.temperature_c[-1], abs=0.05)


def test_each_creep_component_relaxes_with_its_own_time_constant() -> None:
    act, _ = build_bench("nylon")
    p = dataclasses.replace(act.strain, hysteresis_width_k=0.0)
    act = dataclasses.replace(act, strain=p)
    dynamics = act.dynamics(DT)
    state = act.rest_state(22.0)
    start_strain = dynamics.start(state, 1.0)
    hot = 120.0
    strains = [dynamics.step(state, hot, hot, 1.0) for _ in range(int(300 / DT))]
    from pipeline.bench.materials.nylon import equilibrium_strain

    eq_hot, eq_cold = equilibrium_strain(p, hot), equilibrium_strain(p, 22.0)
    k = np.arange(1, len(strains) + 1)
    expected = (1 - sum(f for f, _ in creep_spectrum(p))) * eq_hot + sum(
        f * (eq_hot + (eq_cold - eq_hot) * (1 - DT / tau) ** k) for f, tau in creep_spectrum(p)) + state.set_strain
    np.testing.assert_allclose(strains, expected, rtol=1e-12, atol=1e-12)
    assert len(creep_spectrum(p)) == 3 and strains[0] > start_strain


def test_ageing_follows_the_dissipated_energy() -> None:
    act, _ = build_bench("nylon")
    act = _calm(act)
    run = simulate(act, Schedule(np.array([2.0]), np.array([100.0])), DT, np.random.default_rng(0))
    assert run.final_state.dose_j == pytest.approx(200.0, rel=0.01)  # ∫P dt at constant power
    gain, offset = heat.ageing(act.ageing, 20_000.0)
    used = 1 - math.exp(-20_000.0 / act.ageing.dose_scale_j)
    assert gain == pytest.approx(1 - act.ageing.stroke_loss * used) and offset == pytest.approx(-act.ageing.zero_creep
                                                                                                 * used)
    fresh = simulate(act, Schedule(np.array([3.0]), np.array([120.0])), DT, np.random.default_rng(1))
    aged = simulate(act, Schedule(np.array([3.0]), np.array([120.0])), DT, np.random.default_rng(1),
                    start_dose_j=20_000.0)
    stroke_fresh = fresh.displacement_mm[-1] - fresh.displacement_mm[0]
    stroke_aged = aged.displacement_mm[-1] - aged.displacement_mm[0]
    assert stroke_aged < stroke_fresh * (1 - 0.5 * act.ageing.stroke_loss * used)  # measurably different


def test_specimens_are_reproducible_draws_of_the_batch() -> None:
    nominal = NylonActuator()
    first, again, other = (specimen_overrides(nominal, "nylon", k) for k in (0, 0, 1))
    assert first == again and first != other and set(first) == set(NylonActuator.BATCH)
    draws = np.array([specimen_overrides(nominal, "nylon", k)["electrical.r0_ohm"] for k in range(300)])
    assert np.std(np.log(draws)) == pytest.approx(NylonActuator.BATCH["electrical.r0_ohm"][1], rel=0.15)
    a0, _ = build_bench("nylon", specimen=0)
    a1, _ = build_bench("nylon", specimen=1)
    assert a0 != a1 and a0.electrical.r0_ohm == pytest.approx(first["electrical.r0_ohm"])


def test_the_ideal_profile_is_the_quiet_bench() -> None:
    act, cam = build_bench("nylon", profile="ideal")
    assert act.thermal.core_fraction == 0 and act.ageing.dose_scale_j == 0 and not act.load.sway
    assert act.variability.air_current_jitter == 0 and len(creep_spectrum(act.strain)) == 1
    assert act.electrical.r0_ohm == NylonActuator().electrical.r0_ohm  # nominal: no specimen draw
    assert cam.distortion_k1 == 0 and cam.ruler_offset_mm == 0 and cam.ruler_magnification == 1.0


def test_the_ruler_out_of_plane_gives_its_known_scale_error_and_the_lens_is_invertible() -> None:
    cam = CameraParams()
    (x1, y1), (x2, y2) = cam.ideal_reference_points_px
    assert math.hypot(x2 - x1, y2 - y1) == pytest.approx(cam.reference_length_mm * cam.px_per_mm
                                                        * cam.working_distance_mm
                                                        / (cam.working_distance_mm - cam.ruler_offset_mm))
    xs, ys = np.meshgrid(np.linspace(0, cam.width_px, 7), np.linspace(0, cam.height_px, 9))
    ux, uy = cam.undistort(*cam.distort(xs, ys))
    np.testing.assert_allclose(ux, xs, atol=1e-6)
    np.testing.assert_allclose(uy, ys, atol=1e-6)
    dx, _ = cam.distort(cam.width_px, cam.height_px / 2)
    assert 0.997 * cam.width_px < float(dx) < cam.width_px  # barrel: the edge moves in by ~0.3 %


def test_a_frame_through_the_lens_is_the_whole_pinhole_image_remapped() -> None:
    """The renderer remaps only the pixels that see the load's window (the backdrop's lens image is taken once): every
    pixel must come out as cv2.remap of the whole pinhole frame gives it."""
    import cv2

    from pipeline.bench.camera import SceneRenderer

    _, cam = build_bench("nylon")
    assert cam.distortion_k1 != 0  # the realistic camera has a lens to remap through
    rng = np.random.default_rng(3)
    renderer = SceneRenderer(cam, np.random.default_rng(0), cam.rest_y_px - 60.0, 2.5)
    assert renderer.maps is not None
    for y, speed, dx in zip(cam.rest_y_px - rng.uniform(0, 60, 40), rng.uniform(0, 40, 40), rng.normal(0, 1, 40)):
        whole = cv2.remap(renderer.pinhole(y, speed, dx), renderer.maps[0], renderer.maps[1], cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
        assert np.array_equal(renderer.render(y, speed, dx), whole)


def _whole_window_pinhole(renderer, y_px: float, speed_px_s: float, dx_px: float) -> np.ndarray:
    """The pinhole image with every layer blended over the load's whole window (the renderer's code before it blended
    each layer over its own bounding box): the reference the renderer must match bit for bit."""
    import math

    from pipeline.bench.camera import _ramp

    cam = renderer.cam
    blur = math.hypot(cam.optical_blur_px, speed_px_s * cam.exposure_s)
    frame = renderer.background.copy()
    y_hi = min(cam.height_px, int(math.ceil(y_px + cam.load_half_height_px + 3)))
    win = frame[renderer.thread_end:y_hi, renderer.x_lo:renderer.x_hi]
    ys = (np.arange(renderer.thread_end, y_hi) - y_px)[:, None]
    xs = renderer.xs - dx_px
    win += (renderer.THREAD - win) * (_ramp(1.0 - np.abs(xs), blur) * _ramp(-ys - cam.load_half_height_px, blur))
    load = _ramp(cam.load_half_width_px - np.abs(xs), blur) * _ramp(cam.load_half_height_px - np.abs(ys), blur)
    win += (renderer.LOAD - win) * load
    radius = np.sqrt(xs * xs + ys * ys)
    win += (renderer.MARKER - win) * _ramp(cam.marker_radius_px - radius, blur)
    win += (renderer.DOT - win) * _ramp(cam.dot_radius_px - radius, blur)
    return frame


@pytest.mark.parametrize("engine", ["python", "compiled"])
@pytest.mark.parametrize("camera", ["realistic", "ideal"])
def test_each_layer_blended_over_its_own_box_is_the_whole_window_s_frame(camera: str, engine: str) -> None:
    """Blending each layer only where its coverage can be non-zero (numpy over each layer's box, or the compiled
    per-pixel loop) leaves every pixel bit for bit as blending it over the whole window does: across the load's travel
    (the top of the window, the frame's bottom edge that cuts the window), sideways sway beyond the renderer's reach,
    still and fast motion (the ramps' width)."""
    from pipeline import jit
    from pipeline.bench.camera import CAMERA_IDEAL, SceneRenderer

    if engine == "compiled" and not jit.available():
        pytest.skip("numba is not installed")
    _, cam = build_bench("nylon")
    if camera == "ideal":
        cam = dataclasses.replace(cam, **CAMERA_IDEAL)
    rng = np.random.default_rng(5)
    top = cam.rest_y_px - 70.0
    renderer = SceneRenderer(cam, np.random.default_rng(1), top, 3.0, engine=engine)
    ys = np.concatenate([[top, top + 0.5, cam.rest_y_px, cam.height_px - 10.0, cam.height_px + 5.0],
                         rng.uniform(top, cam.height_px, 60)])
    for y, speed, dx in zip(ys, np.r_[0.0, 900.0, 0.0, 300.0, 40.0, rng.uniform(0, 400, 60)],
                            np.r_[0.0, -3.0, 3.0, 2.2, -1.0, rng.uniform(-3.0, 3.0, 60)]):
        assert np.array_equal(renderer.pinhole(y, speed, dx), _whole_window_pinhole(renderer, y, speed, dx))


def test_the_render_engine_compiles_only_after_its_threshold_and_the_video_is_the_same(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """"auto" blends with numpy for the process's first ``COMPILE_AFTER_FRAMES`` frames, then compiled; a video written
    across the switch is byte for byte the numpy one. An unknown engine is refused by name before any frame."""
    from pipeline import jit
    from pipeline.bench import camera

    if not jit.available():
        pytest.skip("numba is not installed")
    _, cam = build_bench("nylon")
    rows = cam.rest_y_px - 20.0 * (1.0 - np.cos(np.arange(90) / 9.0))
    calls = {"compiled": 0}
    kernel = jit.jit(camera._blend_kernel)

    def counted(*args: object) -> None:
        calls["compiled"] += 1
        kernel(*args)

    monkeypatch.setattr(camera, "jit", lambda function: counted)
    monkeypatch.setattr(camera.SWITCH, "done", 0)
    monkeypatch.setattr(camera.SWITCH, "after", 40)
    camera.write_video(tmp_path / "auto.mp4", cam, rows, np.random.default_rng(3))
    assert calls["compiled"] == len(rows) - 40  # the first 40 frames in numpy, the rest compiled
    monkeypatch.setattr(camera.SWITCH, "done", 0)
    monkeypatch.setattr(camera.SWITCH, "after", 10**9)
    camera.write_video(tmp_path / "numpy.mp4", cam, rows, np.random.default_rng(3))
    assert calls["compiled"] == len(rows) - 40
    assert (tmp_path / "auto.mp4").read_bytes() == (tmp_path / "numpy.mp4").read_bytes()
    with pytest.raises(ValueError, match="unknown render engine 'fast'"):
        camera.SceneRenderer(cam, np.random.default_rng(0), cam.rest_y_px, engine="fast")


def test_the_camera_reads_a_move_with_the_ruler_s_scale_error() -> None:
    from pipeline.control.evaluation import camera_track

    cam = dataclasses.replace(CameraParams(), read_noise_dn=0.5, flicker=0.0, flicker_jitter=0.0)
    true = np.concatenate([np.zeros(30), np.linspace(0, 5, 120), np.full(60, 5.0)])
    measured = camera_track(cam, 0.0, true, 1, TrackSection())
    scale = float(np.polyfit(true, measured, 1)[0])
    assert scale == pytest.approx(1 / cam.ruler_magnification, abs=0.003)  # ≈ −1 %: the calibration's error


def test_the_default_bench_reaches_the_papers_observations_and_cited_variability(tmp_path: Path) -> None:
    """Fig. 1B ≈ 1 W, constant voltage runs away, Fig. 1A rises then falls, τ a few seconds, and the variability
    the bench documents (docs/bench.md)."""
    from pipeline.stages.characterize import characterize

    data = yaml.safe_load((REPO / "params.yaml").read_text())
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(data))
    m = characterize(parse_params(data), ws(tmp_path))
    assert 0.8 <= m["hysteresis_w"] <= 1.2
    assert m["cv_runaway"] and m["fig1a_rise_then_fall"]
    assert 2.0 <= m["tau_s"]["median_s"] <= 20.0
    assert 0.02 <= m["repeat_spread_fraction"] <= 0.05
    assert 10.0 <= m["hold_jitter_um"] <= 30.0
    assert 0.02 <= m["specimen_stroke_cv"] <= 0.15
    assert json.loads((tmp_path / "metrics/nylon/characterize.json").read_text())["cv_runaway"] is True
