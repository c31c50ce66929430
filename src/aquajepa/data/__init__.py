"""data stage: the episode schema, the Zarr episode store, the fail-closed collector, causal
training windows and ROS bag import (see docs/data.md).

Public surface: ``aquajepa.data.schema`` (``Episode``, ``validate_episode``, ``SCHEMA_VERSION``),
``aquajepa.data.store`` (``EpisodeStore``), ``aquajepa.data.collect`` (``CollectConfig``,
``collect``), ``aquajepa.data.windows`` (``WindowDataset``, ``observation_to_tensors``,
``sonar_profile``), ``aquajepa.data.rosbag`` (``import_bags``, ``load_topic_map``) and
``aquajepa.data.synthetic`` (simulator-free stores for tests). Import the submodules directly:
this package imports nothing heavy.
"""
