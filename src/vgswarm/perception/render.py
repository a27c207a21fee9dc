"""Headless rendering of what each drone's four wide-angle cameras see (moderngl, EGL).

How the wide-angle lens is rendered: the cameras share the body origin (see
:class:`~vgswarm.perception.camera.CameraRig`), so one cube map around each drone holds every
ray its four cameras can see. The six cube faces are plain perspective renders (straight edges
stay straight, so meshes need no extra tessellation), 4x multisampled; a second pass then fills
every pixel of the 2x2 stitched frame by looking up the cube along that pixel's ray, computed
once on the CPU by :meth:`CameraModel.unproject` at the pixel centre. The lens model in the
images is therefore exactly the one the rest of the perception chain uses, for any of
``pinhole`` / ``equidistant`` / ``sine``, and a vertex-shader projection (which bends only the
vertices and draws straight edges between them) is avoided. Faces are rendered slightly wider
than 90 deg so that bilinear lookups next to a face edge never read outside it.

Scene content, at real sizes (local frame: x right, y nose, z up):

- captor (0.35 m across, 0.12 m tall): quadcopter, dark frame, grey rotors, orange prop guard;
- target (0.90 m across, 0.30 m tall): hexacopter, white body, black rotors, red motors, blue
  prop guard, landing skids. Both guards are circles of the body's full width, so the box width
  hardly changes with yaw (as the ellipsoid of the synthetic detector's model);
- pillars: textured cylinders; ground: an infinite plane with a procedural texture; sky:
  elevation gradient with a sun; Lambert lighting with ambient and sun terms, distance fog.

Ground-truth boxes (:meth:`Renderer.boxes`) project points of the same geometry (mesh vertices
of the drones; tangent generators and rims of the pillars) with ``CameraModel.project_extended``.
A box cut by the image border is then trimmed to the pixels the object covers, found by casting
the box's pixel rays at the cylinder or the drone's triangles (a bent outline clipped to the
border would otherwise reach past them).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cache, partial

import numpy as np

from vgswarm.geometry import tilt_rotation
from vgswarm.perception.camera import CameraModel, CameraRig
from vgswarm.perception.synthetic import CLASS_CAPTOR, CLASS_OBSTACLE, CLASS_TARGET
from vgswarm.sim.world import WorldView

# Height / width of the drone meshes; the same ratios as synthetic.BodyShapes.
CAPTOR_HEIGHT_RATIO = 0.12 / 0.35
TARGET_HEIGHT_RATIO = 0.30 / 0.90
_FACE_MARGIN_DEG = 1.5  # each cube face spans 90 + 2 * margin degrees
_NEAR, _FAR = 0.02, 2500.0
_GROUND_HALF_M = 2000.0

# -- environment --------------------------------------------------------------------------


@dataclass(frozen=True)
class Environment:
    """Lighting and textures of one scene (colours linear RGB in [0, 1])."""

    sun_dir: tuple[float, float, float] = (0.35, -0.45, 0.82)  # towards the sun, world ENU
    sun_colour: tuple[float, float, float] = (1.0, 0.97, 0.9)
    sun_strength: float = 0.75
    ambient: float = 0.45
    sky_zenith: tuple[float, float, float] = (0.30, 0.50, 0.85)
    sky_horizon: tuple[float, float, float] = (0.78, 0.85, 0.93)
    ground_a: tuple[float, float, float] = (0.30, 0.42, 0.20)
    ground_b: tuple[float, float, float] = (0.45, 0.40, 0.28)
    ground_scale_m: float = 3.0
    ground_pattern: int = 0  # 0 mottled noise, 1 tiles, 2 stripes (fields / roads)
    texture_seed: float = 0.0
    fog_m: float = 400.0
    pillar_colour: tuple[float, float, float] = (0.62, 0.60, 0.57)
    pillar_pattern: int = 0  # 0 concrete noise, 1 horizontal bands, 2 vertical panels
    exposure: float = 1.0

    @classmethod
    def random(cls, rng: np.random.Generator) -> Environment:
        """A random daylight environment (for datasets)."""
        el = np.deg2rad(rng.uniform(15, 80))
        az = rng.uniform(0, 2 * np.pi)
        sun = (np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el))
        warm = rng.uniform(0.0, 0.15)
        palettes = [
            ((0.30, 0.42, 0.20), (0.45, 0.40, 0.28)),  # grass / soil
            ((0.42, 0.42, 0.42), (0.30, 0.30, 0.32)),  # asphalt / concrete
            ((0.70, 0.62, 0.45), (0.55, 0.47, 0.33)),  # sand
            ((0.22, 0.35, 0.15), (0.35, 0.50, 0.22)),  # fields
            ((0.55, 0.55, 0.52), (0.25, 0.38, 0.18)),  # paving and lawn
        ]
        a, b = palettes[int(rng.integers(len(palettes)))]
        jit = lambda c: tuple(float(np.clip(x * rng.uniform(0.8, 1.2), 0, 1)) for x in c)  # noqa: E731
        haze = rng.uniform(0.0, 0.35)
        zen = np.array([0.30, 0.50, 0.85]) * (1 - haze) + haze * np.array([0.7, 0.72, 0.75])
        hor = np.array([0.78, 0.85, 0.93]) * (1 - haze) + haze * np.array([0.85, 0.85, 0.85])
        return cls(
            sun_dir=tuple(float(x) for x in sun),
            sun_colour=(1.0, 1.0 - warm / 2, 1.0 - warm),
            sun_strength=float(rng.uniform(0.35, 0.95)),
            ambient=float(rng.uniform(0.3, 0.6)),
            sky_zenith=jit(zen),
            sky_horizon=jit(hor),
            ground_a=jit(a),
            ground_b=jit(b),
            ground_scale_m=float(np.exp(rng.uniform(np.log(0.8), np.log(8.0)))),
            ground_pattern=int(rng.integers(3)),
            texture_seed=float(rng.uniform(0, 1000)),
            fog_m=float(rng.uniform(150, 800)),
            pillar_colour=jit((0.6, 0.58, 0.55)) if rng.random() < 0.6 else jit((0.55, 0.3, 0.22)),
            pillar_pattern=int(rng.integers(3)),
            exposure=float(rng.uniform(0.8, 1.2)),
        )


# -- scene --------------------------------------------------------------------------------


def yaw_rotation(yaw: np.ndarray, pitch: np.ndarray | None = None,
                 roll: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """World-from-body rotations ``(..., 3, 3)``: columns are body x (right), y (nose), z (up)
    in world ENU. ``pitch`` turns about body x (nose up), ``roll`` about body y."""
    yaw = np.asarray(yaw, dtype=float)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rz = np.zeros((*yaw.shape, 3, 3))
    rz[..., :, 0] = np.stack([sy, -cy, np.zeros_like(yaw)], -1)
    rz[..., :, 1] = np.stack([cy, sy, np.zeros_like(yaw)], -1)
    rz[..., 2, 2] = 1.0
    if pitch is None and roll is None:
        return rz
    p = np.zeros_like(yaw) if pitch is None else np.asarray(pitch, dtype=float)
    r = np.zeros_like(yaw) if roll is None else np.asarray(roll, dtype=float)
    return rz @ tilt_rotation(r, p)


@dataclass(frozen=True)
class RenderScene:
    """Bodies and pillars in world ENU. ``kind`` uses the detector classes (0 captor, 1
    target); ``rotation`` is world-from-body ``(b, 3, 3)``; pillars ``[x, y, radius, height]``."""

    position: np.ndarray  # (b, 3)
    rotation: np.ndarray  # (b, 3, 3)
    kind: np.ndarray  # (b,)
    size: np.ndarray  # (b,)
    visible: np.ndarray  # (b,) bool
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    @classmethod
    def from_world(cls, world: WorldView) -> RenderScene:
        """The scene of a simulator snapshot: bodies turned by their yaw, and tilted where the
        world models their attitude (:attr:`WorldView.tilt`)."""
        yaw = np.asarray(world.yaw, dtype=float)
        if world.tilt is None:
            rotation = yaw_rotation(yaw)
        else:
            tilt = np.asarray(world.tilt, dtype=float)
            rotation = yaw_rotation(yaw, tilt[:, 1], tilt[:, 0])
        return cls(
            position=np.asarray(world.position, dtype=float),
            rotation=rotation,
            kind=np.asarray(world.kind, dtype=np.int64),
            size=np.asarray(world.size, dtype=float),
            visible=np.asarray(world.visible, dtype=bool),
            obstacles=np.asarray(world.obstacles, dtype=float).reshape(-1, 4),
        )


# -- meshes (triangle soups: position, normal, colour) ------------------------------------

Mesh = tuple[np.ndarray, np.ndarray, np.ndarray]


def _cat(parts: list[Mesh]) -> Mesh:
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))  # type: ignore[return-value]


def _box(centre: tuple[float, float, float], half: tuple[float, float, float],
         colour: tuple[float, float, float], yaw: float = 0.0) -> Mesh:  # fmt: skip
    c = np.asarray(centre, float)
    h = np.asarray(half, float)
    quads, normals = [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            a, b = [(axis + 1) % 3, (axis + 2) % 3]
            corners = []
            for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis] = sign * h[axis]
                p[a], p[b] = s * h[a], t * h[b]
                corners.append(p)
            q = np.array(corners)
            quads.append(q[[0, 1, 2, 0, 2, 3]])
            normals.append(np.repeat(n[None], 6, 0))
    pos, nor = np.concatenate(quads), np.concatenate(normals)
    cy, sy = np.cos(yaw), np.sin(yaw)
    rot = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    pos, nor = pos @ rot.T + c, nor @ rot.T
    return pos, nor, np.repeat(np.asarray(colour, float)[None], len(pos), 0)


def _cylinder(centre: tuple[float, float, float], radius: float, half_h: float,
              colour: tuple[float, float, float], seg: int = 24) -> Mesh:  # fmt: skip
    c = np.asarray(centre, float)
    a = np.linspace(0, 2 * np.pi, seg + 1)
    ca, sa = np.cos(a), np.sin(a)
    pos, nor = [], []
    for i in range(seg):
        p0 = np.array([radius * ca[i], radius * sa[i], 0.0])
        p1 = np.array([radius * ca[i + 1], radius * sa[i + 1], 0.0])
        dz = np.array([0.0, 0.0, half_h])
        n0, n1 = np.array([ca[i], sa[i], 0.0]), np.array([ca[i + 1], sa[i + 1], 0.0])
        pos += [p0 - dz, p1 - dz, p1 + dz, p0 - dz, p1 + dz, p0 + dz]
        nor += [n0, n1, n1, n0, n1, n0]
        for sgn in (-1.0, 1.0):
            pos += [sgn * dz, p0 + sgn * dz, p1 + sgn * dz]
            nor += [np.array([0.0, 0.0, sgn])] * 3
    pos_a = np.array(pos) + c
    return pos_a, np.array(nor), np.repeat(np.asarray(colour, float)[None], len(pos_a), 0)


def _torus(big_r: float, small_r: float, z: float, colour: tuple[float, float, float],
           seg: int = 48, tube: int = 10, flatten: float = 1.0) -> Mesh:  # fmt: skip
    u = np.linspace(0, 2 * np.pi, seg + 1)
    v = np.linspace(0, 2 * np.pi, tube + 1)
    uu, vv = np.meshgrid(u, v, indexing="ij")
    nx = np.cos(vv) * np.cos(uu)
    ny = np.cos(vv) * np.sin(uu)
    nz = np.sin(vv)
    px = (big_r + small_r * np.cos(vv)) * np.cos(uu)
    py = (big_r + small_r * np.cos(vv)) * np.sin(uu)
    pz = z + flatten * small_r * np.sin(vv)
    p = np.stack([px, py, pz], -1)
    n = np.stack([nx, ny, nz / max(flatten, 1e-3)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    idx = []
    for i in range(seg):
        for j in range(tube):
            a, b, c, d = (i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)
            idx += [a, b, c, a, c, d]
    ii = np.array(idx)
    pos = p[ii[:, 0], ii[:, 1]]
    return pos, n[ii[:, 0], ii[:, 1]], np.repeat(np.asarray(colour, float)[None], len(pos), 0)


@cache
def drone_mesh(kind: int) -> Mesh:
    """Triangle soup of a drone of unit width centred on its body origin (local frame)."""
    parts: list[Mesh] = []
    if kind == CLASS_TARGET:
        top = TARGET_HEIGHT_RATIO / 2
        white, dark, black = (0.88, 0.88, 0.9), (0.18, 0.18, 0.2), (0.06, 0.06, 0.07)
        red, blue = (0.8, 0.08, 0.06), (0.1, 0.3, 0.85)
        parts.append(_box((0, 0, 0.02), (0.13, 0.19, 0.06), white))
        parts.append(_box((0, 0.17, 0.02), (0.06, 0.03, 0.04), red))
        parts.append(_box((0, 0, 0.095), (0.08, 0.1, 0.015), dark))
        for k in range(6):
            a = np.pi / 6 + k * np.pi / 3
            r = 0.35
            parts.append(_box((0.19 * np.cos(a), 0.19 * np.sin(a), 0.04), (0.17, 0.018, 0.018),
                              dark, yaw=a))  # fmt: skip
            parts.append(_cylinder((r * np.cos(a), r * np.sin(a), 0.06), 0.03, 0.03, red, 12))
            parts.append(_cylinder((r * np.cos(a), r * np.sin(a), 0.095), 0.14, 0.004, black))
        parts.append(_torus(0.48, 0.02, 0.06, blue, seg=64, tube=8, flatten=1.5))
        for sx in (-1, 1):
            parts.append(_box((sx * 0.12, 0.0, -0.08), (0.012, 0.012, 0.07), dark))
            parts.append(_box((sx * 0.14, 0.0, -top + 0.012), (0.014, 0.22, 0.012), dark))
        parts.append(_cylinder((0, 0, top - 0.02), 0.035, 0.02, white, 12))
    else:
        top = CAPTOR_HEIGHT_RATIO / 2
        dark, grey, black = (0.16, 0.16, 0.18), (0.62, 0.64, 0.68), (0.05, 0.05, 0.05)
        orange, red = (1.0, 0.42, 0.04), (0.85, 0.06, 0.05)
        parts.append(_box((0, 0, 0.0), (0.11, 0.16, 0.06), dark))
        parts.append(_box((0, 0.16, 0.0), (0.05, 0.025, 0.035), red))
        for k in range(4):
            a = np.pi / 4 + k * np.pi / 2
            parts.append(_box((0.16 * np.cos(a), 0.16 * np.sin(a), 0.03), (0.16, 0.025, 0.02),
                              dark, yaw=a))  # fmt: skip
            parts.append(_cylinder((0.3 * np.cos(a), 0.3 * np.sin(a), 0.06), 0.15, 0.006, grey))
        parts.append(_torus(0.465, 0.035, 0.03, orange, seg=64, tube=10, flatten=1.2))
        for sx in (-1, 1):
            parts.append(_box((sx * 0.09, 0.0, -top + 0.04), (0.015, 0.12, 0.04), black))
        parts.append(_cylinder((0, 0, top - 0.04), 0.07, 0.04, grey, 16))
    return _cat(parts)


@cache
def drone_label_points(kind: int) -> np.ndarray:
    """Unique vertices of the unit drone mesh: the points ground-truth boxes are built from."""
    return np.unique(np.round(drone_mesh(kind)[0], 6), axis=0)


def drone_triangles(scene: RenderScene, body: int) -> np.ndarray:
    """World-frame triangles ``(T, 3, 3)`` of body ``body`` as the renderer draws them."""
    pos = drone_mesh(int(scene.kind[body]))[0] * scene.size[body]
    return (pos @ scene.rotation[body].T + scene.position[body]).reshape(-1, 3, 3)


def pillar_label_points(pillar: np.ndarray, eye: np.ndarray, n_z: int = 65,
                        n_rim: int = 64) -> np.ndarray:  # fmt: skip
    """Points on the silhouette-generating set of a pillar seen from ``eye`` (world): both
    tangent generators sampled along the height, plus the top and bottom rims."""
    x, y, r, h = (float(v) for v in pillar)
    d = np.array([x - eye[0], y - eye[1]])
    dist = max(float(np.hypot(*d)), 1e-9)
    a = np.linspace(0, 2 * np.pi, n_rim, endpoint=False)
    rim = np.stack([x + r * np.cos(a), y + r * np.sin(a)], -1)
    pts = [np.column_stack([rim, np.zeros(n_rim)]), np.column_stack([rim, np.full(n_rim, h)])]
    if dist > r:
        base = np.arctan2(-d[1], -d[0])
        half = np.arccos(min(r / dist, 1.0))
        z = np.linspace(0.0, h, n_z)
        for s in (-1.0, 1.0):
            t = base + s * half
            pts.append(np.column_stack([np.full(n_z, x + r * np.cos(t)),
                                        np.full(n_z, y + r * np.sin(t)), z]))  # fmt: skip
    return np.concatenate(pts)


# -- face geometry ------------------------------------------------------------------------

# Cube faces in the body frame: (right, up, forward) per face.
_FACES = np.array([
    [[1, 0, 0], [0, 0, 1], [0, 1, 0]],
    [[0, -1, 0], [0, 0, 1], [1, 0, 0]],
    [[-1, 0, 0], [0, 0, 1], [0, -1, 0]],
    [[0, 1, 0], [0, 0, 1], [-1, 0, 0]],
    [[1, 0, 0], [0, -1, 0], [0, 0, 1]],
    [[1, 0, 0], [0, 1, 0], [0, 0, -1]],
], dtype=float)  # fmt: skip


def _perspective(s: float) -> np.ndarray:
    n, f = _NEAR, _FAR
    return np.array([
        [1 / s, 0, 0, 0],
        [0, 1 / s, 0, 0],
        [0, 0, -(f + n) / (f - n), -2 * f * n / (f - n)],
        [0, 0, -1, 0],
    ])  # fmt: skip


def stitched_rays(rig: CameraRig) -> np.ndarray:
    """Body-frame unit ray of every stitched-frame pixel centre ``(H, W, 3)``; zero where the
    lens has no ray (sine-model corners) or no camera sits (incomplete last row)."""
    w, h = rig.stitched_size
    m = rig.model
    vv, uu = np.mgrid[0 : m.height, 0 : m.width]
    pix = np.stack([uu + 0.5, vv + 0.5], -1).astype(float)
    cam_rays = m.unproject(pix)
    out = np.zeros((h, w, 3))
    for c in range(rig.n_cameras):
        body = rig.to_body(cam_rays, c)
        x0 = (c % 2) * m.width
        y0 = (c // 2) * m.height
        out[y0 : y0 + m.height, x0 : x0 + m.width] = np.nan_to_num(body, nan=0.0)
    return out


# -- shaders ------------------------------------------------------------------------------

_NOISE_GLSL = """
float hash21(vec2 p) { p = fract(p * vec2(123.34, 456.21)); p += dot(p, p + 45.32);
                       return fract(p.x * p.y); }
float vnoise(vec2 p) { vec2 i = floor(p), f = fract(p); vec2 u = f * f * (3.0 - 2.0 * f);
  return mix(mix(hash21(i), hash21(i + vec2(1, 0)), u.x),
             mix(hash21(i + vec2(0, 1)), hash21(i + vec2(1, 1)), u.x), u.y); }
float fbm(vec2 p, float fade) { float a = 0.5, s = 0.0;
  for (int k = 0; k < 5; k++) { s += a * vnoise(p) * (k < 2 ? 1.0 : fade); p *= 2.03; a *= 0.5; }
  return s; }
"""

_COMMON_UNIFORMS = """
uniform vec3 sun_dir; uniform vec3 sun_colour; uniform float sun_strength; uniform float ambient;
uniform vec3 sky_zenith; uniform vec3 sky_horizon; uniform float fog_m; uniform vec3 eye;
uniform float exposure;
vec3 sky(vec3 d) {
  float e = clamp(d.z, -0.2, 1.0);
  vec3 c = mix(sky_horizon, sky_zenith, pow(max(e, 0.0), 0.6));
  float sd = max(dot(normalize(d), sun_dir), 0.0);
  c += sun_colour * (0.25 * pow(sd, 40.0) + 2.0 * pow(sd, 900.0));
  return c;
}
vec3 fogged(vec3 c, vec3 p) {
  float f = 1.0 - exp(-length(p - eye) / fog_m);
  return mix(c, sky_horizon, f);
}
"""

_SKY_VS = """
#version 330
in vec2 in_xy; out vec2 v_xy;
void main() { v_xy = in_xy; gl_Position = vec4(in_xy, 1.0, 1.0); }
"""
_SKY_FS = (
    "#version 330\n"
    + _COMMON_UNIFORMS
    + """
uniform vec3 f_right; uniform vec3 f_up; uniform vec3 f_fwd; uniform float half_tan;
in vec2 v_xy; out vec4 colour;
void main() {
  vec3 d = normalize(f_fwd + half_tan * (v_xy.x * f_right + v_xy.y * f_up));
  colour = vec4(sky(d) * exposure, 1.0);
}
"""
)

_GROUND_VS = """
#version 330
uniform mat4 vp; uniform vec3 eye; uniform float half_m; in vec2 in_xy; out vec3 v_world;
void main() { v_world = vec3(eye.xy + in_xy * half_m, 0.0); gl_Position = vp * vec4(v_world, 1.0); }
"""
_GROUND_FS = (
    "#version 330\n"
    + _COMMON_UNIFORMS
    + _NOISE_GLSL
    + """
uniform vec3 ground_a; uniform vec3 ground_b; uniform float ground_scale; uniform int pattern;
uniform float tex_seed;
in vec3 v_world; out vec4 colour;
void main() {
  vec2 p = v_world.xy / ground_scale + vec2(tex_seed, 0.37 * tex_seed);
  float dist = length(v_world - eye);
  // Fine octaves fade with distance: a cheap stand-in for mipmapping against aliasing.
  float fade = clamp(1.5 - dist / (25.0 * ground_scale), 0.0, 1.0);
  float n = fbm(p, fade);
  float m = n;
  if (pattern == 1) {
    vec2 c = floor(p * 0.5);
    m = mix(n, mod(c.x + c.y, 2.0), 0.55 * fade + 0.2);
  } else if (pattern == 2) {
    m = mix(n, step(0.5, fract(p.x * 0.25 + 0.3 * n)), 0.5 * fade + 0.15);
  }
  vec3 base = mix(ground_a, ground_b, clamp(m, 0.0, 1.0));
  base *= 0.85 + 0.3 * vnoise(p * 7.0) * fade;
  float lit = ambient + sun_strength * max(sun_dir.z, 0.0);
  colour = vec4(fogged(base * lit * sun_colour, v_world) * exposure, 1.0);
}
"""
)

_MESH_VS = """
#version 330
uniform mat4 vp; uniform int skip_body;
in vec3 in_pos; in vec3 in_normal; in vec3 in_colour; in float in_body; in float in_material;
out vec3 v_world; out vec3 v_normal; out vec3 v_colour; flat out int v_material;
void main() {
  v_world = in_pos; v_normal = in_normal; v_colour = in_colour;
  v_material = int(in_material + 0.5);
  gl_Position = vp * vec4(in_pos, 1.0);
  // The observer does not see its own airframe: push its triangles out of the clip volume.
  if (int(floor(in_body + 0.5)) == skip_body) gl_Position = vec4(4.0, 4.0, 4.0, 1.0);
}
"""
_MESH_FS = (
    "#version 330\n"
    + _COMMON_UNIFORMS
    + _NOISE_GLSL
    + """
uniform vec3 pillar_colour; uniform int pillar_pattern; uniform float tex_seed;
in vec3 v_world; in vec3 v_normal; in vec3 v_colour; flat in int v_material; out vec4 colour;
void main() {
  vec3 n = normalize(v_normal);
  vec3 base = v_colour;
  if (v_material == 1) {
    float ang = atan(n.y, n.x);
    vec2 q = vec2(ang * 3.0, v_world.z * 2.0) + tex_seed;
    float t = fbm(q, 1.0);
    if (pillar_pattern == 1) t = mix(t, step(0.5, fract(v_world.z * 0.5)), 0.5);
    if (pillar_pattern == 2) t = mix(t, step(0.5, fract(ang * 1.27)), 0.4);
    base = pillar_colour * (0.75 + 0.5 * t);
  }
  float diff = max(dot(n, sun_dir), 0.0);
  // Hemisphere ambient: faces looking down get a little less sky light.
  float amb = ambient * (0.8 + 0.2 * n.z);
  vec3 c = base * (amb + sun_strength * diff * sun_colour);
  colour = vec4(fogged(c, v_world) * exposure, 1.0);
}
"""
)

_REMAP_VS = """
#version 330
in vec2 in_xy;
void main() { gl_Position = vec4(in_xy, 0.0, 1.0); }
"""
_REMAP_FS = """
#version 330
uniform sampler2D rays;
uniform sampler2D face0; uniform sampler2D face1; uniform sampler2D face2;
uniform sampler2D face3; uniform sampler2D face4; uniform sampler2D face5;
uniform vec3 f_right[6]; uniform vec3 f_up[6]; uniform vec3 f_fwd[6]; uniform float half_tan;
out vec4 colour;
vec4 pick(int k, vec2 uv) {
  if (k == 0) return textureLod(face0, uv, 0.0);
  if (k == 1) return textureLod(face1, uv, 0.0);
  if (k == 2) return textureLod(face2, uv, 0.0);
  if (k == 3) return textureLod(face3, uv, 0.0);
  if (k == 4) return textureLod(face4, uv, 0.0);
  return textureLod(face5, uv, 0.0);
}
void main() {
  vec3 d = texelFetch(rays, ivec2(gl_FragCoord.xy), 0).xyz;
  if (dot(d, d) < 0.25) { colour = vec4(0.0, 0.0, 0.0, 1.0); return; }
  int best = 0; float bf = -2.0;
  for (int k = 0; k < 6; k++) { float f = dot(d, f_fwd[k]); if (f > bf) { bf = f; best = k; } }
  vec2 ndc = vec2(dot(d, f_right[best]), dot(d, f_up[best])) / (bf * half_tan);
  colour = vec4(pick(best, 0.5 * ndc + 0.5).rgb, 1.0);
}
"""


# -- renderer -----------------------------------------------------------------------------


def create_context():
    """A headless OpenGL 3.3+ context: EGL first (Mesa llvmpipe on a CPU, the GPU's driver
    otherwise), then moderngl's default backend."""
    import moderngl

    try:
        return moderngl.create_standalone_context(backend="egl")
    except Exception:
        return moderngl.create_standalone_context()


class Renderer:
    """Renders stitched four-camera frames of drones in a :class:`RenderScene`."""

    def __init__(self, rig: CameraRig | None = None, face_size: int | None = None,
                 samples: int = 4) -> None:  # fmt: skip
        import moderngl

        self.rig = rig or CameraRig()
        m = self.rig.model
        self.half_tan = float(np.tan(np.deg2rad(45.0 + _FACE_MARGIN_DEG)))
        if face_size is None:
            # At least one face texel per image pixel at the face centre (the lowest density).
            face_size = int(np.ceil(2 * max(m.fx, m.fy) * self.half_tan / 16) * 16)
        self.face_size = int(face_size)
        self.ctx = create_context()
        ctx = self.ctx
        samples = min(int(samples), int(ctx.max_samples)) if samples > 1 else 0
        self.samples = samples
        r = self.face_size
        self._msaa = ctx.framebuffer(
            color_attachments=[ctx.renderbuffer((r, r), 4, samples=samples)],
            depth_attachment=ctx.depth_renderbuffer((r, r), samples=samples),
        )
        self._faces = [ctx.texture((r, r), 4) for _ in range(6)]
        self._face_fbos = [ctx.framebuffer(color_attachments=[t]) for t in self._faces]
        for t in self._faces:
            t.filter = (moderngl.LINEAR, moderngl.LINEAR)
            t.repeat_x = t.repeat_y = False
        w, h = self.rig.stitched_size
        self.size = (w, h)
        rays = stitched_rays(self.rig).astype("f4")
        self._rays = ctx.texture((w, h), 3, rays[::-1].tobytes(), dtype="f4")
        self._rays.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._out = ctx.framebuffer(color_attachments=[ctx.renderbuffer((w, h), 4)])
        self._sky = ctx.program(vertex_shader=_SKY_VS, fragment_shader=_SKY_FS)
        self._ground = ctx.program(vertex_shader=_GROUND_VS, fragment_shader=_GROUND_FS)
        self._mesh = ctx.program(vertex_shader=_MESH_VS, fragment_shader=_MESH_FS)
        self._remap = ctx.program(vertex_shader=_REMAP_VS, fragment_shader=_REMAP_FS)
        tri = np.array([-1, -1, 3, -1, -1, 3], dtype="f4")
        self._tri = ctx.buffer(tri.tobytes())
        self._sky_vao = ctx.vertex_array(self._sky, [(self._tri, "2f", "in_xy")])
        self._remap_vao = ctx.vertex_array(self._remap, [(self._tri, "2f", "in_xy")])
        quad = np.array([-1, -1, 1, -1, 1, 1, -1, -1, 1, 1, -1, 1], dtype="f4")
        self._quad = ctx.buffer(quad.tobytes())
        self._ground_vao = ctx.vertex_array(self._ground, [(self._quad, "2f", "in_xy")])
        self._mesh_buf = None
        self._mesh_vao = None
        self._n_mesh = 0
        self._remap["rays"] = 0
        for k in range(6):
            self._remap[f"face{k}"] = k + 1
        self._remap["f_right"].write(_FACES[:, 0].astype("f4").tobytes())
        self._remap["f_up"].write(_FACES[:, 1].astype("f4").tobytes())
        self._remap["f_fwd"].write(_FACES[:, 2].astype("f4").tobytes())
        self._remap["half_tan"] = self.half_tan

    def release(self) -> None:
        """Free the GL context."""
        self.ctx.release()

    # -- geometry upload
    def _upload(self, scene: RenderScene) -> None:
        chunks = []
        for i in range(scene.position.shape[0]):
            if not scene.visible[i]:
                continue
            pos, nor, col = drone_mesh(int(scene.kind[i]))
            rot = scene.rotation[i]
            p = (pos * scene.size[i]) @ rot.T + scene.position[i]
            chunks.append(np.column_stack([p, nor @ rot.T, col, np.full(len(p), i),
                                           np.zeros(len(p))]))  # fmt: skip
        for ob in np.asarray(scene.obstacles, float).reshape(-1, 4):
            x, y, r, h = ob
            pos, nor, col = _cylinder((x, y, h / 2), r, h / 2, (1, 1, 1), seg=48)
            chunks.append(np.column_stack([pos, nor, col, np.full(len(pos), -1),
                                           np.ones(len(pos))]))  # fmt: skip
        data = np.concatenate(chunks).astype("f4") if chunks else np.zeros((3, 11), "f4")
        self._n_mesh = len(data) if chunks else 0
        if self._mesh_buf is not None:
            self._mesh_vao.release()
            self._mesh_buf.release()
        self._mesh_buf = self.ctx.buffer(data.tobytes())
        self._mesh_vao = self.ctx.vertex_array(
            self._mesh,
            [(self._mesh_buf, "3f 3f 3f 1f 1f", "in_pos", "in_normal", "in_colour", "in_body",
              "in_material")],
        )  # fmt: skip

    def _set_env(self, env: Environment, eye: np.ndarray) -> None:
        sun = np.asarray(env.sun_dir, float)
        sun = sun / np.linalg.norm(sun)
        common = {
            "sun_dir": tuple(sun), "sun_colour": env.sun_colour, "sun_strength": env.sun_strength,
            "ambient": env.ambient, "sky_zenith": env.sky_zenith, "sky_horizon": env.sky_horizon,
            "fog_m": env.fog_m, "eye": tuple(float(v) for v in eye), "exposure": env.exposure,
        }  # fmt: skip
        for prog in (self._sky, self._ground, self._mesh):
            for k, v in common.items():
                if k in prog:
                    prog[k] = v
        g = self._ground
        g["ground_a"], g["ground_b"] = env.ground_a, env.ground_b
        g["ground_scale"], g["pattern"] = env.ground_scale_m, env.ground_pattern
        g["tex_seed"] = env.texture_seed
        g["half_m"] = _GROUND_HALF_M
        mp = self._mesh
        mp["pillar_colour"], mp["pillar_pattern"] = env.pillar_colour, env.pillar_pattern
        mp["tex_seed"] = env.texture_seed

    # -- rendering
    def render(self, scene: RenderScene, observers: np.ndarray | list[int] | None = None,
               env: Environment | None = None) -> np.ndarray:  # fmt: skip
        """Stitched RGB frames ``(len(observers), H, W, 3)`` uint8 (default: every captor,
        i.e. every body of class captor). Each observer sees all other visible bodies."""
        import moderngl

        env = env or Environment()
        if observers is None:
            observers = np.nonzero(np.asarray(scene.kind) == CLASS_CAPTOR)[0]
        obs = np.asarray(observers, dtype=int).reshape(-1)
        self._upload(scene)
        ctx = self.ctx
        proj = _perspective(self.half_tan)
        w, h = self.size
        out = np.empty((obs.size, h, w, 3), dtype=np.uint8)
        r = self.face_size
        for j, o in enumerate(obs):
            eye = np.asarray(scene.position[o], float)
            rot = np.asarray(scene.rotation[o], float)
            self._set_env(env, eye)
            self._mesh["skip_body"] = int(o)
            for k in range(6):
                right, up, fwd = (rot @ _FACES[k, i] for i in range(3))
                view = np.eye(4)
                view[0, :3], view[1, :3], view[2, :3] = right, up, -fwd
                view[:3, 3] = -view[:3, :3] @ eye
                vp = (proj @ view).astype("f4")
                self._msaa.use()
                ctx.viewport = (0, 0, r, r)
                ctx.disable(moderngl.DEPTH_TEST)
                self._sky["f_right"], self._sky["f_up"] = tuple(right), tuple(up)
                self._sky["f_fwd"], self._sky["half_tan"] = tuple(fwd), self.half_tan
                ctx.clear(0.0, 0.0, 0.0, 1.0, depth=1.0)
                self._sky_vao.render(moderngl.TRIANGLES, vertices=3)
                ctx.enable(moderngl.DEPTH_TEST)
                if eye[2] > 0:
                    self._ground["vp"].write(vp.T.tobytes())
                    self._ground_vao.render(moderngl.TRIANGLES)
                if self._n_mesh:
                    self._mesh["vp"].write(vp.T.tobytes())
                    self._mesh_vao.render(moderngl.TRIANGLES, vertices=self._n_mesh)
                ctx.copy_framebuffer(self._face_fbos[k], self._msaa)
            ctx.disable(moderngl.DEPTH_TEST)
            self._out.use()
            ctx.viewport = (0, 0, w, h)
            self._rays.use(0)
            for k in range(6):
                self._faces[k].use(k + 1)
            self._remap_vao.render(moderngl.TRIANGLES, vertices=3)
            buf = self._out.read(components=3, alignment=1)
            out[j] = np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3)[::-1]
        return out

    # -- ground truth
    def boxes(self, scene: RenderScene, observer: int, min_side_px: float = 1.0,
              occlusion_drop: float = 0.5) -> dict[str, np.ndarray]:  # fmt: skip
        """Exact boxes of everything ``observer`` sees, per camera: ``camera``, ``cls``,
        ``box`` ``[u0, v0, u1, v1]`` (camera pixels, clipped), ``gt`` (body index, or
        obstacle index for pillars), ``depth`` (m), and ``truncated`` (cut by the border).
        A box is dropped when nearer boxes in the same camera cover at least
        ``occlusion_drop`` of it (as in the synthetic detector)."""
        return object_boxes(self.rig, scene, observer, min_side_px, occlusion_drop)


def _ray_hits_pillar(eye: np.ndarray, rays: np.ndarray, pillar: np.ndarray) -> np.ndarray:
    """Whether world rays ``(..., 3)`` from ``eye`` hit the solid pillar ``[x, y, r, h]``
    (a vertical cylinder standing on z = 0) in front of the eye."""
    x, y, r, h = (float(v) for v in pillar)
    ox, oy, oz = eye[0] - x, eye[1] - y, eye[2]
    dx, dy, dz = rays[..., 0], rays[..., 1], rays[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        # radial interval: |o + t d|^2 <= r^2 in the horizontal plane
        a = dx * dx + dy * dy
        b = ox * dx + oy * dy
        c = ox * ox + oy * oy - r * r
        disc = np.sqrt(np.maximum(b * b - a * c, 0.0))
        vertical = a < 1e-18
        hits_side = (b * b - a * c >= 0.0) | vertical
        t0 = np.where(vertical, np.where(c <= 0, -np.inf, np.inf), (-b - disc) / a)
        t1 = np.where(vertical, np.where(c <= 0, np.inf, -np.inf), (-b + disc) / a)
        # height interval: 0 <= oz + t dz <= h
        za, zb = (0.0 - oz) / dz, (h - oz) / dz
        level = np.abs(dz) < 1e-18
        inside_z = (oz >= 0.0) & (oz <= h)
        z0 = np.where(level, np.where(inside_z, -np.inf, np.inf), np.minimum(za, zb))
        z1 = np.where(level, np.where(inside_z, np.inf, -np.inf), np.maximum(za, zb))
    t_in = np.maximum(np.maximum(t0, z0), 0.0)
    t_out = np.minimum(t1, z1)
    return hits_side & (t_in <= t_out)


def _ray_hits_mesh(eye: np.ndarray, rays: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Whether world rays ``(P, 3)`` from ``eye`` hit any of ``triangles (T, 3, 3)`` in front of
    the eye (Moller-Trumbore). From a fixed eye, the determinant and both barycentric numerators
    are linear in the ray, so one matrix product gives them for every (ray, triangle) pair."""
    v0 = triangles[:, 0]
    e1, e2 = triangles[:, 1] - v0, triangles[:, 2] - v0
    to_eye = eye - v0
    normal = np.cross(e2, e1)  # det = d . (e2 x e1)
    along_u = np.cross(e2, to_eye)  # u det = d . (e2 x (eye - v0))
    along_v = np.cross(to_eye, e1)  # v det = d . ((eye - v0) x e1)
    t_num = np.einsum("ij,ij->i", e2, along_v)  # t det
    coeffs = np.concatenate([normal, along_u, along_v]).T  # (3, 3T)
    hit = np.zeros(rays.shape[0], bool)
    n_tri = triangles.shape[0]
    step = max(1, (1 << 21) // max(3 * n_tri, 1))  # a few MB of (ray, triangle) pairs a pass
    for p0 in range(0, rays.shape[0], step):
        d = np.nan_to_num(rays[p0 : p0 + step])  # no lens ray: a zero ray hits nothing
        prod = d @ coeffs
        det, u, v = prod[:, :n_tri], prod[:, n_tri : 2 * n_tri], prod[:, 2 * n_tri :]
        sign = np.sign(det)
        u, v, t, det = u * sign, v * sign, t_num * sign, np.abs(det)
        inside = (det > 1e-15) & (u >= 0) & (v >= 0) & (u + v <= det) & (t > 0)
        hit[p0 : p0 + step] = inside.any(axis=1)
    return hit


def _visible_box(rig: CameraRig, camera: int, box: np.ndarray, rot: np.ndarray,
                 hits) -> np.ndarray | None:  # fmt: skip
    """Trim an object's border-clipped box to the pixels the object covers (None: none).

    Clipping the projected outline to the image is exact for a shape that leaves the image
    once, but a wide-angle lens bends a near object: it can leave by one border and come back
    by another, or only its far-out points clip onto a border or a corner. The clipped box then
    covers pixels the object never reaches (a label on empty sky). Casting the rays of the
    box's pixel centres at the object (``hits``: world rays ``(..., 3)`` to bool) finds the
    pixels it covers; every edge of the box moves in to within one pixel of them (an edge that
    is right stays where it is)."""
    m = rig.model
    u0, v0 = int(np.floor(box[0])), int(np.floor(box[1]))
    u1, v1 = int(np.ceil(box[2])), int(np.ceil(box[3]))
    if u1 <= u0 or v1 <= v0:
        return None
    vv, uu = np.mgrid[v0:v1, u0:u1]
    pix = np.stack([uu + 0.5, vv + 0.5], -1).astype(float).reshape(-1, 2)
    world = rig.to_body(m.unproject(pix), camera) @ rot.T  # body to world: R d
    hit = hits(world).reshape(v1 - v0, u1 - u0)  # NaN rays (no lens ray) never hit
    if not hit.any():
        return None
    cols, rows = np.nonzero(hit.any(axis=0))[0], np.nonzero(hit.any(axis=1))[0]
    return np.array([
        max(box[0], u0 + cols[0] + 0.5 - 1.0), max(box[1], v0 + rows[0] + 0.5 - 1.0),
        min(box[2], u0 + cols[-1] + 0.5 + 1.0), min(box[3], v0 + rows[-1] + 0.5 + 1.0),
    ])  # fmt: skip


def object_boxes(rig: CameraRig, scene: RenderScene, observer: int, min_side_px: float = 1.0,
                 occlusion_drop: float = 0.5) -> dict[str, np.ndarray]:  # fmt: skip
    """See :meth:`Renderer.boxes` (usable without a GL context)."""
    m: CameraModel = rig.model
    eye = np.asarray(scene.position[observer], float)
    rot = np.asarray(scene.rotation[observer], float)
    objs: list[tuple[int, int, np.ndarray, float]] = []  # (cls, gt, world points, depth)
    for i in range(scene.position.shape[0]):
        if i == observer or not scene.visible[i]:
            continue
        pts = (drone_label_points(int(scene.kind[i])) * scene.size[i]) @ scene.rotation[i].T
        pts = pts + scene.position[i]
        objs.append((int(scene.kind[i]), i, pts, float(np.linalg.norm(scene.position[i] - eye))))
    for k, ob in enumerate(np.asarray(scene.obstacles, float).reshape(-1, 4)):
        dist = float(np.hypot(ob[0] - eye[0], ob[1] - eye[1]) - ob[2])
        objs.append((CLASS_OBSTACLE, k, pillar_label_points(ob, eye), dist))
    rows = []
    hi = np.array([m.width, m.height, m.width, m.height], float)
    obstacles = np.asarray(scene.obstacles, float).reshape(-1, 4)
    for cls, gt, pts, depth in objs:
        body = (pts - eye) @ rot  # world to body: R^T (p - eye)
        cam = rig.to_camera(body)  # (P, cams, 3)
        for c in range(rig.n_cameras):
            pix = m.project_extended(cam[:, c])
            inside = m.in_image(pix)
            if not inside.any():
                continue
            raw = np.concatenate([pix.min(0), pix.max(0)])
            box = np.minimum(np.maximum(raw, 0.0), hi)
            trunc = bool(np.any(np.abs(box - raw) > 1e-9))
            if trunc:
                if cls == CLASS_OBSTACLE:
                    hits = partial(_ray_hits_pillar, eye, pillar=obstacles[gt])
                else:
                    hits = partial(_ray_hits_mesh, eye, triangles=drone_triangles(scene, gt))
                box = _visible_box(rig, c, box, rot, hits)
                if box is None:
                    continue
            if min(box[2] - box[0], box[3] - box[1]) < min_side_px:
                continue
            rows.append((c, cls, gt, depth, trunc, box))
    if not rows:
        return {
            "camera": np.zeros(0, int),
            "cls": np.zeros(0, int),
            "gt": np.zeros(0, int),
            "depth": np.zeros(0),
            "truncated": np.zeros(0, bool),
            "box": np.zeros((0, 4)),
        }
    camera = np.array([r[0] for r in rows])
    box = np.array([r[5] for r in rows])
    depth = np.array([r[3] for r in rows])
    keep = np.ones(len(rows), bool)
    for a in range(len(rows)):
        ba = box[a]
        area = (ba[2] - ba[0]) * (ba[3] - ba[1])
        cover = 0.0
        for b in range(len(rows)):
            if b == a or camera[b] != camera[a] or depth[b] >= depth[a]:
                continue
            bb = box[b]
            iw = min(ba[2], bb[2]) - max(ba[0], bb[0])
            ih = min(ba[3], bb[3]) - max(ba[1], bb[1])
            cover += max(iw, 0.0) * max(ih, 0.0)
        keep[a] = cover < occlusion_drop * max(area, 1e-12)
    return {
        "camera": camera[keep],
        "cls": np.array([r[1] for r in rows])[keep],
        "gt": np.array([r[2] for r in rows])[keep],
        "depth": depth[keep],
        "truncated": np.array([r[4] for r in rows])[keep],
        "box": box[keep],
    }


def split_stitched(frame: np.ndarray, rig: CameraRig | None = None) -> np.ndarray:
    """The four camera images ``(cams, h, w, 3)`` of a stitched frame."""
    rig = rig or CameraRig()
    m = rig.model
    tiles = []
    for c in range(rig.n_cameras):
        x0, y0 = (c % 2) * m.width, (c // 2) * m.height
        tiles.append(frame[y0 : y0 + m.height, x0 : x0 + m.width])
    return np.stack(tiles)


def save_png(path: str, image: np.ndarray) -> None:
    """Write an RGB uint8 image (Pillow, which matplotlib already depends on)."""
    from PIL import Image

    Image.fromarray(np.ascontiguousarray(image)).save(path)
