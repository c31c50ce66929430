"""AquaJEPA: action-conditioned multimodal world models of underwater robots.

Stages, in the order an observation travels: ``sim`` (MuJoCo BlueROV2 Heavy and its sensors),
``data`` (episode store and training windows), ``models`` (the JEPA family and baselines),
``train`` (objective and trainer), ``control`` (shared planner, reactive controller),
``evaluation`` (prediction metrics, closed loop, statistics, report), ``pipeline`` (presets,
job graph, executors).
"""

__version__ = "0.1.0"
