"""Dataset: labels are the exact projections, agree with the pixels, splits are seeded."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("moderngl")

from vgswarm.detector.dataset import (
    DatasetConfig,
    frame,
    generate,
    random_scene,
    read_labels,
    stitched_labels,
)
from vgswarm.perception.render import Renderer, RenderScene


@pytest.fixture(scope="module")
def renderer() -> Renderer:
    try:
        return Renderer()
    except Exception as exc:
        pytest.skip(f"no headless OpenGL context: {exc}")


def test_generate_writes_yolo_labels_matching_projection(renderer: Renderer, tmp_path) -> None:
    cfg = DatasetConfig(seed=5, train_frames=1, val_frames=0, test_frames=2, crops_per_frame=2)
    out = generate(tmp_path / "ds", cfg, renderer, progress=False)
    assert (out / "data.yaml").exists() and (out / "meta.json").exists()
    assert len(list((out / "images" / "train").glob("*.png"))) == 2
    for i in range(2):
        lbl = read_labels(out / "labels" / "test" / f"{i:05d}.txt", 1280, 960)
        rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 2, i]))
        scene, obs, _ = random_scene(rng, cfg.max_range_m)
        want = stitched_labels(renderer, scene, obs, cfg)
        assert lbl.shape == want.shape
        np.testing.assert_allclose(lbl, want, atol=2e-3 * 1280)


def test_frames_are_deterministic_and_splits_differ(renderer: Renderer) -> None:
    cfg = DatasetConfig(seed=1)
    a, la, _ = frame(renderer, cfg, "train", 3)
    b, lb, _ = frame(renderer, cfg, "train", 3)
    c, _, _ = frame(renderer, cfg, "test", 3)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(la, lb)
    assert np.abs(a.astype(int) - c).mean() > 1.0


def test_labels_cover_the_drawn_pixels(renderer: Renderer) -> None:
    """Each labelled drone of a random scene covers the pixels it adds to the frame."""
    cfg = DatasetConfig(seed=3)
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(6):
        scene, obs, env = random_scene(rng, 12.0)
        scene = RenderScene(scene.position, scene.rotation, scene.kind, scene.size,
                            scene.visible, np.zeros((0, 4)))  # fmt: skip
        rows = stitched_labels(renderer, scene, obs, cfg)
        full = renderer.render(scene, [obs], env)[0].astype(int)
        for body in range(1, scene.position.shape[0]):
            vis = scene.visible.copy()
            vis[body] = False
            alone = RenderScene(scene.position, scene.rotation, scene.kind, scene.size, vis)
            diff = np.abs(full - renderer.render(alone, [obs], env)[0]).sum(-1) > 24
            b = renderer.boxes(scene, obs)
            mine = (b["gt"] == body) & (b["cls"] != 2)
            for cam, box in zip(b["camera"][mine], b["box"][mine], strict=True):
                if min(box[2] - box[0], box[3] - box[1]) < 4:
                    continue
                x0, y0 = (cam % 2) * 640, (cam // 2) * 480
                ys, xs = np.nonzero(diff[y0 : y0 + 480, x0 : x0 + 640])
                if xs.size < 10:
                    continue  # hidden behind a nearer drone
                got = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float)
                # Drawn pixels lie inside the label (2 px of anti-aliasing and noise).
                assert np.all(got[:2] >= box[:2] - 2) and np.all(got[2:] <= box[2:] + 2)
                checked += 1
        assert rows.shape[1] == 5
    assert checked >= 3


def test_resume_refuses_a_dataset_with_other_label_rules(tmp_path) -> None:
    """--resume never mixes frames of another dataset version or other settings."""
    import json

    from typer.testing import CliRunner

    from vgswarm.cli import app
    from vgswarm.detector.dataset import DATASET_VERSION, _check_resumable
    from vgswarm.errors import ConfigError

    cfg = DatasetConfig(seed=3, train_frames=2, val_frames=1, test_frames=1, crop=320)
    meta = {"version": DATASET_VERSION, "config": dict(cfg.__dict__)}
    (tmp_path / "meta.json").write_text(json.dumps(meta))
    _check_resumable(tmp_path, DatasetConfig(**{**cfg.__dict__, "train_frames": 9}))  # more frames
    with pytest.raises(ConfigError, match="crop"):
        _check_resumable(tmp_path, DatasetConfig(**{**cfg.__dict__, "crop": 640}))
    (tmp_path / "meta.json").write_text(json.dumps({**meta, "version": DATASET_VERSION - 1}))
    res = CliRunner().invoke(app, ["dataset", "--out", str(tmp_path), "--seed", "3", "--resume"])
    assert res.exit_code != 0 and "new directory" in res.output
    assert "Traceback" not in res.output
    # Without --resume a directory holding a dataset is refused too: fewer new frames would
    # leave old ones, with their labels, among them.
    res = CliRunner().invoke(app, ["dataset", "--out", str(tmp_path), "--train", "1"])
    assert res.exit_code != 0 and "already holds a dataset" in res.output
