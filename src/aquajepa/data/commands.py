"""Command-line entry points of this stage (registered on the top-level ``aquajepa`` app).

``aquajepa collect``, ``aquajepa data info``, ``aquajepa data validate``, ``aquajepa data import-bag``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NoReturn

import typer

from aquajepa.cli_errors import EXIT_INVALID, cap_workers, check_output_dir, fail, positive_finite
from aquajepa.parsing import parse_image_size

# preset name or path -> its data section ({"episodes", "duration", "image_size", "seed"}); raises
# ValueError naming the file and key. Presets are the pipeline's: the top-level CLI passes one in.
PresetDataReader = Callable[[str], Mapping[str, Any]]


def _parse_size(text: str) -> tuple[int, int]:
    try:
        return parse_image_size(text)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None


def _fail(message: str, code: int = 1) -> NoReturn:
    fail(message, code)  # one `error:` line, as every command (aquajepa.cli_errors)


def register(app: typer.Typer, preset_data: PresetDataReader | None = None) -> None:
    """Add this stage's sub-commands to ``app``; ``preset_data`` serves ``collect --preset`` (without
    it the option is refused)."""
    data_app = typer.Typer(no_args_is_help=True, help="Inspect, validate and import episode datasets.")
    app.add_typer(data_app, name="data")

    @app.command("collect")
    def collect_command(
        out: Path = typer.Option(..., "--out", help="Store directory (created, or resumed if same settings)."),
        preset: str | None = typer.Option(None, "--preset", help="Take episodes, duration, image size and seed "
                                          "from a preset (smoke, quick, paper or a YAML path); explicit options win."),
        episodes: int | None = typer.Option(None, "--episodes", help="Episodes, split 80/10/10 by whole episode "
                                            "[default: 150, or the preset's]."),
        workers: int = typer.Option(2, "--workers", help="Parallel simulator processes."),
        image_size: str | None = typer.Option(None, "--image-size", help="Camera HxW in pixels [default: 96x128]."),
        duration: float | None = typer.Option(None, "--duration", callback=positive_finite,
                                              help="Seconds per episode, 10 Hz ticks [default: 30]."),
        seed: int | None = typer.Option(None, "--seed", help="Base seed of scenarios, policy and splits [default: 0]."),
        max_attempts: int = typer.Option(3, "--max-attempts", help="Tries per episode before it is failed."),
        progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
    ) -> None:
        """Collect the training corpus: randomized scenarios, exploration policy, fail-closed checks."""
        from aquajepa.data.collect import CollectConfig, collect
        from aquajepa.data.store import StoreBusy, StoreError

        check_output_dir(out)
        workers = cap_workers(workers)
        sizes: dict[str, Any] = {"episodes": 150, "duration": 30.0, "image_size": (96, 128), "seed": 0}  # the paper's corpus
        if preset is not None:
            if preset_data is None:
                _fail("--preset: presets are not available to this command", code=2)
            try:
                sizes = dict(preset_data(preset))
            except ValueError as exc:
                _fail(str(exc), code=EXIT_INVALID)
        try:
            config = CollectConfig(
                episodes=sizes["episodes"] if episodes is None else episodes,
                duration=sizes["duration"] if duration is None else duration,
                image_size=sizes["image_size"] if image_size is None else _parse_size(image_size),
                seed=sizes["seed"] if seed is None else seed, max_attempts=max_attempts)
        except ValueError as exc:  # an option out of range: invalid input
            _fail(str(exc), code=EXIT_INVALID)
        try:
            summary = collect(config, out, workers=workers, progress=progress)
        except StoreBusy as exc:
            _fail(str(exc), code=3)
        except (StoreError, ValueError) as exc:
            _fail(str(exc))
        for eid, why in summary["incomplete_found"].items():
            outcome = "still missing" if eid in summary["failed_ids"] else "collected again"
            typer.secho(f"{eid} was incomplete ({why}; left by an interrupted or concurrent writer): {outcome}",
                        err=True, fg=typer.colors.YELLOW)
        for rejection in summary["rejections"]:
            typer.secho(f"rejected {rejection['episode_id']} attempt {rejection['attempt']}: {rejection['reason']}",
                        err=True, fg=typer.colors.YELLOW)
        typer.echo(f"{out}: {summary['written']} written, {summary['skipped']} already present, "
                   f"{summary['failed']} failed, {len(summary['rejections'])} rejected attempts "
                   f"in {summary['seconds']:.1f} s")
        if summary["failed"]:
            _fail(f"episodes failed every attempt: {summary['failed_ids']}", code=2)

    @data_app.command("info")
    def info_command(
        path: Path = typer.Argument(..., help="Episode store directory."),
        as_json: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    ) -> None:
        """Counts, durations and per-split statistics of a store."""
        from rich.console import Console
        from rich.table import Table

        from aquajepa.data.store import EpisodeStore, StoreError

        try:
            summary = EpisodeStore.open(path).summary()
        except StoreError as exc:
            _fail(str(exc))
        if as_json:
            typer.echo(json.dumps(summary, indent=1))
            return
        table = Table(title=f"{path} (schema v{summary['schema_version']}, config {summary['config_hash']}, "
                            f"aquajepa {summary['package_version']})")
        for column in ("split", "episodes", "ticks", "minutes", "mean episode s", "DVL valid", "mean |v| m/s",
                       "mean |u|"):
            table.add_column(column)
        for split, row in summary["splits"].items():
            table.add_row(split, f"{row['episodes']}/{row['planned']}", str(row["ticks"]),
                          f"{row['duration_s'] / 60:.1f}", f"{row['mean_episode_s']:.1f}",
                          f"{row['dvl_valid_fraction']:.2f}", f"{row['mean_dvl_speed']:.3f}",
                          f"{sum(row['mean_abs_command']) / max(1, len(row['mean_abs_command'])):.3f}")
        console = Console()
        console.print(table)
        console.print(f"rejected attempts recorded: {summary['rejections']}")

    @data_app.command("validate")
    def validate_command(path: Path = typer.Argument(..., help="Episode store directory.")) -> None:
        """Check every episode (schema, checksums) and the manifest; non-zero exit on any problem."""
        from aquajepa.data.store import EpisodeStore, StoreError

        try:
            store = EpisodeStore.open(path)
            problems = store.validate()
        except StoreError as exc:
            _fail(str(exc))
        if problems:
            for problem in problems:
                typer.secho(problem, err=True, fg=typer.colors.RED)
            _fail(f"{path}: {len(problems)} problem(s)")
        typer.echo(f"{path}: {len(store.finished_ids())} episodes valid (schema v{store.manifest['schema_version']})")

    @data_app.command("import-bag")
    def import_bag_command(
        bags: list[Path] = typer.Argument(..., help="ROS 1 .bag files or ROS 2 bag directories."),
        out: Path = typer.Option(..., "--out", help="Store directory (created or extended)."),
        topics: Path | None = typer.Option(None, "--topics", help="Topic map YAML (default: Stonefish BlueROV2)."),
        tolerance: float | None = typer.Option(None, "--tolerance", help="Max sample age / gap in s (map default)."),
        split: str | None = typer.Option(None, "--split", help="train/val/test for all bags (default 80/10/10)."),
        episode_duration: float | None = typer.Option(None, "--episode-duration", help="Cut bags into episodes of s."),
        seed: int = typer.Option(0, "--seed", help="Seed of the split assignment."),
        name: str | None = typer.Option(None, "--name", help="Episode name of the (single) bag "
                                        "[default: the bag's file name]."),
    ) -> None:
        """Import bags into the episode schema, resampled to 10 Hz; fails closed naming topic and time.

        Exit 2 (one line, nothing written) for a bag, topic map or store that cannot be imported.
        """
        from aquajepa.data.rosbag import import_bags, load_topic_map
        from aquajepa.data.store import StoreBusy, StoreError

        if name is not None and len(bags) != 1:
            _fail(f"--name names one bag, got {len(bags)} bags", 2)
        check_output_dir(out)
        try:
            topic_map = load_topic_map(topics, tolerance_s=tolerance)
            written = import_bags(bags, out, topic_map, split=split, seed=seed, episode_duration=episode_duration,
                                  names=None if name is None else [name])
        except StoreBusy as exc:  # the importer takes the store's writer lock in EpisodeStore.create
            _fail(str(exc), code=3)
        except (StoreError, ValueError, OSError) as exc:
            _fail(" ".join(str(exc).split()), 2)
        typer.echo(f"{out}: imported {len(written)} episode(s): {', '.join(written) or '-'}")
