"""Robustness: success and time to success as perception degrades and captors fail.

Scenario ``open`` at ``d0 = 10 m``, V-GRN with vision, the same seeds at every level (common
random numbers, see :mod:`vgswarm.experiments.runner`). One factor varies at a time, the others
stay at their defaults:

* ``miss_floor``: the detector's per-box miss probability floor
  (:class:`~vgswarm.perception.synthetic.DetectorNoise`; default 0.01; misses still rise for
  small boxes on top of it);
* ``edge_sigma_frac``: box edge noise as a fraction of the box side (default 0.03);
* ``latency_s``: sensing-to-actuation latency (scenario field; default the realism profile's,
  0.1 s under ``airsim``);
* ``failed_captors``: how many captors fail (land, stay visible) at ``FAULT_TIME_S``. This
  factor flies **6 captors** (spread 90 deg, like scenario ``faults``) at every level, so that
  three can still fill the paper's three sectors when three have failed.

The level equal to a default is run with that default itself (no override), so the three
perception factors and the latency share their nominal trials. Writes::

    DIR/robustness.csv      long format, one row per (factor, level): CSV_COLUMNS
    DIR/robustness.md       the same as tables, with settings and definitions
    DIR/robustness.png      2 x 2 panel, one per factor
    DIR/results.parquet     every trial record;  DIR/sweep.json, DIR/trials/ (resume)

Success: the paper's criterion (Fig. 8) by 10 s (``success_10s_*``) and within the episode
(``success_*``), 95 % Wilson bounds; held (the criterion held the scenario's ``success_hold_s``,
default 1 s, timed from the start of the hold) and, as ``first_success_*``, the first tick it
held; the median times to success are over successful runs.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from vgswarm.atomic import ensure_writable_dir, write_files_atomically
from vgswarm.errors import ConfigError
from vgswarm.experiments import aggregate as agg
from vgswarm.experiments.runner import (
    Backend,
    describe_backend,
    resolve_workers,
    run_recorded_sweep,
    trial_seeds,
)
from vgswarm.experiments.trial import TrialConfig, trial_key
from vgswarm.sim.scenarios import builtin_scenario

SCENARIO = "open"
D0_M = 10.0
HORIZON_S = 10.0
DEFAULT_DURATION_S = 20.0
DEFAULT_SEEDS = 5
FAULT_TIME_S = 3.0
FAULT_CAPTORS = 6
FAULT_SPREAD_DEG = 90.0


@dataclass(frozen=True)
class Factor:
    name: str
    label: str
    kind: str  # "noise" | "scenario" | "faults"
    levels: tuple[float, ...]


FACTORS: dict[str, Factor] = {
    f.name: f
    for f in (
        Factor("miss_floor", "detection miss probability (miss_floor)", "noise",
               (0.01, 0.1, 0.2, 0.4, 0.6, 0.8)),
        Factor("edge_sigma_frac", "box edge noise (fraction of side)", "noise",
               (0.03, 0.06, 0.1, 0.2, 0.3)),
        Factor("latency_s", "sensing latency (s)", "scenario", (0.0, 0.1, 0.3, 0.5, 1.0)),
        Factor("failed_captors", f"failed captors (of {FAULT_CAPTORS})", "faults",
               (0, 1, 2, 3)),
    )
}  # fmt: skip

CSV_COLUMNS: tuple[str, ...] = (
    "factor",
    "level",
    "runs",
    "success_10s_pct",
    "success_10s_lo_pct",
    "success_10s_hi_pct",
    "first_success_10s_pct",
    "first_success_10s_lo_pct",
    "first_success_10s_hi_pct",
    "median_success_time_s",
    "median_first_success_time_s",
    "success_pct",
    "success_lo_pct",
    "success_hi_pct",
    "first_success_pct",
    "first_success_lo_pct",
    "first_success_hi_pct",
    "collisions",
    "entrapment_error_m",
    "captors",
    "success_hold_s",
)
CSV_FILE = "robustness.csv"
MD_FILE = "robustness.md"
PLOT_FILE = "robustness.png"
RESULTS_FILE = "results.parquet"


@dataclass(frozen=True)
class Robustness:
    rows: list[dict[str, Any]]
    records: pa.Table
    settings: dict[str, Any]


def level_config(
    factor: Factor, level: float, duration_s: float = DEFAULT_DURATION_S
) -> TrialConfig:
    """The trial config of ``factor`` at ``level`` (module docstring)."""
    from vgswarm.perception.synthetic import DetectorNoise

    overrides: dict[str, Any] = {"d0": D0_M, "duration_s": float(duration_s)}
    noise: dict[str, float] = {}
    if factor.kind == "noise":
        if not np.isclose(level, getattr(DetectorNoise(), factor.name)):
            noise = {factor.name: float(level)}
    elif factor.kind == "scenario":
        if not np.isclose(level, getattr(builtin_scenario(SCENARIO), factor.name)):
            overrides[factor.name] = float(level)
    elif factor.kind == "faults":
        k = int(level)
        if k != level or not 0 <= k < FAULT_CAPTORS:
            raise ConfigError(
                f"failed_captors levels must be whole numbers in [0, {FAULT_CAPTORS - 1}], "
                f"got {level}"
            )
        overrides["captors"] = FAULT_CAPTORS
        overrides["start_spread_deg"] = FAULT_SPREAD_DEG
        overrides["faults"] = [
            {"captor": i, "time_s": FAULT_TIME_S, "mode": "land", "visible": True} for i in range(k)
        ]
    else:  # pragma: no cover - FACTORS is fixed
        raise ConfigError(f"unknown factor kind {factor.kind!r}")
    return TrialConfig(
        scenario=SCENARIO,
        overrides=overrides,
        controller="vgrn",
        perception="vision",
        perception_noise=noise,
    )


def plan(
    factors: Sequence[str], levels: dict[str, Sequence[float]] | None, duration_s: float
) -> list[tuple[Factor, float, TrialConfig]]:
    """Every (factor, level, config), factors in the given order."""
    out = []
    for name in factors:
        if name not in FACTORS:
            raise ConfigError(f"unknown factor {name!r}; known: {', '.join(FACTORS)}")
        factor = FACTORS[name]
        chosen = tuple((levels or {}).get(name, factor.levels))
        if not chosen:
            raise ConfigError(f"factor {name!r} needs at least one level")
        for level in chosen:
            out.append((factor, float(level), level_config(factor, float(level), duration_s)))
    return out


def summarize_level(records: pa.Table) -> dict[str, Any]:
    out: dict[str, Any] = {"runs": records.num_rows}
    for name in ("success", "first_success"):
        times = agg.column(records, f"{name}_time_s")
        for key, horizon in ((f"{name}_10s", HORIZON_S), (name, None)):
            r = agg.rate(times, horizon)
            out |= {f"{key}_pct": r["pct"], f"{key}_lo_pct": r["lo_pct"],
                    f"{key}_hi_pct": r["hi_pct"]}  # fmt: skip
        out[f"median_{name}_time_s"] = agg.median_finite(times)
    hold = agg.column(records, "success_hold_s")
    return {
        **out,
        "success_hold_s": float(hold[0]) if len(hold) and np.all(hold == hold[0]) else None,
        "collisions": int(np.nansum(agg.column(records, "collisions"))),
        "entrapment_error_m": agg.mean_finite(agg.column(records, "final_entrapment_error_m")),
    }


def levels_csv(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    """One CSV line per row of a sweep over levels: empty for None, a level as ``%g`` (or its
    name), lengths in metres to 3 decimals and other floats to 1."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        cells = []
        for c in columns:
            v = row[c]
            if v is None:
                cells.append("")
            elif c == "level":
                cells.append(v if isinstance(v, str) else f"{v:g}")
            elif isinstance(v, float):
                cells.append(f"{v:.{3 if c.endswith('_m') else 1}f}")
            else:
                cells.append(str(v))
        writer.writerow(cells)
    return buf.getvalue()


def robustness_csv(rows: Sequence[dict[str, Any]]) -> str:
    return levels_csv(rows, CSV_COLUMNS)


def duration_note(duration_s: float) -> str | None:
    """The note for episodes that end before the horizon, else None."""
    if duration_s >= HORIZON_S:
        return None
    return (
        f"Note: episodes of {duration_s:g} s end before the {HORIZON_S:g} s horizon; rates by "
        f"{HORIZON_S:g} s are lower bounds."
    )


def _ci(row: dict[str, Any], prefix: str) -> str:
    return agg.pct_ci(row[f"{prefix}_pct"], row[f"{prefix}_lo_pct"], row[f"{prefix}_hi_pct"])


def robustness_text(rows: Sequence[dict[str, Any]], settings: dict[str, Any]) -> str:
    """The table for a terminal (what ``vgswarm robustness`` prints), with its notes."""
    h = f"{HORIZON_S:g}"
    head = ["factor", "level", "runs", f"held <= {h} s %", f"first <= {h} s %", "held episode %",
            "first episode %", "median held s", "median first s", "collisions",
            "error m"]  # fmt: skip
    cells = [
        [r["factor"], f"{r['level']:g}", str(r["runs"]), _ci(r, "success_10s"),
         _ci(r, "first_success_10s"), _ci(r, "success"), _ci(r, "first_success"),
         agg.fmt(r["median_success_time_s"], 2), agg.fmt(r["median_first_success_time_s"], 2),
         str(r["collisions"]), agg.fmt(r["entrapment_error_m"], 3)]
        for r in rows
    ]  # fmt: skip
    notes = [
        f"Scenario {SCENARIO} (d0 = {D0_M:g} m), V-GRN + vision, {settings['seeds_count']} seeds "
        f"per level, episodes of {settings['duration_s']:g} s. Success: runs entrapped (ring "
        f"criterion) by {h} s and within the episode, in % (95 % Wilson interval): held = the "
        f"criterion held for {agg.hold_words(rows)} without a break, timed from the start of "
        "the hold; first = the first tick it held; median times to success; failed_captors "
        f"flies {FAULT_CAPTORS} captors; error: eq. 11 at the end.",
    ]
    note = duration_note(settings["duration_s"])
    if note:
        notes.append(note)
    return agg.text_table(head, cells) + agg.wrapped(notes)


def robustness_markdown(rows: Sequence[dict[str, Any]], settings: dict[str, Any]) -> str:
    lines = [
        "# Robustness: scenario `open`, d0 = 10 m, V-GRN + vision",
        "",
        f"![success and time to success against each factor]({PLOT_FILE})",
        "",
        f"{settings['seeds_count']} seeds per level (root seed {settings['root_seed']}, the same "
        f"seeds at every level), episodes of {settings['duration_s']:g} s. Success: the paper "
        "criterion, by 10 s and within the episode, 95 % Wilson interval; held: it held for "
        f"{agg.hold_words(rows)} without a break, timed from the start of the hold; first: the "
        "first tick it held; median times over successful runs. `failed_captors` flies "
        f"{FAULT_CAPTORS} captors (spread {FAULT_SPREAD_DEG:g}°); the first k land, still "
        f"visible, at {FAULT_TIME_S:g} s.",
        "",
        "| factor | level | runs | held <= 10 s % (95 % CI) | first <= 10 s % (95 % CI) | "
        "held within episode % (95 % CI) | first within episode % (95 % CI) | "
        "median held time (s) | median first time (s) | collisions | eq. 11 error at end (m) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| `{r['factor']}` | {r['level']:g} | {r['runs']} | {_ci(r, 'success_10s')} | "
            f"{_ci(r, 'first_success_10s')} | {_ci(r, 'success')} | {_ci(r, 'first_success')} | "
            f"{agg.fmt(r['median_success_time_s'], 2)} | "
            f"{agg.fmt(r['median_first_success_time_s'], 2)} | "
            f"{r['collisions']} | {agg.fmt(r['entrapment_error_m'], 3)} |"
        )
    note = duration_note(settings["duration_s"])
    if note:
        lines += ["", note]
    ran = describe_backend(settings["backend"], settings["workers"], settings.get("dask_address"))
    lines += [
        "",
        f"Command: `{settings['command']}`; wall time {settings['sweep_wall_s']:.0f} s "
        f"({settings['trials']} distinct trials, {settings['trials_run']} run now; trials ran "
        f"{ran}).",
        "",
    ]
    return "\n".join(lines)


def plot_robustness(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """One panel per factor: success by 10 s (Wilson bars), within the episode, median time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r["factor"] for r in rows))
    cols = 2 if len(names) > 1 else 1
    nrows = int(np.ceil(len(names) / cols))
    fig, axes = plt.subplots(nrows, cols, figsize=(5.2 * cols, 3.5 * nrows), squeeze=False)
    for ax in axes.ravel()[len(names) :]:
        ax.set_visible(False)
    for ax, name in zip(axes.ravel(), names, strict=False):
        sel = [r for r in rows if r["factor"] == name]
        x = np.array([r["level"] for r in sel])
        p = np.array([r["success_10s_pct"] for r in sel], float)
        lo = np.array([r["success_10s_lo_pct"] for r in sel], float)
        hi = np.array([r["success_10s_hi_pct"] for r in sel], float)
        ax.errorbar(x, p, yerr=[p - lo, hi - p], fmt="o-", color="#2e86de", capsize=3,
                    label="held success <= 10 s")  # fmt: skip
        first = np.array([r["first_success_10s_pct"] for r in sel], float)
        ax.plot(x, first, "o", color="#2e86de", ms=7, mfc="none", alpha=0.6, zorder=2,
                label="first success <= 10 s")  # fmt: skip
        anytime = np.array([r["success_pct"] for r in sel], float)
        ax.plot(x, anytime, "s--", color="#27ae60", ms=6, mfc="none", zorder=3,
                label="held within episode")  # fmt: skip
        ax.set_ylim(-5, 105)
        ax.set_xlabel(FACTORS[name].label if name in FACTORS else name)
        ax.set_ylabel("runs entrapped (%)")
        ax.grid(alpha=0.3)
        tx = ax.twinx()
        med = np.array(
            [np.nan if r["median_success_time_s"] is None else r["median_success_time_s"]
             for r in sel], float,
        )  # fmt: skip
        tx.plot(x, med, "^:", color="#e67e22", label="median held time")
        tx.set_ylabel("median time to success (s)", color="#e67e22")
        finite = med[np.isfinite(med)]
        tx.set_ylim(0, max(12.0, float(finite.max()) * 1.15 if len(finite) else 12.0))
        handles = ax.get_legend_handles_labels()
        extra = tx.get_legend_handles_labels()
        ax.legend(handles[0] + extra[0], handles[1] + extra[1], fontsize=7, loc="best")
    fig.suptitle("Robustness, scenario open (d0 = 10 m), V-GRN + vision", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=90)
    plt.close(fig)


def run_robustness(
    out_dir: Path,
    *,
    seeds: int = DEFAULT_SEEDS,
    root_seed: int = 0,
    factors: Sequence[str] | None = None,
    levels: dict[str, Sequence[float]] | None = None,
    duration_s: float = DEFAULT_DURATION_S,
    backend: Backend = "processes",
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
    command: str | None = None,
) -> Robustness:
    """Run (or resume) the robustness sweep into ``out_dir``; write CSV, Markdown and plot."""
    if seeds < 1:
        raise ConfigError(f"seeds must be at least 1, got {seeds}")
    if not (np.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"duration must be positive, got {duration_s}")
    names = list(factors) if factors else list(FACTORS)
    if len(set(names)) != len(names):
        raise ConfigError(f"factors must be distinct, got {names}")
    planned = plan(names, levels, duration_s)
    workers = resolve_workers(workers)
    out_dir = ensure_writable_dir(Path(out_dir))
    seed_list = trial_seeds(root_seed, seeds)
    settings: dict[str, Any] = {
        "experiment": "robustness",
        "scenario": SCENARIO,
        "d0_m": D0_M,
        "root_seed": root_seed,
        "seeds_count": seeds,
        "duration_s": float(duration_s),
        "factors": {n: [lv for f, lv, _ in planned if f.name == n] for n in names},
        "command": command or f"vgswarm robustness --out {out_dir} --seeds {seeds}",
    }
    configs = [c for _, _, c in planned]
    records = run_recorded_sweep(
        configs,
        seed_list,
        out_dir,
        settings,
        backend=backend,
        workers=workers,
        dask_address=dask_address,
        progress=progress,
    )
    settings.update(
        backend=backend,
        workers=workers,
        dask_address=dask_address,
    )
    rows = []
    for factor, level, config in planned:
        spec = config.resolve()
        group = agg.select(records, [trial_key(config, s, spec) for s in seed_list])
        row = {"factor": factor.name, "level": level, **summarize_level(group),
               "captors": spec.captors}  # fmt: skip
        rows.append({c: row[c] for c in CSV_COLUMNS})
    write_files_atomically(
        out_dir,
        {
            CSV_FILE: lambda p: p.write_text(robustness_csv(rows), encoding="utf-8"),
            MD_FILE: lambda p: p.write_text(robustness_markdown(rows, settings), encoding="utf-8"),
            PLOT_FILE: lambda p: plot_robustness(rows, p),
            RESULTS_FILE: lambda p: pq.write_table(records, p),
        },
    )
    return Robustness(rows=rows, records=records, settings=settings)
