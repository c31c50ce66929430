"""The single ``aquajepa`` command. Each stage registers its own sub-commands."""

from __future__ import annotations

import typer

from aquajepa import cli_errors
from aquajepa.benchmark import commands as benchmark_commands
from aquajepa.control import commands as control_commands
from aquajepa.data import commands as data_commands
from aquajepa.deploy import commands as deploy_commands
from aquajepa.evaluation import commands as evaluation_commands
from aquajepa.models import commands as models_commands
from aquajepa.pipeline import commands as pipeline_commands
from aquajepa.pipeline.config import preset_data
from aquajepa.sim import commands as sim_commands
from aquajepa.train import commands as train_commands

app = typer.Typer(no_args_is_help=True, add_completion=False,
                  help="AquaJEPA: simulate a BlueROV2 Heavy, collect episodes, train the world-model family, "
                       "plan in closed loop and report the paper's tables. Start with `aquajepa reproduce "
                       "--preset quick --out runs/quick`.")

sim_commands.register(app)
data_commands.register(app, preset_data=preset_data)  # presets are the pipeline's; the data stage gets a reader
for stage in (models_commands, train_commands, control_commands, deploy_commands, benchmark_commands,
              evaluation_commands, pipeline_commands):
    stage.register(app)
cli_errors.install(app)  # a refused path or a full disk: one line and exit 2 / 1, never a traceback


@app.command("version")
def version() -> None:
    """Print the package version."""
    from aquajepa import __version__

    typer.echo(__version__)


def main() -> None:
    app()
