"""Camera models, the rig and the stitched frame."""

import numpy as np
import pytest

from vgswarm.perception.camera import (
    CAMERA_KINDS,
    CameraModel,
    CameraRig,
    extended_lens_scale,
    extended_rho,
)
from vgswarm.perception.ranging import paper_position_formula


def _rays_in_view(model: CameraModel, n: int = 400, seed: int = 0) -> np.ndarray:
    """Unit rays of random pixels that have a ray (sine-model corners have none)."""
    rng = np.random.default_rng(seed)
    pix = rng.uniform([0, 0], [model.width, model.height], size=(n, 2))
    rays = model.unproject(pix)
    return rays[np.all(np.isfinite(rays), axis=1)]


@pytest.mark.parametrize("kind", CAMERA_KINDS)
def test_project_unproject_round_trip(kind: str) -> None:
    model = CameraModel(kind)
    rays = _rays_in_view(model)
    assert rays.shape[0] > 200
    pix = model.project(rays)
    np.testing.assert_allclose(model.unproject(pix), rays, atol=1e-12)
    rng = np.random.default_rng(1)
    pix = rng.uniform([0, 0], [model.width, model.height], size=(300, 2))
    ok = np.all(np.isfinite(model.unproject(pix)), axis=1)
    np.testing.assert_allclose(model.project(model.unproject(pix[ok])), pix[ok], atol=1e-9)
    # The length of a direction does not matter.
    np.testing.assert_allclose(model.project(3.7 * rays), model.project(rays), atol=1e-9)


@pytest.mark.parametrize("kind", CAMERA_KINDS)
def test_field_of_view_lands_on_the_image_edges(kind: str) -> None:
    model = CameraModel(kind)
    h, v = np.deg2rad(60.0), np.deg2rad(45.0)
    edges = np.array([[np.sin(h), 0, np.cos(h)], [-np.sin(h), 0, np.cos(h)],
                      [0, -np.sin(v), np.cos(v)], [0, np.sin(v), np.cos(v)]])  # fmt: skip
    np.testing.assert_allclose(
        model.project(edges), [[640, 240], [0, 240], [320, 0], [320, 480]], atol=1e-9
    )
    assert np.all(np.isnan(model.project(np.array([[0.0, 0.0, -1.0]]))))


def test_default_model_has_square_pixels() -> None:
    model = CameraModel()
    assert model.kind == "equidistant"
    assert model.fx == pytest.approx(model.fy)
    assert CameraModel("pinhole").fx != pytest.approx(CameraModel("pinhole").fy)


def test_bad_camera_settings_raise() -> None:
    with pytest.raises(ValueError, match="unknown camera model"):
        CameraModel("fisheye")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="outside"):
        CameraModel("pinhole", fov_h_deg=180.0)


@pytest.mark.parametrize("kind", CAMERA_KINDS)
def test_rig_round_trip_for_every_camera(kind: str) -> None:
    rig = CameraRig(CameraModel(kind))
    rays_cam = _rays_in_view(rig.model, 200, seed=2)
    for cam in range(rig.n_cameras):
        body = rig.to_body(rays_cam, cam)
        back = rig.to_camera(body)[:, cam]
        np.testing.assert_allclose(back, rays_cam, atol=1e-12)
        pix = rig.model.project(back)
        np.testing.assert_allclose(rig.to_body(rig.model.unproject(pix), cam), body, atol=1e-12)


def test_rig_orientation() -> None:
    rig = CameraRig()
    axes = np.array([[0, 1.0, 0], [1.0, 0, 0], [0, -1.0, 0], [-1.0, 0, 0]])  # nose, right, ...
    for cam, axis in enumerate(axes):
        np.testing.assert_allclose(rig.model.project(rig.to_camera(axis)[cam]), [320, 240])
    # Up is up in every image; the left camera sees the nose side on its right.
    up = rig.to_camera(np.array([0.0, 0.3, 1.0]))[0]
    assert rig.model.project(up)[1] < 240
    ahead_left = rig.to_camera(np.array([-1.0, 0.5, 0.0]))[3]
    assert rig.model.project(ahead_left)[0] > 320


def test_stitched_round_trip_and_layout() -> None:
    rig = CameraRig()
    assert rig.stitched_size == (1280, 960)
    rng = np.random.default_rng(3)
    pix = rng.uniform([0.5, 0.5], [639.5, 479.5], size=(50, 2))
    origins = {0: (0, 0), 1: (640, 0), 2: (0, 480), 3: (640, 480)}
    for cam, origin in origins.items():
        st = rig.to_stitched(cam, pix)
        np.testing.assert_allclose(st - pix, np.broadcast_to(origin, pix.shape))
        back_cam, back = rig.from_stitched(st)
        assert np.all(back_cam == cam)
        np.testing.assert_allclose(back, pix)


def test_paper_formula_matches_sine_model_and_not_pinhole() -> None:
    sine = CameraModel("sine")
    rng = np.random.default_rng(4)
    rays = _rays_in_view(sine, 300, seed=4)
    pix = sine.project(rays)
    d = rng.uniform(1.0, 15.0, size=rays.shape[0])
    local = paper_position_formula(pix[:, 0] - sine.cx, sine.cy - pix[:, 1], d)
    # X and Z are exact for the sine lens everywhere (camera frame: x right, y down).
    np.testing.assert_allclose(local[:, 0], d * rays[:, 0], atol=1e-9)
    np.testing.assert_allclose(local[:, 2], -d * rays[:, 1], atol=1e-9)
    # Y = sqrt(D^2 - X^2) is exact at eye level only (the paper leaves Z out of it).
    level = np.array([[np.sin(a), 0.0, np.cos(a)] for a in np.deg2rad([-55, -20, 0, 35, 59])])
    pl = sine.project(level)
    loc = paper_position_formula(pl[:, 0] - sine.cx, sine.cy - pl[:, 1], 7.0)
    np.testing.assert_allclose(loc, 7.0 * level[:, [0, 2, 1]] * [1, 1, -1], atol=1e-9)
    # A 120 deg pinhole lens: near the axis X comes out cos(60 deg) = 0.5 times too small
    # (pixel scale 1 / tan vs 1 / sin of the half field of view), still 20 % off at 50 deg.
    pin = CameraModel("pinhole")
    for deg, lo, hi in ((1.0, 0.499, 0.501), (50.0, 0.2, 0.3)):
        a = np.deg2rad(deg)
        p = pin.project(np.array([np.sin(a), 0.0, np.cos(a)]))
        x_est = paper_position_formula(p[0] - pin.cx, 0.0, 10.0)[0]
        rel = abs(x_est - 10 * np.sin(a)) / (10 * np.sin(a))
        assert lo <= rel <= hi, (deg, rel)


@pytest.mark.parametrize("kind", CAMERA_KINDS)
def test_extended_radial_law_and_its_stretch(kind: str) -> None:
    # extended_rho is the law project_extended applies, and no two nearby rays within the
    # bounded angle land farther apart than extended_lens_scale allows.
    model = CameraModel(kind)
    theta = np.linspace(0.0, 3.0, 301)
    rays = np.stack([np.sin(theta) * 0.6, np.sin(theta) * 0.8, np.cos(theta)], -1)
    pix = model.project_extended(rays)
    m = np.hypot((pix[:, 0] - model.cx) / model.fx, (pix[:, 1] - model.cy) / model.fy)
    np.testing.assert_allclose(m, extended_rho(kind, theta), rtol=1e-12, atol=1e-12)
    corner = np.hypot(model.cx / model.fx, model.cy / model.fy)
    scale = extended_lens_scale(model, corner, 0.1)
    rng = np.random.default_rng(1)
    a = rng.normal(size=(4000, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = a + 1e-4 * rng.normal(size=a.shape)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    theta_max = np.searchsorted(extended_rho(kind, np.linspace(0, np.pi, 100001)), corner)
    within = np.arccos(np.maximum(a[:, 2], b[:, 2])) < theta_max * np.pi / 100000 + 0.1
    within &= np.arccos(np.minimum(a[:, 2], b[:, 2])) < theta_max * np.pi / 100000 + 0.1
    pa, pb = model.project_extended(a[within]), model.project_extended(b[within])
    d_norm = np.hypot((pa[:, 0] - pb[:, 0]) / model.fx, (pa[:, 1] - pb[:, 1]) / model.fy)
    angle = np.arccos(np.clip(np.sum(a[within] * b[within], axis=1), -1, 1))
    assert within.sum() > 1000
    assert np.all(d_norm <= scale * angle * (1 + 1e-6))
    wide = CameraModel("equidistant", fov_h_deg=350.0, fov_v_deg=300.0)
    assert extended_lens_scale(wide, np.hypot(wide.cx / wide.fx, wide.cy / wide.fy), 0.1) == np.inf
