"""The ``vgswarm`` command line."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from vgswarm.errors import VgswarmError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Vision-based GRN swarm entrapment: simulate, evaluate, reproduce the paper.",
    pretty_exceptions_enable=False,
)


def _fail(message: str, code: int = 2) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


@app.command("scenarios")
def scenarios_cmd() -> None:
    """List the built-in scenarios with one-line descriptions."""
    from vgswarm.sim.scenarios import builtin_scenario, scenario_names

    names = scenario_names()
    width = max(len(n) for n in names)
    for name in names:
        typer.echo(f"{name:<{width}}  {builtin_scenario(name).description}")


@app.command("run")
def run_cmd(
    scenario: Annotated[str | None, typer.Option(help="Built-in scenario name.")] = None,
    scenario_file: Annotated[
        Path | None, typer.Option(help="TOML or YAML scenario file (instead of --scenario).")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a scenario parameter: KEY=VALUE (repeatable)."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed; same seed, same episode.")] = 0,
    duration: Annotated[float | None, typer.Option(help="Episode length (s).")] = None,
    controller: Annotated[str | None, typer.Option(help="Controller name.")] = None,
    perception: Annotated[str | None, typer.Option(help="Perception name.")] = None,
    out: Annotated[Path | None, typer.Option(help="Output directory.")] = None,
    json_: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Run one episode and write trajectory, config, summary and a picture."""
    from vgswarm.registry import (
        DEFAULT_CONTROLLER,
        DEFAULT_PERCEPTION,
        make_controller,
        make_sensor,
    )
    from vgswarm.results import write_run
    from vgswarm.sim.engine import run_episode
    from vgswarm.sim.scenarios import apply_overrides, resolve_scenario

    if scenario is None and scenario_file is None:
        scenario = "open"
    if scenario is not None and scenario_file is not None:
        _fail("give either --scenario or --scenario-file, not both")
    if seed < 0:
        _fail(f"--seed must be a non-negative integer, got {seed}")
    try:
        spec = resolve_scenario(scenario, scenario_file, set_ or [])
        if duration is not None:
            spec = apply_overrides(spec, {"duration_s": duration})
        ctrl = make_controller(controller or DEFAULT_CONTROLLER)
        sensor = make_sensor(perception or DEFAULT_PERCEPTION, spec)
        out_dir = out or Path("runs") / f"{spec.name}-{ctrl.name}-seed{seed}"
        from vgswarm.atomic import ensure_writable_dir

        ensure_writable_dir(out_dir)
        episode = run_episode(spec, seed, ctrl, sensor, progress=progress and not json_)
        summary = write_run(episode, out_dir)
    except VgswarmError as err:
        _fail(str(err))
    except KeyboardInterrupt:
        _fail("interrupted; no results were written", code=130)
    if json_:
        typer.echo(json.dumps(summary, indent=2))
    else:
        succ = summary["success_time_s"]
        outcome = f"entrapped at {succ:.2f} s" if succ is not None else "not entrapped"
        typer.echo(
            f"{spec.name} seed {seed}: {outcome}, {summary['collisions']} collisions, "
            f"{summary['realtime_factor']}x real time -> {out_dir}"
        )


@app.command("figures")
def figures_cmd(
    out: Annotated[Path, typer.Option(help="Output directory.")] = Path("docs/figures"),
) -> None:
    """Draw the V-GRN field and pattern gallery (open, pillar, lanes, cone)."""
    from vgswarm.atomic import ensure_writable_dir
    from vgswarm.viz.field import field_gallery

    try:
        ensure_writable_dir(out)
    except VgswarmError as err:
        _fail(str(err))
    info = field_gallery(out / "vgrn_fields.png")
    for name, item in info.items():
        typer.echo(
            f"{name:<20} C_P={item['level']:.4f} feasible={item['feasible']} "
            f"along/across={item['ratio_y_x']:.2f}"
        )
    typer.echo(f"-> {out / 'vgrn_fields.png'}")


def _register_plugins() -> None:
    from vgswarm.experiments.commands import register as register_experiments

    register_experiments(app)


_register_plugins()


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("error: interrupted", err=True)
        sys.exit(130)


if __name__ == "__main__":
    main()
