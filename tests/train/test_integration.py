"""The trainer and evaluation on the data stage's real WindowDataset, and the planner contract."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from aquajepa.data import synthetic, windows
from aquajepa.evaluation.prediction import CONDITIONS, evaluate_prediction
from aquajepa.train.checkpoint import load_world_model
from aquajepa.train.config import TrainConfig
from aquajepa.train.trainer import train_method

SIZE = (32, 40)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    path = tmp_path_factory.mktemp("store") / "store.zarr"
    synthetic.synthetic_store(path, num_episodes=10, num_ticks=30)
    return path


def test_train_and_evaluate_on_window_dataset(store, tmp_path) -> None:
    train = windows.WindowDataset(store, "train", image_size=SIZE)
    val = windows.WindowDataset(store, "val", image_size=SIZE)
    test = windows.WindowDataset(store, "test", image_size=SIZE)
    out = train_method("aquajepa_robust", 11, train, val, tmp_path / "run", TrainConfig(epochs=1), progress=False)
    model = load_world_model(out)
    torch.testing.assert_close(model.proprio_mean, torch.as_tensor(train.proprio_mean))
    frame = evaluate_prediction([out], test)
    assert list(frame.condition) == list(CONDITIONS) and frame.velocity_mae.notna().all()


def test_predict_candidates_on_observation_to_tensors(store, tmp_path) -> None:
    train = windows.WindowDataset(store, "train", image_size=SIZE)
    out = train_method("supervised", 1, train, train, tmp_path / "run", TrainConfig(epochs=1), progress=False)
    model = load_world_model(out)
    rng = np.random.default_rng(0)
    n_envs = 6
    obs = {"camera": rng.integers(0, 256, (n_envs, 60, 80, 3), dtype=np.uint8),
           "sonar": rng.random((n_envs, 24, 32), dtype=np.float32),
           "proprio": rng.normal(size=(n_envs, 15)).astype(np.float32),
           "mask": np.ones((n_envs, 3), np.float32)}
    inputs = windows.observation_to_tensors(obs, model.image_size)
    candidates = torch.rand(n_envs, 9, 5, 8) * 2 - 1
    dt = torch.full((n_envs, 1), 0.5)
    scored = model.predict_candidates(inputs, candidates, dt)
    assert scored["dv"].shape == (n_envs, 9, 3) and torch.isfinite(scored["dv"]).all()
    single = model.predict(inputs, candidates[:, 4], dt)
    torch.testing.assert_close(single["dv"], scored["dv"][:, 4], rtol=2e-2, atol=2e-3)
