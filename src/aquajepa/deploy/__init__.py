"""deploy stage: the exported planner on a robot's computer, with onnxruntime and numpy only.

``aquajepa export`` (``control.export``) writes the ONNX graphs and ``manifest.json``;
:class:`OnnxPlanner` loads them and plans (``plan`` for B vehicles, ``act`` at 10 Hz for one).
Importing this package imports neither torch nor the simulator (tests/deploy checks it); see
docs/deploy.md.
"""

from aquajepa.deploy.manifest import FORMAT_VERSION, DeployError, read_manifest
from aquajepa.deploy.planner import OnnxPlanner, Plan, PlannerState

__all__ = ["FORMAT_VERSION", "DeployError", "OnnxPlanner", "Plan", "PlannerState", "read_manifest"]
