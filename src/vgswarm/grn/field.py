"""Concentration fields of the V-GRN upper layer (paper II.D, eq. 5-9).

Each sensed object is a source of a protein that diffuses and decays (eq. 5-7)::

    dT/dt = l^2 lap(T) + gamma - T

With the diffusion length ``l`` in metres this is the paper's equation in physical units. Its
steady state for a uniform disc source of radius ``a`` is, outside the disc, exactly proportional
to the screened-Poisson Green's function ``K0(r / l)`` (K0: modified Bessel function of the second
kind). We normalise every source so that its concentration is 1 on its rim and use 1 inside it::

    c(r) = K0(max(r, a) / l) / K0(a / l)        in (0, 1]

which keeps ``1 - T^2`` in [0, 1] for a single target and gives the threshold ``theta`` of eq. 9 a
meaning. The fused protein M is eq. 8 at steady state (dM/dt = 0)::

    M = sig(1 - T^2) + sig(O^2) + sig(N^2),   T, O, N: sums over targets, obstacles, neighbours

M is low at the target, rises outward and is raised locally by obstacles and neighbours.

Everything here is pure, two-dimensional and vectorised. Coordinates are metres in any frame the
caller likes (usually a drone's body frame); position arrays may carry a third (z) column, which
is ignored. Every array argument may carry leading batch axes (one row per drone); they broadcast
against each other.

:func:`solve_grid_steady_state` is the reference: it integrates eq. 5-8 in time on a grid and is
what the closed form is tested and benchmarked against.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.fft
import scipy.special

__all__ = [
    "FieldParams",
    "FieldSample",
    "GridSolution",
    "PreparedSources",
    "concentration",
    "evaluate_field",
    "fuse",
    "k0_fast",
    "prepare_sources",
    "sig",
    "solve_grid_steady_state",
    "source_sum",
    "sum_prepared",
]


def require_positive(params: object, *names: str) -> None:
    """Raise ValueError naming the first of ``names`` on ``params`` that is not finite and > 0."""
    for name in names:
        value = getattr(params, name)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(
                f"{type(params).__name__}.{name} must be a finite number > 0, got {value!r}"
            )


@dataclass(frozen=True)
class FieldParams:
    """Parameters of the concentration fields (lengths in metres).

    The defaults are chosen so that the target field still varies well beyond the safe distance
    (long ``target_length_m``) while obstacles and neighbours act within a couple of metres, which
    is what lets the pattern bend into an ellipse in a lane and a droplet in a cone.
    """

    target_length_m: float = 20.0
    obstacle_length_m: float = 1.4
    neighbour_length_m: float = 0.6
    target_radius_m: float = 0.45
    neighbour_radius_m: float = 0.2
    theta: float = 0.5
    k: float = 4.0

    def __post_init__(self) -> None:
        require_positive(
            self,
            "target_length_m",
            "obstacle_length_m",
            "neighbour_length_m",
            "target_radius_m",
            "neighbour_radius_m",
            "k",
        )
        if not np.isfinite(self.theta):
            raise ValueError(f"FieldParams.theta must be finite, got {self.theta!r}")


@dataclass(frozen=True)
class FieldSample:
    """Fields sampled at points: the fused M and the summed T, O, N, each of shape ``(..., P)``."""

    M: np.ndarray
    T: np.ndarray
    O: np.ndarray  # noqa: E741 - the paper's name for the obstacle protein
    N: np.ndarray


# --- fast K0 ------------------------------------------------------------------------------------
# scipy's k0 costs ~30 ns per value, which dominates the controller's hot path. K0 is smooth in
# s = ln(x) (linear near 0, where K0 ~ -ln x), so a uniform table in s with linear interpolation
# is accurate to ~1e-7 absolute and roughly twice as fast. Beyond the table K0 < 1e-40: use 0.
K0_S_LO = np.log(1e-6)
K0_S_HI = np.log(100.0)
K0_N_TAB = 8192
K0_STEP = (K0_S_HI - K0_S_LO) / (K0_N_TAB - 1)
K0_TAB = scipy.special.k0(np.exp(np.linspace(K0_S_LO, K0_S_HI, K0_N_TAB)))
K0_TAB[-1] = 0.0
K0_DTAB = np.append(np.diff(K0_TAB), 0.0)
K0_U_MAX = float(K0_N_TAB - 1)


def _k0_of_log(s: np.ndarray) -> np.ndarray:
    """K0(exp(s)) from the table; requires s >= ln(1e-6) (checked by the callers)."""
    return _lookup((s - K0_S_LO) * (1.0 / K0_STEP))


def _lookup(u: np.ndarray) -> np.ndarray:
    """Linear interpolation in the table at fractional indices ``u`` (overwritten)."""
    np.minimum(u, K0_U_MAX, out=u)
    i = u.astype(np.intp)
    u -= i
    # mode="clip" keeps a NaN point from raising; its NaN weight still propagates to the result
    u *= np.take(K0_DTAB, i, mode="clip")
    u += np.take(K0_TAB, i, mode="clip")
    return u


def k0_fast(x: np.ndarray | float) -> np.ndarray:
    """Table approximation of K0(x) for x >= 1e-6 (absolute error < 1e-6); exact below."""
    x = np.asarray(x, dtype=float)
    with np.errstate(divide="ignore"):
        s = np.log(x)
    small = s < K0_S_LO
    out = _k0_of_log(np.where(small, K0_S_LO, s))
    if np.any(small):
        out = np.where(small, scipy.special.k0(x), out)
    return out


# --- kernels ------------------------------------------------------------------------------------
def concentration(r: np.ndarray | float, length: float, radius: np.ndarray | float) -> np.ndarray:
    """Normalised steady-state concentration of one source at distance ``r``.

    ``K0(max(r, radius) / length) / K0(radius / length)``: 1 at and inside the source radius,
    decreasing outward, 0 (not NaN) far away. Uses scipy's exact K0; broadcasts.
    """
    r = np.asarray(r, dtype=float)
    radius = np.asarray(radius, dtype=float)
    return scipy.special.k0(np.maximum(r, radius) / length) / scipy.special.k0(radius / length)


@dataclass(frozen=True)
class PreparedSources:
    """Sources of one kind made ready for repeated evaluation (see :func:`prepare_sources`).

    ``xy (..., K, 2)`` with masked rows zeroed, ``rad2 (..., K)`` squared source radii and
    ``weight (..., K)`` = 1 / K0(radius / length), 0 for masked sources.
    """

    xy: np.ndarray
    rad2: np.ndarray
    weight: np.ndarray
    length: float
    exact: bool

    def rows(self, index: np.ndarray) -> PreparedSources:
        """The sources of batch rows ``index`` (fancy indexing on the leading axis)."""
        return PreparedSources(
            self.xy[index], self.rad2[index], self.weight[index], self.length, self.exact
        )


def prepare_sources(
    sources: np.ndarray, mask: np.ndarray | None, length: float, radius: np.ndarray | float
) -> PreparedSources:
    """Validate and precompute what :func:`source_sum` needs, for reuse over many point sets."""
    sources = np.asarray(sources, dtype=float)[..., :2]
    radius = np.asarray(radius, dtype=float)
    if mask is None:
        mask = np.ones(sources.shape[:-1], dtype=bool)
    mask = np.asarray(mask, dtype=bool)
    shape = np.broadcast_shapes(radius.shape, mask.shape, sources.shape[:-1])
    # broadcast only what needs it: this runs several times per control tick
    if mask.shape != shape:
        mask = np.broadcast_to(mask, shape)
    if sources.shape[:-1] != shape:
        sources = np.broadcast_to(sources, (*shape, 2))
    # masked rows may hold garbage (NaN, inf); zero them so no warning or NaN leaks through
    xy = np.where(mask[..., None], sources, 0.0)
    if radius.ndim == 0:
        # one radius for all (targets, neighbours): one K0, not one per source
        r, any_valid = float(radius), bool(mask.any())
        if any_valid and r <= 0:
            raise ValueError("source radii must be > 0")
        rad2 = np.where(mask, r * r, 1.0)
        weight = (
            np.where(mask, 1.0 / float(scipy.special.k0(r / length)), 0.0)
            if any_valid
            else (np.zeros(shape))
        )
        smallest = (r if any_valid else 1.0) if mask.all() else min(r if any_valid else 1.0, 1.0)
        exact = bool(mask.size) and smallest / length < 1e-6
        return PreparedSources(xy, rad2, weight, float(length), exact)
    radius = np.where(mask, np.broadcast_to(radius, shape), 1.0)
    if np.any(radius <= 0):
        raise ValueError("source radii must be > 0")
    weight = np.where(mask, 1.0 / scipy.special.k0(radius / length), 0.0)
    # the K0 table starts at 1e-6; tinier sources take scipy's exact (slower) path
    exact = bool(radius.size) and float(np.min(radius)) / length < 1e-6
    return PreparedSources(xy, radius * radius, weight, float(length), exact)


# Work in blocks of about this many (point, source) pairs: the ~15 temporaries of a block then
# stay in cache and are recycled by the allocator, which measured 2-3x faster than whole arrays.
_BLOCK = 8192


def _sum_block(points: np.ndarray, src: PreparedSources) -> np.ndarray:
    """:func:`sum_prepared` on one block."""
    dx = points[..., :, None, 0] - src.xy[..., None, :, 0]
    dy = points[..., :, None, 1] - src.xy[..., None, :, 1]
    r2 = np.multiply(dx, dx, out=dx)
    r2 += np.multiply(dy, dy, out=dy)
    np.maximum(r2, src.rad2[..., None, :], out=r2)
    if src.exact:
        k0 = scipy.special.k0(np.sqrt(r2) / src.length)
    else:
        k0 = k0_of_log_r2(np.log(r2), src.length)
    # matmul sums over K in one BLAS pass instead of a temporary (..., P, K) product
    return np.matmul(k0, src.weight[..., :, None])[..., 0]


def k0_of_log_r2(log_r2: np.ndarray, length: float) -> np.ndarray:
    """K0(sqrt(r2) / length) from ln(r2) (``log_r2`` is left intact)."""
    u = log_r2 * (0.5 / K0_STEP)
    u -= (K0_S_LO + np.log(length)) / K0_STEP
    return _lookup(u)


def sum_prepared(points: np.ndarray, src: PreparedSources) -> np.ndarray:
    """:func:`source_sum` for prepared sources: ``points (..., P, 2)`` -> ``(..., P)``."""
    points = np.asarray(points, dtype=float)[..., :2]
    P, K = points.shape[-2], src.xy.shape[-2]
    batch = np.broadcast_shapes(points.shape[:-2], src.xy.shape[:-2])
    nb = math.prod(batch)
    if nb * P * K <= 2 * _BLOCK:
        return _sum_block(points, src)
    pts = np.broadcast_to(points, (*batch, P, 2)).reshape(nb, P, 2)
    flat = PreparedSources(
        np.broadcast_to(src.xy, (*batch, K, 2)).reshape(nb, K, 2),
        np.broadcast_to(src.rad2, (*batch, K)).reshape(nb, K),
        np.broadcast_to(src.weight, (*batch, K)).reshape(nb, K),
        src.length,
        src.exact,
    )
    out = np.empty((nb, P))
    if P * K >= _BLOCK:
        step = max(_BLOCK // max(K, 1), 1)
        for b in range(nb):
            for p0 in range(0, P, step):
                sl = slice(p0, p0 + step)
                out[b, sl] = _sum_block(pts[b, sl], flat.rows(b))
    else:
        step = max(_BLOCK // (P * K), 1)
        for b0 in range(0, nb, step):
            sl = slice(b0, b0 + step)
            out[sl] = _sum_block(pts[sl], flat.rows(sl))
    return out.reshape(*batch, P)


def source_sum(
    points: np.ndarray,
    sources: np.ndarray,
    mask: np.ndarray | None,
    length: float,
    radius: np.ndarray | float,
) -> np.ndarray:
    """Sum of :func:`concentration` over the unmasked sources at each point.

    Shapes: ``points (..., P, 2)``, ``sources (..., K, 2)``, ``mask (..., K)`` bool (None: all
    valid), ``radius`` scalar or ``(..., K)``; returns ``(..., P)``. Masked sources contribute
    exactly 0 whatever their coordinates; ``K`` may be 0. K0 comes from a table (absolute
    error < 1e-6, see :func:`k0_fast`).
    """
    points = np.asarray(points, dtype=float)[..., :2]
    return sum_prepared(points, prepare_sources(sources, mask, length, radius))


def sig(x: np.ndarray | float, theta: float, k: float) -> np.ndarray:
    """Sigmoid of eq. 9, ``1 / (1 + exp(-k (x - theta)))``, overflow-free."""
    return scipy.special.expit(k * (np.asarray(x, dtype=float) - theta))


def fuse(T: np.ndarray, O: np.ndarray, N: np.ndarray, params: FieldParams) -> np.ndarray:  # noqa: E741
    """Eq. 8 at steady state: ``M = sig(1 - T^2) + sig(O^2) + sig(N^2)``."""
    th, k = params.theta, params.k
    return sig(1.0 - np.square(T), th, k) + sig(np.square(O), th, k) + sig(np.square(N), th, k)


def evaluate_field(
    points: np.ndarray,
    targets: np.ndarray,
    target_mask: np.ndarray | None,
    obstacles: np.ndarray | None,
    obstacle_radius: np.ndarray | float | None,
    obstacle_mask: np.ndarray | None,
    neighbours: np.ndarray | None,
    neighbour_mask: np.ndarray | None,
    params: FieldParams,
    *,
    include_neighbours: bool = True,
) -> FieldSample:
    """Sample T, O, N and the fused M at ``points (..., P, 2)``.

    Sources are ``(..., K, 2|3)`` arrays with ``(..., K)`` masks (None: all valid). Obstacles use
    their own ``obstacle_radius`` (scalar or ``(..., Ko)``) as source radius. ``None`` for
    obstacles or neighbours means there are none. With ``include_neighbours=False`` N is zero
    (its constant ``sig(0)`` term stays in M).
    """
    points = np.asarray(points, dtype=float)
    T = source_sum(points, targets, target_mask, params.target_length_m, params.target_radius_m)
    if obstacles is None:
        O = np.zeros_like(T)  # noqa: E741
    else:
        if obstacle_radius is None:
            raise ValueError("obstacles need obstacle_radius (scalar or one per obstacle)")
        O = source_sum(  # noqa: E741
            points, obstacles, obstacle_mask, params.obstacle_length_m, obstacle_radius
        )
    if include_neighbours and neighbours is not None:
        N = source_sum(
            points, neighbours, neighbour_mask, params.neighbour_length_m, params.neighbour_radius_m
        )
    else:
        N = np.zeros_like(T)
    T, O, N = np.broadcast_arrays(T, O, N)  # noqa: E741
    return FieldSample(M=fuse(T, O, N, params), T=T, O=O, N=N)


# --- grid reference (eq. 5-8 integrated in time) --------------------------------------------------
@dataclass(frozen=True)
class GridSolution:
    """Steady fields on a cell-centred grid; arrays are ``(ny, nx)``, row ``j`` is ``y[j]``.

    ``steps`` time steps of size ``dt`` were taken; ``converged`` tells whether the largest change
    of any field in the last step fell below the tolerance.
    """

    x: np.ndarray
    y: np.ndarray
    T: np.ndarray
    O: np.ndarray  # noqa: E741
    N: np.ndarray
    M: np.ndarray
    steps: int
    dt: float
    converged: bool

    def points(self) -> np.ndarray:
        """Cell centres as an ``(ny, nx, 2)`` array of (x, y)."""
        xx, yy = np.meshgrid(self.x, self.y)
        return np.stack([xx, yy], axis=-1)


def _disc_value_at_rim(radius: float, length: float) -> float:
    """Exact steady value on the rim of a unit-strength disc source: x I1(x) K0(x), x = a / l.

    Dividing a source by this makes the continuum solution equal K0(r/l) / K0(a/l) outside
    the disc, so only the spatial shape, not the scale, is left to the time integration.
    """
    x = radius / length
    return float(x * scipy.special.i1(x) * scipy.special.k0(x))


def _rasterise_discs(
    x: np.ndarray,
    y: np.ndarray,
    discs: np.ndarray,
    length: float,
    supersample: int,
) -> np.ndarray:
    """Source term gamma: area coverage of each disc (supersampled), scaled to a unit rim."""
    dx, dy = x[1] - x[0], y[1] - y[0]
    gamma = np.zeros((y.size, x.size))
    offs = (np.arange(supersample) + 0.5) / supersample - 0.5
    for cx, cy, a in discs:
        # only the cells in the disc's bounding box can be covered
        i0 = max(int(np.floor((cx - a - x[0]) / dx)), 0)
        i1 = min(int(np.ceil((cx + a - x[0]) / dx)) + 1, x.size)
        j0 = max(int(np.floor((cy - a - y[0]) / dy)), 0)
        j1 = min(int(np.ceil((cy + a - y[0]) / dy)) + 1, y.size)
        if i0 >= i1 or j0 >= j1:
            continue
        sx = (x[i0:i1, None] + offs[None, :] * dx).ravel()
        sy = (y[j0:j1, None] + offs[None, :] * dy).ravel()
        inside = (sx[None, :] - cx) ** 2 + (sy[:, None] - cy) ** 2 <= a * a
        cover = inside.reshape(j1 - j0, supersample, i1 - i0, supersample).mean(axis=(1, 3))
        gamma[j0:j1, i0:i1] += cover / _disc_value_at_rim(a, length)
    return gamma


def _as_discs(sources: np.ndarray | Sequence | None, default_radius: float | None, kind: str):
    if sources is None:
        return np.zeros((0, 3))
    arr = np.asarray(sources, dtype=float)
    if arr.size == 0:
        return np.zeros((0, 3))
    arr = np.atleast_2d(arr)
    if arr.ndim != 2 or arr.shape[1] not in (2, 3):
        raise ValueError(f"{kind} must be a sequence of (x, y) or (x, y, radius), got {arr.shape}")
    if arr.shape[1] == 2:
        if default_radius is None:
            raise ValueError(f"{kind} need a radius: pass rows (x, y, radius)")
        arr = np.column_stack([arr, np.full(len(arr), default_radius)])
    if np.any(arr[:, 2] <= 0):
        raise ValueError(f"{kind} radii must be > 0")
    return arr


def solve_grid_steady_state(
    targets: np.ndarray | Sequence | None = None,
    obstacles: np.ndarray | Sequence | None = None,
    neighbours: np.ndarray | Sequence | None = None,
    params: FieldParams | None = None,
    *,
    extent: float | tuple[float, float, float, float] = 30.0,
    resolution_m: float = 0.1,
    dt: float = 4.0,
    tol: float = 1e-7,
    max_steps: int = 2000,
    supersample: int = 8,
) -> GridSolution:
    """Integrate eq. 5-8 in time on a uniform grid until the fields stop changing.

    Sources are rows ``(x, y)`` or ``(x, y, radius)`` (targets and neighbours default to the
    radii in ``params``; obstacles need theirs). Each is a uniform disc source gamma of its radius,
    scaled so that a lone source would be 1 on its rim (sums therefore compare directly with
    :func:`source_sum`). ``extent`` is a half-width around the origin or ``(xmin, xmax, ymin,
    ymax)``; the walls are zero-flux, so keep them several diffusion lengths from where the
    result is used.

    Time stepping is backward Euler for ``dT/dt = l^2 lap(T) + gamma - T`` with the 5-point
    Laplacian; the zero-flux 5-point Laplacian is diagonal in the DCT-II basis, so each implicit
    step is two fast transforms and is stable for any ``dt`` (an explicit step would need
    ``dt < dx^2 / (4 l^2)``, i.e. ~1e5 steps for the target field). M follows eq. 8,
    ``dM/dt = -M + sig(...)``, also backward Euler, from M = T = O = N = 0 at t = 0. The fixed
    point does not depend on ``dt``; a larger ``dt`` only gets there in fewer steps.
    """
    params = FieldParams() if params is None else params
    if resolution_m <= 0 or dt <= 0 or tol <= 0:
        raise ValueError("resolution_m, dt and tol must be > 0")
    if np.ndim(extent) == 0:
        half = float(extent)  # type: ignore[arg-type]
        xmin, xmax, ymin, ymax = -half, half, -half, half
    else:
        xmin, xmax, ymin, ymax = (float(v) for v in extent)  # type: ignore[union-attr]
    nx = round((xmax - xmin) / resolution_m)
    ny = round((ymax - ymin) / resolution_m)
    if nx < 3 or ny < 3:
        raise ValueError("the grid needs at least 3 cells per axis: enlarge extent or refine")
    h = resolution_m
    x = xmin + (np.arange(nx) + 0.5) * h
    y = ymin + (np.arange(ny) + 0.5) * h

    kinds = [
        (_as_discs(targets, params.target_radius_m, "targets"), params.target_length_m),
        (_as_discs(obstacles, None, "obstacles"), params.obstacle_length_m),
        (_as_discs(neighbours, params.neighbour_radius_m, "neighbours"), params.neighbour_length_m),
    ]
    lam_x = (2.0 - 2.0 * np.cos(np.pi * np.arange(nx) / nx)) / h**2
    lam_y = (2.0 - 2.0 * np.cos(np.pi * np.arange(ny) / ny)) / h**2
    lam = lam_y[:, None] + lam_x[None, :]
    gammas = [_rasterise_discs(x, y, discs, length, supersample) for discs, length in kinds]
    gains = [1.0 / (1.0 + dt * (1.0 + length**2 * lam)) for _, length in kinds]
    gamma_hat = [scipy.fft.dctn(g, type=2, norm="ortho") for g in gammas]

    fields = [np.zeros((ny, nx)) for _ in kinds]
    hats = [np.zeros((ny, nx)) for _ in kinds]
    M = np.zeros((ny, nx))
    converged = False
    steps = 0
    for steps in range(1, max_steps + 1):  # noqa: B007 - steps is reported
        change = 0.0
        for idx, (disc_rows, _) in enumerate(kinds):
            if not len(disc_rows):
                continue
            # (1 + dt) U' - dt l^2 lap U' = U + dt gamma, solved mode by mode
            hats[idx] = (hats[idx] + dt * gamma_hat[idx]) * gains[idx]
            new = scipy.fft.idctn(hats[idx], type=2, norm="ortho")
            change = max(change, float(np.max(np.abs(new - fields[idx]))))
            fields[idx] = new
        M_new = (M + dt * fuse(*fields, params)) / (1.0 + dt)
        change = max(change, float(np.max(np.abs(M_new - M))))
        M = M_new
        if change < tol:
            converged = True
            break
    T, O, N = fields  # noqa: E741
    return GridSolution(x=x, y=y, T=T, O=O, N=N, M=M, steps=steps, dt=dt, converged=converged)
