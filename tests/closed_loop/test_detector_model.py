"""The shipped ONNX detector on rendered frames, and a short closed-loop episode on pixels."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("moderngl")
pytest.importorskip("onnxruntime")

from vgswarm.perception.detector import DEFAULT_MODEL, OnnxDetector, box_iou_matrix
from vgswarm.perception.render import Renderer, RenderScene, yaw_rotation

pytestmark = pytest.mark.skipif(not DEFAULT_MODEL.exists(), reason="no shipped detector model")


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    try:
        return Renderer()
    except Exception as exc:
        pytest.skip(f"no headless OpenGL context: {exc}")


def test_finds_a_large_and_a_small_drone(renderer: Renderer) -> None:
    # Observer faces east at 2 m; a target 4 m ahead (large), a captor 9 m to the right (small:
    # about 12 px wide in the stitched frame).
    pos = np.array([[0, 0, 2.0], [4.0, 0.4, 2.2], [0.5, -9.0, 2.1]])
    scene = RenderScene(pos, yaw_rotation(np.array([0.0, 0.6, 1.3])), np.array([0, 1, 0]),
                        np.array([0.35, 0.9, 0.35]), np.ones(3, bool))  # fmt: skip
    frame = renderer.render(scene, [0])[0]
    b = renderer.boxes(scene, 0)
    rig = renderer.rig
    truth = np.hstack([rig.to_stitched(b["camera"], b["box"][:, :2]),
                       rig.to_stitched(b["camera"], b["box"][:, 2:])])  # fmt: skip
    det = OnnxDetector().detect(frame)
    assert det.n >= 2
    for body, cls in ((1, 1), (2, 0)):
        t = truth[(b["gt"] == body) & (b["cls"] == cls)]
        iou = box_iou_matrix(t, det.boxes)
        hit = (iou > 0.5) & (det.cls[None, :] == cls)
        assert hit.any(), f"body {body} (class {cls}) not found: {det}"
    # The small one really is small.
    small = truth[(b["gt"] == 2)][0]
    assert small[2] - small[0] < 20


def test_closed_loop_episode_runs() -> None:
    from vgswarm.agent import VgrnController
    from vgswarm.perception.rendered import RenderedSensor
    from vgswarm.sim.engine import run_episode
    from vgswarm.sim.scenarios import apply_overrides, builtin_scenario

    spec = apply_overrides(builtin_scenario("open"), {"duration_s": 0.1, "captors": 3})
    sensor = RenderedSensor()
    ep = run_episode(spec, 0, VgrnController(), sensor)
    assert ep.position.shape[0] == 3 and np.isfinite(ep.position).all()
    t = sensor.timing_summary()
    assert t["ticks"] == 2 and t["render_ms"] > 0 and t["detect_ms"] > 0
    assert sensor.last_detections.n >= 0


def test_eval_detector_cli_reports_ap_and_flags_old_labels(renderer: Renderer, tmp_path) -> None:
    """`vgswarm eval-detector --json` on held-out frames: AP, parameters and time per frame;
    a dataset written with older label rules gets a warning."""
    import json

    from typer.testing import CliRunner

    from vgswarm.cli import app
    from vgswarm.detector.dataset import DATASET_VERSION, DatasetConfig, generate

    cfg = DatasetConfig(seed=11, train_frames=0, val_frames=0, test_frames=2)
    generate(tmp_path, cfg, renderer=renderer, progress=False)
    runner = CliRunner()
    res = runner.invoke(app, ["eval-detector", "--data", str(tmp_path), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert 0.0 <= out["ap50_95"] <= out["ap50"] <= 1.0
    assert out["params"] > 1_000_000 and out["ms_per_frame"] > 0 and out["images"] == 2
    assert out["dataset_version"] == DATASET_VERSION and "warning" not in res.output
    meta = json.loads((tmp_path / "meta.json").read_text())
    (tmp_path / "meta.json").write_text(json.dumps({**meta, "version": DATASET_VERSION - 1}))
    res = runner.invoke(app, ["eval-detector", "--data", str(tmp_path)])
    assert res.exit_code == 0 and "regenerate it" in res.output and "AP50" in res.output


def test_closed_loop_uses_the_cores_it_is_given(monkeypatch) -> None:
    """The closed loop's detector takes OMP_NUM_THREADS where set (sweep workers, benchmarks),
    else every core; its network output does not depend on the thread count."""
    import os

    from vgswarm.perception.rendered import detector_threads

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert detector_threads() == 1
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert detector_threads() == max(1, os.cpu_count() or 1)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (960, 1280, 3), dtype=np.uint8)
    outs = [OnnxDetector(None, threads=t).raw(img)[0] for t in (1, 2)]
    assert np.array_equal(outs[0], outs[1])
