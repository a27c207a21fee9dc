"""The ``vgswarm`` command line."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from vgswarm import __version__
from vgswarm.cliutil import (
    check_out_dir,
    check_out_file,
    created_folders,
    names_help,
    out_parser,
)
from vgswarm.cliutil import fail as _fail
from vgswarm.errors import ConfigError, VgswarmError
from vgswarm.registry import CONTROLLERS, DEFAULT_CONTROLLER, DEFAULT_PERCEPTION, SENSORS
from vgswarm.sim.scenarios import scenario_names

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Vision-based GRN swarm entrapment: simulate, evaluate, reproduce the paper.\n\n"
    "Scenario files and every --set key: docs/scenarios.md, or `vgswarm scenarios --keys`.",
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

SCENARIO_HELP = names_help("Built-in scenario", scenario_names(), "open")
CONTROLLER_HELP = names_help("Controller", list(CONTROLLERS), DEFAULT_CONTROLLER)
PERCEPTION_HELP = names_help(
    "Perception (rendered needs the vision extra)", list(SENSORS), DEFAULT_PERCEPTION
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"vgswarm {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: Annotated[
        bool | None,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = None,
) -> None:
    """The options before any command (``--version``)."""


@app.command("scenarios")
def scenarios_cmd(
    show: Annotated[
        str | None,
        typer.Option(
            "--show",
            metavar="NAME",
            help="Print every setting of scenario NAME as a scenario file (YAML) to start from.",
        ),
    ] = None,
    keys: Annotated[
        bool, typer.Option("--keys", help="Print the scenario-file and --set reference.")
    ] = False,
) -> None:
    """List the built-in scenarios with one-line descriptions."""
    from vgswarm.sim.scenarios import builtin_scenario, scenario_file_text

    if show is not None and keys:
        _fail("give either --show or --keys, not both")
    if keys:
        from vgswarm.scenario_reference import reference_markdown

        typer.echo(reference_markdown(), nl=False)
        return
    if show is not None:
        try:
            typer.echo(scenario_file_text(builtin_scenario(show)), nl=False)
        except VgswarmError as err:
            _fail(str(err))
        return
    names = scenario_names()
    width = max(len(n) for n in names)
    for name in names:
        typer.echo(f"{name:<{width}}  {builtin_scenario(name).description}")


@app.command("run")
def run_cmd(
    scenario: Annotated[str | None, typer.Option(help=SCENARIO_HELP, show_default=False)] = None,
    scenario_file: Annotated[
        Path | None, typer.Option(help="TOML or YAML scenario file (instead of --scenario).")
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", help="Override a scenario parameter: KEY=VALUE (repeatable)."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Random seed; same seed, same episode.")] = 0,
    duration: Annotated[float | None, typer.Option(help="Episode length (s).")] = None,
    controller: Annotated[str | None, typer.Option(help=CONTROLLER_HELP)] = None,
    param: Annotated[
        list[str] | None,
        typer.Option(
            "--param",
            help="Override a V-GRN parameter: KEY=VALUE (repeatable), e.g. "
            "field.target_length_m=15 or departures.spreading=false.",
        ),
    ] = None,
    perception: Annotated[str | None, typer.Option(help=PERCEPTION_HELP)] = None,
    ranging: Annotated[
        Path | None, typer.Option(help="Ranging calibration file (from `vgswarm calibrate`).")
    ] = None,
    camera_model: Annotated[
        str | None,
        typer.Option(
            help="Lens of vision perception: equidistant (default), pinhole or sine "
            "(shipped ranging coefficients for each; --ranging must match the lens)."
        ),
    ] = None,
    detector_profile: Annotated[
        str | None,
        typer.Option(
            help="Noise of the synthetic detector (vision perception): ideal (the hand-set "
            "default), cnn (measured from the shipped CNN) or a profile .json from "
            "`vgswarm calibrate-detector`."
        ),
    ] = None,
    threads: Annotated[
        int,
        typer.Option(
            help="Threads that share each tick (detector, local map, V-GRN controller) by "
            "blocks of drones; pays from about 30 drones. The same result for any number."
        ),
    ] = 1,
    out: Annotated[
        Path | None,
        typer.Option(
            parser=out_parser(),
            metavar="DIR",
            help="Output directory (an older run's outputs in it are replaced). "
            "Default: runs/SCENARIO-CONTROLLER-seedSEED.",
        ),
    ] = None,
    record: Annotated[
        Path | None,
        typer.Option(
            parser=out_parser("--record"),
            metavar="FILE.rrd",
            help="Also write a Rerun recording (.rrd) of the episode.",
        ),
    ] = None,
    json_: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Run one episode and write trajectory, config, summary and a picture."""
    from vgswarm.metrics import outcome_text
    from vgswarm.registry import make_controller, make_sensor
    from vgswarm.results import write_run
    from vgswarm.sim.engine import run_episode
    from vgswarm.sim.scenarios import apply_overrides, resolve_scenario

    if scenario is None and scenario_file is None:
        scenario = "open"
    if scenario is not None and scenario_file is not None:
        _fail("give either --scenario or --scenario-file, not both")
    if seed < 0:
        _fail(f"--seed must be a non-negative integer, got {seed}")
    from vgswarm.atomic import interrupt_exit_code, sigterm_as_interrupt

    # SIGTERM (a scheduler's stop) ends the run as Ctrl-C does
    with sigterm_as_interrupt(), created_folders() as folders:
        try:
            spec = resolve_scenario(scenario, scenario_file, set_ or [])
            if duration is not None:
                spec = apply_overrides(spec, {"duration_s": duration})
            params = controller_params(param or [])
            ctrl = make_controller(controller or DEFAULT_CONTROLLER, threads=threads, params=params)
            sensor = make_sensor(
                perception or DEFAULT_PERCEPTION,
                spec,
                None if ranging is None else str(ranging),
                noise=None if detector_profile is None else {"profile": detector_profile},
                camera_model=camera_model,
                threads=threads,
            )
            out_dir = out or Path("runs") / f"{spec.name}-{ctrl.name}-seed{seed}"
            # checked before the episode runs: a long run must not end in a lost output
            check_out_dir(out_dir)
            if record is not None:
                if record.suffix != ".rrd":
                    _fail(f"--record expects a .rrd file name, got {str(record)!r}")
                if importlib.util.find_spec("rerun") is None:
                    _fail("--record needs the viz extra: pip install 'vgswarm[viz]'")
                check_out_file(record, "--record")
            folders.make(out_dir)
            from importlib.metadata import version

            from vgswarm.startup import compile_once

            compile_once(lambda message: typer.echo(message, err=True))
            episode = run_episode(spec, seed, ctrl, sensor, progress=progress and not json_)
            extra = {**(_sensor_config(sensor) or {}), "numba": version("numba")}
            if threads > 1:
                extra["threads"] = threads
            if params:
                extra["controller_params"] = params
            if record is not None:
                try:
                    from vgswarm.viz.rerun_replay import record_episode
                except ImportError:
                    _fail("--record needs the viz extra: pip install 'vgswarm[viz]'")
                folders.make(record.parent)
                extra = {**(extra or {}), "replay": record_episode(episode, record)}
            timing = _stage_timing(sensor)
            summary = write_run(
                episode,
                out_dir,
                extra_config=extra,
                extra_summary={"perception_timing_ms": timing} if timing else None,
            )
        except VgswarmError as err:
            _fail(str(err))
        except KeyboardInterrupt as err:
            how = "terminated" if interrupt_exit_code(err) == 143 else "interrupted"
            _fail(f"{how}; no results were written", code=interrupt_exit_code(err))
    if json_:
        typer.echo(json.dumps(summary, indent=2))
    else:
        typer.echo(
            f"{spec.name} seed {seed}: {outcome_text(summary)}; {summary['collisions']} "
            f"captor collisions; {summary['realtime_factor']}x real time after "
            f"{summary['startup_s']:.1f} s start-up -> {out_dir}"
        )


def controller_params(items: list[str]) -> dict[str, str]:
    """``["field.theta=0.4"]`` -> ``{"field.theta": "0.4"}`` (the controller checks names and
    values); ConfigError on an item without ``=``."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--param expects KEY=VALUE, got {item!r}")
        out[key.strip()] = value.strip()
    return out


def _unwrapped(sensor: object, attribute: str) -> object | None:
    """The first sensor with ``attribute`` through wrappers (``inner``, e.g. the range gate)."""
    while sensor is not None and not hasattr(sensor, attribute):
        sensor = getattr(sensor, "inner", None)
    return sensor


def _sensor_config(sensor: object) -> dict | None:
    """The resolved settings of a camera sensor (lens, ranging file, noise), for config.json."""
    config = getattr(_unwrapped(sensor, "config"), "config", None)
    if config is None or not hasattr(config, "model_dump"):
        return None
    return {"perception_config": config.model_dump(mode="json")}


def _stage_timing(sensor: object) -> dict[str, float] | None:
    """Per-stage mean timing of a sensor that keeps one (rendered perception), else None."""
    sensor = _unwrapped(sensor, "timing_summary")
    return None if sensor is None else sensor.timing_summary()


@app.command("figures")
def figures_cmd(
    out: Annotated[
        Path, typer.Option(parser=out_parser(), metavar="DIR", help="Output directory.")
    ] = Path("runs/figures"),
) -> None:
    """Draw the V-GRN field and pattern gallery (open, pillar, lanes, cone)."""
    from vgswarm.viz.field import field_gallery

    with created_folders() as folders:
        try:
            check_out_dir(out)
            folders.make(out)
        except VgswarmError as err:
            _fail(str(err))
        info = field_gallery(out / "vgrn_fields.png")
    for name, item in info.items():
        typer.echo(
            f"{name:<20} C_P={item['level']:.4f} feasible={item['feasible']} "
            f"along/across={item['ratio_y_x']:.2f}"
        )
    typer.echo(f"-> {out / 'vgrn_fields.png'}")


@app.command("calibrate")
def calibrate_cmd(
    out: Annotated[
        Path,
        typer.Option(
            parser=out_parser(), metavar="FILE", help="Where to write the coefficients (JSON)."
        ),
    ] = Path("ranging.json"),
    camera_model: Annotated[str, typer.Option(help="pinhole, equidistant or sine.")] = (
        "equidistant"
    ),
    noise: Annotated[str, typer.Option(help="Detector noise preset: default or none.")] = (
        "default"
    ),
    seed: Annotated[int, typer.Option(help="Seed of the calibration flights.")] = 0,
    json_: Annotated[bool, typer.Option("--json", help="Print the fit as JSON.")] = False,
) -> None:
    """Fly the ranging calibration in the simulator (eq. 1 labels) and fit D = alpha A^beta."""
    from vgswarm.perception.ranging import calibrate
    from vgswarm.perception.synthetic import DetectorNoise

    if seed < 0:
        _fail(f"--seed must be a non-negative integer, got {seed}")

    try:
        preset = DetectorNoise.preset(noise)
    except (KeyError, ValueError) as err:
        _fail(f"--noise: {err}")
    with created_folders() as folders:
        try:
            check_out_file(out)
            result = calibrate(camera_model, noise=preset, seed=seed)
            folders.make(out.parent)
            result.model.save(out)
        except ValueError as err:  # VgswarmError included
            _fail(str(err))
        except OSError as err:
            _fail(f"cannot write {str(out)!r}: {err.strerror}")
    report = json.loads(out.read_text())
    if json_:
        typer.echo(json.dumps(report, indent=2))
    else:
        fly = "" if camera_model == "equidistant" else f" --camera-model {camera_model}"
        typer.echo(
            f"calibrated {camera_model} ranging -> {out} (fly: vgswarm run{fly} --ranging {out})"
        )


@app.command("eval-ranging")
def eval_ranging_cmd(
    out: Annotated[
        Path, typer.Option(parser=out_parser(), metavar="DIR", help="Output directory.")
    ] = Path("runs/eval-ranging"),
    ranging: Annotated[Path | None, typer.Option(help="Ranging calibration file.")] = None,
    noise: Annotated[str, typer.Option(help="Detector noise preset: default or none.")] = (
        "default"
    ),
    seed: Annotated[int, typer.Option(help="Seed.")] = 0,
    json_: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Position error of the vision chain against ground truth over 0-15 m, all bearings."""
    from vgswarm.atomic import write_json_atomic
    from vgswarm.perception.ranging import RangingModelError
    from vgswarm.perception.vision import VisionConfig, evaluate_ranging, plot_ranging_errors

    if seed < 0:
        _fail(f"--seed must be a non-negative integer, got {seed}")

    with created_folders() as folders:
        try:
            check_out_dir(out)
            config = VisionConfig(ranging_path=None if ranging is None else str(ranging))
            config = config.with_noise(noise)
            evaluation = evaluate_ranging(config, seed=seed)
            folders.make(out)
        except VgswarmError as err:
            _fail(str(err))
        except (RangingModelError, KeyError, ValueError, OSError) as err:
            _fail(str(err))
        evaluation.to_csv(out / "ranging_error.csv")
        plot_ranging_errors(evaluation, out / "ranging_error.png")
        write_json_atomic(out / "summary.json", evaluation.to_dict())
    summary = evaluation.summary
    if json_:
        typer.echo(json.dumps(summary, indent=2))
    else:
        typer.echo(
            f"mean relative position error within 10 m: "
            f"{summary['mean_rel_error_within_10m_pct']:.2f} % "
            f"(p95 {summary['p95_rel_error_within_10m_pct']:.2f} %) -> {out}"
        )


def _register_plugins() -> None:
    from vgswarm.experiments.commands import register as register_experiments

    register_experiments(app)
    from vgswarm.detector.commands import register as register_detector
    from vgswarm.detector.commands import register_calibration

    register_detector(app)
    register_calibration(app)


_register_plugins()


# The optional extras (pyproject.toml) and the top-level modules that only they install.
EXTRA_OF_MODULE = {
    "numba": "fast",
    "llvmlite": "fast",
    "onnxruntime": "vision",
    "moderngl": "vision",
    "glcontext": "vision",
    "torch": "train",
    "torchvision": "train",
    "ultralytics": "train",
    "onnx": "train",
    "onnxslim": "train",
    "imageio": "viz",
    "rerun": "viz",
    "pettingzoo": "rl",
    "gymnasium": "rl",
    "dask": "cluster",
    "distributed": "cluster",
    "msgpack": "airsim",
    "pymavlink": "px4",
}


def missing_extra_message(err: ImportError) -> str | None:
    """The one-line advice for a module that an optional extra installs, else None."""
    name = (getattr(err, "name", None) or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(name)
    if extra is None:
        return None
    hint = " (install torch first: docs/detector.md)" if extra == "train" else ""
    return (
        f"this command needs {name!r}, from the {extra} extra: pip install 'vgswarm[{extra}]'{hint}"
    )


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except KeyboardInterrupt:
        typer.echo("error: interrupted", err=True)
        sys.exit(130)
    except ImportError as err:
        message = missing_extra_message(err)
        if message is None:
            raise
        typer.echo(f"error: {message}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
