"""One image-size rule for the models, the preset and the training CLI (narrow images give NaN in bf16)."""

from __future__ import annotations

import pytest
import torch
from typer.testing import CliRunner

from aquajepa.cli import app
from aquajepa.models import registry
from aquajepa.models.image_size import MIN_IMAGE_HEIGHT, MIN_IMAGE_WIDTH, check_image_size
from aquajepa.models.world_model import WorldModel
from aquajepa.pipeline.config import PresetError, load_preset


@pytest.mark.parametrize("size", ["[8, 8]", "[24, 16]", "[96, 16]"])
def test_preset_refuses_image_sizes_the_models_cannot_train_on(size):
    with pytest.raises(PresetError) as error:
        load_preset("smoke", [f"data.image_size={size}"])
    lines = str(error.value).splitlines()
    assert len(lines) == 1 and "data.image_size: image size" in lines[0]
    assert f"width >= {MIN_IMAGE_WIDTH}" in lines[0]


def test_preset_accepts_the_smallest_size_the_models_take():
    assert load_preset("smoke", [f"data.image_size=[{MIN_IMAGE_HEIGHT}, {MIN_IMAGE_WIDTH}]"]).data.image_size == [8, 17]


def test_reproduce_with_a_too_small_image_exits_2_at_config_load(tmp_path):
    out = tmp_path / "run"
    result = CliRunner().invoke(app, ["reproduce", "--preset", "smoke", "--out", str(out),
                                      "--set", "data.image_size=[8,8]"])
    assert result.exit_code == 2
    assert len(result.output.strip().splitlines()) == 1 and "data.image_size" in result.output
    assert not out.exists()


def test_train_cli_and_model_use_the_same_rule(tmp_path):
    result = CliRunner().invoke(app, ["train", "--method", "state_only", "--data", str(tmp_path),
                                      "--out", str(tmp_path / "runs"), "--image-size", "24x16"])
    assert result.exit_code == 2 and f"width >= {MIN_IMAGE_WIDTH}" in result.output
    with pytest.raises(ValueError, match=f"image size 24x16 is too small.*width >= {MIN_IMAGE_WIDTH}"):
        WorldModel(registry.get("state_only"), (24, 16), torch.zeros(15), torch.ones(15))
    assert check_image_size([16, 24]) == (16, 24)
