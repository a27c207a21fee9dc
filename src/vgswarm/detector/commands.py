"""``vgswarm render``, ``dataset``, ``train-detector`` and ``eval-detector``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from vgswarm.atomic import ensure_writable_dir
from vgswarm.cliutil import check_out_dir, check_out_file, created_folders, out_parser
from vgswarm.errors import VgswarmError


def _fail(message: str, code: int = 2) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def world_at(scenario: str, time_s: float, seed: int, overrides: list[str] | None = None):
    """The simulated world of ``scenario`` at ``time_s`` (oracle perception, V-GRN)."""
    from vgswarm.registry import make_controller, make_sensor
    from vgswarm.sim.engine import run_episode
    from vgswarm.sim.scenarios import apply_overrides, resolve_scenario
    from vgswarm.sim.world import WorldView

    spec = resolve_scenario(scenario, None, overrides or [])
    dt = spec.control_dt
    spec = apply_overrides(spec, {"duration_s": max(time_s, dt)})
    ep = run_episode(spec, seed, make_controller("vgrn"), make_sensor("oracle", spec))
    k = int(np.clip(round(time_s / dt), 0, ep.time_s.size - 1))
    n = spec.captors
    size = np.array([spec.captor.size_m] * n + [t.vehicle.size_m for t in spec.all_targets])
    return WorldView(
        time_s=float(ep.time_s[k]), position=ep.position[k], velocity=ep.velocity[k],
        yaw=ep.yaw[k], kind=ep.kind, radius=ep.radius, size=size,
        visible=np.ones(ep.kind.shape[0], bool), obstacles=ep.obstacles, n_captors=n,
    )  # fmt: skip


def register(app: typer.Typer) -> None:
    """Add the detector commands to ``app``."""

    @app.command("render")
    def render_cmd(
        scenario: Annotated[str, typer.Option(help="Built-in scenario name.")] = "open",
        time: Annotated[float, typer.Option("--time", help="Scenario time (s).")] = 0.0,
        seed: Annotated[int, typer.Option(help="Episode seed.")] = 0,
        out: Annotated[
            Path, typer.Option(parser=out_parser(), metavar="DIR", help="Output directory.")
        ] = Path("runs/render"),
        set_: Annotated[list[str] | None, typer.Option("--set", help="KEY=VALUE override.")] = None,
        drones: Annotated[str, typer.Option(help="Captor indices, e.g. 0,2 (default: all).")] = "",
    ) -> None:
        """Render what each captor's cameras see at a moment of a scenario (needs `vision`)."""
        from vgswarm.perception.camera import CAMERA_NAMES
        from vgswarm.perception.render import Renderer, RenderScene, save_png, split_stitched

        if not np.isfinite(time) or time < 0:
            _fail(f"--time must be a finite number of seconds >= 0, got {time}")
        if seed < 0:
            _fail(f"--seed must be a non-negative integer, got {seed}")
        try:
            picked = [int(x) for x in drones.split(",") if x.strip()]
        except ValueError:
            _fail(f"--drones expects comma-separated captor indices, got {drones!r}")
        try:
            check_out_dir(out)
            world = world_at(scenario, time, seed, set_)
        except (VgswarmError, ValueError) as exc:
            _fail(str(exc))
        wrong = [o for o in picked if not 0 <= o < world.n_captors]
        if wrong:
            last = world.n_captors - 1
            _fail(f"--drones: no captor {wrong[0]}; {scenario!r} has captors 0-{last}")
        obs = picked or list(range(world.n_captors))
        renderer = Renderer()
        scene = RenderScene.from_world(world)
        frames = renderer.render(scene, obs)
        try:
            # made once the frames exist: a missing extra (the renderer) leaves no folder
            ensure_writable_dir(out)
        except VgswarmError as exc:
            _fail(str(exc))
        boxes = {}
        for o, f in zip(obs, frames, strict=True):
            save_png(str(out / f"drone{o}_stitched.png"), f)
            for c, tile in enumerate(split_stitched(f, renderer.rig)):
                save_png(str(out / f"drone{o}_{CAMERA_NAMES[c]}.png"), tile)
            b = renderer.boxes(scene, o)
            boxes[f"drone{o}"] = [
                {"camera": CAMERA_NAMES[int(c)], "cls": int(k), "body": int(g),
                 "box_xyxy": [round(float(v), 2) for v in bx]}
                for c, k, g, bx in zip(b["camera"], b["cls"], b["gt"], b["box"], strict=True)
            ]  # fmt: skip
        (out / "boxes.json").write_text(json.dumps(
            {"scenario": scenario, "time_s": world.time_s, "seed": seed, "boxes": boxes},
            indent=1) + "\n")  # fmt: skip
        typer.echo(f"wrote {len(obs)} stitched frames and {4 * len(obs)} camera frames to {out}")

    @app.command("dataset")
    def dataset_cmd(
        out: Annotated[
            Path, typer.Option(parser=out_parser(), metavar="DIR", help="Dataset directory.")
        ] = Path("data/vgdet"),
        seed: Annotated[int, typer.Option(help="Dataset seed (splits derive from it).")] = 0,
        train: Annotated[int, typer.Option(help="Training frames (x crops each).")] = 500,
        val: Annotated[int, typer.Option(help="Validation frames (x crops each).")] = 50,
        test: Annotated[int, typer.Option(help="Held-out full frames.")] = 100,
        crop: Annotated[int, typer.Option(help="Crop side (native pixel scale).")] = 320,
        resume: Annotated[bool, typer.Option(help="Keep frames already written.")] = False,
    ) -> None:
        """Render a YOLO-format dataset with exact boxes (needs the `vision` extra)."""
        from vgswarm.detector.dataset import DatasetConfig, generate

        if min(train, val, test) < 0 or crop < 32 or crop > 960:
            _fail("frame counts must be >= 0 and --crop within [32, 960]")
        if seed < 0:
            _fail(f"--seed must be a non-negative integer, got {seed}")
        cfg = DatasetConfig(seed=seed, train_frames=train, val_frames=val, test_frames=test,
                            crop=crop)  # fmt: skip
        try:
            check_out_dir(out)
            with created_folders(out):  # removed again if a missing extra stops it
                path = generate(out, cfg, resume=resume)
        except VgswarmError as err:
            _fail(str(err))
        except OSError as err:
            _fail(f"cannot write the dataset to {str(out)!r}: {err.strerror or err}")
        typer.echo(json.dumps(json.loads((path / "meta.json").read_text())["counts"]))

    @app.command("train-detector")
    def train_cmd(
        data: Annotated[Path, typer.Option(help="Dataset directory (from `dataset`).")] = Path(
            "data/vgdet"
        ),
        run: Annotated[
            Path,
            typer.Option(parser=out_parser("--run"), metavar="DIR", help="Training run directory."),
        ] = Path("runs/vgdet"),
        epochs: Annotated[int, typer.Option(help="Epochs.")] = 60,
        batch: Annotated[int, typer.Option(help="Batch size.")] = 16,
        imgsz: Annotated[int, typer.Option(help="Training size (the dataset's crop).")] = 320,
        threads: Annotated[int, typer.Option(help="Torch CPU threads.")] = 1,
        resume: Annotated[bool, typer.Option(help="Resume the run's last.pt.")] = False,
        init: Annotated[
            Path | None, typer.Option(help="Continue from these weights (.pt).")
        ] = None,
        export: Annotated[
            Path | None,
            typer.Option(
                parser=out_parser("--export"), metavar="FILE", help="Write the ONNX model here."
            ),
        ] = None,
    ) -> None:
        """Train the detector from scratch, offline, and export ONNX (needs the `train` extra)."""
        try:
            from vgswarm.detector.train import TrainConfig, train
        except ImportError as exc:
            _fail(f"training needs the train extra (pip install 'vgswarm[train]'): {exc}")
        if not (data / "data.yaml").exists():
            _fail(f"{data / 'data.yaml'} not found; run `vgswarm dataset --out {data}` first")
        onnx_path = export or run / "vgdet_p2.onnx"
        try:
            check_out_dir(run, "--run")
            check_out_file(onnx_path, "--export")
        except VgswarmError as exc:
            _fail(str(exc))
        cfg = TrainConfig(epochs=epochs, imgsz=imgsz, batch=batch, threads=threads)
        with created_folders(run):  # removed again if training stops before writing anything
            best = train(data / "data.yaml", run, cfg, resume=resume, init=init)
        ship(best, onnx_path, data, run)
        typer.echo(f"exported {onnx_path}")

    @app.command("eval-detector")
    def eval_cmd(
        data: Annotated[Path, typer.Option(help="Dataset directory.")] = Path("data/vgdet"),
        model: Annotated[Path | None, typer.Option(help="ONNX model (default: shipped).")] = None,
        split: Annotated[str, typer.Option(help="Split of full frames.")] = "test",
        limit: Annotated[int | None, typer.Option(help="Evaluate the first N images.")] = None,
        threads: Annotated[int, typer.Option(help="onnxruntime threads.")] = 1,
        json_: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
    ) -> None:
        """AP50 / AP50-95 on held-out rendered frames with the run-time path (onnxruntime)."""
        from vgswarm.detector.evaluate import evaluate

        if limit is not None and limit < 1:
            _fail(f"--limit must be at least 1, got {limit}")
        if threads < 1:
            _fail(f"--threads must be at least 1, got {threads}")
        try:
            res = evaluate(model, data, split, limit, threads)
        except (FileNotFoundError, VgswarmError) as exc:
            _fail(str(exc))
        from vgswarm.detector.dataset import DATASET_VERSION

        if res["dataset_version"] is not None and res["dataset_version"] < DATASET_VERSION:
            typer.echo(
                f"warning: {data} has labels of dataset version {res['dataset_version']} (this is "
                f"{DATASET_VERSION}: objects cut by a border were labelled too large); "
                "regenerate it for comparable numbers",
                err=True,
            )
        if json_:
            typer.echo(json.dumps(res, indent=2))
            return
        typer.echo(f"AP50 {res['ap50']:.4f}  AP50-95 {res['ap50_95']:.4f}  params {res['params']}"
                   f"  {res['ms_per_frame']:.0f} ms/frame  ({res['images']} images)")  # fmt: skip
        for name, c in res["per_class"].items():
            typer.echo(f"  {name:<9} AP50 {c['ap50']:.4f}  AP50-95 {c['ap50_95']:.4f}"
                       f"  ({c['n_gt']} boxes)")  # fmt: skip


def register_calibration(app: typer.Typer) -> None:
    """``record-flights``, ``calibrate-detector`` and ``compare-detectors``."""

    @app.command("record-flights")
    def record_flights_cmd(
        out: Annotated[
            Path, typer.Option(parser=out_parser(), metavar="DIR", help="Flights directory.")
        ] = Path("data/flights"),
        seeds: Annotated[str, typer.Option(help="Flight seeds, e.g. 1-6 or 1,3,100.")] = "1-6",
        model: Annotated[Path | None, typer.Option(help="ONNX model (default: shipped).")] = None,
        threads: Annotated[int | None, typer.Option(help="onnxruntime threads.")] = None,
        progress: Annotated[bool, typer.Option(help="Show progress bars.")] = True,
    ) -> None:
        """Fly, render every captor's cameras and run the CNN on them: the data of
        `calibrate-detector` and `compare-detectors` (needs the `vision` extra; slow: about
        a second per stitched frame on a CPU). Seeds already recorded are kept."""
        from vgswarm.detector.calibrate import parse_seeds
        from vgswarm.detector.flights import record

        try:
            chosen = parse_seeds(seeds) or []
            if not chosen:
                _fail("--seeds names no flight")
            if threads is not None and threads < 1:
                _fail(f"--threads must be at least 1, got {threads}")
            if model is not None and not model.is_file():
                _fail(f"detector model {str(model)!r} not found")
            record(out, chosen, model=model, threads=threads, progress=progress)
        except VgswarmError as err:
            _fail(str(err))
        typer.echo(f"recorded flights {seeds} in {out}")

    @app.command("calibrate-detector")
    def calibrate_detector_cmd(
        data: Annotated[Path, typer.Option(help="Flights directory (`record-flights`).")],
        out: Annotated[
            Path, typer.Option(parser=out_parser(), metavar="PROFILE.json", help="Profile file.")
        ],
        seeds: Annotated[
            str | None, typer.Option(help="Flights to fit on (default: all recorded).")
        ] = None,
        progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    ) -> None:
        """Fit the synthetic detector's measured noise model to the CNN on recorded flights
        and write it as a detector profile (use it with `--detector-profile PROFILE.json`)."""
        from vgswarm.atomic import write_json_atomic
        from vgswarm.detector.calibrate import calibrate_profile, parse_seeds

        if out.suffix != ".json":
            _fail(f"--out expects a .json file name, got {str(out)!r}")
        try:
            check_out_file(out, "--out")
            profile = calibrate_profile(data, parse_seeds(seeds), progress=progress)
            ensure_writable_dir(out.parent if str(out.parent) else Path("."))
            write_json_atomic(out, profile)
        except VgswarmError as err:
            _fail(str(err))
        except OSError as err:
            _fail(f"{str(out)!r} cannot be written: {err.strerror or err}")
        n = sum(profile["measured"]["n_boxes"])
        typer.echo(f"fitted on {n} boxes of flights {profile['provenance']['dataset_seeds']} "
                   f"-> {out}")  # fmt: skip

    @app.command("compare-detectors")
    def compare_detectors_cmd(
        data: Annotated[Path, typer.Option(help="Flights directory (`record-flights`).")],
        profile: Annotated[
            str, typer.Option(help="Detector profile: cnn, ideal or a profile .json.")
        ] = "cnn",
        seeds: Annotated[
            str | None, typer.Option(help="Flights to compare on (default: all recorded).")
        ] = None,
        repeats: Annotated[
            int, typer.Option(help="Synthetic runs pooled (independent draws).")
        ] = 5,
        seed: Annotated[int, typer.Option(help="Seed of the synthetic detector's draws.")] = 0,
        json_: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
        full: Annotated[
            bool, typer.Option(help="With --json: add both detectors' full statistics.")
        ] = False,
        progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
    ) -> None:
        """The CNN against the synthetic detector with a profile on the same rendered frames:
        recall, edge error and false positives per short-side size bin."""
        from vgswarm.detector.calibrate import agreement, compare, parse_seeds
        from vgswarm.detector.flights import flight_files
        from vgswarm.perception.synthetic import DetectorNoise

        if repeats < 1:
            _fail(f"--repeats must be at least 1, got {repeats}")
        try:
            noise = DetectorNoise.preset(profile)
        except ValueError as err:
            _fail(f"--profile: {err}")
        except VgswarmError as err:
            _fail(str(err))
        try:
            files = flight_files(data, parse_seeds(seeds))
            result = compare(files, noise, seed, progress and not json_, repeats)
        except VgswarmError as err:
            _fail(str(err))
        problems = agreement(result)
        result["agree"] = not problems
        result["disagreements"] = problems
        if json_:
            if not full:
                result.pop("cnn")
                result.pop("synthetic")
            typer.echo(json.dumps(result))
            return
        typer.echo(f"{'bin px':>12} {'boxes':>6} {'CNN rec':>8} {'syn rec':>8} "
                   f"{'CNN edge':>9} {'syn edge':>9}")  # fmt: skip

        def f(x):
            return "-" if x is None else f"{x:.3f}"

        bins = result["bins_px"]
        for k, n in enumerate(result["n_boxes"]):
            typer.echo(f"{bins[k]:>5g}-{bins[k + 1]:<6g} {n:>6} {f(result['cnn_recall'][k]):>8} "
                       f"{f(result['synthetic_recall'][k]):>8} "
                       f"{f(result['cnn_edge_err_px'][k]):>9} "
                       f"{f(result['synthetic_edge_err_px'][k]):>9}")  # fmt: skip
        typer.echo(f"false positives per frame: CNN {result['cnn_fp_per_frame']:.4f}, "
                   f"synthetic {result['synthetic_fp_per_frame']:.4f}")  # fmt: skip
        typer.echo("agree" if not problems else "disagree: " + "; ".join(problems))


def ship(best: Path, onnx_path: Path, data: Path, run: Path) -> dict:
    """Export ``best`` to ``onnx_path`` and write its metadata JSON beside it (parameters,
    training config, dataset seed and config)."""
    from vgswarm.detector.train import count_parameters, export_onnx

    export_onnx(best, onnx_path)
    meta_path = data / "meta.json"
    dataset_meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    cfg_path = run / "train_config.json"
    info = {
        "model": onnx_path.name,
        "params": count_parameters(best),
        "size_bytes": onnx_path.stat().st_size,
        "train_config": json.loads(cfg_path.read_text()) if cfg_path.exists() else {},
        "dataset": dataset_meta,
    }
    onnx_path.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
    return info
