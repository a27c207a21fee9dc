"""Ablations: which of our departures from the paper's controller carry the result, and how
much the safe distance and the diffusion lengths matter.

One scenario per sweep (``open`` at ``d0 = 10 m`` by default), the same seeds at every level
(common random numbers, :mod:`vgswarm.experiments.runner`). One factor varies at a time, the
others stay at their defaults:

* ``departures``: each of our departures from the paper (:class:`vgswarm.agent.Departures`)
  turned off alone, the others on (level = the departure turned off); ``ours`` is the default
  controller, ``paper`` the paper-literal controller ``vgrn_paper`` (every departure off) and
  ``paper_safety`` the same with our safety filter (``vgrn_paper_safety``); on request
  (``levels``), ``paper_safety+NAME`` adds the departure NAME to ``paper_safety``
  (``paper_safety+NAME+NAME...`` several);
* ``safe_distance_m``: the scenario's safe distance (the pattern's radius in the open);
* ``target_length_m``, ``obstacle_length_m``: the diffusion lengths of the target and pillar
  fields (``field.*`` of :class:`vgswarm.agent.VgrnParams`);
* ``spread_length_m``: the neighbours' diffusion length that spreads drones along the pattern
  in our controller (``motion.spread_length_m``);
* ``neighbour_length_m``: the neighbours' diffusion length of eq. 8 (``field.neighbour_length_m``),
  which acts only where the neighbours are inside M: with ``--controller vgrn_paper`` or
  ``vgrn_paper_safety``.

The numeric factors run the controller given (default ``vgrn``); the level equal to its default
is run with that default itself (no override), so the factors share the nominal trials. Writes::

    DIR/ablation.csv        long format, one row per (factor, level): CSV_COLUMNS
    DIR/ablation.md         the same as tables, with settings and the command
    DIR/ablation.png        success, median time and contacts against each factor's levels
    DIR/results.parquet     every trial record;  DIR/sweep.json, DIR/trials/ (resume)

Success: the paper's criterion (Fig. 8) within the episode and by 10 s, 95 % Wilson bounds; the
median time to success is over successful runs; contacts: captor contacts (with captors, the
target or pillars), in total and the share of runs with any.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from vgswarm.agent import Departures, VgrnParams
from vgswarm.atomic import ensure_writable_dir, write_files_atomically
from vgswarm.errors import ConfigError
from vgswarm.experiments import aggregate as agg
from vgswarm.experiments.robustness import HORIZON_S, levels_csv, summarize_level
from vgswarm.experiments.runner import (
    Backend,
    describe_backend,
    resolve_workers,
    run_recorded_sweep,
    trial_seeds,
)
from vgswarm.experiments.trial import TrialConfig, trial_key
from vgswarm.metrics import wilson_interval
from vgswarm.sim.scenarios import builtin_scenario

DEFAULT_SCENARIO = "open"
OPEN_D0_M = 10.0  # scenario open runs at d0 = 10 m, as the robustness sweep
DEFAULT_SEEDS = 10
PAPER_CONTROLLERS = ("vgrn_paper", "vgrn_paper_safety")
DEPARTURE_NAMES: tuple[str, ...] = tuple(f.name for f in fields(Departures))
DEPARTURE_LEVELS: tuple[str, ...] = ("ours", *DEPARTURE_NAMES, "paper_safety", "paper")
# the other way round, on request (--levels): the paper with the safety filter plus one departure
ADDED_TO_PAPER_LEVELS: tuple[str, ...] = tuple(
    f"paper_safety+{n}" for n in DEPARTURE_NAMES if n != "safety_filter"
)


@dataclass(frozen=True)
class Factor:
    name: str
    label: str
    kind: str  # "departures" | "scenario" | "controller"
    key: str  # the scenario field or the dotted V-GRN parameter
    levels: tuple[float | str, ...]


FACTORS: dict[str, Factor] = {
    f.name: f
    for f in (
        Factor("departures", "one departure off (the others on); the paper (+ departures added)",
               "departures", "",
               DEPARTURE_LEVELS),
        Factor("safe_distance_m", "safe distance (m)", "scenario", "safe_distance_m",
               (2.0, 3.0, 4.0, 5.0)),
        Factor("target_length_m", "target diffusion length (m)", "controller",
               "field.target_length_m", (10.0, 15.0, 20.0, 30.0)),
        Factor("obstacle_length_m", "obstacle diffusion length (m)", "controller",
               "field.obstacle_length_m", (1.0, 1.2, 1.4, 1.7, 2.0)),
        Factor("spread_length_m", "neighbour spreading length (m)", "controller",
               "motion.spread_length_m", (2.0, 4.0, 8.0)),
        Factor("neighbour_length_m", "neighbour diffusion length, eq. 8 (m)", "controller",
               "field.neighbour_length_m", (0.3, 0.6, 1.2, 2.4)),
    )
}  # fmt: skip

CSV_COLUMNS: tuple[str, ...] = (
    "scenario",
    "factor",
    "level",
    "controller",
    "runs",
    "success_pct",
    "success_lo_pct",
    "success_hi_pct",
    "success_10s_pct",
    "success_10s_lo_pct",
    "success_10s_hi_pct",
    "median_success_time_s",
    "contacts",
    "runs_with_contact_pct",
    "runs_with_contact_lo_pct",
    "runs_with_contact_hi_pct",
    "entrapment_error_m",
)
CSV_FILE = "ablation.csv"
MD_FILE = "ablation.md"
PLOT_FILE = "ablation.png"
RESULTS_FILE = "results.parquet"


@dataclass(frozen=True)
class Ablation:
    rows: list[dict[str, Any]]
    records: pa.Table
    settings: dict[str, Any]


def _default_of(key: str) -> float:
    group, _, name = key.partition(".")
    return float(getattr(getattr(VgrnParams(), group), name))


def _added_to_paper(level: float | str) -> bool:
    """Whether ``level`` is ``paper_safety+NAME[+NAME...]`` with distinct departures other
    than the safety filter."""
    if not isinstance(level, str) or not level.startswith("paper_safety+"):
        return False
    added = level.split("+")[1:]
    allowed = set(DEPARTURE_NAMES) - {"safety_filter"}
    return len(set(added)) == len(added) and set(added) <= allowed


def level_config(
    scenario: str, factor: Factor, level: float | str, controller: str = "vgrn"
) -> TrialConfig:
    """The trial config of ``factor`` at ``level`` in ``scenario`` (module docstring)."""
    overrides: dict[str, Any] = {"d0": OPEN_D0_M} if scenario == "open" else {}
    params: dict[str, bool | float] = {}
    if factor.kind == "departures":
        if level == "paper":
            controller = "vgrn_paper"
        elif level == "paper_safety":
            controller = "vgrn_paper_safety"
        elif level in DEPARTURE_NAMES:
            controller, params = "vgrn", {f"departures.{level}": False}
        elif level == "ours":
            controller = "vgrn"
        elif _added_to_paper(level):
            added = str(level).split("+")[1:]
            controller, params = "vgrn_paper_safety", {f"departures.{n}": True for n in added}
        else:
            known = ", ".join(DEPARTURE_LEVELS + ADDED_TO_PAPER_LEVELS)
            raise ConfigError(f"unknown departures level {level!r}; known: {known}")
    else:
        if isinstance(level, str) or not (np.isfinite(level) and level > 0):
            raise ConfigError(f"{factor.name} levels must be positive numbers, got {level!r}")
        if factor.name == "neighbour_length_m" and controller not in PAPER_CONTROLLERS:
            raise ConfigError(
                "neighbour_length_m acts only where the neighbours are inside M: use "
                f"--controller {' or '.join(PAPER_CONTROLLERS)}"
            )
        if factor.kind == "scenario":
            if not np.isclose(level, getattr(builtin_scenario(scenario), factor.key)):
                overrides[factor.key] = float(level)
        elif not np.isclose(level, _default_of(factor.key)):
            params = {factor.key: float(level)}
    return TrialConfig(
        scenario=scenario, overrides=overrides, controller=controller, controller_params=params
    )


def parse_levels(factor: str, text: str) -> tuple[float | str, ...]:
    """``"2,3,4"`` -> levels of ``factor`` (names for ``departures``); ValueError if bad."""
    parts = [p.strip() for p in text.split(",")]
    if any(not p for p in parts):
        raise ValueError(f"--levels expects comma-separated levels, got {text!r}")
    if factor == "departures":
        return tuple(parts)
    try:
        return tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--levels of {factor} expects numbers, got {text!r}") from None


def plan(
    scenario: str,
    factors: Sequence[str],
    levels: dict[str, Sequence[float | str]] | None,
    controller: str = "vgrn",
) -> list[tuple[Factor, float | str, TrialConfig]]:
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
            value = level if isinstance(level, str) else float(level)
            out.append((factor, value, level_config(scenario, factor, value, controller)))
    return out


def summarize_ablation_level(records: pa.Table) -> dict[str, Any]:
    """:func:`~vgswarm.experiments.robustness.summarize_level` plus the runs with a contact."""
    row = summarize_level(records)
    contacts = agg.column(records, "collisions")
    hit = int(np.sum(contacts > 0))
    n = records.num_rows
    lo, hi = wilson_interval(hit, n) if n else (float("nan"), float("nan"))
    row.update(
        contacts=row.pop("collisions"),
        runs_with_contact_pct=100.0 * hit / n if n else None,
        runs_with_contact_lo_pct=100.0 * float(lo) if n else None,
        runs_with_contact_hi_pct=100.0 * float(hi) if n else None,
    )
    return row


def ablation_csv(rows: Sequence[dict[str, Any]]) -> str:
    return levels_csv(rows, CSV_COLUMNS)


def _level_text(level: float | str) -> str:
    return level if isinstance(level, str) else f"{level:g}"


def _cells(r: dict[str, Any]) -> list[str]:
    return [
        r["factor"], _level_text(r["level"]), r["controller"], str(r["runs"]),
        agg.pct_ci(r["success_pct"], r["success_lo_pct"], r["success_hi_pct"]),
        agg.pct_ci(r["success_10s_pct"], r["success_10s_lo_pct"], r["success_10s_hi_pct"]),
        agg.fmt(r["median_success_time_s"], 2), str(r["contacts"]),
        agg.fmt(r["runs_with_contact_pct"], 0), agg.fmt(r["entrapment_error_m"], 3),
    ]  # fmt: skip


HEAD = ["factor", "level", "controller", "runs", "success %", f"<= {HORIZON_S:g} s %",
        "median s", "contacts", "runs w/ contact %", "error m"]  # fmt: skip


def _note(settings: dict[str, Any]) -> str:
    return (
        f"Scenario {settings['scenario']}{settings['d0_note']}, vision perception, "
        f"{settings['seeds_count']} seeds per level (the same at every level), episodes of "
        f"{settings['duration_s']:g} s. Success: the ring criterion within the episode and by "
        f"{HORIZON_S:g} s, % (95 % Wilson interval); median time to success over successful "
        "runs; contacts: captor contacts summed over the runs; error: eq. 11 at the end."
    )


def ablation_text(rows: Sequence[dict[str, Any]], settings: dict[str, Any]) -> str:
    """The table for a terminal (what ``vgswarm ablation`` prints), with its note."""
    return agg.text_table(HEAD, [_cells(r) for r in rows]) + agg.wrapped([_note(settings)])


def ablation_markdown(rows: Sequence[dict[str, Any]], settings: dict[str, Any]) -> str:
    lines = [
        f"# Ablations: scenario `{settings['scenario']}`",
        "",
        f"![success, median time and contacts against each factor]({PLOT_FILE})",
        "",
        _note(settings),
        "",
        "| " + " | ".join(HEAD) + " |",
        "|" + "---|" * len(HEAD),
    ]
    for r in rows:
        cells = _cells(r)
        cells[0], cells[1] = f"`{cells[0]}`", f"`{cells[1]}`"
        lines.append("| " + " | ".join(cells) + " |")
    ran = describe_backend(settings["backend"], settings["workers"], settings.get("dask_address"))
    lines += [
        "",
        f"Command: `{settings['command']}`; wall time {settings['sweep_wall_s']:.0f} s "
        f"({settings['trials']} distinct trials, {settings['trials_run']} run now; trials ran "
        f"{ran}).",
        "",
    ]
    return "\n".join(lines)


def _bars(ax, x, rows, rate: str, **kw) -> None:
    """``rate``'s percentages of ``rows`` with their Wilson bars (``rate_pct``, ``_lo_pct``,
    ``_hi_pct``)."""
    p, lo, hi = (np.array([r[f"{rate}{end}"] for r in rows], float)
                 for end in ("_pct", "_lo_pct", "_hi_pct"))  # fmt: skip
    # a Wilson bound may miss the rate by a rounding error (10 of 10: 99.99999...)
    below, above = np.maximum(p - lo, 0.0), np.maximum(hi - p, 0.0)
    ax.errorbar(x, p, yerr=[below, above], capsize=3, **kw)


def plot_ablation(rows: Sequence[dict[str, Any]], path: Path, title: str) -> None:
    """One column per factor; rows: success (Wilson bars), median time, runs with contact."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r["factor"] for r in rows))
    most = max(sum(r["factor"] == n for r in rows) for n in names)
    width = max(4.2 * len(names), 6.5, 2.0 + 0.6 * most)
    fig, axes = plt.subplots(3, len(names), figsize=(width, 8.4), squeeze=False)
    for col, name in enumerate(names):
        sel = [r for r in rows if r["factor"] == name]
        categorical = any(isinstance(r["level"], str) for r in sel)
        x = np.arange(len(sel)) if categorical else np.array([r["level"] for r in sel], float)
        line = "" if categorical else "-"  # no line between unordered levels
        top, mid, low = axes[0, col], axes[1, col], axes[2, col]
        _bars(top, x, sel, "success", fmt="o" + line, color="#2e86de", label="within episode")
        _bars(top, x, sel, "success_10s", fmt="s" + line * 2, color="#27ae60", mfc="none",
              label=f"by {HORIZON_S:g} s")  # fmt: skip
        top.set_ylim(-5, 105)
        top.set_ylabel("runs entrapped (%)")
        top.legend(fontsize=7, loc="best")
        med = [np.nan if r["median_success_time_s"] is None else r["median_success_time_s"]
               for r in sel]  # fmt: skip
        mid.plot(x, med, "^" + line, color="#e67e22")
        mid.set_ylabel("median time to success (s)")
        finite = [m for m in med if np.isfinite(m)]
        mid.set_ylim(0, 1.2 * max(finite) if finite else 1.0)
        _bars(low, x, sel, "runs_with_contact", fmt="D" + line, color="#c0392b")
        low.set_ylim(-5, 105)
        low.set_ylabel("runs with a contact (%)")
        low.set_xlabel(FACTORS[name].label if name in FACTORS else name)
        for ax in (top, mid, low):
            ax.grid(alpha=0.3)
            if categorical:
                ax.set_xticks(x)
                ax.set_xticklabels([str(r["level"]) for r in sel], rotation=40, ha="right",
                                   fontsize=7)  # fmt: skip
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=90)
    plt.close(fig)


def run_ablation(
    out_dir: Path,
    *,
    scenario: str = DEFAULT_SCENARIO,
    seeds: int = DEFAULT_SEEDS,
    root_seed: int = 0,
    factors: Sequence[str] | None = None,
    levels: dict[str, Sequence[float | str]] | None = None,
    controller: str = "vgrn",
    duration_s: float | None = None,
    backend: Backend = "processes",
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
    command: str | None = None,
) -> Ablation:
    """Run (or resume) the ablation sweep into ``out_dir``; write CSV, Markdown and plot."""
    if seeds < 1:
        raise ConfigError(f"seeds must be at least 1, got {seeds}")
    if duration_s is not None and not (np.isfinite(duration_s) and duration_s > 0):
        raise ConfigError(f"duration must be positive, got {duration_s}")
    names = list(factors) if factors else [n for n in FACTORS if n != "neighbour_length_m"]
    if len(set(names)) != len(names):
        raise ConfigError(f"factors must be distinct, got {names}")
    builtin_scenario(scenario)  # a one-line error for an unknown scenario
    planned = plan(scenario, names, levels, controller)
    if duration_s is not None:
        planned = [
            (f, lv, c.model_copy(update={"overrides": {**c.overrides, "duration_s": duration_s}}))
            for f, lv, c in planned
        ]
    for _, _, config in planned:
        config.check()  # bad parameters fail here, before the sweep fans out
    workers = resolve_workers(workers)
    out_dir = ensure_writable_dir(Path(out_dir))
    seed_list = trial_seeds(root_seed, seeds)
    spec0 = planned[0][2].resolve()
    settings: dict[str, Any] = {
        "experiment": "ablation",
        "scenario": scenario,
        "d0_note": f" (d0 = {spec0.d0:g} m)",
        "controller": controller,
        "root_seed": root_seed,
        "seeds_count": seeds,
        "duration_s": float(spec0.duration_s),
        "factors": {n: [lv for f, lv, _ in planned if f.name == n] for n in names},
        "command": command or f"vgswarm ablation --out {out_dir} --seeds {seeds}",
    }
    records = run_recorded_sweep(
        [c for _, _, c in planned],
        seed_list,
        out_dir,
        settings,
        backend=backend,
        workers=workers,
        dask_address=dask_address,
        progress=progress,
    )
    settings.update(backend=backend, workers=workers, dask_address=dask_address)
    rows = []
    for factor, level, config in planned:
        spec = config.resolve()
        group = agg.select(records, [trial_key(config, s, spec) for s in seed_list])
        row = {"scenario": scenario, "factor": factor.name, "level": level,
               "controller": config.controller, **summarize_ablation_level(group)}  # fmt: skip
        rows.append({c: row[c] for c in CSV_COLUMNS})
    title = f"Ablations, scenario {scenario}{settings['d0_note']}, vision, {seeds} seeds a level"
    write_files_atomically(
        out_dir,
        {
            CSV_FILE: lambda p: p.write_text(ablation_csv(rows), encoding="utf-8"),
            MD_FILE: lambda p: p.write_text(ablation_markdown(rows, settings), encoding="utf-8"),
            PLOT_FILE: lambda p: plot_ablation(rows, p, title),
            RESULTS_FILE: lambda p: pq.write_table(records, p),
        },
    )
    return Ablation(rows=rows, records=records, settings=settings)
