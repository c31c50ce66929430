"""Trainer: learning, determinism, resume, NaN handling, checkpoints, selection, evaluation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from aquajepa.evaluation.prediction import evaluate_prediction, summarize_prediction
from aquajepa.train.checkpoint import CheckpointError, load_world_model, read_config, read_metrics
from aquajepa.train.config import TrainConfig
from aquajepa.train.metrics import CONDITIONS, METRIC_COLUMNS
from aquajepa.train.synthetic import SyntheticWindowDataset
from aquajepa.train.trainer import NonFiniteLossError, selection_score, train_method

SIZE = (16, 24)


@pytest.fixture(scope="module")
def train_set() -> SyntheticWindowDataset:
    return SyntheticWindowDataset(256, SIZE, seed=0)


@pytest.fixture(scope="module")
def val_set() -> SyntheticWindowDataset:
    return SyntheticWindowDataset(96, SIZE, seed=1)


def weights(directory: Path) -> dict[str, torch.Tensor]:
    return load_file(str(directory / "model.safetensors"))


def test_training_lowers_every_loss_and_action_rank_beats_chance(train_set, val_set, tmp_path) -> None:
    # 12 epochs x 16 steps of batch 16 = 192 optimizer steps.
    out = train_method("aquajepa_base", 11, train_set, val_set, tmp_path / "base",
                       TrainConfig(epochs=12, batch_size=16), progress=False)
    history = read_metrics(out)["history"]
    first, last = history[0]["train"], history[-1]["train"]
    assert set(first) == {"latent", "velocity", "sonar", "cross_modal", "action", "total"}
    for term in first:
        assert last[term] < first[term], (term, first[term], last[term])
    selected = read_metrics(out)["validation"]
    # Chance is 0.5: the commands shape the future here. Over ~77 active validation windows one
    # epoch's rank has a sampling std of ~0.06, so the rise is asserted on the best epoch, and the
    # selected epoch must at least not be below chance.
    assert max(h["validation"]["action_rank"] for h in history) > 0.6
    assert selected["action_rank"] > 0.5
    assert selected["no_action_gap"] > 0
    # Held-out velocity error improves on the first epoch's. (Whether 192 steps at 16 x 24 beat the
    # zero predictor, ~0.043 m/s, depends on the thread count's rounding: 0.038-0.044 measured.)
    assert min(h["validation"]["velocity_mae"] for h in history[1:]) < 0.9 * history[0]["validation"]["velocity_mae"]


def test_same_seed_same_weights_and_resume_equals_uninterrupted(train_set, val_set, tmp_path) -> None:
    small = SyntheticWindowDataset(64, SIZE, seed=5)
    one, two, three = (TrainConfig(epochs=e, batch_size=16) for e in (1, 2, 3))
    a = train_method("aquajepa_robust", 7, small, val_set, tmp_path / "a", two, progress=False)
    b = train_method("aquajepa_robust", 7, small, val_set, tmp_path / "b", two, progress=False)
    c = train_method("aquajepa_robust", 7, small, val_set, tmp_path / "c", one, progress=False)
    # Writes a kill interrupted: ours (.<name>.<random>.tmp) and safetensors' own (.tmp<random>).
    torn = [c / "last" / ".state.pt.k1ll3d.tmp", c / ".tmpoANoru"]
    for path in torn:
        path.write_text("half")
    c = train_method("aquajepa_robust", 7, small, val_set, tmp_path / "c", two, progress=False)  # resumes
    assert not any(path.exists() for path in torn)
    d = train_method("aquajepa_robust", 8, small, val_set, tmp_path / "d", two, progress=False)
    state_a = torch.load(a / "last" / "state.pt", weights_only=False)["model"]
    for other in (b, c):
        state = torch.load(other / "last" / "state.pt", weights_only=False)["model"]
        assert all(torch.equal(state_a[k], state[k]) for k in state_a)
        assert read_metrics(other)["history"] == read_metrics(a)["history"]
    state_d = torch.load(d / "last" / "state.pt", weights_only=False)["model"]
    assert not all(torch.equal(state_a[k], state_d[k]) for k in state_a)
    # A finished run returns at once; resuming under another method is refused.
    assert train_method("aquajepa_robust", 7, small, val_set, tmp_path / "a", two, progress=False) == a
    with pytest.raises(ValueError, match="cannot resume"):
        train_method("wo_ema", 7, small, val_set, tmp_path / "a", three, progress=False)


class PoisonedDataset(SyntheticWindowDataset):
    """The same windows with a NaN in one proprio reading."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.tensors["proprio"] = self.tensors["proprio"].clone()
        self.tensors["proprio"][3, 4] = math.nan


def test_nan_stops_training_and_keeps_the_last_good_checkpoint(val_set, tmp_path) -> None:
    clean = SyntheticWindowDataset(64, SIZE, seed=5)
    out = train_method("supervised", 3, clean, val_set, tmp_path / "run", TrainConfig(epochs=1, batch_size=16),
                       progress=False)
    good = weights(out)
    poisoned = PoisonedDataset(64, SIZE, seed=5)
    poisoned.proprio_mean, poisoned.proprio_std = clean.proprio_mean, clean.proprio_std
    with pytest.raises(NonFiniteLossError, match=r"non-finite training loss .* epoch 2 .*last good checkpoint"):
        train_method("supervised", 3, poisoned, val_set, out, TrainConfig(epochs=2, batch_size=16), progress=False)
    assert read_config(out)["epoch"] == 1
    after = weights(out)
    assert all(torch.equal(good[k], after[k]) for k in good)
    load_world_model(out)  # still loadable


def test_checkpoint_round_trip_and_schema_mismatch(train_set, val_set, tmp_path) -> None:
    out = train_method("recurrent", 5, train_set, val_set, tmp_path / "rec", TrainConfig(epochs=1, batch_size=64),
                       progress=False)
    config = json.loads((out / "config.json").read_text())
    assert config["schema_version"] == 1 and config["method"] == "recurrent" and config["seed"] == 5
    assert config["image_size"] == list(SIZE) and len(config["proprio_mean"]) == 15
    assert set(json.loads((out / "metrics.json").read_text())) >= {"selected_epoch", "validation", "history"}
    model = load_world_model(out)
    assert (model.method, model.seed, model.image_size, model.training) == ("recurrent", 5, SIZE, False)
    batch = val_set.get_batch(range(4))
    again = load_world_model(out).predict(batch, batch["actions"], batch["dt"])
    torch.testing.assert_close(model.predict(batch, batch["actions"], batch["dt"])["dv"], again["dv"])

    config["schema_version"] = 999
    (out / "config.json").write_text(json.dumps(config))
    with pytest.raises(CheckpointError, match="schema_version 999"):
        load_world_model(out)
    with pytest.raises(CheckpointError, match="config.json not found"):
        load_world_model(tmp_path / "missing")


def test_selection_score_penalizes_low_rank_and_negative_gap() -> None:
    good = {"velocity_mae": 0.01, "zero_velocity_mae": 0.02, "action_rank": 0.7, "no_action_gap": 0.01}
    assert selection_score(good, "composite") == pytest.approx(0.5 + 0.5 * 0.3)
    low_rank = dict(good, action_rank=0.5)
    assert selection_score(low_rank, "composite") == pytest.approx(0.5 + 0.25 + 0.5 + 2.0 * 0.05)
    negative_gap = dict(good, no_action_gap=-0.002)
    assert selection_score(negative_gap, "composite") == pytest.approx(0.65 + 0.5 + 50 * 0.002)
    # A more accurate but action-insensitive epoch loses to an action-sensitive one.
    insensitive = {"velocity_mae": 0.008, "zero_velocity_mae": 0.02, "action_rank": 0.45, "no_action_gap": -0.001}
    assert selection_score(insensitive, "composite") > selection_score(good, "composite")
    assert selection_score(insensitive, "velocity") < selection_score(good, "velocity")
    assert selection_score(dict(good, velocity_mae=math.nan), "composite") == math.inf


def test_evaluate_prediction_rows_conditions_and_summary(train_set, val_set, tmp_path) -> None:
    dirs = [train_method(m, s, train_set, val_set, tmp_path / f"{m}{s}", TrainConfig(epochs=1, batch_size=64),
                         progress=False)
            for m, s in (("state_only", 1), ("state_only", 2), ("aquajepa_robust", 1))]
    results = evaluate_prediction(dirs, val_set, batch_size=40)
    assert len(results) == 3 * len(CONDITIONS)
    assert list(results.columns[:3]) == ["method", "seed", "condition"]
    assert set(METRIC_COLUMNS) <= set(results.columns)
    assert results[list(METRIC_COLUMNS)].notna().all().all()
    state = results[results.method == "state_only"].set_index(["seed", "condition"])
    for seed in (1, 2):  # camera/sonar do not exist for state-only: those interventions change nothing
        for metric in METRIC_COLUMNS:
            assert state.loc[(seed, "camera_absent"), metric] == pytest.approx(state.loc[(seed, "nominal"), metric])
        assert state.loc[(seed, "dvl_absent"), "velocity_mae"] != state.loc[(seed, "nominal"), "velocity_mae"]
    robust = results[results.method == "aquajepa_robust"].set_index("condition")
    assert robust.loc["camera_absent", "latent_cosine_error"] != robust.loc["nominal", "latent_cosine_error"]
    summary = summarize_prediction(results)
    row = summary[(summary.method == "state_only") & (summary.condition == "nominal")].iloc[0]
    assert row["n_seeds"] == 2
    assert row["velocity_mae_mean"] == pytest.approx(state.xs("nominal", level="condition")["velocity_mae"].mean())
    assert row["velocity_mae_std"] > 0
    with pytest.raises(ValueError, match="unknown condition"):
        evaluate_prediction(dirs, val_set, conditions=("fog",))


def test_cli_train_and_evaluate_prediction(monkeypatch, tmp_path) -> None:
    import typer
    from typer.testing import CliRunner

    import aquajepa.data.windows as windows
    from aquajepa.evaluation import commands as evaluation_commands
    from aquajepa.train import commands

    def fake_window_dataset(store_path, split, image_size=(96, 128), horizon=5):
        return SyntheticWindowDataset(48, tuple(image_size), seed={"train": 0, "val": 1, "test": 2}[split])

    monkeypatch.setattr(windows, "WindowDataset", fake_window_dataset)
    app = typer.Typer()
    commands.register(app)
    evaluation_commands.register(app)
    store = tmp_path / "store.zarr"
    store.mkdir()
    runner = CliRunner()
    result = runner.invoke(app, ["train", "--method", "aquajepa_c", "--seed", "4", "--data", str(store),
                                 "--out", str(tmp_path / "runs"), "--epochs", "1", "--batch-size", "16",
                                 "--image-size", "16x24", "--no-progress"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "runs" / "aquajepa_c" / "seed4" / "model.safetensors").is_file()
    result = runner.invoke(app, ["evaluate-prediction", "--checkpoint", str(tmp_path / "runs"), "--data", str(store),
                                 "--out", str(tmp_path / "pred")])
    assert result.exit_code == 0, result.output
    import pandas as pd

    frame = pd.read_parquet(tmp_path / "pred" / "prediction.parquet")
    assert len(frame) == len(CONDITIONS) and set(frame.method) == {"aquajepa_c"}
    assert (tmp_path / "pred" / "prediction_summary.csv").is_file()
    bad = runner.invoke(app, ["train", "--method", "nope", "--data", str(store), "--out", str(tmp_path)])
    assert bad.exit_code != 0 and "unknown method" in bad.output


def test_iterate_batches_same_windows_with_and_without_get_batch(val_set) -> None:
    from aquajepa.train.batches import iterate_batches

    class ItemsOnly(torch.utils.data.Dataset):
        def __len__(self) -> int:
            return len(val_set)

        def __getitem__(self, index: int):
            return val_set[index]

    fast = list(iterate_batches(val_set, 40, shuffle=True, generator=torch.Generator().manual_seed(3)))
    slow = list(iterate_batches(ItemsOnly(), 40, shuffle=True, generator=torch.Generator().manual_seed(3)))
    assert [b["actions"].shape[0] for b in fast] == [40, 40, 16]
    for a, b in zip(fast, slow, strict=True):
        assert all(torch.equal(a[k], b[k]) for k in a)
    assert len(list(iterate_batches(val_set, 40, drop_last=True))) == 2
