"""Modules, registry and the planner interface of the world model."""

from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from torch import nn

from aquajepa.models import registry
from aquajepa.models.encoders import ConvEncoder
from aquajepa.models.world_model import (
    DVL_PROPRIO_INDICES,
    EMA_MOMENTUM,
    WorldModel,
    candidate_action_summary,
    gru_final_state,
    shared_candidate_columns,
    zero_dvl,
)
from aquajepa.train.objective import training_losses
from aquajepa.train.synthetic import SyntheticWindowDataset

SIZE = (16, 24)
EXPECTED_METHODS = {"aquajepa_base", "aquajepa_c", "aquajepa_s", "aquajepa_robust", "state_only", "supervised",
                    "recurrent", "wo_ema", "wo_margin", "wo_masks", "wo_modality_dropout", "supervised_nodrop",
                    "recurrent_nodrop", "state_only_nodrop"}


@pytest.fixture(scope="module")
def data() -> SyntheticWindowDataset:
    return SyntheticWindowDataset(8, SIZE, seed=3)


def make_model(name: str, data: SyntheticWindowDataset, seed: int = 0) -> WorldModel:
    torch.manual_seed(seed)
    return WorldModel(registry.get(name), SIZE, data.proprio_mean, data.proprio_std, seed=seed).eval()


def test_registry_has_exactly_the_methods_and_a_clear_error() -> None:
    assert set(registry.METHODS) == EXPECTED_METHODS
    assert all(name == cfg.name for name, cfg in registry.METHODS.items())
    with pytest.raises(ValueError, match="unknown method 'nope'"):
        registry.get("nope")
    robust = registry.get("aquajepa_robust")
    assert (robust.exteroceptive_dropout, robust.dvl_dropout) == (0.35, 0.35)
    # The ensemble study's supervised/recurrent match robust's corruption; *_nodrop have none.
    for name in ("supervised", "recurrent"):
        cfg = registry.get(name)
        assert (cfg.exteroceptive_dropout, cfg.dvl_dropout) == (0.35, 0.35) and cfg.objective == "supervised"
    for name in ("supervised_nodrop", "recurrent_nodrop", "state_only_nodrop"):
        assert (registry.get(name).exteroceptive_dropout, registry.get(name).dvl_dropout) == (0.0, 0.0)
    # State-only, a control of the ensemble, meets robust's DVL dropout (it has no camera or sonar
    # to drop); its zero-dropout control differs from it in nothing else.
    state_only = registry.get("state_only")
    assert (state_only.exteroceptive_dropout, state_only.dvl_dropout) == (0.0, 0.35)
    assert not (state_only.use_camera or state_only.use_sonar)
    assert replace(registry.get("state_only_nodrop"), name="state_only", dvl_dropout=0.35,
                   description=state_only.description) == state_only
    assert registry.get("wo_modality_dropout").exteroceptive_dropout == 0.0
    assert registry.get("wo_modality_dropout").dvl_dropout == 0.35
    assert registry.get("recurrent").transition == "recurrent"
    assert registry.get("wo_ema").target == "online"
    assert not registry.get("wo_masks").explicit_masks
    assert not registry.get("wo_margin").action_margin_loss
    assert registry.get("supervised").selection == "velocity" and robust.selection == "composite"


def test_method_config_validates_and_round_trips() -> None:
    cfg = registry.get("wo_masks")
    assert registry.MethodConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="dvl_dropout"):
        registry.MethodConfig("x", "x", dvl_dropout=1.5)
    with pytest.raises(ValueError, match="unknown field"):
        registry.MethodConfig.from_dict({**cfg.to_dict(), "extra": 1})


def test_methods_command_prints_one_line_each() -> None:
    import typer
    from typer.testing import CliRunner

    from aquajepa.models import commands

    app = typer.Typer()
    commands.register(app)

    @app.command("noop")
    def noop() -> None:  # a second command keeps typer in sub-command mode
        pass

    result = CliRunner().invoke(app, ["methods"])
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == len(EXPECTED_METHODS)
    assert {line.split()[0] for line in lines} == EXPECTED_METHODS


def test_conv_encoder_architecture() -> None:
    encoder = ConvEncoder(3)
    convs = [m for m in encoder.modules() if isinstance(m, nn.Conv2d)]
    assert [c.out_channels for c in convs] == [32, 64, 96, 128]
    assert all(c.kernel_size == (5, 5) and c.stride == (2, 2) for c in convs)
    assert sum(isinstance(m, nn.GroupNorm) for m in encoder.modules()) == 4
    assert sum(isinstance(m, nn.GELU) for m in encoder.modules()) == 4
    assert encoder(torch.rand(2, 3, 96, 128)).shape == (2, 64)


@pytest.mark.parametrize("name", sorted(EXPECTED_METHODS))
def test_shapes_through_every_method(name: str, data: SyntheticWindowDataset) -> None:
    model = make_model(name, data)
    batch = data.get_batch(range(4))
    out = model.predict(batch, batch["actions"], batch["dt"])
    assert out["dv"].shape == (4, 3) and out["sonar_profile"].shape == (4, 32)
    assert out["dv"].dtype == torch.float32
    candidates = torch.rand(4, 7, 5, 8) * 2 - 1
    scored = model.predict_candidates(batch, candidates, batch["dt"])
    assert scored["dv"].shape == (4, 7, 3) and scored["sonar_profile"].shape == (4, 7, 32)
    model.train()
    terms = training_losses(model, batch, torch.Generator().manual_seed(0))
    assert torch.isfinite(terms["total"]) and terms["total"].requires_grad
    expected = {"velocity", "sonar", "total"}
    cfg = model.config
    if cfg.is_jepa:
        expected |= {"latent"} | ({"action"} if cfg.action_margin_loss else set())
        expected |= {"cross_modal"} if cfg.use_camera and cfg.use_sonar else set()
    assert set(terms) == expected


def test_predict_candidates_equals_predict_per_candidate(data: SyntheticWindowDataset) -> None:
    for name in ("aquajepa_base", "recurrent"):
        model = make_model(name, data)
        batch = data.get_batch(range(3))
        candidates = torch.rand(3, 4, 5, 8, generator=torch.Generator().manual_seed(1)) * 2 - 1
        scored = model.predict_candidates(batch, candidates, batch["dt"], amp=False)
        for c in range(4):
            single = model.predict(batch, candidates[:, c], batch["dt"], amp=False)
            torch.testing.assert_close(scored["dv"][:, c], single["dv"], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(scored["sonar_profile"][:, c], single["sonar_profile"], rtol=1e-5, atol=1e-6)


def test_masks_zero_their_modality_contribution(data: SyntheticWindowDataset) -> None:
    model = make_model("aquajepa_base", data)
    batch = data.get_batch(range(4))
    for index, key in ((0, "camera"), (1, "sonar")):
        masked = dict(batch, mask=batch["mask"].clone())
        masked["mask"][:, index] = 0.0
        changed = dict(masked, **{key: torch.rand_like(batch[key])})
        with torch.no_grad():
            z1, z2 = model.encode(masked).z, model.encode(changed).z
            z_visible = model.encode(dict(batch, **{key: changed[key]})).z
        torch.testing.assert_close(z1, z2)
        assert not torch.allclose(z_visible, model.encode(batch).z)  # unmasked, the content matters


def test_state_only_ignores_camera_and_sonar(data: SyntheticWindowDataset) -> None:
    model = make_model("state_only", data)
    assert model.encoder.camera is None and model.encoder.sonar is None
    batch = data.get_batch(range(4))
    other = dict(batch, camera=torch.rand_like(batch["camera"]), sonar=torch.rand_like(batch["sonar"]))
    a = model.predict(batch, batch["actions"], batch["dt"], amp=False)
    b = model.predict(other, batch["actions"], batch["dt"], amp=False)
    torch.testing.assert_close(a["dv"], b["dv"])
    moved = dict(batch, proprio=batch["proprio"] + 1.0)
    assert not torch.allclose(model.predict(moved, batch["actions"], batch["dt"], amp=False)["dv"], a["dv"])


def test_hidden_masks_zero_inputs_but_fusion_never_sees_the_mask(data: SyntheticWindowDataset) -> None:
    model = make_model("wo_masks", data)
    assert model.encoder.fusion[0].in_features == 3 * 64
    batch = data.get_batch(range(4))
    mask = batch["mask"].clone()
    mask[:, 0] = 0.0
    camera, _, _, _ = model.prepare_observation(batch, mask)
    assert torch.count_nonzero(camera) == 0  # inputs still zeroed
    # Feeding the already-zeroed camera with the mask bit set gives the same latent: no mask input.
    zeroed = dict(batch, camera=torch.zeros_like(batch["camera"]))
    with torch.no_grad():
        torch.testing.assert_close(model.encode(batch, mask).z, model.encode(zeroed).z)
    explicit = make_model("aquajepa_robust", data)
    assert explicit.encoder.fusion[0].in_features == 3 * 64 + 3
    with torch.no_grad():
        assert not torch.allclose(explicit.encode(batch, mask).z, explicit.encode(zeroed).z)


def test_ema_update_matches_formula(data: SyntheticWindowDataset) -> None:
    model = make_model("aquajepa_base", data)
    with torch.no_grad():
        for p in model.encoder.parameters():
            p.add_(torch.randn_like(p))
    before = [p.clone() for p in model.target_encoder.parameters()]
    online = [p.clone() for p in model.encoder.parameters()]
    model.update_target()
    for old, new, theta in zip(before, model.target_encoder.parameters(), online, strict=True):
        torch.testing.assert_close(new, EMA_MOMENTUM * old + (1 - EMA_MOMENTUM) * theta)
    assert not any(p.requires_grad for p in model.target_encoder.parameters())


def test_without_ema_the_target_is_the_online_encoder_with_stop_gradient(data: SyntheticWindowDataset) -> None:
    model = make_model("wo_ema", data)
    assert model.target_encoder is None
    batch = data.get_batch(range(4))
    future = {k: batch[f"future_{k}"] for k in ("camera", "sonar", "proprio", "mask")}
    target = model.target_latent(future)
    assert not target.requires_grad
    with torch.no_grad():
        torch.testing.assert_close(target, model.encode(future).z)
    model.update_target()  # a no-op, not an error


def test_recurrent_transition_applies_a_grucell_per_command(data: SyntheticWindowDataset) -> None:
    model = make_model("recurrent", data)
    assert isinstance(model.predictor, nn.GRUCell) and model.action_encoder is None
    z = torch.randn(3, 64)
    actions = torch.rand(3, 5, 8) * 2 - 1
    dt = torch.full((3, 1), 0.5)
    h = z
    for k in range(5):
        h = model.predictor(torch.cat([actions[:, k], dt / 5], dim=1), h)
    with torch.no_grad():
        torch.testing.assert_close(model.transition(z, actions, dt), h)


def test_zero_dvl_zeroes_velocity_and_altitude_only() -> None:
    proprio = torch.arange(30, dtype=torch.float32).reshape(2, 15) + 1
    out = zero_dvl(proprio, torch.tensor([0.0, 1.0]))
    dvl = list(DVL_PROPRIO_INDICES)
    assert torch.all(out[0, dvl] == 0) and torch.equal(out[1], proprio[1])
    others = [i for i in range(15) if i not in dvl]
    assert torch.equal(out[0, others], proprio[0, others])
    assert torch.all(zero_dvl(proprio)[:, dvl] == 0)


def test_bad_inputs_fail_clearly(data: SyntheticWindowDataset) -> None:
    model = make_model("aquajepa_base", data)
    batch = data.get_batch(range(2))
    with pytest.raises(ValueError, match="image size"):
        model.predict(dict(batch, camera=torch.rand(2, 3, 32, 32)), batch["actions"], batch["dt"])
    with pytest.raises(ValueError, match="candidates"):
        model.predict_candidates(batch, torch.rand(2, 5, 8), batch["dt"])
    with pytest.raises(ValueError, match="lack key"):
        model.predict({"camera": batch["camera"]}, batch["actions"], batch["dt"])
    with pytest.raises(ValueError, match="15 entries"):
        WorldModel(registry.get("aquajepa_base"), SIZE, torch.zeros(3), torch.ones(3))


def test_planner_action_summary_equals_the_training_gru() -> None:
    torch.manual_seed(0)
    gru = torch.nn.GRU(8, 64, batch_first=True)
    gen = torch.Generator().manual_seed(2)
    candidates = torch.rand(4, 6, 5, 8, generator=gen) * 2 - 1
    candidates[:, 1] = candidates[0, 1]  # two columns shared by every environment, four not
    candidates[:, 4] = 0.0
    assert shared_candidate_columns(candidates).tolist() == [False, True, False, False, True, False]
    with torch.no_grad():
        expected = gru(candidates.reshape(24, 5, 8))[1][-1].reshape(4, 6, 64)
        torch.testing.assert_close(gru_final_state(gru, candidates.reshape(24, 5, 8)), expected.reshape(24, 64),
                                   rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(candidate_action_summary(gru, candidates), expected, rtol=1e-6, atol=1e-6)
        single = candidate_action_summary(gru, candidates[:1])  # one environment: every column is shared
        torch.testing.assert_close(single, expected[:1], rtol=1e-6, atol=1e-6)
    with pytest.raises(ValueError, match="one-layer"):
        gru_final_state(torch.nn.GRU(8, 64, num_layers=2, batch_first=True), candidates[0])


def test_predict_candidates_with_shared_columns_equals_transition(data: SyntheticWindowDataset) -> None:
    model = make_model("aquajepa_base", data)
    batch = data.get_batch(range(3))
    candidates = torch.rand(3, 5, 5, 8, generator=torch.Generator().manual_seed(3)) * 2 - 1
    candidates[:, :2] = candidates[:1, :2]
    scored = model.predict_candidates(batch, candidates, batch["dt"], amp=False)
    with torch.no_grad():
        z = model.encode(batch).z.repeat_interleave(5, 0)
        reference = model.heads(model.transition(z, candidates.reshape(15, 5, 8), batch["dt"].repeat_interleave(5, 0)))
    for key in ("dv", "sonar_profile"):
        torch.testing.assert_close(scored[key], reference[key].reshape(3, 5, -1), rtol=1e-5, atol=1e-6)
