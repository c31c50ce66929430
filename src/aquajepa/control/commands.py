"""Command-line entry point of this stage: ``aquajepa export`` (the planner as ONNX graphs, docs/deploy.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from aquajepa.cli_errors import check_output_dir, fail
from aquajepa.facts import TRAINING_SEEDS

SEEDS_TEXT = ",".join(map(str, TRAINING_SEEDS))


def register(app: typer.Typer) -> None:
    """Add this stage's sub-commands to ``app``."""

    @app.command("export")
    def export(
        models: Annotated[Path, typer.Option("--models", help="one method's checkpoints: RUN/models/<method>")],
        out: Annotated[Path, typer.Option("--out", help="export folder (new, empty or an earlier export)")],
        seeds: Annotated[str, typer.Option("--seeds", help="ensemble members, comma-separated")] = SEEDS_TEXT,
        camera_size: Annotated[str | None, typer.Option(
            "--camera-size", help="HxW of the camera images the vehicle delivers (default: the models' size)")] = None,
        sonar_size: Annotated[str, typer.Option(
            "--sonar-size", help="BEAMSxBINS of the sonar images the vehicle delivers")] = "96x128",
        execution: Annotated[str, typer.Option(
            "--execution", help="sequence or first, as `aquajepa benchmark --execution`")] = "sequence",
        quantize: Annotated[str, typer.Option(
            "--quantize", help="none (float32) or int8 (the encoders' convolutions; approximate, docs/deploy.md)")] = "none",
        calibration: Annotated[Path | None, typer.Option(
            "--calibration", help="episode store whose train-split observations calibrate --quantize int8")] = None,
    ) -> None:
        """Export an ensemble and the shared planner to ONNX for `aquajepa.deploy` (onnxruntime, no torch)."""
        from aquajepa.parsing import parse_image_size, parse_seeds

        check_output_dir(out)
        try:
            seed_list = parse_seeds(seeds)
            camera = parse_image_size(camera_size) if camera_size else None
            sonar = parse_image_size(sonar_size)
        except ValueError as error:
            fail(str(error))
        if not models.is_dir():
            fail(f"--models {models}: no such directory")
        members = [models / f"seed{s}" for s in seed_list]
        missing = [str(m) for m in members if not m.is_dir()]
        if missing:
            fail(f"--models {models}: missing member checkpoint(s) {', '.join(missing)}")
        try:
            from aquajepa.control.export import export_planner

            manifest = export_planner(members, out, camera_size=camera, sonar_size=sonar, execution=execution,
                                      quantize=quantize, calibration=calibration)
        except ValueError as error:
            fail(" ".join(str(error).split()))
        files = ([m["file"] for m in manifest["members"]] + [manifest[k]["file"] for k in ("fused_encoders", "scorer")
                                                             if k in manifest])
        precision = "int8 encoder convolutions" if manifest["quantization"]["mode"] == "int8" else "float32"
        typer.echo(f"exported {manifest['method']} seeds {','.join(map(str, manifest['seeds']))} "
                   f"({manifest['num_candidates']} candidates, camera {'x'.join(map(str, manifest['camera_size']))}, "
                   f"sonar {'x'.join(map(str, manifest['sonar_size']))}, {precision}) -> {out}: "
                   f"{', '.join(files)}, manifest.json")
