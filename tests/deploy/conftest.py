"""Shared fixtures of the deploy tests: a tiny trained two-member ensemble and its ONNX export.

Both are session-scoped: training two seeds for a few steps takes seconds, each exported graph
about five (torch.export + the ONNX translation), so every deploy test shares one export.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from deploy_fixtures import IMAGE, METHOD, SEEDS, SONAR


@pytest.fixture(scope="session")
def trained_models(tmp_path_factory) -> Path:
    """RUN/models layout: ``<root>/aquajepa_base/seed11`` and ``seed22``, trained on synthetic windows."""
    from aquajepa.train.config import TrainConfig
    from aquajepa.train.synthetic import SyntheticWindowDataset
    from aquajepa.train.trainer import train_method

    root = tmp_path_factory.mktemp("models")
    train, val = SyntheticWindowDataset(64, IMAGE, seed=0), SyntheticWindowDataset(32, IMAGE, seed=1)
    for seed in SEEDS:
        train_method(METHOD, seed, train, val, root / METHOD / f"seed{seed}", TrainConfig(epochs=2, batch_size=16),
                     progress=False)
    return root


@pytest.fixture(scope="session")
def exported(trained_models, tmp_path_factory) -> Path:
    """The two-member ensemble exported for the simulator's sensors (camera 32x40, sonar 96x128)."""
    from aquajepa.control.export import export_planner

    out = tmp_path_factory.mktemp("export") / "planner"
    export_planner([trained_models / METHOD / f"seed{s}" for s in SEEDS], out, camera_size=IMAGE, sonar_size=SONAR)
    return out


@pytest.fixture(scope="session")
def calibration_store(tmp_path_factory) -> Path:
    """Observations of the simulator's sensors for ``--quantize int8``: two 4 s episodes of the
    data collection (other seeds than the closed loops the tests replay)."""
    from aquajepa.data.collect import CollectConfig, collect

    out = tmp_path_factory.mktemp("calibration") / "store"
    summary = collect(CollectConfig(episodes=2, duration=4.0, image_size=IMAGE, seed=5), out, progress=False)
    assert summary["written"] == 2, summary
    return out


@pytest.fixture(scope="session")
def exported_int8(trained_models, calibration_store, tmp_path_factory) -> Path:
    """The ensemble of ``exported`` with int8 encoder convolutions calibrated on ``calibration_store``."""
    from aquajepa.control.export import export_planner

    out = tmp_path_factory.mktemp("export-int8") / "planner"
    export_planner([trained_models / METHOD / f"seed{s}" for s in SEEDS], out, camera_size=IMAGE, sonar_size=SONAR,
                   quantize="int8", calibration=calibration_store)
    return out
