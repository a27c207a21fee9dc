"""``vgswarm table1`` and ``vgswarm animate``; ``register(app)`` adds them to the CLI.

Kept out of ``cli.py`` so that the experiments layer owns its commands; errors are one line on
stderr and a non-zero exit, as everywhere in the CLI.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from vgswarm.errors import VgswarmError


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


def table1_cmd(
    runs: Annotated[int, typer.Option(help="Runs (seeds) per initial distance.")] = 20,
    distances: Annotated[
        str, typer.Option(help="Initial average distances d0 (m), comma-separated.")
    ] = "6,10,14",
    perception: Annotated[
        str | None, typer.Option(help="Perception name (default: the registry's).")
    ] = None,
    controller: Annotated[str | None, typer.Option(help="Controller: vgrn or baseline.")] = None,
    root_seed: Annotated[
        int, typer.Option(help="Root seed; every trial seed derives from it.")
    ] = 0,
    duration: Annotated[
        float, typer.Option(help="Episode length (s); 15 s covers the 14 s horizon.")
    ] = 15.0,
    out: Annotated[Path | None, typer.Option(help="Output directory.")] = None,
    backend: Annotated[str, typer.Option(help="serial, processes or dask.")] = "processes",
    workers: Annotated[
        int | None, typer.Option(help="Parallel workers (default: all cores).")
    ] = None,
    dask_address: Annotated[
        str | None, typer.Option(help="Dask scheduler address (default: a local cluster).")
    ] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Reproduce paper Table 1: success at 6/10/14 s and speed against d0 (scenario open).

    Writes table1.csv, table1.md (beside the paper), table1_success.png and sweep.json.

    Each trial is kept as DIR/trials/KEY.parquet: rerun the same command to resume.
    """
    from vgswarm.experiments.runner import BACKENDS
    from vgswarm.experiments.table1 import run_table1, table1_csv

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
    from vgswarm.registry import DEFAULT_CONTROLLER, DEFAULT_PERCEPTION

    controller = controller or DEFAULT_CONTROLLER
    perception = perception or DEFAULT_PERCEPTION
    out_dir = out or Path("runs") / f"table1-{controller}-{perception}"
    try:
        result = run_table1(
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
        )
    except VgswarmError as err:
        _fail(str(err))
    except KeyboardInterrupt:
        _fail(
            f"interrupted; finished trials are kept in {out_dir / 'trials'}: rerun the same "
            "command to resume",
            code=130,
        )
    typer.echo(table1_csv(result.rows), nl=False)
    typer.echo(f"-> {out_dir}/table1.csv, table1.md, table1_success.png")


def animate_cmd(
    run_dir: Annotated[Path, typer.Argument(help="A directory written by `vgswarm run`.")],
    out: Annotated[
        Path | None, typer.Option(help="Output .gif or .mp4 (default RUN_DIR/animation.gif).")
    ] = None,
    fps: Annotated[float, typer.Option(help="Frames per second.")] = 10.0,
    every: Annotated[
        int | None, typer.Option(help="Draw every K-th control tick (default: real time).")
    ] = None,
) -> None:
    """Render a run as a top-view animation (GIF; MP4 needs ffmpeg)."""
    from vgswarm.viz.animate import animate_run

    try:
        path = animate_run(run_dir, out, fps=fps, every=every)
    except VgswarmError as err:
        _fail(str(err))
    except KeyboardInterrupt:
        _fail("interrupted; no animation was written", code=130)
    typer.echo(f"-> {path}")


def register(app: typer.Typer) -> None:
    """Add ``table1`` and ``animate`` to ``app``."""
    app.command("table1")(table1_cmd)
    app.command("animate")(animate_cmd)
