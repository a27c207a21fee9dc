"""One trial of a sweep: a scenario, a controller, a perception and a seed -> one flat record.

:func:`run_trial` is pure: the record depends only on the config and the seed (apart from
``wall_s``), so trials can run in any process, in any order, and be compared bit for bit.
"""

from __future__ import annotations

import hashlib
import json
import time
from typing import Any

import numpy as np
import pyarrow as pa
from pydantic import BaseModel, ConfigDict, Field

from vgswarm import __version__, metrics
from vgswarm.config import ScenarioSpec
from vgswarm.registry import DEFAULT_CONTROLLER, DEFAULT_PERCEPTION

_COLLISION_KINDS = ("captor-captor", "captor-target", "captor-obstacle", "target-obstacle")


class TrialConfig(BaseModel):
    """What a trial runs, except the seed.

    ``scenario`` is a built-in name or a full scenario dict (the fields of
    :class:`~vgswarm.config.ScenarioSpec`); ``overrides`` are dotted ``--set`` keys applied on
    top (``{"d0": 14, "captor.max_speed_mps": 3}``). ``perception_noise`` overrides fields of
    :class:`~vgswarm.perception.synthetic.DetectorNoise` (camera perception only:
    ``{"miss_floor": 0.2, "edge_sigma_frac": 0.1}``, or ``{"profile": "cnn"}`` for a detector
    profile); empty means the default detector. ``controller_params`` are dotted V-GRN
    parameter overrides (``{"field.target_length_m": 15.0, "departures.spreading": False}``,
    :class:`vgswarm.agent.VgrnParams`); empty means the controller's own.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    scenario: str | dict[str, Any] = "open"
    overrides: dict[str, Any] = Field(default_factory=dict)
    controller: str = DEFAULT_CONTROLLER
    perception: str = DEFAULT_PERCEPTION
    perception_noise: dict[str, float | str] = Field(default_factory=dict)
    controller_params: dict[str, bool | float] = Field(default_factory=dict)

    def resolve(self) -> ScenarioSpec:
        """The validated scenario this trial simulates (raises ScenarioError if invalid)."""
        from vgswarm.sim.scenarios import apply_overrides, builtin_scenario, validate_scenario

        if isinstance(self.scenario, str):
            spec = builtin_scenario(self.scenario)
        else:
            spec = validate_scenario(dict(self.scenario), "trial scenario dict")
        return apply_overrides(spec, self.overrides) if self.overrides else spec

    def check(self) -> ScenarioSpec:
        """Resolve the scenario and build controller and sensor once, so that a bad name fails
        before a sweep fans out rather than in every worker."""
        from vgswarm.registry import make_controller, make_sensor

        spec = self.resolve()
        make_controller(self.controller, params=self.controller_params)
        make_sensor(self.perception, spec, noise=self.perception_noise or None)
        return spec


def trial_key(config: TrialConfig, seed: int, spec: ScenarioSpec | None = None) -> str:
    """Stable 16-hex-digit id of (resolved scenario, controller, perception, seed).

    Hashing the *resolved* scenario means two spellings of the same scenario share results, and
    a changed built-in default does not silently reuse stale ones. It does not include the
    package version: a rerun after a code change resumes; delete the results to recompute.
    ``perception_noise`` and ``controller_params`` enter the hash only when they are not
    empty, so keys of trials without them are the same as before these fields existed.
    """
    spec = config.resolve() if spec is None else spec
    payload = {
        "scenario": spec.model_dump(mode="json"),
        "controller": config.controller,
        "perception": config.perception,
        "seed": int(seed),
    }
    if config.perception_noise:
        payload["perception_noise"] = {
            k: v if isinstance(v, str) else float(v) for k, v in config.perception_noise.items()
        }
    if config.controller_params:
        payload["controller_params"] = dict(config.controller_params)
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


# One row per trial; explicit so that part files written by different workers (and columns that
# are null in every trial so far) always concatenate.
RECORD_SCHEMA = pa.schema(
    [
        ("trial_key", pa.string()),
        ("scenario", pa.string()),
        ("overrides", pa.string()),
        ("controller", pa.string()),
        ("perception", pa.string()),
        ("seed", pa.int64()),
        ("captors", pa.int64()),
        ("targets", pa.int64()),
        ("d0_m", pa.float64()),
        ("duration_s", pa.float64()),
        ("success_time_s", pa.float64()),
        ("first_success_time_s", pa.float64()),
        ("success_time_max_gap_s", pa.float64()),
        ("pattern_success_time_s", pa.float64()),
        ("pattern_first_success_time_s", pa.float64()),
        ("success_hold_s", pa.float64()),
        ("target_success_times_s", pa.list_(pa.float64())),
        ("target_merged_success_times_s", pa.list_(pa.float64())),
        ("success_at_end", pa.bool_()),
        ("first_detection_s", pa.float64()),
        ("time_from_detection_s", pa.float64()),
        ("avg_speed_mps", pa.float64()),
        ("mean_entrapment_error_m", pa.float64()),
        ("entrapment_error_at_success_m", pa.float64()),
        ("final_entrapment_error_m", pa.float64()),
        ("collisions", pa.int64()),
        *[(f"collisions_{k.replace('-', '_')}", pa.int64()) for k in _COLLISION_KINDS],
        ("min_captor_separation_m", pa.float64()),
        ("min_target_distance_m", pa.float64()),
        ("wall_s", pa.float64()),
        ("vgswarm_version", pa.string()),
        ("perception_noise", pa.string()),
        ("controller_params", pa.string()),
    ]
)
RECORD_COLUMNS: tuple[str, ...] = tuple(RECORD_SCHEMA.names)


def _finite(x: float | None) -> float | None:
    return None if x is None or not np.isfinite(x) else float(x)


def run_trial(config: TrialConfig, seed: int) -> dict[str, Any]:
    """Simulate one episode and return its flat record (the columns of :data:`RECORD_SCHEMA`).

    Times are from the episode start; ``None`` means "never" (no success, never detected).
    ``success_time_s`` is when every target is entrapped at once, ``target_success_times_s``
    each target's own success (the ring criterion, :func:`vgswarm.results.summarize`),
    ``target_merged_success_times_s`` its success in a merged pattern (None: never).
    Success times are held success (``success_time_s``, ``success_time_max_gap_s``,
    ``pattern_success_time_s`` and the per-target ones: the criterion held ``success_hold_s``
    from then on, see :func:`vgswarm.results.held_success_times`) unless named ``first_*``
    (the first tick it held at all). ``time_from_detection_s`` runs from first detection to
    held success. ``entrapment_error_at_success_m`` is paper eq. 11 at the held success tick,
    ``final_entrapment_error_m`` at the last tick, ``mean_entrapment_error_m`` averaged over
    every tick. ``avg_speed_mps`` is the mean captor speed from first detection to success
    (to the end if never successful), as in :func:`vgswarm.results.summarize`.
    """
    from vgswarm.registry import make_controller, make_sensor
    from vgswarm.results import success_series, summarize
    from vgswarm.sim.engine import run_episode

    wall0 = time.perf_counter()
    spec = config.resolve()
    episode = run_episode(
        spec,
        int(seed),
        make_controller(config.controller, params=config.controller_params),
        make_sensor(config.perception, spec, noise=config.perception_noise or None),
    )
    summary = summarize(episode)
    n = episode.n_captors
    present = ~episode.failed
    success = summary["success_time_s"]
    first_seen = summary["first_detection_s"]
    at_success = None
    if success is not None:
        # summarize rounds times to ms; pick the tick nearest to it
        k = int(np.argmin(np.abs(episode.time_s - success)))
        at_success = _finite(success_series(episode)["entrapment_error"][k])
    return {
        "trial_key": trial_key(config, seed, spec),
        "scenario": spec.name,
        "overrides": json.dumps(config.overrides, sort_keys=True),
        "controller": config.controller,
        "perception": config.perception,
        "seed": int(seed),
        "captors": n,
        "targets": episode.n_targets,
        "d0_m": float(spec.d0),
        "duration_s": float(episode.time_s[-1]),
        "success_time_s": success,
        "first_success_time_s": summary["first_success_time_s"],
        "success_time_max_gap_s": summary["success_time_max_gap_s"],
        "pattern_success_time_s": summary["pattern_success_time_s"],
        "pattern_first_success_time_s": summary["pattern_first_success_time_s"],
        "success_hold_s": float(spec.success_hold_s),
        "target_success_times_s": [t["success_time_s"] for t in summary["per_target"]],
        "target_merged_success_times_s": [
            t["merged_success_time_s"] for t in summary["per_target"]
        ],
        "success_at_end": bool(summary["success_at_end"]),
        "first_detection_s": first_seen,
        "time_from_detection_s": (
            None if success is None or first_seen is None else round(success - first_seen, 3)
        ),
        "avg_speed_mps": summary["avg_speed_mps"],
        "mean_entrapment_error_m": summary["mean_entrapment_error_m"],
        "entrapment_error_at_success_m": at_success,
        "final_entrapment_error_m": summary["final_entrapment_error_m"],
        "collisions": int(summary["collisions"]),
        **{
            f"collisions_{k.replace('-', '_')}": int(episode.collision_counts.get(k, 0))
            for k in _COLLISION_KINDS
        },
        "min_captor_separation_m": summary["min_captor_separation_m"],
        "min_target_distance_m": _finite(
            metrics.min_target_distance(episode.position[:, :n], episode.position[:, n:], present)
        ),
        "wall_s": round(time.perf_counter() - wall0, 3),
        "vgswarm_version": __version__,
        "perception_noise": json.dumps(config.perception_noise, sort_keys=True),
        "controller_params": json.dumps(config.controller_params, sort_keys=True),
    }
