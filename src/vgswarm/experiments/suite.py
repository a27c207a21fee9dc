"""The scenario suite: every registered scenario, three methods, a report that opens with figures.

``run_suite(out_dir)`` runs, for every scenario of :func:`vgswarm.sim.scenarios.scenario_names`
and every method of :data:`METHODS` (V-GRN with vision, V-GRN with the oracle sensor, the
classical baseline with vision), the same seeds (from one root seed, see
:mod:`vgswarm.experiments.runner`) through :func:`run_sweep`, so it resumes like ``table1``.
It then simulates one *representative* episode per figure (V-GRN + vision, the sweep's first
seed: the figure shows one of the runs that the tables count) and writes::

    DIR/report.md                 figures first, then the per-scenario, comparison and paired
                                  tables
    DIR/figures/*.png             Fig. 10, 11, 12 analogues, FSM timelines, swarm10, faults
    DIR/suite.csv                 one row per (scenario, method), every column of the tables
    DIR/paired.csv                one row per (scenario, other method): the paired comparison
    DIR/results.parquet           every trial record (RECORD_SCHEMA), one file
    DIR/sweep.json, DIR/trials/   the resolved sweep and its per-trial records (resume)
    DIR/episodes/<scenario>/      the figure episodes: trajectory.parquet, config.json, summary

Definitions: *success* is the paper's criterion (each fixed 120 deg sector holds a captor
stopped within 1 m of the safe ring) held without a break for the scenario's ``success_hold_s``
(default 1 s) at some time within the episode, timed from the start of the hold; *first success*
is the first tick the criterion holds at all; *pattern success* replaces the ring by the true
V-GRN pattern (an ellipse in lanes, a droplet in a cone), held and first alike; *entrapped at the
end* is the paper criterion at the last tick (for moving targets: re-encircled); every rate has a
95 % Wilson interval; median times are over successful runs; collisions are captor collisions
summed over runs; min separation is the smallest centre distance between two working captors
over all runs.

*Paired comparison*: every other method against :data:`PRIMARY` on the same seeds of each
scenario (:func:`paired_rows`): held success by an exact McNemar test on the discordant seeds,
and held time to success by a Wilcoxon signed-rank test on the seeds where both succeed.
"""

from __future__ import annotations

import csv
import io
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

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
from vgswarm.experiments.suite_figures import FIGURE_SCENARIOS, draw_suite_figures
from vgswarm.experiments.trial import TrialConfig, trial_key


@dataclass(frozen=True)
class Method:
    """A controller and a perception, compared on the same scenarios and seeds."""

    name: str
    controller: str
    perception: str
    label: str


METHODS: tuple[Method, ...] = (
    Method("vgrn-vision", "vgrn", "vision", "V-GRN + vision"),
    Method("vgrn-oracle", "vgrn", "oracle", "V-GRN + oracle"),
    Method("baseline-vision", "baseline", "vision", "baseline + vision"),
)
PRIMARY = METHODS[0]
DEFAULT_SEEDS = 10

REPORT_FILE = "report.md"
CSV_FILE = "suite.csv"
PAIRED_FILE = "paired.csv"
RESULTS_FILE = "results.parquet"
FIGURES_DIR = "figures"
EPISODES_DIR = "episodes"

CSV_COLUMNS: tuple[str, ...] = (
    "scenario",
    "method",
    "controller",
    "perception",
    "runs",
    "duration_s",
    "success_hold_s",
    "success_pct",
    "success_lo_pct",
    "success_hi_pct",
    "first_success_pct",
    "first_success_lo_pct",
    "first_success_hi_pct",
    "median_success_time_s",
    "median_first_success_time_s",
    "pattern_success_pct",
    "pattern_success_lo_pct",
    "pattern_success_hi_pct",
    "pattern_first_success_pct",
    "pattern_first_success_lo_pct",
    "pattern_first_success_hi_pct",
    "median_pattern_success_time_s",
    "median_pattern_first_success_time_s",
    "success_at_end_pct",
    "success_at_end_lo_pct",
    "success_at_end_hi_pct",
    "collisions",
    "min_captor_separation_m",
    "mean_entrapment_error_m",
    "final_entrapment_error_m",
)


PAIRED_COLUMNS: tuple[str, ...] = (
    "scenario",
    "method_a",
    "method_b",
    "pairs",
    "both_succeed",
    "only_a_succeeds",
    "only_b_succeeds",
    "neither_succeeds",
    "success_p",
    "time_pairs",
    "median_time_diff_s",
    "time_p",
)


@dataclass(frozen=True)
class Suite:
    """Aggregated rows (one per scenario and method), the paired comparison (one row per
    scenario and method other than :data:`PRIMARY`), the records and where the files are."""

    rows: list[dict[str, Any]]
    records: pa.Table
    settings: dict[str, Any]
    figures: dict[str, Path]
    report: Path
    paired: list[dict[str, Any]] = field(default_factory=list)


def _overrides(duration_s: float | None) -> dict[str, Any]:
    return {} if duration_s is None else {"duration_s": float(duration_s)}


def suite_configs(
    scenarios: Sequence[str],
    methods: Sequence[Method],
    duration_s: float | None = None,
) -> list[TrialConfig]:
    """One config per (scenario, method), scenario-major."""
    return [
        TrialConfig(
            scenario=s,
            overrides=_overrides(duration_s),
            controller=m.controller,
            perception=m.perception,
        )
        for s in scenarios
        for m in methods
    ]


def _rate_columns(prefix: str, times: np.ndarray) -> dict[str, Any]:
    r = agg.rate(times)
    return {f"{prefix}_pct": r["pct"], f"{prefix}_lo_pct": r["lo_pct"],
            f"{prefix}_hi_pct": r["hi_pct"]}  # fmt: skip


def summarize_group(records: pa.Table) -> dict[str, Any]:
    """The table columns for the records of one (scenario, method) (module docstring)."""
    columns = {
        name: agg.column(records, f"{name}_time_s")
        for name in ("success", "first_success", "pattern_success", "pattern_first_success")
    }
    end = np.array([bool(v) for v in records.column("success_at_end").to_pylist()])
    hold = agg.column(records, "success_hold_s")
    return {
        "runs": records.num_rows,
        "duration_s": agg.mean_finite(agg.column(records, "duration_s")),
        "success_hold_s": float(hold[0]) if len(hold) and np.all(hold == hold[0]) else None,
        **{k: v for name, t in columns.items() for k, v in _rate_columns(name, t).items()},
        **{f"median_{name}_time_s": agg.median_finite(t) for name, t in columns.items()},
        # times of 0 for entrapped, NaN for not: the rate of "entrapped at the end"
        **_rate_columns("success_at_end", np.where(end, 0.0, np.nan)),
        "collisions": int(np.nansum(agg.column(records, "collisions"))),
        "min_captor_separation_m": agg.min_finite(agg.column(records, "min_captor_separation_m")),
        "mean_entrapment_error_m": agg.mean_finite(agg.column(records, "mean_entrapment_error_m")),
        "final_entrapment_error_m": agg.mean_finite(
            agg.column(records, "final_entrapment_error_m")
        ),
    }


def summarize_suite(
    records: pa.Table,
    scenarios: Sequence[str],
    methods: Sequence[Method],
    seeds: Sequence[int],
    duration_s: float | None = None,
) -> list[dict[str, Any]]:
    """One row per (scenario, method) with :data:`CSV_COLUMNS`; rows picked by trial key."""
    rows = []
    for s in scenarios:
        for m in methods:
            config = TrialConfig(
                scenario=s,
                overrides=_overrides(duration_s),
                controller=m.controller,
                perception=m.perception,
            )
            spec = config.resolve()
            keys = [trial_key(config, seed, spec) for seed in seeds]
            group = agg.select(records, keys)
            rows.append(
                {
                    "scenario": s,
                    "method": m.name,
                    "controller": m.controller,
                    "perception": m.perception,
                    **summarize_group(group),
                }
            )
    return [{c: row[c] for c in CSV_COLUMNS} for row in rows]


def _times_by_seed(
    records: pa.Table,
    scenario: str,
    method: Method,
    seeds: Sequence[int],
    duration_s: float | None,
    column: str = "success_time_s",
) -> np.ndarray:
    """``column`` of one (scenario, method) in ``seeds`` order (NaN: never, or not run)."""
    config = TrialConfig(scenario=scenario, overrides=_overrides(duration_s),
                         controller=method.controller, perception=method.perception)  # fmt: skip
    spec = config.resolve()
    keys = [trial_key(config, seed, spec) for seed in seeds]
    group = agg.select(records, keys)
    by_key = dict(zip(group.column("trial_key").to_pylist(), agg.column(group, column),
                      strict=True))  # fmt: skip
    return np.array([by_key.get(k, np.nan) for k in keys], dtype=float)


def paired_rows(
    records: pa.Table,
    scenarios: Sequence[str],
    methods: Sequence[Method],
    seeds: Sequence[int],
    duration_s: float | None = None,
    reference: Method = PRIMARY,
) -> list[dict[str, Any]]:
    """Every method but ``reference`` against it on the same seeds, per scenario
    (:data:`PAIRED_COLUMNS`; A is ``reference``, B the other method).

    Held success by the exact McNemar test on discordant seeds (:func:`agg.paired_success`),
    held time to success by the Wilcoxon signed-rank test on the seeds where both succeed
    (:func:`agg.paired_times`; ``median_time_diff_s`` is A - B, negative when A is faster).
    Empty when ``reference`` is not among ``methods``.
    """
    if reference not in methods:
        return []
    rows = []
    for s in scenarios:
        a = _times_by_seed(records, s, reference, seeds, duration_s)
        for m in methods:
            if m == reference:
                continue
            b = _times_by_seed(records, s, m, seeds, duration_s)
            ok = agg.paired_success(np.isfinite(a), np.isfinite(b))
            times = agg.paired_times(a, b)
            rows.append({
                "scenario": s, "method_a": reference.name, "method_b": m.name,
                "pairs": ok["pairs"], "both_succeed": ok["both"],
                "only_a_succeeds": ok["only_a"], "only_b_succeeds": ok["only_b"],
                "neither_succeeds": ok["neither"], "success_p": ok["p"],
                "time_pairs": times["n"], "median_time_diff_s": times["median_diff_s"],
                "time_p": times["p"],
            })  # fmt: skip
    return rows


def _csv(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow(
            [
                "" if row[c] is None else (f"{row[c]:.4g}" if isinstance(row[c], float) else row[c])
                for c in columns
            ]
        )
    return buf.getvalue()


def suite_csv(rows: Sequence[dict[str, Any]]) -> str:
    return _csv(rows, CSV_COLUMNS)


def paired_csv(rows: Sequence[dict[str, Any]]) -> str:
    return _csv(rows, PAIRED_COLUMNS)


def _ci(row: dict[str, Any], prefix: str) -> str:
    """``"80 (49-94)"``: the rate ``prefix_pct`` of ``row`` and its Wilson interval."""
    return agg.pct_ci(row[f"{prefix}_pct"], row[f"{prefix}_lo_pct"], row[f"{prefix}_hi_pct"])


def _counts(row: dict[str, Any]) -> str:
    """``"8/1/0/1"``: both succeed / only A / only B / neither."""
    return (f"{row['both_succeed']}/{row['only_a_succeeds']}/{row['only_b_succeeds']}/"
            f"{row['neither_succeeds']}")  # fmt: skip


def suite_text(rows: Sequence[dict[str, Any]], paired: Sequence[dict[str, Any]] = ()) -> str:
    """The per-scenario table for a terminal (what ``vgswarm suite`` prints), both criteria,
    held and first, then the paired comparison if given."""
    head = ["scenario", "method", "runs", "ring held %", "ring first %", "median s",
            "pattern held %", "pattern first %", "median s", "collisions"]  # fmt: skip
    cells = [
        [r["scenario"], r["method"], str(r["runs"]), _ci(r, "success"), _ci(r, "first_success"),
         agg.fmt(r["median_success_time_s"], 2), _ci(r, "pattern_success"),
         _ci(r, "pattern_first_success"), agg.fmt(r["median_pattern_success_time_s"], 2),
         str(r["collisions"])]
        for r in rows
    ]  # fmt: skip
    note = (
        "Runs entrapped within the episode, in % (95 % Wilson interval): held = the criterion "
        f"held for {agg.hold_words(rows)} without a break (timed from the start of the hold), "
        "first = it held at some tick, however briefly; median time to held success; ring = "
        "the paper's criterion (the safe ring), pattern = the true V-GRN pattern (an ellipse in "
        "lanes, a droplet in a cone); collisions of captors, summed."
    )
    text = agg.text_table(head, cells) + agg.wrapped([note])
    if paired:
        head = ["scenario", "A", "B", "both/A/B/neither", "McNemar p", "timed", "median A-B s",
                "Wilcoxon p"]  # fmt: skip
        cells = [
            [p["scenario"], p["method_a"], p["method_b"], _counts(p), agg.fmt_p(p["success_p"]),
             str(p["time_pairs"]), agg.fmt(p["median_time_diff_s"], 2), agg.fmt_p(p["time_p"])]
            for p in paired
        ]  # fmt: skip
        note = (
            "Paired on the same seeds (ring criterion, held): seeds where both, only A, only B "
            "or neither succeed, and the exact McNemar p on the discordant ones; on the seeds "
            "where both succeed (timed), the median difference of time to success A - B "
            "(negative: A faster) and the Wilcoxon signed-rank p."
        )
        text += "\n" + agg.text_table(head, cells) + agg.wrapped([note])
    return text


# ------------------------------------------------------------------------------ figure episodes


def run_figure_episode(
    scenario: str,
    overrides: dict[str, Any],
    seed: int,
    controller: str,
    perception: str,
    out_dir: str,
) -> dict[str, Any]:
    """Simulate one full episode and write it as a run directory (no picture); its summary."""
    from vgswarm.registry import make_controller, make_sensor
    from vgswarm.results import write_run
    from vgswarm.sim.engine import run_episode

    spec = TrialConfig(scenario=scenario, overrides=overrides).resolve()
    episode = run_episode(
        spec, int(seed), make_controller(controller), make_sensor(perception, spec)
    )
    return write_run(
        episode,
        Path(out_dir),
        picture=False,
        extra_config={"suite_overrides": overrides},
    )


def _episode_is_current(run_dir: Path, spec_json: str, seed: int, method: Method) -> bool:
    """True when ``run_dir`` already holds this exact episode (so a rerun skips it)."""
    from vgswarm.results import CONFIG, SUMMARY, TRAJECTORY

    if not all((run_dir / f).is_file() for f in (CONFIG, SUMMARY, TRAJECTORY)):
        return False
    try:
        config = json.loads((run_dir / CONFIG).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return (
        config.get("seed") == seed
        and config.get("controller") == method.controller
        and json.dumps(config.get("scenario"), sort_keys=True) == spec_json
    )


def run_figure_episodes(
    out_dir: Path,
    scenarios: Sequence[str],
    seed: int,
    duration_s: float | None,
    workers: int,
    progress: bool,
    method: Method = PRIMARY,
) -> dict[str, Path]:
    """The figure episodes (those of :data:`FIGURE_SCENARIOS` in ``scenarios``), resumable.

    They run in local processes (or serially with one worker) whatever the sweep's backend:
    there are at most six of them.
    """
    base = ensure_writable_dir(Path(out_dir) / EPISODES_DIR)
    wanted = [s for s in FIGURE_SCENARIOS if s in scenarios] or list(scenarios[:1])
    dirs = {s: base / s for s in wanted}
    calls = []
    for s in wanted:
        overrides = _overrides(duration_s)
        spec = TrialConfig(scenario=s, overrides=overrides).resolve()
        spec_json = json.dumps(spec.model_dump(mode="json"), sort_keys=True)
        if not _episode_is_current(dirs[s], spec_json, seed, method):
            calls.append(
                (s, overrides, int(seed), method.controller, method.perception, str(dirs[s]))
            )
    if calls:
        bar = tqdm(total=len(calls), disable=not progress, unit="episode", desc="figures")
        try:
            agg.parallel_map(run_figure_episode, calls, workers, progress=lambda: bar.update(1))
        finally:
            bar.close()
    return dirs


# -------------------------------------------------------------------------------------- report


def scenario_table(rows: Sequence[dict[str, Any]], method: Method = PRIMARY) -> list[str]:
    head = [
        "scenario",
        "runs",
        "held success % (95 % CI)",
        "first success % (95 % CI)",
        "median held time (s)",
        "median first time (s)",
        "pattern held % (95 % CI)",
        "pattern first % (95 % CI)",
        "median pattern held time (s)",
        "entrapped at end % (95 % CI)",
        "collisions",
        "min separation (m)",
        "eq. 11 error at end (m)",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        if row["method"] != method.name:
            continue
        cells = [
            f"`{row['scenario']}`",
            str(row["runs"]),
            _ci(row, "success"),
            _ci(row, "first_success"),
            agg.fmt(row["median_success_time_s"], 2),
            agg.fmt(row["median_first_success_time_s"], 2),
            _ci(row, "pattern_success"),
            _ci(row, "pattern_first_success"),
            agg.fmt(row["median_pattern_success_time_s"], 2),
            _ci(row, "success_at_end"),
            str(row["collisions"]),
            agg.fmt(row["min_captor_separation_m"], 2),
            agg.fmt(row["final_entrapment_error_m"], 2),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def comparison_table(rows: Sequence[dict[str, Any]], methods: Sequence[Method]) -> list[str]:
    head = ["scenario"]
    for m in methods:
        head += [f"{m.label}: held %", "first %", "median held (s)", "coll."]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    by_key = {(r["scenario"], r["method"]): r for r in rows}
    for s in dict.fromkeys(r["scenario"] for r in rows):
        cells = [f"`{s}`"]
        for m in methods:
            r = by_key.get((s, m.name))
            if r is None:
                cells += ["-", "-", "-", "-"]
                continue
            cells += [
                _ci(r, "success"),
                _ci(r, "first_success"),
                agg.fmt(r["median_success_time_s"], 2),
                str(r["collisions"]),
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def paired_table(paired: Sequence[dict[str, Any]], methods: Sequence[Method]) -> list[str]:
    """The paired comparison as Markdown: one row per scenario and other method."""
    labels = {m.name: m.label for m in methods}
    head = ["scenario", "A vs B", "seeds: both / only A / only B / neither", "McNemar p",
            "both succeed", "median time A - B (s)", "Wilcoxon p"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in paired:
        a, b = labels.get(p["method_a"], p["method_a"]), labels.get(p["method_b"], p["method_b"])
        cells = [
            f"`{p['scenario']}`",
            f"{a} vs {b}",
            _counts(p).replace("/", " / "),
            agg.fmt_p(p["success_p"]),
            str(p["time_pairs"]),
            agg.fmt(p["median_time_diff_s"], 2, empty="-"),
            agg.fmt_p(p["time_p"]),
        ]
        if p["median_time_diff_s"] is not None and p["median_time_diff_s"] > 0:
            cells[5] = "+" + cells[5]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


_CAPTIONS = {
    "fig10": (
        "Fig. 10 analogue: trajectories and encirclement of a target that hovers, drifts, then "
        "escapes (`dynamic_target`); snapshots of the formation with the safe ring, and each "
        "captor's distance to the target against time."
    ),
    "fig11": (
        "Fig. 11 analogue: average entrapment distance error (paper eq. 11, every control tick); "
        "green where the paper criterion holds; target speed dotted. Right: eq. 11 in every "
        "figure episode."
    ),
    "fig12": (
        "Fig. 12 analogue: field M (eq. 8) around the target's final position with the true "
        "V-GRN pattern (red) and the captors' last seconds (white trails; dots coloured by FSM "
        "state) in each obstacle scenario."
    ),
    "fsm": "FSM state of every captor against time (colours: behaviour).",
    "swarm10": "Ten captors entrap one static target (`swarm10`, safe distance 4 m).",
    "faults": (
        "Fault tolerance (`faults`): two of six captors fail (x: where they stopped); the rest "
        "re-spread and still entrap. Right: distance to the target; dashed: fault times."
    ),
}


def report_markdown(
    rows: Sequence[dict[str, Any]],
    methods: Sequence[Method],
    settings: dict[str, Any],
    figures: dict[str, Path],
    out_dir: Path,
    paired: Sequence[dict[str, Any]] = (),
) -> str:
    """The report: a title, then every figure, then the tables and how they were made."""
    lines = ["# VG-Swarm scenario suite", ""]
    for key, path in figures.items():
        rel = path.relative_to(out_dir).as_posix()
        caption = _CAPTIONS.get(key, f"Top view of `{key.removeprefix('overview_')}`.")
        lines += [f"![{key}]({rel})", "", f"*{caption}*", ""]
    seeds = settings["seeds"]
    lines += [
        f"## Per scenario ({PRIMARY.label}, {len(seeds)} seeds)",
        "",
        *scenario_table(rows),
        "",
        f"## Comparison (same scenarios and seeds; {len(seeds)} runs per cell)",
        "",
        *comparison_table(rows, methods),
        "",
    ]
    if paired:
        lines += [
            f"## Paired comparison (same seeds; {len(seeds)} per row)",
            "",
            *paired_table(paired, methods),
            "",
            "Ring criterion, held. Seeds: how many of the paired seeds both methods, only A, "
            "only B or neither entrap; McNemar p: exact two-sided test on the discordant seeds "
            "(only A against only B; 1 when there are none). Both succeed: the seeds timed; "
            "median time A - B: median of the paired differences in held time to success "
            "(negative: A faster); Wilcoxon p: two-sided signed-rank test on those differences "
            "(1 when all are zero). A McNemar p below 0.05 needs at least 6 discordant seeds, "
            "all one way; p-values are per row, not corrected for the number of rows.",
            "",
        ]
    lines += [
        "## Definitions",
        "",
        "Success: the paper's criterion (Fig. 8): each fixed 120° sector around the target holds "
        "a working captor stopped (speed relative to the target < 0.3 m/s) within 1 m of the safe "
        f"ring. *Held* success: it holds without a break for {agg.hold_words(rows)} (every control "
        "tick from the start of the hold to its end, which must fall inside the episode), timed "
        "from the start of the hold, the moment the encirclement is reached; *first* success: the "
        "first tick it holds at all. Every rate: runs that succeed at any time in the episode, "
        "with its 95 % Wilson interval. Pattern success: the same on the "
        "true V-GRN pattern instead of the ring (ellipse in lanes, droplet in a cone). Entrapped "
        "at end: the paper criterion at the last tick. Median times: over successful runs. "
        "Collisions: captor collisions summed over runs. Min separation: smallest distance "
        "between two working captors' centres over all runs. Eq. 11 error at end: mean over runs "
        "of the average |distance to target - safe distance| at the last tick. Figures: one "
        f"episode per scenario ({PRIMARY.label}, seed {settings['figure_seed']}, the sweep's "
        "first run).",
        "",
        "## How this was made",
        "",
        f"`{settings['command']}`",
        "",
        f"Root seed {settings['root_seed']}; seeds {', '.join(str(s) for s in seeds)}; "
        f"scenarios {', '.join(settings['scenarios'])}; episode length "
        + (
            "each scenario's own"
            if settings["duration_s"] is None
            else f"{settings['duration_s']:g} s (override)"
        )
        + f". Trials ran {_ran(settings)}. Wall time of "
        f"this invocation: sweep {settings['sweep_wall_s']:.0f} s ({settings['trials']} trials, "
        f"{settings['trials_run']} run now), figure episodes {settings['episodes_wall_s']:.0f} s, "
        f"figures {settings['figures_wall_s']:.0f} s; the trials took "
        f"{settings['trial_compute_s']:.0f} s of worker time in all. Trial records: "
        f"`{RESULTS_FILE}` and `trials/`; resolved configs: `sweep.json` and "
        f"`{EPISODES_DIR}/*/config.json`.",
        "",
    ]
    return "\n".join(lines)


def _ran(settings: dict[str, Any]) -> str:
    return describe_backend(settings["backend"], settings["workers"], settings.get("dask_address"))


def run_suite(
    out_dir: Path,
    *,
    seeds: int = DEFAULT_SEEDS,
    root_seed: int = 0,
    scenarios: Sequence[str] | None = None,
    methods: Sequence[Method] = METHODS,
    duration_s: float | None = None,
    backend: Backend = "processes",
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
    command: str | None = None,
) -> Suite:
    """Run (or resume) the suite into ``out_dir`` and write the report (module docstring)."""
    from vgswarm.sim.scenarios import builtin_scenario, scenario_names

    if seeds < 1:
        raise ConfigError(f"seeds must be at least 1, got {seeds}")
    if duration_s is not None and not (np.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"duration must be positive, got {duration_s}")
    names = list(scenarios) if scenarios else scenario_names()
    for name in names:
        builtin_scenario(name)  # unknown names fail here, listing the known ones
    if len(set(names)) != len(names):
        raise ConfigError(f"scenarios must be distinct, got {names}")
    if not methods:
        raise ConfigError("give at least one method")
    workers = resolve_workers(workers)
    out_dir = ensure_writable_dir(Path(out_dir))
    seed_list = trial_seeds(root_seed, seeds)
    settings: dict[str, Any] = {
        "experiment": "suite",
        "seeds": seed_list,
        "root_seed": root_seed,
        "scenarios": names,
        "methods": [m.name for m in methods],
        "duration_s": None if duration_s is None else float(duration_s),
        "figure_seed": seed_list[0],
        "command": command or f"vgswarm suite --out {out_dir} --seeds {seeds}",
    }
    configs = suite_configs(names, methods, duration_s)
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
    settings["trial_compute_s"] = float(np.nansum(agg.column(records, "wall_s")))
    settings["backend"] = backend
    settings["workers"] = workers
    settings["dask_address"] = dask_address

    t0 = time.perf_counter()
    episode_dirs = run_figure_episodes(
        out_dir, names, seed_list[0], duration_s, workers if backend != "serial" else 1, progress
    )
    settings["episodes_wall_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    figures = draw_suite_figures(episode_dirs, out_dir / FIGURES_DIR)
    settings["figures_wall_s"] = time.perf_counter() - t0

    rows = summarize_suite(records, names, methods, seed_list, duration_s)
    paired = paired_rows(records, names, methods, seed_list, duration_s)
    report = out_dir / REPORT_FILE
    write_files_atomically(
        out_dir,
        {
            CSV_FILE: lambda p: p.write_text(suite_csv(rows), encoding="utf-8"),
            PAIRED_FILE: lambda p: p.write_text(paired_csv(paired), encoding="utf-8"),
            RESULTS_FILE: lambda p: pq.write_table(records, p),
            REPORT_FILE: lambda p: p.write_text(
                report_markdown(rows, methods, settings, figures, out_dir, paired),
                encoding="utf-8",
            ),
        },
    )
    return Suite(rows=rows, records=records, settings=settings, figures=figures, report=report,
                 paired=paired)  # fmt: skip
