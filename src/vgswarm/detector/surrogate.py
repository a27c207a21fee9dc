"""The surrogate check, closed loop: does the fast chain (the synthetic detector with the
measured ``cnn`` noise profile) fly like the real one (rendered frames through the CNN)?

Both arms fly scenario ``open`` (d0 = 10 m by default) with V-GRN on the same seeds. They agree
when each arm's success rate lies inside the other's 95 % Wilson interval and their median
success times differ by at most :data:`MEDIAN_TOLERANCE_S`. Rendered episodes are slow on a
CPU (the renderer and the network per camera frame), so the check runs as a resumable sweep:
a rerun with more seeds adds only the new ones.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from vgswarm.atomic import ensure_writable_dir, write_files_atomically
from vgswarm.errors import ConfigError
from vgswarm.experiments import aggregate as agg
from vgswarm.experiments.runner import Backend, resolve_workers, run_recorded_sweep, trial_seeds
from vgswarm.experiments.trial import TrialConfig, trial_key
from vgswarm.metrics import wilson_interval

MEDIAN_TOLERANCE_S = 0.5
ARMS = ("rendered_cnn", "synthetic_cnn_profile")
JSON_FILE, MD_FILE, RESULTS_FILE = "surrogate.json", "surrogate.md", "results.parquet"


@dataclass(frozen=True)
class Surrogate:
    """The check's verdict (``report``, also in ``surrogate.json``) and the trial records."""

    report: dict[str, Any]
    records: Any


def arm_configs(d0_m: float, duration_s: float, profile: str) -> dict[str, TrialConfig]:
    """The two arms: rendered frames and the CNN, and the synthetic detector with ``profile``."""
    overrides = {"d0": float(d0_m), "duration_s": float(duration_s)}
    return {
        ARMS[0]: TrialConfig(scenario="open", overrides=overrides, perception="rendered"),
        ARMS[1]: TrialConfig(
            scenario="open", overrides=overrides, perception="vision",
            perception_noise={"profile": profile},
        ),
    }  # fmt: skip


def arm_summary(times: np.ndarray) -> dict[str, Any]:
    """Success count, rate, its Wilson interval and the median time of one arm's runs."""
    times = np.asarray(times, dtype=float)
    k, n = int(np.isfinite(times).sum()), int(times.size)
    low, high = wilson_interval(k, n)
    return {"runs": n, "successes": k, "rate": k / n if n else float("nan"),
            "rate_ci95": [float(low), float(high)],
            "median_success_s": agg.median_finite(times)}  # fmt: skip


def verdict(a: dict[str, Any], b: dict[str, Any]) -> tuple[bool, list[str]]:
    """Whether two arms agree (rates in each other's interval, medians within the tolerance)
    and, if not, why."""
    reasons = []
    for x, y in ((a, b), (b, a)):
        lo, hi = y["rate_ci95"]
        if not lo <= x["rate"] <= hi:
            reasons.append(f"success rate {x['rate']:.2f} outside [{lo:.2f}, {hi:.2f}]")
    ma, mb = a["median_success_s"], b["median_success_s"]
    if ma is None or mb is None:
        if (ma is None) != (mb is None):
            reasons.append("only one arm has a successful run")
    elif abs(ma - mb) > MEDIAN_TOLERANCE_S:
        reasons.append(f"median success times {ma:.2f} s and {mb:.2f} s differ by more than "
                       f"{MEDIAN_TOLERANCE_S} s")  # fmt: skip
    return not reasons, reasons


def surrogate_markdown(report: dict[str, Any]) -> str:
    """The report as a short Markdown page."""
    lines = [
        "# Surrogate check: rendered frames + CNN against the synthetic detector + profile",
        "",
        f"`{report['command']}`: scenario open, d0 = {report['d0_m']} m, "
        f"{report['seeds_count']} seeds, episodes of {report['duration_s']} s.",
        "",
        "| arm | runs | success | 95 % interval | median success (s) |",
        "|---|---|---|---|---|",
    ]
    for name in ARMS:
        s = report["arms"][name]
        lo, hi = s["rate_ci95"]
        lines.append(f"| {name} | {s['runs']} | {100 * s['rate']:.0f} % | {100 * lo:.0f}-"
                     f"{100 * hi:.0f} % | {agg.fmt(s['median_success_s'], 2)} |")  # fmt: skip
    lines += ["", "**Agree**" if report["agree"] else "**Disagree**: " + "; ".join(
        report["disagreements"])]  # fmt: skip
    return "\n".join(lines) + "\n"


def run_surrogate(
    out_dir: Path,
    *,
    seeds: int = 10,
    root_seed: int = 0,
    d0_m: float = 10.0,
    duration_s: float = 20.0,
    profile: str = "cnn",
    backend: Backend = "processes",
    workers: int | None = None,
    progress: bool = True,
    command: str | None = None,
) -> Surrogate:
    """Run (or resume) the surrogate check into ``out_dir``; write JSON, Markdown, records."""
    if seeds < 1:
        raise ConfigError(f"seeds must be at least 1, got {seeds}")
    for name, value in (("duration", duration_s), ("d0", d0_m)):
        if not (np.isfinite(value) and value > 0):
            raise ConfigError(f"{name} must be positive, got {value}")
    configs = arm_configs(d0_m, duration_s, profile)
    for config in configs.values():
        config.check()  # a bad profile or a missing vision extra fails here, not in a worker
    out_dir = ensure_writable_dir(Path(out_dir))
    seed_list = trial_seeds(root_seed, seeds)
    settings: dict[str, Any] = {
        "experiment": "surrogate", "d0_m": float(d0_m), "duration_s": float(duration_s),
        "profile": profile, "root_seed": root_seed, "seeds_count": seeds,
        "command": command or f"vgswarm eval-surrogate --out {out_dir} --seeds {seeds}",
    }  # fmt: skip
    records = run_recorded_sweep(
        list(configs.values()), seed_list, out_dir, settings, backend=backend,
        workers=resolve_workers(workers), progress=progress,
    )  # fmt: skip
    arms = {}
    for name, config in configs.items():
        spec = config.resolve()
        group = agg.select(records, [trial_key(config, s, spec) for s in seed_list])
        arms[name] = arm_summary(agg.column(group, "success_time_s"))
    agree, reasons = verdict(arms[ARMS[0]], arms[ARMS[1]])
    report = {**settings, "arms": arms, "agree": agree, "disagreements": reasons}
    write_files_atomically(
        out_dir,
        {
            JSON_FILE: lambda p: p.write_text(json.dumps(report, indent=1), encoding="utf-8"),
            MD_FILE: lambda p: p.write_text(surrogate_markdown(report), encoding="utf-8"),
            RESULTS_FILE: lambda p: pq.write_table(records, p),
        },
    )
    return Surrogate(report=report, records=records)
