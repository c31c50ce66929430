"""Each loss term alone, on hand-computed values, and the robust sensor dropout."""

from __future__ import annotations

import math

import pytest
import torch

from aquajepa.models.registry import get
from aquajepa.models.world_model import DVL_PROPRIO_INDICES
from aquajepa.train import objective as obj


def test_cosine_distance_known_values() -> None:
    a = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0], [2.0, 2.0]])
    b = torch.tensor([[3.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [1.0, 0.0]])
    torch.testing.assert_close(obj.cosine_distance(a, b), torch.tensor([0.0, 1.0, 2.0, 1 - 1 / math.sqrt(2)]))
    assert obj.latent_loss(a, b).item() == pytest.approx((0 + 1 + 2 + 1 - 1 / math.sqrt(2)) / 4, abs=1e-6)


def test_action_margin_hand_computed() -> None:
    e_exec = torch.tensor([0.10, 0.30])
    e_inv = torch.tensor([0.50, 0.31])
    e_zero = torch.tensor([0.11, 0.20])
    # row 0: 0.5 * (max(0, .02+.1-.5) + max(0, .02+.1-.11)) = 0.005
    # row 1: 0.5 * (max(0, .02+.3-.31) + max(0, .02+.3-.2)) = 0.065
    value = obj.action_margin_loss(e_exec, e_inv, e_zero, torch.ones(2))
    assert value.item() == pytest.approx(0.035, abs=1e-6)


def test_action_margin_is_zero_when_the_executed_action_wins_by_the_margin() -> None:
    e_exec = torch.tensor([0.10, 0.05])
    value = obj.action_margin_loss(e_exec, e_exec + 0.021, e_exec + 0.5, torch.ones(2))
    assert value.item() == 0.0
    # just inside the margin it is positive again
    assert obj.action_margin_loss(e_exec, e_exec + 0.019, e_exec + 0.5, torch.ones(2)).item() > 0


def test_action_margin_excludes_near_zero_commands() -> None:
    actions = torch.zeros(3, 5, 8)
    actions[0] = 0.3
    actions[1] = 0.01  # negligible
    actions[2, :, 0] = 0.4  # mean |u| = 0.05: exactly at the threshold, counted
    active = obj.active_commands(actions)
    torch.testing.assert_close(active, torch.tensor([1.0, 0.0, 1.0]))
    e_exec = torch.tensor([0.2, 0.9, 0.2])
    e_alt = torch.tensor([0.2, 0.0, 0.2])
    value = obj.action_margin_loss(e_exec, e_alt, e_alt, active)
    assert value.item() == pytest.approx(0.02, abs=1e-6)  # the inactive row's large hinge is ignored
    assert obj.action_margin_loss(e_exec, e_alt, e_alt, torch.zeros(3)).item() == 0.0


def test_velocity_and_sonar_l1() -> None:
    pred = torch.tensor([[0.1, 0.2, 0.3], [9.0, 9.0, 9.0]])
    target = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert obj.velocity_loss(pred, target, torch.tensor([1.0, 0.0])).item() == pytest.approx(0.2)
    assert obj.velocity_loss(pred, target).item() == pytest.approx((0.2 + 9.0) / 2)
    assert obj.sonar_profile_loss(torch.full((2, 32), 0.5), torch.zeros(2, 32)).item() == pytest.approx(0.5)


def test_cross_modal_only_where_both_streams_present() -> None:
    h_cam = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    h_son = torch.tensor([[0.0, 1.0], [-1.0, 0.0]])
    assert obj.cross_modal_loss(h_cam, h_son, torch.tensor([1.0, 0.0])).item() == pytest.approx(1.0)
    assert obj.cross_modal_loss(h_cam, h_son, torch.tensor([1.0, 1.0])).item() == pytest.approx(1.5)


def test_total_loss_weights() -> None:
    terms = {k: torch.tensor(1.0) for k in ("latent", "velocity", "sonar", "cross_modal", "action")}
    assert obj.total_loss(terms).item() == pytest.approx(1 + 1 + 0.5 + 0.1 + 2.0)
    assert obj.total_loss({"velocity": torch.tensor(2.0), "sonar": torch.tensor(2.0)}).item() == pytest.approx(3.0)


def test_robust_dropout_rates() -> None:
    n = 40_000
    keep_cam, keep_son, keep_dvl = obj.sample_sensor_dropout(n, 0.35, 0.35, torch.Generator().manual_seed(0))
    drop_cam, drop_son, drop_dvl = 1 - keep_cam, 1 - keep_son, 1 - keep_dvl
    assert (drop_cam + drop_son).mean().item() == pytest.approx(0.35, abs=0.01)  # one exteroceptive stream
    assert drop_cam.mean().item() == pytest.approx(0.175, abs=0.01)
    assert drop_son.mean().item() == pytest.approx(0.175, abs=0.01)
    assert (drop_cam * drop_son).sum().item() == 0  # never both
    assert drop_dvl.mean().item() == pytest.approx(0.35, abs=0.01)
    extero = drop_cam + drop_son
    assert (extero * drop_dvl).mean().item() == pytest.approx(0.35 * 0.35, abs=0.01)  # independent
    none = obj.sample_sensor_dropout(1000, 0.0, 0.0, torch.Generator().manual_seed(0))
    assert all(k.min().item() == 1.0 for k in none)


def test_corrupt_observation_zeroes_dvl_and_clears_mask_bits() -> None:
    batch = {"camera": torch.rand(2000, 3, 4, 4), "sonar": torch.rand(2000, 1, 4, 4),
             "proprio": torch.rand(2000, 15) + 1.0, "mask": torch.ones(2000, 3)}
    out = obj.corrupt_observation(batch, get("aquajepa_robust"), torch.Generator().manual_seed(1))
    dvl = list(DVL_PROPRIO_INDICES)
    dropped = out["proprio"][:, 0] == 0
    assert 0.3 < dropped.float().mean().item() < 0.4
    assert torch.all(out["proprio"][dropped][:, dvl] == 0)
    others = [i for i in range(15) if i not in dvl]
    torch.testing.assert_close(out["proprio"][:, others], batch["proprio"][:, others])
    assert torch.all(out["proprio"][~dropped] == batch["proprio"][~dropped])
    assert 0.3 < (out["mask"][:, :2].sum(1) < 2).float().mean().item() < 0.4
    assert torch.all(out["mask"][:, 2] == 1)
    assert torch.all(batch["mask"] == 1)  # the input batch is untouched
    untouched = obj.corrupt_observation(batch, get("aquajepa_base"))
    assert untouched["proprio"] is batch["proprio"]
    dvl_only = obj.corrupt_observation(batch, get("wo_modality_dropout"), torch.Generator().manual_seed(1))
    assert torch.all(dvl_only["mask"] == 1) and (dvl_only["proprio"][:, 0] == 0).any()
