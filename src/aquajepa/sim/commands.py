"""``aquajepa sim ...``: look at the simulator."""

from __future__ import annotations

from pathlib import Path

import typer

from aquajepa.cli_errors import check_output_dir, positive_finite

sim_app = typer.Typer(no_args_is_help=True, help="The embedded BlueROV2 Heavy simulator.")


@sim_app.command("demo")
def demo(out: Path = typer.Option(..., "--out", help="Folder for contact_sheet.png and episode.gif."),
         height: int = typer.Option(96, min=4, help="Camera image height (px)."),
         width: int = typer.Option(128, min=4, help="Camera image width (px)."),
         seconds: float = typer.Option(12.0, callback=positive_finite, help="Length of the animated episode (s).")
         ) -> None:
    """Contact sheet (camera + sonar at Jerlov 0.10-0.25 in the three evaluation layouts) and an episode GIF."""
    check_output_dir(out)
    from aquajepa.sim.demo import contact_sheet, episode_animation
    from aquajepa.sim.sensors import SensorConfig

    sensors = SensorConfig(image_height=height, image_width=width)
    sheet = contact_sheet(out / "contact_sheet.png", sensors)
    typer.echo(f"wrote {sheet}")
    gif = episode_animation(out / "episode.gif", seconds=seconds, sensors=sensors)
    typer.echo(f"wrote {gif}")


def register(app: typer.Typer) -> None:
    """Add ``aquajepa sim`` to ``app``."""
    app.add_typer(sim_app, name="sim")
