"""The method registry: every trained method and ablation as one small declarative config.

Adding a method is one entry in ``METHODS``. The names are the keys used on the command line,
in checkpoint configs and in result tables; keep them stable.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any, Literal

ObjectiveKind = Literal["jepa", "supervised"]
TargetKind = Literal["ema", "online"]
TransitionKind = Literal["feedforward", "recurrent"]


@dataclass(frozen=True)
class MethodConfig:
    """What distinguishes one method from another; encoders, sizes and the recipe are shared.

    Attributes:
        name: registry key.
        description: one line for ``aquajepa methods``.
        objective: ``"jepa"`` (latent + heads + cross-modal + action margin) or ``"supervised"``
            (velocity and sonar-profile heads only).
        latent_loss, cross_modal_loss, action_margin_loss: JEPA terms on/off (ignored for supervised).
        use_camera, use_sonar: False = that stream is permanently masked (never encoded).
        exteroceptive_dropout: per-sample probability that camera or sonar (one of the two,
            uniformly) is removed during training.
        dvl_dropout: per-sample probability that DVL velocity and altitude are zeroed during training.
        target: ``"ema"`` (momentum copy of the observation encoder) or ``"online"`` (the online
            encoder with stop-gradient).
        explicit_masks: True = fusion sees ``[m_I h_I; m_S h_S; m_p h_p; m]``; False = fusion sees
            ``[h_I; h_S; h_p]`` of the zeroed inputs and never the mask.
        transition: ``"feedforward"`` (GRU action summary + predictor MLP) or ``"recurrent"``
            (a GRUCell applied once per command).
    """

    name: str
    description: str
    objective: ObjectiveKind = "jepa"
    latent_loss: bool = True
    cross_modal_loss: bool = True
    action_margin_loss: bool = True
    use_camera: bool = True
    use_sonar: bool = True
    exteroceptive_dropout: float = 0.0
    dvl_dropout: float = 0.0
    target: TargetKind = "ema"
    explicit_masks: bool = True
    transition: TransitionKind = "feedforward"

    def __post_init__(self) -> None:
        for name in ("exteroceptive_dropout", "dvl_dropout"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"MethodConfig {self.name!r}: {name} must be in [0, 1), got {value}")
        if self.objective not in ("jepa", "supervised"):
            raise ValueError(f"MethodConfig {self.name!r}: unknown objective {self.objective!r}")
        if self.target not in ("ema", "online"):
            raise ValueError(f"MethodConfig {self.name!r}: unknown target {self.target!r}")
        if self.transition not in ("feedforward", "recurrent"):
            raise ValueError(f"MethodConfig {self.name!r}: unknown transition {self.transition!r}")
        if self.exteroceptive_dropout > 0 and not (self.use_camera and self.use_sonar):
            raise ValueError(f"MethodConfig {self.name!r}: exteroceptive dropout needs camera and sonar")

    @property
    def is_jepa(self) -> bool:
        return self.objective == "jepa"

    @property
    def uses_latent_target(self) -> bool:
        """Whether training needs z+ of the future observation (latent or margin term)."""
        return self.is_jepa and (self.latent_loss or self.action_margin_loss)

    @property
    def uses_cross_modal(self) -> bool:
        return self.is_jepa and self.cross_modal_loss and self.use_camera and self.use_sonar

    @property
    def selection(self) -> Literal["composite", "velocity"]:
        """Checkpoint-selection rule (docs/training.md): JEPA composite or velocity MAE."""
        return "composite" if self.is_jepa else "velocity"

    def summary(self) -> str:
        """One line: name, objective, sensors, dropout, target, masks, transition."""
        sensors = "+".join(s for s, on in (("cam", self.use_camera), ("sonar", self.use_sonar)) if on)
        sensors = (sensors + "+" if sensors else "") + "proprio"
        if self.is_jepa:
            terms = ["lat" if self.latent_loss else None, "vel", "sonar",
                     "cm" if self.uses_cross_modal else None, "act" if self.action_margin_loss else None]
            objective = "jepa[" + ",".join(t for t in terms if t) + "]"
        else:
            objective = "supervised[vel,sonar]"
        return (f"{self.name:<22} {objective:<30} sensors={sensors:<20} "
                f"drop(ext={self.exteroceptive_dropout:.2f},dvl={self.dvl_dropout:.2f}) "
                f"target={self.target if self.uses_latent_target else '-':<6} "
                f"masks={'explicit' if self.explicit_masks else 'hidden':<8} {self.transition:<11} "
                f"| {self.description}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MethodConfig:
        """Inverse of ``to_dict``; unknown keys are an error naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"MethodConfig: unknown field(s) {unknown}")
        return cls(**data)


ROBUST_DROPOUT = 0.35

_BASE = MethodConfig("aquajepa_base", "AquaJEPA-base: camera, sonar, proprio; no training-time sensor dropout")
_ROBUST = replace(_BASE, name="aquajepa_robust",
                  description="AquaJEPA-robust: camera/sonar dropout 0.35, DVL dropout 0.35",
                  exteroceptive_dropout=ROBUST_DROPOUT, dvl_dropout=ROBUST_DROPOUT)
_SUPERVISED = replace(_ROBUST, name="supervised", objective="supervised", latent_loss=False,
                      cross_modal_loss=False, action_margin_loss=False,
                      description="supervised dynamics: same encoders+predictor, velocity and sonar "
                                  "losses only; robust's dropout schedule")
_RECURRENT = replace(_SUPERVISED, name="recurrent", transition="recurrent",
                     description="recurrent world model: supervised, GRUCell transition per command; "
                                 "robust's dropout schedule")

# The ensemble's controls are trained with robust's corruption schedule (paper, "The ensemble
# comparison matches AquaJEPA-robust's sensor-corruption schedule"; docs/training.md "Methods"):
# for state-only that is its DVL dropout (it sees no camera or sonar to drop).
_STATE_ONLY = replace(_BASE, name="state_only", use_camera=False, use_sonar=False, dvl_dropout=ROBUST_DROPOUT,
                      description="state-only: both exteroceptive streams masked; proprio only; "
                                  "robust's DVL dropout 0.35")

METHODS: dict[str, MethodConfig] = {m.name: m for m in (
    _BASE,
    replace(_BASE, name="aquajepa_c", use_sonar=False, description="AquaJEPA-C: sonar permanently masked"),
    replace(_BASE, name="aquajepa_s", use_camera=False, description="AquaJEPA-S: camera permanently masked"),
    _ROBUST,
    _STATE_ONLY,
    _SUPERVISED,
    _RECURRENT,
    replace(_ROBUST, name="wo_ema", target="online",
            description="robust w/o EMA target: online encoder with stop-gradient as target"),
    replace(_ROBUST, name="wo_margin", action_margin_loss=False,
            description="robust w/o action margin: L_act removed"),
    replace(_ROBUST, name="wo_masks", explicit_masks=False,
            description="robust w/o explicit masks: mask hidden from fusion, inputs still zeroed"),
    replace(_ROBUST, name="wo_modality_dropout", exteroceptive_dropout=0.0,
            description="robust w/o modality dropout: camera/sonar dropout removed, DVL dropout kept"),
    replace(_SUPERVISED, name="supervised_nodrop", exteroceptive_dropout=0.0, dvl_dropout=0.0,
            description="supervised dynamics, zero-dropout control (seed-wise study)"),
    replace(_RECURRENT, name="recurrent_nodrop", exteroceptive_dropout=0.0, dvl_dropout=0.0,
            description="recurrent world model, zero-dropout control (seed-wise study)"),
    replace(_STATE_ONLY, name="state_only_nodrop", dvl_dropout=0.0,
            description="state-only, zero-dropout control (no DVL dropout); in no study by default"),
)}


def get(name: str) -> MethodConfig:
    """The config of method ``name``; an unknown name is a ValueError listing the known ones."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; known methods: {', '.join(METHODS)}") from None
