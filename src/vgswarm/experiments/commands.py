"""``vgswarm table1``, ``suite``, ``robustness``, ``ablation``, ``eval-surrogate`` and
``animate``; ``register(app)`` adds them.

Kept out of ``cli.py`` so that the experiments layer owns its commands; errors are one line on
stderr and a non-zero exit, as everywhere in the CLI.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from vgswarm.cliutil import check_out_dir, check_out_file, created_folders, names_help, out_parser
from vgswarm.errors import VgswarmError
from vgswarm.registry import CONTROLLERS, DEFAULT_CONTROLLER, DEFAULT_PERCEPTION, SENSORS

# The sweep commands share how they run: one definition of each option.
BackendOption = Annotated[str, typer.Option(help="serial, processes or dask.")]
WorkersOption = Annotated[int | None, typer.Option(help="Parallel workers (default: all cores).")]
DaskAddressOption = Annotated[
    str | None, typer.Option(help="Dask scheduler address (default: a local cluster).")
]
ProgressOption = Annotated[bool, typer.Option(help="Show a progress bar.")]


ControllerOption = Annotated[
    str | None, typer.Option(help=names_help("Controller", list(CONTROLLERS), DEFAULT_CONTROLLER))
]
PerceptionOption = Annotated[
    str | None,
    typer.Option(help=names_help("Perception", list(SENSORS), DEFAULT_PERCEPTION)),
]


def _out_option(default: str | None) -> object:
    shown = f" Default: {default}." if default else ""
    return typer.Option(
        parser=out_parser(), metavar="DIR", show_default=False, help=f"Output directory.{shown}"
    )


def _fail(message: str, code: int = 2) -> None:
    # a copy of cli._fail: importing cli here would be circular (cli imports this module)
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def parse_distances(text: str) -> list[float]:
    """``"6,10,14"`` -> ``[6.0, 10.0, 14.0]``; raises ValueError with a readable message."""
    parts = [p.strip() for p in text.split(",")]
    if not parts or any(not p for p in parts):
        raise ValueError(f"--distances expects comma-separated numbers like 6,10,14, got {text!r}")
    values = []
    for part in parts:
        try:
            value = float(part)
        except ValueError:
            raise ValueError(
                f"--distances expects comma-separated numbers like 6,10,14; {part!r} is not one"
            ) from None
        if not value > 0 or value == float("inf"):
            raise ValueError(f"--distances must be positive and finite, got {part!r}")
        values.append(value)
    return values


def _resumable(out_dir: Path, run):
    """Run a sweep: bad input, Ctrl-C or SIGTERM end with one line; finished trials stay for a
    rerun. SIGTERM ends it as Ctrl-C does (workers killed), with exit code 143. A sweep that
    fails before it stores anything leaves no folder behind."""
    from vgswarm.atomic import interrupt_exit_code, sigterm_as_interrupt

    try:
        check_out_dir(out_dir)
    except VgswarmError as err:
        _fail(str(err))
    with created_folders(out_dir):
        try:
            with sigterm_as_interrupt():
                return run()
        except VgswarmError as err:
            _fail(str(err))
        except KeyboardInterrupt as err:
            how = "terminated" if interrupt_exit_code(err) == 143 else "interrupted"
            _fail(
                f"{how}; finished trials are kept in {out_dir / 'trials'}: rerun the same "
                "command to resume",
                code=interrupt_exit_code(err),
            )


def table1_cmd(
    runs: Annotated[int, typer.Option(help="Runs (seeds) per initial distance.")] = 20,
    distances: Annotated[
        str, typer.Option(help="Initial average distances d0 (m), comma-separated.")
    ] = "6,10,14",
    perception: PerceptionOption = None,
    controller: ControllerOption = None,
    root_seed: Annotated[
        int, typer.Option(help="Root seed; every trial seed derives from it.")
    ] = 0,
    duration: Annotated[
        float, typer.Option(help="Episode length (s); 15 s covers the 14 s horizon.")
    ] = 15.0,
    out: Annotated[Path | None, _out_option("runs/table1-CONTROLLER-PERCEPTION")] = None,
    backend: BackendOption = "processes",
    workers: WorkersOption = None,
    dask_address: DaskAddressOption = None,
    progress: ProgressOption = True,
    realism: Annotated[
        str | None,
        typer.Option(
            help="Realism profile: ideal, airsim or field. Default: the scenario's "
            "(airsim); another profile adds -REALISM to the default --out."
        ),
    ] = None,
) -> None:
    """Reproduce paper Table 1: success at 6/10/14 s and speed against d0 (scenario open).

    Writes table1.csv, table1.md (beside the paper), table1_success.png and sweep.json.

    Each trial is kept as DIR/trials/KEY.parquet: rerun the same command to resume.
    """
    from vgswarm.experiments.runner import BACKENDS
    from vgswarm.experiments.table1 import run_table1, table1_text

    if runs < 1:
        _fail(f"--runs must be at least 1, got {runs}")
    if root_seed < 0:
        _fail(f"--root-seed must be a non-negative integer, got {root_seed}")
    if workers is not None and workers < 1:
        _fail(f"--workers must be at least 1, got {workers}")
    if backend not in BACKENDS:
        _fail(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if not duration > 0:
        _fail(f"--duration must be positive, got {duration}")
    try:
        d0 = parse_distances(distances)
    except ValueError as err:
        _fail(str(err))
    controller = controller or DEFAULT_CONTROLLER
    perception = perception or DEFAULT_PERCEPTION
    from vgswarm.realism import DEFAULT_REALISM, REALISM_PROFILES

    if realism is not None and realism not in REALISM_PROFILES:
        _fail(f"--realism must be one of {', '.join(REALISM_PROFILES)}, got {realism!r}")
    suffix = "" if realism in (None, DEFAULT_REALISM) else f"-{realism}"
    out_dir = out or Path("runs") / f"table1-{controller}-{perception}{suffix}"
    result = _resumable(
        out_dir,
        lambda: run_table1(
            out_dir,
            runs=runs,
            distances=d0,
            controller=controller,
            perception=perception,
            root_seed=root_seed,
            duration_s=duration,
            backend=backend,  # type: ignore[arg-type]
            workers=workers,
            dask_address=dask_address,
            progress=progress,
            realism=realism,
        ),
    )
    typer.echo(table1_text(result.rows, result.settings), nl=False)
    typer.echo(f"-> {out_dir}/table1.csv (every column), table1.md, table1_success.png")


def animate_cmd(
    run_dir: Annotated[Path, typer.Argument(help="A directory written by `vgswarm run`.")],
    out: Annotated[
        Path | None,
        typer.Option(
            parser=out_parser(),
            metavar="FILE",
            help="Output .gif or .mp4 (default RUN_DIR/animation.gif).",
        ),
    ] = None,
    fps: Annotated[float, typer.Option(help="Frames per second.")] = 10.0,
    every: Annotated[
        int | None, typer.Option(help="Draw every K-th control tick (default: real time).")
    ] = None,
    progress: ProgressOption = True,
) -> None:
    """Render a run as a top-view animation (GIF; MP4 needs ffmpeg)."""
    from vgswarm.atomic import interrupt_exit_code, sigterm_as_interrupt
    from vgswarm.viz.animate import animate_run

    with created_folders() as folders, sigterm_as_interrupt():
        try:
            if out is not None:
                check_out_file(out)
                folders.track(out.parent)
            path = animate_run(run_dir, out, fps=fps, every=every, progress=progress)
        except VgswarmError as err:
            _fail(str(err))
        except KeyboardInterrupt as err:
            _fail("interrupted; no animation was written", code=interrupt_exit_code(err))
    typer.echo(f"-> {path}")


def parse_names(text: str, option: str) -> list[str]:
    """``"open, faults"`` -> ``["open", "faults"]``; raises ValueError on empty items."""
    parts = [p.strip() for p in text.split(",")]
    if not parts or any(not p for p in parts):
        raise ValueError(f"{option} expects comma-separated names, got {text!r}")
    return parts


def _check_sweep_options(seeds: int, root_seed: int, workers: int | None, backend: str) -> None:
    from vgswarm.experiments.runner import BACKENDS

    if seeds < 1:
        _fail(f"--seeds must be at least 1, got {seeds}")
    if root_seed < 0:
        _fail(f"--root-seed must be a non-negative integer, got {root_seed}")
    if workers is not None and workers < 1:
        _fail(f"--workers must be at least 1, got {workers}")
    if backend not in BACKENDS:
        _fail(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")


def _command_line(name: str, options: dict[str, object]) -> str:
    """The command as a user would type it, for the report's "how this was made"."""
    parts = ["vgswarm", name]
    for key, value in options.items():
        if value is None:
            continue
        parts += [f"--{key}", str(value)]
    return " ".join(parts)


def suite_cmd(
    out: Annotated[Path, _out_option("runs/suite")] = Path("runs/suite"),
    seeds: Annotated[int, typer.Option(help="Seeds (runs) per scenario and method.")] = 10,
    root_seed: Annotated[int, typer.Option(help="Root seed; every seed derives from it.")] = 0,
    scenarios: Annotated[
        str | None, typer.Option(help="Comma-separated scenarios (default: every registered).")
    ] = None,
    duration: Annotated[
        float | None, typer.Option(help="Override every episode's length (s).")
    ] = None,
    backend: BackendOption = "processes",
    workers: WorkersOption = None,
    dask_address: DaskAddressOption = None,
    progress: ProgressOption = True,
) -> None:
    """Every scenario x {V-GRN+vision, V-GRN+oracle, baseline+vision}: report with figures.

    Writes DIR/report.md (figures first, then the per-scenario, comparison and paired
    tables), DIR/figures/, DIR/suite.csv, DIR/paired.csv, DIR/results.parquet and sweep.json.
    Rerun to resume.
    """
    from vgswarm.experiments.suite import run_suite, suite_text

    _check_sweep_options(seeds, root_seed, workers, backend)
    names = None
    if scenarios is not None:
        try:
            names = parse_names(scenarios, "--scenarios")
        except ValueError as err:
            _fail(str(err))
    if duration is not None and not duration > 0:
        _fail(f"--duration must be positive, got {duration}")
    command = _command_line(
        "suite",
        {"out": out, "seeds": seeds, "root-seed": root_seed or None, "scenarios": scenarios,
         "duration": duration},
    )  # fmt: skip
    result = _resumable(
        out,
        lambda: run_suite(
            out,
            seeds=seeds,
            root_seed=root_seed,
            scenarios=names,
            duration_s=duration,
            backend=backend,  # type: ignore[arg-type]
            workers=workers,
            dask_address=dask_address,
            progress=progress,
            command=command,
        ),
    )
    s = result.settings
    typer.echo(suite_text(result.rows, result.paired), nl=False)
    typer.echo(
        f"{s['trials']} trials ({s['trials_run']} run now) in {s['sweep_wall_s']:.0f} s, "
        f"figures in {s['episodes_wall_s'] + s['figures_wall_s']:.0f} s"
    )
    typer.echo(f"-> {result.report}")


def robustness_cmd(
    out: Annotated[Path, _out_option("runs/robustness")] = Path("runs/robustness"),
    seeds: Annotated[int, typer.Option(help="Seeds (runs) per level.")] = 5,
    root_seed: Annotated[int, typer.Option(help="Root seed; every seed derives from it.")] = 0,
    factors: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated factors: miss_floor, edge_sigma_frac, latency_s, "
            "failed_captors (default: all)."
        ),
    ] = None,
    duration: Annotated[float, typer.Option(help="Episode length (s).")] = 20.0,
    backend: BackendOption = "processes",
    workers: WorkersOption = None,
    dask_address: DaskAddressOption = None,
    progress: ProgressOption = True,
) -> None:
    """Success and time to success in scenario open (d0 = 10 m) as perception degrades.

    Factors: detection miss probability, box noise, sensing latency, failed captors. Writes
    DIR/robustness.csv (long format), robustness.md, robustness.png, results.parquet.
    """
    from vgswarm.experiments.robustness import robustness_text, run_robustness

    _check_sweep_options(seeds, root_seed, workers, backend)
    names = None
    if factors is not None:
        try:
            names = parse_names(factors, "--factors")
        except ValueError as err:
            _fail(str(err))
    if not duration > 0:
        _fail(f"--duration must be positive, got {duration}")
    command = _command_line(
        "robustness",
        {"out": out, "seeds": seeds, "root-seed": root_seed or None, "factors": factors,
         "duration": duration if duration != 20.0 else None},
    )  # fmt: skip
    result = _resumable(
        out,
        lambda: run_robustness(
            out,
            seeds=seeds,
            root_seed=root_seed,
            factors=names,
            duration_s=duration,
            backend=backend,  # type: ignore[arg-type]
            workers=workers,
            dask_address=dask_address,
            progress=progress,
            command=command,
        ),
    )
    typer.echo(robustness_text(result.rows, result.settings), nl=False)
    typer.echo(f"-> {out}/robustness.csv (every column), robustness.md, robustness.png")


def ablation_cmd(
    out: Annotated[Path | None, _out_option("runs/ablation-SCENARIO")] = None,
    scenario: Annotated[str, typer.Option(help="Built-in scenario (open runs at d0 = 10 m).")] = (
        "open"
    ),
    seeds: Annotated[int, typer.Option(help="Seeds (runs) per level.")] = 10,
    root_seed: Annotated[int, typer.Option(help="Root seed; every seed derives from it.")] = 0,
    factors: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated factors: departures, safe_distance_m, target_length_m, "
            "obstacle_length_m, spread_length_m, neighbour_length_m (paper controllers only) "
            "(default: all but neighbour_length_m)."
        ),
    ] = None,
    levels: Annotated[
        list[str] | None,
        typer.Option(
            help="Levels of one factor, FACTOR=L1,L2,... (repeatable; default: the built-in "
            "levels; departures take names: ours, a departure, paper_safety, paper, "
            "paper_safety+DEPARTURE)."
        ),
    ] = None,
    controller: ControllerOption = None,
    duration: Annotated[
        float | None, typer.Option(help="Episode length (s); default: the scenario's.")
    ] = None,
    backend: BackendOption = "processes",
    workers: WorkersOption = None,
    dask_address: DaskAddressOption = None,
    progress: ProgressOption = True,
) -> None:
    """Which departures from the paper carry the result; safe distance and diffusion lengths.

    One factor at a time, the same seeds at every level.
    Writes DIR/ablation.csv (long format), ablation.md, ablation.png, results.parquet.
    """
    from vgswarm.experiments.ablation import ablation_text, parse_levels, run_ablation

    _check_sweep_options(seeds, root_seed, workers, backend)
    out = out or Path("runs") / f"ablation-{scenario}"
    names = None
    chosen: dict[str, tuple] = {}
    try:
        if factors is not None:
            names = parse_names(factors, "--factors")
        for item in levels or []:
            name, sep, text = item.partition("=")
            if not sep:
                raise ValueError(f"--levels expects FACTOR=L1,L2,..., got {item!r}")
            chosen[name.strip()] = parse_levels(name.strip(), text)
    except ValueError as err:
        _fail(str(err))
    unknown = [n for n in chosen if names is not None and n not in names]
    if unknown:
        _fail(f"--levels names {unknown[0]!r}, which is not among --factors")
    if duration is not None and not duration > 0:
        _fail(f"--duration must be positive, got {duration}")
    command = _command_line(
        "ablation",
        {"out": out, "scenario": scenario, "seeds": seeds, "root-seed": root_seed or None,
         "factors": factors, "controller": controller, "duration": duration},
    )  # fmt: skip
    for item in levels or []:
        command += f" --levels {item}"
    result = _resumable(
        out,
        lambda: run_ablation(
            out,
            scenario=scenario,
            seeds=seeds,
            root_seed=root_seed,
            factors=names,
            levels=chosen,
            controller=controller or DEFAULT_CONTROLLER,
            duration_s=duration,
            backend=backend,  # type: ignore[arg-type]
            workers=workers,
            dask_address=dask_address,
            progress=progress,
            command=command,
        ),
    )
    typer.echo(ablation_text(result.rows, result.settings), nl=False)
    typer.echo(f"-> {out}/ablation.csv (every column), ablation.md, ablation.png")


def eval_surrogate_cmd(
    out: Annotated[Path, _out_option("runs/surrogate")] = Path("runs/surrogate"),
    seeds: Annotated[int, typer.Option(help="Seeds (runs) per arm.")] = 10,
    root_seed: Annotated[int, typer.Option(help="Root seed; every seed derives from it.")] = 0,
    d0: Annotated[float, typer.Option(help="Start distance of the captors (m).")] = 10.0,
    duration: Annotated[float, typer.Option(help="Episode length (s).")] = 20.0,
    profile: Annotated[
        str, typer.Option(help="Detector profile of the synthetic arm: cnn or a .json.")
    ] = "cnn",
    backend: BackendOption = "processes",
    workers: WorkersOption = None,
    progress: ProgressOption = True,
) -> None:
    """Surrogate check: V-GRN in scenario open on rendered frames through the CNN, and on the
    synthetic detector with a measured profile, on the same seeds (needs the vision extra).

    They agree when each success rate lies in the other's 95 % Wilson interval and the
    median success times differ by at most 0.5 s. Writes DIR/surrogate.json, surrogate.md and
    results.parquet; rendered runs are slow on a CPU, so rerun to resume or to add seeds.
    """
    from vgswarm.detector.surrogate import run_surrogate, surrogate_markdown

    _check_sweep_options(seeds, root_seed, workers, backend)
    command = _command_line(
        "eval-surrogate",
        {"out": out, "seeds": seeds, "root-seed": root_seed or None,
         "d0": d0 if d0 != 10.0 else None, "duration": duration if duration != 20.0 else None,
         "profile": profile if profile != "cnn" else None},
    )  # fmt: skip
    result = _resumable(
        out,
        lambda: run_surrogate(
            out, seeds=seeds, root_seed=root_seed, d0_m=d0, duration_s=duration,
            profile=profile, backend=backend, workers=workers,  # type: ignore[arg-type]
            progress=progress, command=command,
        ),
    )  # fmt: skip
    typer.echo(surrogate_markdown(result.report), nl=False)
    typer.echo(f"-> {out}/surrogate.json, surrogate.md, results.parquet")


def register(app: typer.Typer) -> None:
    """Add ``table1``, ``suite``, ``robustness``, ``ablation``, ``eval-surrogate`` and
    ``animate`` to ``app``."""
    app.command("table1")(table1_cmd)
    app.command("suite")(suite_cmd)
    app.command("robustness")(robustness_cmd)
    app.command("ablation")(ablation_cmd)
    app.command("eval-surrogate")(eval_surrogate_cmd)
    app.command("animate")(animate_cmd)
