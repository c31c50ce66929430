"""Published files follow the user's umask (0666 & ~umask), not the 0600 of a private temporary."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
import torch
from matplotlib.figure import Figure

from aquajepa.atomic import atomic_write, atomic_write_text
from aquajepa.evaluation.figures import save_figure
from aquajepa.evaluation.report import write_report
from aquajepa.evaluation.report_synthetic import synthetic_prediction_metrics
from aquajepa.models.registry import get
from aquajepa.models.world_model import WorldModel
from aquajepa.train.checkpoint import save_checkpoint

# umask -> (file mode, folder mode)
MODES = {0o022: (0o644, 0o755), 0o077: (0o600, 0o700), 0o002: (0o664, 0o775)}


@pytest.fixture(params=sorted(MODES), ids=lambda m: f"umask{m:03o}")
def umask(request) -> int:
    previous = os.umask(request.param)
    yield request.param
    os.umask(previous)


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_atomic_write_publishes_the_umask_mode_even_over_a_private_replacement(umask, tmp_path) -> None:
    def private_write(tmp: Path) -> None:  # as safetensors does: its own 0600 file renamed over tmp
        other = tmp.with_name("private")
        other.write_bytes(b"x")
        other.chmod(0o600)
        os.replace(other, tmp)

    atomic_write(tmp_path / "plain.bin", lambda tmp: tmp.write_bytes(b"x"))
    atomic_write(tmp_path / "replaced.bin", private_write)
    assert _mode(tmp_path / "plain.bin") == _mode(tmp_path / "replaced.bin") == MODES[umask][0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain.bin", "replaced.bin"]


def test_checkpoint_files_follow_the_umask(umask, tmp_path) -> None:
    model = WorldModel(get("recurrent"), (16, 24), torch.zeros(15), torch.ones(15), seed=1)
    directory = save_checkpoint(model, tmp_path / "ckpt", {"selected_epoch": 0})
    names = sorted(p.name for p in directory.iterdir())
    assert names == ["config.json", "metrics.json", "model.safetensors"]
    assert {name: _mode(directory / name) for name in names} == dict.fromkeys(names, MODES[umask][0])


def test_report_tables_figures_and_folder_follow_the_umask(umask, tmp_path) -> None:
    run = tmp_path / "run"
    (run / "prediction").mkdir(parents=True)
    synthetic_prediction_metrics(seeds=(11,)).to_parquet(run / "prediction" / "metrics.parquet")
    index = write_report(run, n_draws=20)
    file_mode, folder_mode = MODES[umask]
    assert _mode(index.parent) == folder_mode  # the report folder itself (built aside, renamed)
    tables = sorted((index.parent / "tables").glob("prediction.*"))
    assert [p.suffix for p in tables] == [".csv", ".md", ".tex"]
    assert {_mode(p) for p in [index, *tables]} == {file_mode}

    figure = Figure(figsize=(1, 1))
    figure.add_subplot().plot([0, 1])
    assert {_mode(p) for p in save_figure(figure, tmp_path / "fig")} == {file_mode}


def test_pipeline_records_follow_the_umask_set_after_import(umask, tmp_path) -> None:
    atomic_write_text(tmp_path / "_job.json", "{}")
    assert _mode(tmp_path / "_job.json") == MODES[umask][0]
