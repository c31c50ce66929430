"""AquaJEPA: action-conditioned multimodal world models of underwater robots.

Stages, in the order an observation travels (each imports only the ones before it; see
docs/architecture.md): the bottom modules ``facts``, ``atomic``, ``progress``, ``parsing``,
``cli_errors``; ``sim`` (MuJoCo BlueROV2 Heavy and its sensors), ``data`` (episode store and
training windows), ``models`` (the JEPA family and baselines), ``train`` (recipe, objective,
trainer, prediction metrics), ``control`` (shared planner, reactive controller, the closed-loop
rollout), ``benchmark`` (the paired studies), ``evaluation`` (held-out prediction, statistics,
report), ``pipeline`` (presets, job graph, executors); ``cli`` on top.
"""

__version__ = "0.1.0"
