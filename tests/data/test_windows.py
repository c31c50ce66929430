"""Causal K = 5 windows: boundaries, dt from timestamps, targets, splits and the shared conversion."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from aquajepa.data.schema import SCHEMA_VERSION
from aquajepa.data.store import EpisodeStore
from aquajepa.data.synthetic import synthetic_episode
from aquajepa.data.windows import WindowDataset, observation_to_tensors, sonar_profile

K = 5


@pytest.fixture
def store(tmp_path):
    """Six episodes of different lengths and start times, 4 train / 1 val / 1 test."""
    ids = [f"e{i}" for i in range(6)]
    splits = {"train": ids[:4], "val": [ids[4]], "test": [ids[5]]}
    store = EpisodeStore.create(tmp_path / "s", {"test": "windows"}, splits)
    for i, eid in enumerate(ids):
        ep = synthetic_episode(eid, num_ticks=12 + 3 * i, image_size=(8, 10), sonar_shape=(6, 64), seed=i,
                               t0=1000.0 * i, jitter=0.03)
        ep.camera[:] = 40 * i  # every frame tagged with its episode
        store.write_episode(ep)
    store.sync_manifest()
    return store


def test_window_count_and_contents_match_episodes(store):
    ds = WindowDataset(store.path, "train", image_size=(8, 10), horizon=K)
    assert len(ds) == sum(12 + 3 * i - K for i in range(4))
    assert ds.windows[:, 1].max() == 12 + 3 * 3 - K - 1
    for index in [0, 6, len(ds) - 1]:
        episode_index, tick = ds.windows[index]
        ep = store.read_episode(ds.episode_ids[episode_index])
        item = ds[index]
        np.testing.assert_array_equal(item["actions"].numpy(), ep.commands[tick:tick + K])
        np.testing.assert_array_equal(item["proprio"].numpy(), ep.proprio[tick])
        np.testing.assert_array_equal(item["future_proprio"].numpy(), ep.proprio[tick + K])
        np.testing.assert_allclose(item["target_dv"].numpy(), ep.proprio[tick + K, :3] - ep.proprio[tick, :3])
        assert item["dvl_valid"].item() == float(ep.dvl_valid[tick])
        assert item["future_dvl_valid"].item() == float(ep.dvl_valid[tick + K])
        expected_camera = np.transpose(ep.camera[tick], (2, 0, 1)).astype(np.float32) / 255.0
        np.testing.assert_array_equal(item["camera"].numpy(), expected_camera)


def test_windows_never_cross_episode_boundaries(store):
    ds = WindowDataset(store.path, "train", image_size=(8, 10), horizon=K)
    batch = ds.get_batch(np.arange(len(ds)))
    # Each frame's camera encodes its episode; o_t and o_{t+K} must agree. And dt stays
    # physical (~0.5 s): a window across episodes would span about 1000 s.
    assert torch.equal(batch["camera"][:, 0, 0, 0], batch["future_camera"][:, 0, 0, 0])
    assert float(batch["dt"].max()) < 0.7
    lengths = {eid: store.episode_attrs(eid)["num_ticks"] for eid in ds.episode_ids}
    for episode_index, tick in ds.windows:
        assert tick + K <= lengths[ds.episode_ids[episode_index]] - 1


def test_dt_comes_from_timestamps_not_indices(store):
    ds = WindowDataset(store.path, "train", image_size=(8, 10), horizon=K)
    episode_index, tick = ds.windows[3]
    ep = store.read_episode(ds.episode_ids[episode_index])
    expected = np.float32(ep.time[tick + K] - ep.time[tick])
    assert ds[3]["dt"].shape == (1,)
    assert ds[3]["dt"].item() == pytest.approx(float(expected), abs=1e-6)
    assert abs(expected - 0.5) > 1e-4  # the jittered schedule really differs from K * 0.1 s
    values = ds.get_batch(np.arange(len(ds)))["dt"].numpy()
    assert values.std() > 1e-3


def test_sonar_profile_matches_hand_computation():
    beams, bins = 4, 64
    sonar = np.zeros((beams, bins), np.float32)
    sonar[:, 10] = 1.0            # every beam: a return in range bin 10 (pooled bin 5)
    sonar[0, 40:44] = 0.8         # one beam: a patch in bins 40-43 (pooled bins 20, 21)
    profile = sonar_profile(sonar)
    expected = np.zeros(32, np.float32)
    expected[5] = 0.5             # mean over beams (1.0), mean over bins 10 and 11 (0.5)
    expected[20] = expected[21] = 0.8 / beams
    np.testing.assert_allclose(profile, expected, atol=1e-7)
    # Non-divisible range (48 bins -> 32): adaptive pooling windows [floor(i*48/32), ceil((i+1)*48/32)).
    ramp = np.tile(np.arange(48, dtype=np.float32), (3, 1))
    edges = [(int(np.floor(i * 48 / 32)), int(np.ceil((i + 1) * 48 / 32))) for i in range(32)]
    np.testing.assert_allclose(sonar_profile(ramp), [np.mean(np.arange(a, b)) for a, b in edges], rtol=1e-6)


def test_sonar_profile_target_is_the_future_frame(store):
    ds = WindowDataset(store.path, "val", image_size=(8, 10), horizon=K)
    ep = store.read_episode(ds.episode_ids[0])
    item = ds[2]
    np.testing.assert_allclose(item["target_sonar_profile"].numpy(), sonar_profile(ep.sonar[2 + K]), rtol=1e-6)


def test_no_val_or_test_frame_reaches_training(store):
    train = WindowDataset(store.path, "train", image_size=(8, 10))
    val = WindowDataset(store.path, "val", image_size=(8, 10))
    test = WindowDataset(store.path, "test", image_size=(8, 10))
    assert not set(train.episode_ids) & (set(val.episode_ids) | set(test.episode_ids))
    tags = set(np.unique(train.get_batch(np.arange(len(train)))["camera"][:, 0, 0, 0].numpy() * 255).round())
    assert tags == {0.0, 40.0, 80.0, 120.0}  # episodes 4 and 5 (tags 160, 200) never appear
    frames = sum(store.episode_attrs(e)["num_ticks"] for e in train.episode_ids)
    stacked = np.concatenate([store.read_episode(e).proprio for e in train.episode_ids])
    assert train.num_frames == frames
    np.testing.assert_allclose(train.proprio_mean, stacked.mean(axis=0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(train.proprio_std, stacked.std(axis=0), rtol=1e-4, atol=1e-6)
    assert train.proprio_mean.dtype == np.float32 and train.proprio_std.shape == (15,)


def test_item_batch_and_dataloader_agree(store):
    ds = WindowDataset(store.path, "train", image_size=(16, 20))
    batch = ds.get_batch([4, 1, 9])
    shapes = {k: tuple(v.shape) for k, v in batch.items()}
    assert shapes == {"camera": (3, 3, 16, 20), "future_camera": (3, 3, 16, 20), "sonar": (3, 1, 16, 20),
                      "future_sonar": (3, 1, 16, 20), "proprio": (3, 15), "future_proprio": (3, 15),
                      "mask": (3, 3), "future_mask": (3, 3), "dvl_valid": (3,), "future_dvl_valid": (3,),
                      "actions": (3, K, 8), "dt": (3, 1), "target_dv": (3, 3), "target_sonar_profile": (3, 32)}
    assert all(v.dtype == torch.float32 for v in batch.values())
    loader = torch.utils.data.DataLoader(ds, batch_size=3, shuffle=False)
    first = next(iter(loader))
    reference = ds.get_batch([0, 1, 2])
    for key in reference:
        assert torch.equal(first[key], reference[key]), key
    fast = list(ds.batch_loader(batch_size=4, shuffle=False))
    assert [len(b["dt"]) for b in fast] == [4] * (len(ds) // 4) + ([len(ds) % 4] if len(ds) % 4 else [])
    for key in reference:
        assert torch.equal(fast[0][key][:3], reference[key]), key
    shuffled = np.concatenate([b["proprio"].numpy() for b in ds.batch_loader(batch_size=4, seed=3)])
    assert shuffled.shape[0] == len(ds) and not np.array_equal(shuffled, ds.get_batch(np.arange(len(ds)))["proprio"])
    seen = np.concatenate([b["proprio"].numpy() for b in ds.iter_batches(batch_size=7, shuffle=True, seed=1)])
    assert seen.shape[0] == len(ds)
    again = np.concatenate([b["proprio"].numpy() for b in ds.iter_batches(batch_size=7, shuffle=True, seed=1)])
    np.testing.assert_array_equal(seen, again)


def test_windows_use_the_same_conversion_as_the_closed_loop(store):
    ds = WindowDataset(store.path, "train", image_size=(5, 7))  # forces a resize of camera and sonar
    episode_index, tick = ds.windows[2]
    ep = store.read_episode(ds.episode_ids[episode_index])
    online = observation_to_tensors({"camera": ep.camera[tick], "sonar": ep.sonar[tick],
                                     "proprio": ep.proprio[tick], "mask": ep.mask[tick]}, image_size=(5, 7))
    item = ds[2]
    for key in ("camera", "sonar", "proprio", "mask"):
        assert torch.equal(online[key][0], item[key]), key


def test_observation_to_tensors_shapes_and_batch_axes():
    rng = np.random.default_rng(0)
    obs = {"camera": rng.integers(0, 256, (2, 3, 24, 32, 3), dtype=np.uint8),
           "sonar": rng.random((2, 3, 20, 40), dtype=np.float32),
           "proprio": rng.normal(size=(2, 3, 15)).astype(np.float32), "mask": np.ones((2, 3, 3), np.float32)}
    out = observation_to_tensors(obs, image_size=(12, 16))
    assert tuple(out["camera"].shape) == (6, 3, 12, 16) and tuple(out["sonar"].shape) == (6, 1, 12, 16)
    assert tuple(out["proprio"].shape) == (6, 15) and tuple(out["mask"].shape) == (6, 3)
    assert float(out["camera"].min()) >= 0.0 and float(out["camera"].max()) <= 1.0
    single = observation_to_tensors({k: v[0, 0] for k, v in obs.items()}, image_size=(24, 32))
    np.testing.assert_array_equal(single["camera"][0].numpy(),
                                  np.transpose(obs["camera"][0, 0], (2, 0, 1)).astype(np.float32) / 255.0)
    with pytest.raises(ValueError, match=r"lacks \['sonar'\]"):
        observation_to_tensors({k: v for k, v in obs.items() if k != "sonar"})


def test_empty_split_is_a_clear_error(tmp_path):
    store = EpisodeStore.create(tmp_path / "s", {"x": 1}, {"train": ["a"]})
    store.write_episode(synthetic_episode("a"))
    with pytest.raises(ValueError, match="split 'val' has no finished episodes"):
        WindowDataset(store.path, "val")
    assert SCHEMA_VERSION == 1
