"""Would a compiled field kernel pay? NumPy's neighbour sums against a Numba loop.

    pip install numba && python benchmarks/compiled_kernel.py

The controller's largest arithmetic cost at scale is two neighbour kernels (spreading and
hazard) of 16 neighbours at a drone's 900 motion samples. This times
:func:`vgswarm.grn.field.sum_prepared_many` against the same sums written as one compiled
loop over (drone, sample, neighbour) that shares the logarithm between the kernels and builds
no temporaries, and prints one JSON line per figure like ``benchmarks/run.py``. Numba is not a
dependency of vgswarm; this script only measures whether it would be worth one.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from vgswarm.grn import field  # noqa: E402

try:
    import numba
except ImportError:
    sys.exit("this benchmark needs numba: pip install numba")


_TAB, _DTAB = field._TAB, field._DTAB
_S_LO, _H_TAB, _U_MAX = field._S_LO, field._H_TAB, field._U_MAX


@numba.njit(cache=False)
def _two_kernel_sums(pts, xy, rad2, w1, length1, w2, length2, out1, out2):
    c1 = (_S_LO + np.log(length1)) / _H_TAB
    c2 = (_S_LO + np.log(length2)) / _H_TAB
    half = 0.5 / _H_TAB
    for b in range(xy.shape[0]):
        for p in range(pts.shape[0]):
            px, py = pts[p, 0], pts[p, 1]
            acc1 = 0.0
            acc2 = 0.0
            for k in range(xy.shape[1]):
                dx = px - xy[b, k, 0]
                dy = py - xy[b, k, 1]
                r2 = max(dx * dx + dy * dy, rad2[b, k])
                s = np.log(r2) * half
                u = min(s - c1, _U_MAX)
                i = int(u)
                acc1 += (_TAB[i] + (u - i) * _DTAB[i]) * w1[b, k]
                u = min(s - c2, _U_MAX)
                i = int(u)
                acc2 += (_TAB[i] + (u - i) * _DTAB[i]) * w2[b, k]
            out1[b, p] = acc1
            out2[b, p] = acc2


def _best_of(fn, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    rng = np.random.default_rng(0)
    drones, samples, neighbours = 100, 900, 16
    pts = rng.normal(0.0, 1.0, (samples, 2))
    src = rng.normal(0.0, 5.0, (drones, neighbours, 2))
    mask = rng.random((drones, neighbours)) < 0.9
    spread, hazard = field.prepare_lengths(src, mask, [4.0, 0.5], 0.2)
    out1, out2 = np.empty((drones, samples)), np.empty((drones, samples))

    def compiled() -> None:
        _two_kernel_sums(pts, spread.xy, spread.rad2, spread.weight, spread.length,
                         hazard.weight, hazard.length, out1, out2)  # fmt: skip

    def vectorised() -> None:
        field.sum_prepared_many(pts, [spread, hazard])

    compiled()  # compile outside the timing
    ref = field.sum_prepared_many(pts, [spread, hazard])
    err = max(float(np.abs(out1 - ref[0]).max()), float(np.abs(out2 - ref[1]).max()))
    pairs = drones * samples * neighbours * 2
    t_np, t_nb = _best_of(vectorised, 7), _best_of(compiled, 7)
    load = os.getloadavg()[0]
    for name, value, unit in (
        ("kernel_ns_numpy", t_np / pairs * 1e9, "ns per kernel value"),
        ("kernel_ns_numba", t_nb / pairs * 1e9, "ns per kernel value"),
        ("kernel_speedup_numba", t_np / t_nb, "x"),
    ):
        print(json.dumps({"name": name, "value": round(value, 3), "unit": unit,
                          "max_abs_diff": err, "numba": numba.__version__,
                          "load_avg_1min": round(load, 2)}))  # fmt: skip


if __name__ == "__main__":
    main()
