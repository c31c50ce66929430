"""Command-line entry point of this stage: ``aquajepa deploy-bag`` (the exported planner on a recorded bag)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from aquajepa.cli_errors import fail


def _parse_point(text: str, option: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        fail(f"{option} {text!r}: must be three comma-separated numbers (X,Y,Z in m)")
    if not all(math.isfinite(v) for v in (x, y, z)):
        fail(f"{option} {text!r}: must be finite")
    return x, y, z


def register(app: typer.Typer) -> None:
    """Add this stage's sub-commands to ``app``."""

    @app.command("deploy-bag")
    def deploy_bag(
        planner_dir: Annotated[Path, typer.Option("--planner", help="an `aquajepa export --out` folder")],
        bag: Annotated[Path, typer.Option("--bag", help="ROS 2 bag directory (or ROS 1 .bag file)")],
        goal: Annotated[str, typer.Option("--goal", help="goal in the world frame (ENU, m) of the bag's odometry: X,Y,Z")],
        topics: Annotated[Path | None, typer.Option("--topics", help="topic map YAML (default: Stonefish BlueROV2)")] = None,
        steps: Annotated[int | None, typer.Option("--steps", min=1, help="stop after this many 10 Hz ticks")] = None,
        threads: Annotated[int, typer.Option("--threads", min=1, help="onnxruntime threads")] = 1,
    ) -> None:
        """Run the exported planner on a bag's sensors at 10 Hz and print the command of every tick.

        What a robot loop does (docs/deploy.md), with recorded sensors: nothing is sent anywhere.
        Exit 2 (one line) for an unusable export folder or bag.
        """
        from aquajepa.deploy.bag_loop import bag_commands, format_step
        from aquajepa.deploy.planner import OnnxPlanner

        point = _parse_point(goal, "--goal")
        try:
            planner = OnnxPlanner(planner_dir, threads=threads)
            for step in bag_commands(planner, bag, point, topics=topics, max_steps=steps):
                typer.echo(format_step(step))
        except ValueError as error:  # DeployError, BagImportError, a bad topic map
            fail(" ".join(str(error).split()))
