"""Zarr store: bit-identical round trip, fail-closed writes, corruption and version errors, splits."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aquajepa.data.schema import EpisodeRejected
from aquajepa.data.store import (
    EpisodeReadError,
    EpisodeStore,
    SchemaVersionError,
    StoreError,
    assign_splits,
    config_hash,
    split_counts,
)
from aquajepa.data.synthetic import synthetic_episode, synthetic_store


def _store(tmp_path, ids=("a", "b", "c")):
    return EpisodeStore.create(tmp_path / "store", {"k": 1}, {"train": list(ids)})


def test_round_trip_is_bit_identical(tmp_path):
    store = _store(tmp_path)
    episode = synthetic_episode("a", num_ticks=70, image_size=(12, 16), seed=5, jitter=0.02)
    episode.attrs["scenario"] = {"layout": "rock_garden", "jerlov": 0.15, "thruster_efficiency": (1.0,) * 8}
    store.write_episode(episode)
    back = EpisodeStore.open(store.path).read_episode("a")
    written, read = episode.arrays(), back.arrays()
    assert written.keys() == read.keys()
    for name, array in written.items():
        assert read[name].dtype == array.dtype, name
        assert read[name].tobytes() == np.ascontiguousarray(array).tobytes(), name
    assert back.attrs["scenario"] == {"layout": "rock_garden", "jerlov": 0.15, "thruster_efficiency": [1.0] * 8}
    assert back.attrs["episode_id"] == "a" and back.num_ticks == 70
    # Chunked along time (several camera chunks for 70 ticks) and compressed.
    camera_chunks = list((store.episodes_dir / "a" / "camera").rglob("c/*/0/0/0"))
    assert len(camera_chunks) == 3
    zarr_meta = json.loads((store.episodes_dir / "a" / "camera" / "zarr.json").read_text())
    assert zarr_meta["zarr_format"] == 3
    assert any(c["name"] == "blosc" and c["configuration"]["cname"] == "zstd" for c in zarr_meta["codecs"])


def test_rejected_episode_leaves_no_trace(tmp_path):
    store = _store(tmp_path)
    episode = synthetic_episode("b", seed=1)
    episode.sonar[4, 0, 0] = np.nan
    with pytest.raises(EpisodeRejected, match="NaN"):
        store.write_episode(episode)
    assert not store.has_episode("b")
    assert not (store.episodes_dir / "b").exists()
    assert not store.staging_dir.exists() or not any(store.staging_dir.iterdir())


def test_duplicate_episode_is_refused(tmp_path):
    store = _store(tmp_path)
    store.write_episode(synthetic_episode("a"))
    with pytest.raises(FileExistsError, match="'a' already stored"):
        store.write_episode(synthetic_episode("a"))


def _first_chunk(store, eid, array="camera"):
    return sorted(p for p in (store.episodes_dir / eid / array / "c").rglob("*") if p.is_file())[0]


@pytest.mark.parametrize("damage", ["corrupt", "truncate", "delete"])
def test_damaged_chunk_names_the_episode(tmp_path, damage):
    store = _store(tmp_path)
    store.write_episode(synthetic_episode("a", num_ticks=40, seed=2))
    chunk = _first_chunk(store, "a")
    data = bytearray(chunk.read_bytes())
    if damage == "corrupt":
        for i in range(len(data) // 3, len(data) // 3 + 64):
            data[i] ^= 0xFF
        chunk.write_bytes(bytes(data))
    elif damage == "truncate":
        chunk.write_bytes(bytes(data[: len(data) // 2]))
    else:
        chunk.unlink()
    with pytest.raises(EpisodeReadError, match=r"episode 'a': array 'camera'"):
        store.read_episode("a")
    assert any("episode 'a'" in problem for problem in store.validate())


def test_schema_version_mismatch_is_a_clear_error(tmp_path):
    store = _store(tmp_path)
    store.write_episode(synthetic_episode("a"))
    manifest = store.manifest
    manifest["schema_version"] = 99
    store.write_manifest(manifest)
    with pytest.raises(SchemaVersionError, match=r"schema version 99, this aquajepa reads version 1"):
        EpisodeStore.open(store.path)
    manifest["schema_version"] = 1
    store.write_manifest(manifest)
    meta_path = store.episodes_dir / "a" / "zarr.json"
    meta = json.loads(meta_path.read_text())
    meta["attributes"]["schema_version"] = 0
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(SchemaVersionError, match=r"episode 'a' .* schema version 0"):
        EpisodeStore.open(store.path).read_episode("a")


def test_resume_requires_the_same_config_and_cleans_staging(tmp_path):
    store = _store(tmp_path)
    (store.staging_dir / "a.123.deadbeef").mkdir(parents=True)
    (store.staging_dir / "a.123.deadbeef" / "zarr.json").write_text("{}")
    assert not store.has_episode("a")
    reopened = EpisodeStore.create(store.path, {"k": 1}, {"train": ["a", "b", "c"]})
    assert not reopened.staging_dir.exists()
    with pytest.raises(StoreError, match="config hash"):
        EpisodeStore.create(store.path, {"k": 2}, {"train": ["a"]})
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "file.txt").write_text("x")
    with pytest.raises(StoreError, match="not an episode store"):
        EpisodeStore.create(tmp_path / "other", {"k": 1}, {"train": ["a"]})


def test_manifest_records_config_hash_version_and_episodes(tmp_path):
    store = synthetic_store(tmp_path / "s", num_episodes=10, num_ticks=12)
    manifest = store.manifest
    assert manifest["config_hash"] == config_hash(manifest["config"])
    assert manifest["package_version"] and manifest["schema_version"] == 1
    assert sorted(manifest["episodes"]) == [f"syn-{i:05d}" for i in range(10)]
    assert manifest["episodes"]["syn-00000"]["num_ticks"] == 12
    assert store.validate() == []
    summary = store.summary()
    assert summary["splits"]["train"]["episodes"] == 8 and summary["splits"]["train"]["ticks"] == 96
    assert summary["splits"]["val"]["duration_s"] == pytest.approx(1.2)


def test_split_rule_and_disjoint_splits():
    assert split_counts(150) == {"train": 120, "val": 15, "test": 15}
    assert split_counts(10) == {"train": 8, "val": 1, "test": 1}
    assert split_counts(25) == {"train": 19, "val": 3, "test": 3}
    assert split_counts(3) == {"train": 1, "val": 1, "test": 1}
    ids = [f"ep-{i:05d}" for i in range(150)]
    splits = assign_splits(ids, seed=4)
    sets = {k: set(v) for k, v in splits.items()}
    assert not (sets["train"] & sets["val"]) and not (sets["train"] & sets["test"]) and not (sets["val"] & sets["test"])
    assert sets["train"] | sets["val"] | sets["test"] == set(ids)
    assert assign_splits(ids, seed=4) == splits and assign_splits(ids, seed=5) != splits


def test_validate_reports_missing_and_overlapping_episodes(tmp_path):
    store = _store(tmp_path)
    store.write_episode(synthetic_episode("a"))
    manifest = store.manifest
    manifest["splits"]["val"] = ["a"]
    store.write_manifest(manifest)
    problems = store.validate()
    assert any("'a' is in both train and val" in p for p in problems)
    assert any("'b' (train) is planned but not stored" in p for p in problems)


def test_validate_cli_reports_a_damaged_episode(tmp_path):
    from typer.testing import CliRunner

    from aquajepa.cli import app

    store = _store(tmp_path, ids=("a",))
    store.write_episode(synthetic_episode("a", num_ticks=40, seed=2))
    runner = CliRunner()
    assert runner.invoke(app, ["data", "validate", str(store.path)]).exit_code == 0
    _first_chunk(store, "a", "sonar").unlink()
    result = runner.invoke(app, ["data", "validate", str(store.path)])
    assert result.exit_code == 1
    assert "episode 'a': array 'sonar' fails its checksum" in result.output
    missing = runner.invoke(app, ["data", "info", str(tmp_path / "nowhere")])
    assert missing.exit_code == 1 and "not an aquajepa episode store" in missing.output
