"""Presets: the three shipped files, typed validation, ``--set`` overrides, errors that name the key."""

from __future__ import annotations

import pytest
import yaml
from typer.testing import CliRunner

from aquajepa.pipeline.config import PresetError, apply_overrides, load_preset, parse_override
from aquajepa.pipeline.graph import JobGraph
from aquajepa.pipeline.stages import build_jobs


def _write(tmp_path, raw) -> str:
    path = tmp_path / "custom.yaml"
    path.write_text(yaml.safe_dump(raw) if not isinstance(raw, str) else raw)
    return str(path)


def _smoke_raw() -> dict:
    from aquajepa.pipeline.config import resolve_preset_path

    return yaml.safe_load(resolve_preset_path("smoke").read_text())


def test_paper_preset_is_the_papers_scale():
    paper = load_preset("paper")
    assert (paper.data.episodes, paper.data.duration, paper.data.image_size) == (150, 30.0, [96, 128])
    assert (paper.train.epochs, paper.train.batch_size, paper.train.learning_rate) == (18, 64, 3e-4)
    assert paper.train.seeds == [11, 22, 33]
    assert len(paper.train.methods) == 13  # 9 methods + 2 seed-wise controls + their 2 extra ablations
    cl = paper.closed_loop
    cells = len(cl.layouts) * len(cl.jerlov) * len(cl.regimes)
    assert cells == 24 and cl.replicates == 5 and cl.duration == 55.0
    assert len(cl.ensemble.controllers) * cells * cl.replicates == 720
    assert len(cl.seedwise.controllers) * len(cl.seedwise.seeds) * cells * cl.replicates == 2160
    assert cl.calibration.enabled and len(cl.calibration.controllers) * cells * cl.replicates == 360


def test_every_preset_builds_a_graph_and_smoke_is_small():
    sizes = {name: len(JobGraph(build_jobs(load_preset(name)))) for name in ("smoke", "quick", "paper")}
    assert sizes["smoke"] < sizes["quick"] <= sizes["paper"]
    smoke = load_preset("smoke")
    assert smoke.data.episodes * smoke.data.duration <= 60 and smoke.train.epochs == 1
    quick = load_preset("quick")
    assert quick.data.image_size == [48, 64] and quick.closed_loop.replicates == 1
    assert "reactive" in quick.closed_loop.ensemble.controllers
    # The calibration study: every diagnostic controller in quick, the cheap pair in smoke.
    assert quick.closed_loop.calibration.controllers == ["blind", "reactive", "oracle"]
    assert smoke.closed_loop.calibration.enabled and smoke.closed_loop.calibration.controllers == ["blind", "oracle"]


def test_the_study_preset_runs_the_full_design_with_every_method_a_claim_needs():
    study = load_preset("study")
    cl = study.closed_loop
    cells = len(cl.layouts) * len(cl.jerlov) * len(cl.regimes)
    assert cells * cl.replicates == 120 and cl.duration == 55.0
    assert study.train.seeds == [11, 22, 33] == cl.ensemble.seeds == cl.seedwise.seeds
    assert study.data.episodes == 150 and study.data.duration == 30.0 and study.data.image_size == [48, 64]
    # C1 base/state-only, C2 robust/w/o modality dropout, C3 w/o margin, C4 supervised, C5 base/S.
    needed = {"aquajepa_base", "state_only", "aquajepa_robust", "wo_modality_dropout", "wo_margin",
              "supervised", "aquajepa_s"}
    assert needed <= set(study.train.methods)
    assert {"aquajepa_base", "state_only", "supervised", "reactive"} <= set(cl.ensemble.controllers)
    assert {"aquajepa_base", "aquajepa_s"} <= set(cl.seedwise.controllers)
    assert cl.calibration.enabled and cl.calibration.controllers == ["blind", "reactive", "oracle"]
    assert study.train.epochs == 4  # from the learning curve in docs/results.md
    assert len(JobGraph(build_jobs(study))) < len(JobGraph(build_jobs(load_preset("paper"))))


def test_overrides_are_typed_and_nested():
    preset = load_preset("smoke", ["train.epochs=6", "train.seeds=[11, 22]", "closed_loop.ensemble.seeds=[22]",
                                   "train.resources.gpus=0.5", "data.duration=4.5"])
    assert preset.train.epochs == 6 and preset.train.seeds == [11, 22]
    assert preset.closed_loop.ensemble.seeds == [22]
    assert preset.train.resources.gpus == 0.5 and preset.data.duration == 4.5
    assert parse_override("report.enabled=false") == (["report", "enabled"], False)
    # An override into a missing optional section creates it.
    assert apply_overrides({"a": 1}, ["b.c=2"]) == {"a": 1, "b": {"c": 2}}


@pytest.mark.parametrize("override, key", [
    ("train.epochz=3", "train.epochz"),
    ("train.epochs=abc", "train.epochs"),
    ("train.epochs=0", "train.epochs"),
    ("train.epochs=1.5", "train.epochs"),
    ("data.image_size=[32]", "data.image_size"),
    ("data.image_size=[4, 4]", "data.image_size.0"),
    ("closed_loop.regimes=[nominal, stormy]", "closed_loop.regimes.1"),
    ("closed_loop.jerlov=[1.5]", "closed_loop.jerlov.0"),
    ("closed_loop.layouts=[moon_base]", "closed_loop.layouts"),
    ("train.methods=[aquajepa_base, no_such_method]", "train.methods"),
    ("closed_loop.seedwise.seeds=[99]", "closed_loop.seedwise.seeds"),
    ("closed_loop.ensemble.controllers=[reactive, recurrent]", "closed_loop.ensemble.controllers"),
    ("prediction.methods=[recurrent]", "prediction.methods"),
    ("train.seeds=[11, 11]", "train.seeds"),
    ("data.episodes=2", "data.episodes"),
    ("data.duration=6.05", "data.duration"),
    ("closed_loop.duration=0.25", "closed_loop.duration"),
    ("data.duration=0.5", "data.duration"),
    ("closed_loop.seedwise.controllers=[reactive]", "closed_loop.seedwise.controllers"),
    ("closed_loop.calibration.controllers=[blind, state_only]", "closed_loop.calibration.controllers"),
    ("closed_loop.calibration.controllers=[oracle, oracle]", "closed_loop.calibration.controllers"),
    ("closed_loop.calibration.controllers=[]", "closed_loop.calibration.controllers"),
    ("closed_loop.calibration.enabled=maybe", "closed_loop.calibration.enabled"),
])
def test_bad_override_names_the_key(override, key):
    with pytest.raises(PresetError) as info:
        load_preset("smoke", [override])
    assert f": {key}: " in str(info.value), str(info.value)


@pytest.mark.parametrize("override, fragment", [
    ("train.epochs", "expected KEY=VALUE"),
    ("=3", "expected KEY=VALUE"),
    ("train..epochs=3", "empty component"),
    ("train.epochs.x=1", "train.epochs is a value, not a section"),
    ("train.epochs=[1", "cannot parse value"),
])
def test_malformed_override_is_explained(override, fragment):
    with pytest.raises(PresetError, match="--set") as info:
        load_preset("smoke", [override])
    assert fragment in str(info.value)


def test_bad_preset_files_name_file_and_key(tmp_path):
    raw = _smoke_raw()
    raw["closed_loop"]["replicatez"] = 2
    with pytest.raises(PresetError) as info:
        load_preset(_write(tmp_path, raw))
    assert "custom.yaml: closed_loop.replicatez: Extra inputs are not permitted" in str(info.value)

    raw = _smoke_raw()
    raw["data"]["duration"] = "six"
    with pytest.raises(PresetError, match=r"custom.yaml: data.duration: "):
        load_preset(_write(tmp_path, raw))

    raw = _smoke_raw()
    del raw["train"]
    with pytest.raises(PresetError, match=r"custom.yaml: train: Field required"):
        load_preset(_write(tmp_path, raw))

    with pytest.raises(PresetError, match="not valid YAML"):
        load_preset(_write(tmp_path, "data: [unclosed"))
    with pytest.raises(PresetError, match="top level must be a mapping"):
        load_preset(_write(tmp_path, "- a\n- b\n"))
    with pytest.raises(PresetError, match="unknown preset 'nope'; known: .*smoke"):
        load_preset("nope")
    with pytest.raises(PresetError, match="does not exist"):
        load_preset(str(tmp_path / "missing.yaml"))


def test_report_needs_an_input():
    with pytest.raises(PresetError, match="report.enabled: the report needs"):
        load_preset("smoke", ["prediction.enabled=false", "closed_loop.ensemble.enabled=false",
                              "closed_loop.seedwise.enabled=false"])
    assert load_preset("smoke", ["prediction.enabled=false", "closed_loop.ensemble.enabled=false",
                                 "closed_loop.seedwise.enabled=false", "report.enabled=false"]).report.enabled is False


def test_a_horizon_other_than_the_planners_is_refused_in_one_line():
    from aquajepa.facts import HORIZON

    with pytest.raises(PresetError) as info:
        load_preset("smoke", ["train.horizon=3"])
    message = str(info.value)
    assert ": train.horizon: 3 is not supported" in message and f"defined for {HORIZON} steps" in message
    assert "\n" not in message
    assert load_preset("smoke", [f"train.horizon={HORIZON}"]).train.horizon == HORIZON


def test_cli_rejects_a_bad_override_with_the_key_and_exit_2(tmp_path):
    from aquajepa.cli import app

    result = CliRunner().invoke(app, ["reproduce", "--preset", "smoke", "--out", str(tmp_path / "run"),
                                      "--set", "train.epochz=3"])
    assert result.exit_code == 2
    assert "train.epochz" in result.output
    assert not (tmp_path / "run").exists()  # nothing is written for an invalid preset


def test_cli_dry_run_lists_jobs_with_keys(tmp_path):
    from aquajepa.cli import app

    result = CliRunner().invoke(app, ["reproduce", "--preset", "smoke", "--out", str(tmp_path / "run"),
                                      "--dry-run"])
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == len(JobGraph(build_jobs(load_preset("smoke"))))
    assert all(line.startswith("todo") for line in lines)
    assert any("train/aquajepa_base/seed11" in line for line in lines)
