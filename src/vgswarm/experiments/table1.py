"""Paper Table 1: success rate at 6 / 10 / 14 s and average speed against the initial distance.

Scenario ``open`` (4 captors start behind a static target at average distance ``d0``), one row
per ``d0``, ``runs`` seeds per row (the same seeds in every row; see
:mod:`vgswarm.experiments.runner`). Episodes last 15 s instead of the scenario's 20 s: only
success by 6, 10 and 14 s is reported, and nothing after 15 s can change it.

Columns of ``table1.csv`` (definitions; thresholds in :mod:`vgswarm.metrics`):

* ``success_{6,10,14}s_pct``: percentage of runs whose paper-criterion held success time (Fig. 8:
  each fixed 120 deg sector holds a captor stopped on the 3 m ring, without a break for the
  scenario's ``success_hold_s``, default 1 s, timed from the start of the hold) is at most
  6 / 10 / 14 s; ``first_success_{6,10,14}s_pct``: the same with the first tick the criterion
  holds at all; ``*_lo_pct`` / ``*_hi_pct``: 95 % Wilson score interval of each;
* ``avg_speed_mps``: mean over runs of each run's mean captor speed from first detection to
  success (to the end if it never succeeds); runs that never detect the target are left out;
* ``entrapment_error_m``: mean over runs of paper eq. 11 (mean |distance to target - 3 m| over
  the captors that have not failed) at the end of the episode, i.e. the residual error once the
  formation has settled; ``entrapment_error_at_success_m`` is the same at each run's held
  success tick (over successful runs only);
* then the median held and first success times, the rate with the rotation-invariant max-gap
  criterion (held) by 10 s with its Wilson bounds, captor collisions summed over runs, the
  smallest captor-to-target distance seen, and the hold (``success_hold_s``).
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

import vgswarm.experiments.aggregate as agg
from vgswarm import metrics
from vgswarm.atomic import write_files_atomically
from vgswarm.errors import ConfigError
from vgswarm.experiments.runner import Backend, run_sweep, trial_seeds
from vgswarm.experiments.trial import TrialConfig

HORIZONS_S: tuple[int, ...] = (6, 10, 14)
DEFAULT_DISTANCES: tuple[float, ...] = (6.0, 10.0, 14.0)
DEFAULT_DURATION_S = 15.0
SCENARIO = "open"

# Paper Table 1 (AirSim, vision): d0 -> (success % at 6, 10, 14 s; average speed m/s)
PAPER_TABLE1: dict[float, tuple[tuple[float, float, float], float]] = {
    6.0: ((0.0, 93.0, 100.0), 0.76),
    10.0: ((80.0, 100.0, 100.0), 2.01),
    14.0: ((73.0, 100.0, 100.0), 2.53),
}

# held success (the headline) and first success, each with its Wilson bounds
CRITERIA: tuple[str, ...] = ("success", "first_success")
LEADING_COLUMNS: tuple[str, ...] = (
    "d0_m",
    "runs",
    *(f"{c}_{h}s_pct" for h in HORIZONS_S for c in CRITERIA),
    "avg_speed_mps",
    "entrapment_error_m",
)
BOUND_COLUMNS: tuple[str, ...] = tuple(
    f"{c}_{h}s_{side}_pct" for c in CRITERIA for h in HORIZONS_S for side in ("lo", "hi")
)
EXTRA_COLUMNS: tuple[str, ...] = (
    "entrapment_error_at_success_m",
    "median_success_time_s",
    "median_first_success_time_s",
    "success_max_gap_10s_pct",
    "success_max_gap_10s_lo_pct",
    "success_max_gap_10s_hi_pct",
    "collisions",
    "min_target_distance_m",
    "success_hold_s",
)
COLUMNS: tuple[str, ...] = LEADING_COLUMNS + BOUND_COLUMNS + EXTRA_COLUMNS

CSV_FILE = "table1.csv"
MD_FILE = "table1.md"
PLOT_FILE = "table1_success.png"


@dataclass(frozen=True)
class Table1:
    """The measured table: one dict per ``d0`` with :data:`COLUMNS`, plus the sweep records."""

    rows: list[dict[str, Any]]
    records: pa.Table
    settings: dict[str, Any]


def table1_configs(
    distances: Sequence[float],
    controller: str,
    perception: str,
    duration_s: float = DEFAULT_DURATION_S,
    realism: str | None = None,
) -> list[TrialConfig]:
    """One trial config per initial distance (scenario ``open``, ``d0`` and duration set; the
    realism profile too when one is given, else the scenario's default)."""
    extra = {} if realism is None else {"realism": realism}
    return [
        TrialConfig(
            scenario=SCENARIO,
            overrides={"d0": float(d), "duration_s": float(duration_s), **extra},
            controller=controller,
            perception=perception,
        )
        for d in distances
    ]


def _mean(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(values.mean()) if len(values) else None


def _column(records: pa.Table, name: str) -> np.ndarray:
    """A numeric column as float with nulls as NaN."""
    return np.array(
        [np.nan if v is None else v for v in records.column(name).to_pylist()], dtype=float
    )


def summarize_rows(records: pa.Table, distances: Sequence[float]) -> list[dict[str, Any]]:
    """Aggregate trial records into one row per ``d0`` (module docstring for definitions)."""
    d0 = _column(records, "d0_m")
    rows = []
    for d in distances:
        sel = np.isclose(d0, float(d))
        n = int(sel.sum())
        succ = _column(records, "success_time_s")[sel]
        first = _column(records, "first_success_time_s")[sel]
        gap = _column(records, "success_time_max_gap_s")[sel]
        row: dict[str, Any] = {"d0_m": float(d), "runs": n}
        for name, times, horizons in (("success", succ, HORIZONS_S),
                                      ("first_success", first, HORIZONS_S),
                                      ("success_max_gap", gap, (10,))):  # fmt: skip
            for h in horizons:
                k = int(metrics.success_within(times, h).sum())
                lo, hi = metrics.wilson_interval(k, n)
                row[f"{name}_{h}s_pct"] = 100.0 * k / n if n else None
                row[f"{name}_{h}s_lo_pct"] = 100.0 * float(lo) if n else None
                row[f"{name}_{h}s_hi_pct"] = 100.0 * float(hi) if n else None
        row["avg_speed_mps"] = _mean(_column(records, "avg_speed_mps")[sel])
        row["entrapment_error_m"] = _mean(_column(records, "final_entrapment_error_m")[sel])
        row["entrapment_error_at_success_m"] = _mean(
            _column(records, "entrapment_error_at_success_m")[sel]
        )
        row["median_success_time_s"] = agg.median_finite(succ)
        row["median_first_success_time_s"] = agg.median_finite(first)
        hold = _column(records, "success_hold_s")[sel]
        row["success_hold_s"] = float(hold[0]) if n and np.all(hold == hold[0]) else None
        row["collisions"] = int(_column(records, "collisions")[sel].sum())
        dmin = _column(records, "min_target_distance_m")[sel]
        row["min_target_distance_m"] = float(np.nanmin(dmin)) if np.isfinite(dmin).any() else None
        rows.append({c: row[c] for c in COLUMNS})
    return rows


_DECIMALS = {"avg_speed_mps": 3, "median_success_time_s": 2, "median_first_success_time_s": 2,
             "success_hold_s": 2}  # fmt: skip


def _fmt(name: str, value: Any) -> str:
    if value is None:
        return ""
    if name in ("runs", "collisions"):
        return str(int(value))
    if name == "d0_m":
        return f"{value:g}"
    return f"{value:.{_DECIMALS.get(name, 3 if name.endswith('_m') else 1)}f}"


def table1_csv(rows: Sequence[dict[str, Any]]) -> str:
    """The CSV text: header :data:`COLUMNS`, one line per row."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow([_fmt(c, row[c]) for c in COLUMNS])
    return buf.getvalue()


def duration_note(duration_s: float) -> str | None:
    """The note for episodes that end before the last horizon, else None."""
    if duration_s >= max(HORIZONS_S):
        return None
    return (
        f"Note: episodes of {duration_s:g} s end before the last horizon; rates at later "
        "horizons are lower bounds."
    )


def table1_text(rows: Sequence[dict[str, Any]], settings: dict[str, Any]) -> str:
    """The table for a terminal (what ``vgswarm table1`` prints), with its notes."""
    head = ["d0 m", "runs"]
    for h in HORIZONS_S:
        head += [f"held <= {h} s %", f"first <= {h} s %"]
    head += ["speed m/s", "median held s", "median first s", "error m", "collisions"]
    cells = []
    for r in rows:
        cells.append(
            [f"{r['d0_m']:g}", str(r["runs"])]
            + [_pct_cell(r, h, c) for h in HORIZONS_S for c in CRITERIA]
            + [agg.fmt(r["avg_speed_mps"], 2), agg.fmt(r["median_success_time_s"], 2),
               agg.fmt(r["median_first_success_time_s"], 2),
               agg.fmt(r["entrapment_error_m"], 3), str(r["collisions"])]
        )  # fmt: skip
    notes = [
        f"Scenario {SCENARIO}, {settings['controller']} + {settings['perception']}, realism "
        f"{settings.get('realism', 'airsim')}, episodes of "
        f"{settings['duration_s']:g} s. Success: runs entrapped (ring criterion, paper Fig. 8) "
        f"by each horizon, in % (95 % Wilson interval): held = the criterion held for "
        f"{agg.hold_words(rows)} without a break, timed from the start of the hold; first = "
        "the first tick it held; median times to success; speed from first detection to held "
        "success; error: eq. 11 at the end; collisions of captors, summed.",
    ]
    note = duration_note(settings["duration_s"])
    if note:
        notes.append(note)
    return agg.text_table(head, cells) + agg.wrapped(notes)


def _pct_cell(row: dict[str, Any], h: int, criterion: str = "success") -> str:
    c = f"{criterion}_{h}s"
    return agg.pct_ci(row[f"{c}_pct"], row[f"{c}_lo_pct"], row[f"{c}_hi_pct"])


def table1_markdown(rows: Sequence[dict[str, Any]], settings: dict[str, Any]) -> str:
    """Our numbers beside the paper's, with the settings and definitions."""
    head = ["d0 (m)", "runs"]
    for h in HORIZONS_S:
        head += [f"held <= {h} s (95 % CI)", f"first <= {h} s (95 % CI)", f"paper {h} s"]
    head += ["ours speed (m/s)", "paper speed", "median held (s)", "median first (s)",
             "entrapment error (m)", "collisions"]  # fmt: skip
    lines = [
        "# Table 1: success rate against the initial average distance",
        "",
        f"Ours: scenario `{SCENARIO}`, controller `{settings['controller']}`, perception "
        f"`{settings['perception']}`, realism `{settings.get('realism', 'airsim')}`, "
        f"{settings['runs']} runs per row, episodes of "
        f"{settings['duration_s']:g} s, root seed {settings['root_seed']}. Paper: AirSim, "
        "vision, more than 20 runs per row.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for row in rows:
        paper = PAPER_TABLE1.get(round(float(row["d0_m"]), 6))
        cells = [f"{row['d0_m']:g}", str(row["runs"])]
        for i, h in enumerate(HORIZONS_S):
            cells += [_pct_cell(row, h), _pct_cell(row, h, "first_success"),
                      f"{paper[0][i]:.0f}" if paper else "-"]  # fmt: skip
        speed = row["avg_speed_mps"]
        err = row["entrapment_error_m"]
        cells += [
            f"{speed:.2f}" if speed is not None else "-",
            f"{paper[1]:.2f}" if paper else "-",
            agg.fmt(row["median_success_time_s"], 2),
            agg.fmt(row["median_first_success_time_s"], 2),
            f"{err:.3f}" if err is not None else "-",
            str(row["collisions"]),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "Success: the paper's criterion (Fig. 8): each fixed 120° sector around the target holds "
        "a captor stopped (relative speed < 0.3 m/s) within 1 m of the 3 m ring. Held: it holds "
        f"without a break for {agg.hold_words(rows)} (every control tick of the hold, which "
        "must end inside the episode), timed from the start of the hold, the moment the "
        "encirclement is reached; first: the first tick it holds at all. A run counts at a "
        "horizon if its success time is no later. Intervals: 95 % Wilson score. Speed: mean "
        "captor speed from first detection to held success. Entrapment error: paper eq. 11 at "
        "the end of the episode, mean over runs.",
    ]
    note = duration_note(settings["duration_s"])
    if note:
        lines += ["", note]
    return "\n".join(lines) + "\n"


def plot_success_curves(
    records: pa.Table, rows: Sequence[dict[str, Any]], duration_s: float, path: Path
) -> None:
    """Fraction of runs entrapped by time t, one step curve per ``d0`` (held success solid, first
    success dashed); paper points as rings."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d0 = _column(records, "d0_m")
    succ = _column(records, "success_time_s")
    first = _column(records, "first_success_time_s")
    t = np.linspace(0.0, duration_s, 301)
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    cmap = plt.get_cmap("viridis")
    for i, row in enumerate(rows):
        colour = cmap(i / max(len(rows) - 1, 1) * 0.85)
        sel = np.isclose(d0, row["d0_m"])
        # broadcasting (t, runs): the share of runs whose success time is <= t
        rate = 100.0 * metrics.success_within(first[sel][None, :], t[:, None]).mean(axis=1)
        ax.step(t, rate, where="post", color=colour, lw=0.9, ls="--", alpha=0.8)
        rate = 100.0 * metrics.success_within(succ[sel][None, :], t[:, None]).mean(axis=1)
        ax.step(t, rate, where="post", color=colour, lw=1.8, label=f"d0 = {row['d0_m']:g} m")
        paper = PAPER_TABLE1.get(round(float(row["d0_m"]), 6))
        if paper:
            ax.plot(HORIZONS_S, paper[0], "o", mfc="none", mec=colour, ms=8, mew=1.6)
    ax.plot([], [], "--", color="black", lw=0.9, label="first success (solid: held)")
    ax.plot([], [], "o", mfc="none", mec="black", ls="", label="paper (Table 1)")
    for h in HORIZONS_S:
        ax.axvline(h, color="#999999", lw=0.8, ls=":")
    ax.set_xlim(0.0, duration_s)
    ax.set_ylim(-3.0, 103.0)
    ax.set_xlabel("time since start (s)")
    ax.set_ylabel("runs entrapped (%)")
    ax.set_title("Success rate over time, scenario open", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)


def run_table1(
    out_dir: Path,
    *,
    runs: int = 20,
    distances: Sequence[float] = DEFAULT_DISTANCES,
    controller: str | None = None,
    perception: str | None = None,
    root_seed: int = 0,
    duration_s: float = DEFAULT_DURATION_S,
    backend: Backend = "processes",
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
    realism: str | None = None,
) -> Table1:
    """Run (or resume) the Table 1 sweep into ``out_dir`` and write CSV, Markdown and plot;
    ``realism`` replaces the scenario's realism profile (:mod:`vgswarm.realism`)."""
    from vgswarm.realism import DEFAULT_REALISM, REALISM_PROFILES
    from vgswarm.registry import DEFAULT_CONTROLLER, DEFAULT_PERCEPTION

    if realism is not None and realism not in REALISM_PROFILES:
        raise ConfigError(
            f"unknown realism {realism!r}; choose one of {', '.join(REALISM_PROFILES)}"
        )

    if runs < 1:
        raise ConfigError(f"runs must be at least 1, got {runs}")
    if not distances:
        raise ConfigError("give at least one initial distance")
    if any(not np.isfinite(d) or d <= 0 for d in distances):
        raise ConfigError(f"initial distances must be positive, got {list(distances)}")
    if len({round(float(d), 6) for d in distances}) != len(distances):
        raise ConfigError(f"initial distances must be distinct, got {list(distances)}")
    if not np.isfinite(duration_s) or duration_s <= 0:
        raise ConfigError(f"duration must be positive, got {duration_s}")
    settings = {
        "experiment": "table1",
        "runs": runs,
        "distances_m": [float(d) for d in distances],
        "controller": controller or DEFAULT_CONTROLLER,
        "perception": perception or DEFAULT_PERCEPTION,
        "root_seed": root_seed,
        "duration_s": float(duration_s),
        "realism": realism or DEFAULT_REALISM,
    }
    configs = table1_configs(distances, settings["controller"], settings["perception"], duration_s,
                             realism)  # fmt: skip
    records = run_sweep(
        configs,
        trial_seeds(root_seed, runs),
        out_dir,
        backend=backend,
        workers=workers,
        dask_address=dask_address,
        progress=progress,
        meta=settings,
    )
    rows = summarize_rows(records, distances)
    write_files_atomically(
        Path(out_dir),
        {
            CSV_FILE: lambda p: p.write_text(table1_csv(rows), encoding="utf-8"),
            MD_FILE: lambda p: p.write_text(table1_markdown(rows, settings), encoding="utf-8"),
            PLOT_FILE: lambda p: plot_success_curves(records, rows, duration_s, p),
        },
    )
    return Table1(rows=rows, records=records, settings=settings)
