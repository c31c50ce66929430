"""benchmark stage: the paired closed-loop studies (SPEC section 7, docs/evaluation.md).

Public surface: ``aquajepa.benchmark.studies`` (the study registry ``STUDIES``, ``ControllerSpec``,
``controller_keys``, ``study_controllers``, ``study_size``; light, no torch), ``.plan`` (factorial
scenario plans), ``.shards`` (``ShardStore``, ``load_trajectory``, ``RECORD_COLUMNS``),
``.runner`` (``run_study``), ``.scenes`` (the one reader of saved episodes into a drawable
scene) and ``.plots`` (top-down plot and episode video). The rollout itself (controllers, the
lockstep loop) is the control stage's (``aquajepa.control.rollout``). Import the submodules
directly: this package imports nothing heavy.
"""
