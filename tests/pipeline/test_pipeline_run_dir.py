"""``reproduce --out``: a folder that is not an aquajepa run is refused untouched; a run resumes."""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from aquajepa.cli import app
from aquajepa.data.store import EpisodeStore
from aquajepa.data.synthetic import synthetic_store
from aquajepa.pipeline.commands import run_pipeline
from aquajepa.pipeline.config import load_preset
from aquajepa.pipeline.progress import QuietReporter, make_reporter
from aquajepa.pipeline.run_dir import RUN_MARKER, NotARunDir

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import pipeline_fake_stages as fake  # noqa: E402


def _tree(root: Path) -> dict[str, str]:
    """Every entry below root -> sha256 of its bytes ('dir' for folders): a byte-for-byte snapshot."""
    return {str(p.relative_to(root)): "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))}


def _reproduce(out: Path):
    return CliRunner().invoke(app, ["reproduce", "--preset", "smoke", "--out", str(out), "--quiet"])


def test_an_episode_store_is_not_a_run_and_stays_untouched(tmp_path):
    store = synthetic_store(tmp_path / "store", num_episodes=3, num_ticks=12)
    before = _tree(store.path)
    result = _reproduce(store.path)
    assert result.exit_code == 2, result.output
    assert result.output.strip() == (f"error: {store.path} is not an aquajepa run (an aquajepa episode store): it "
                                     "holds episodes/, manifest.json, zarr.json; use an empty or new --out "
                                     "(nothing was changed)")
    assert _tree(store.path) == before
    assert EpisodeStore.open(store.path).validate() == []


def test_a_users_folder_with_its_own_preset_is_refused_untouched(tmp_path):
    out = tmp_path / "mine"
    (out / "foo").mkdir(parents=True)
    (out / "preset.yaml").write_text("my: own settings\n")
    (out / "foo" / "notes.txt").write_text("keep me\n")
    before = _tree(out)
    result = _reproduce(out)
    assert result.exit_code == 2, result.output
    assert f"{out} is not an aquajepa run: it holds foo/, preset.yaml;" in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert _tree(out) == before
    with pytest.raises(NotARunDir, match="it holds foo/, preset.yaml"):
        run_pipeline(load_preset("smoke"), out, functions=fake.FUNCTIONS, reporter=QuietReporter())
    assert _tree(out) == before


def test_a_file_as_out_is_refused(tmp_path):
    target = tmp_path / "file"
    target.write_text("data")
    result = _reproduce(target)
    assert result.exit_code == 2 and "is a file" in result.output
    assert target.read_text() == "data"


def test_an_aquajepa_run_resumes_also_one_made_before_the_marker(tmp_path):
    out = tmp_path / "run"
    preset = load_preset("smoke", ["train.epochs=1"])
    first = run_pipeline(preset, out, functions=fake.FUNCTIONS, reporter=make_reporter(out, quiet=True))
    assert first.result.ok and (out / RUN_MARKER).is_file()
    again = run_pipeline(preset, out, functions=fake.FUNCTIONS, reporter=make_reporter(out, quiet=True))
    assert set(again.result.status.values()) == {"cached"}
    (out / RUN_MARKER).unlink()  # a run made by an older version: recognised by its run manifest
    legacy = run_pipeline(preset, out, functions=fake.FUNCTIONS, reporter=make_reporter(out, quiet=True))
    assert set(legacy.result.status.values()) == {"cached"} and (out / RUN_MARKER).is_file()
