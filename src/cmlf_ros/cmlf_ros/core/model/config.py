"""Model configuration for the Cross-Modal Latent Filter (DESIGN.md section 7).

One dataclass describes every variant:

* ``w-cm``     - separate visual / tactile latents (z, y per modality) with the
                 cross-modal prior functions CM_V2T and CM_T2V (the paper's model),
* ``wo-cm``    - the same without cross-modal connections,
* ``joint``    - one shared latent (z, y) fed by both encoders (product of experts),
* ``baseline`` - sequential VAE with one shared latent z and no y hierarchy.

Presets: ``paper`` (conv 32-64-128-256 on the full 128x128 / 80x80 inputs, LSTM
hidden 32) and ``small`` (inputs average-pooled 4x / 2x, conv 8-16-32-32, sized to
train on two CPU cores).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

VARIANTS = ("w-cm", "wo-cm", "joint", "baseline")
VISUAL_SHAPE = (2, 128, 128)
TACTILE_SHAPE = (80, 80)
ACTION_DIM = 3


class ModelConfigError(ValueError):
    """A model configuration field is missing, has the wrong type or is inconsistent."""


@dataclass
class ModelConfig:
    variant: str = "w-cm"
    preset: str = "small"
    n_z: int = 16
    n_y: int = 16
    action_dim: int = ACTION_DIM
    visual_shape: tuple[int, int, int] = VISUAL_SHAPE
    tactile_shape: tuple[int, int] = TACTILE_SHAPE
    visual_pool: int = 4          # average-pool factor applied to vision before the encoder
    tactile_pool: int = 2         # average-pool factor applied to touch before the encoder
    visual_channels: tuple[int, ...] = (8, 16, 32, 32)
    tactile_channels: tuple[int, ...] = (8, 16, 32)
    lstm_hidden: int = 32
    mlp_hidden: int = 64
    num_objects: int = 81         # size of the object-index embedding (hierarchical prior)
    embed_dim: int = 16
    cm_weight: float = 1.0        # weight of the cross-modal prior in the Bayesian integration
    min_var: float = 1e-4
    max_var: float = 10.0
    align_on: str = "y"           # latent the property alignment reads: "y" (paper) or "zy" ([z, y] per modality)

    def __post_init__(self) -> None:
        self.visual_shape = tuple(int(v) for v in self.visual_shape)  # type: ignore[assignment]
        self.tactile_shape = tuple(int(v) for v in self.tactile_shape)  # type: ignore[assignment]
        self.visual_channels = tuple(int(v) for v in self.visual_channels)
        self.tactile_channels = tuple(int(v) for v in self.tactile_channels)
        self.validate()

    # ---------------------------------------------------------------- derived
    @property
    def separate(self) -> bool:
        """Separate visual / tactile latent spaces (w-cm, wo-cm)."""
        return self.variant in ("w-cm", "wo-cm")

    @property
    def cross_modal(self) -> bool:
        return self.variant == "w-cm"

    @property
    def hierarchical(self) -> bool:
        """Has the indirectly observable latent y (all but the baseline)."""
        return self.variant != "baseline"

    @property
    def latent_dim(self) -> int:
        """Size of the feature vector the property alignment reads (see ``CMLF._features``)."""
        if not self.hierarchical:
            return 2 * self.n_z
        return 2 * self.n_y + (2 * self.n_z if self.align_on == "zy" else 0)

    def validate(self) -> None:
        if self.variant not in VARIANTS:
            raise ModelConfigError(f"config field 'variant': {self.variant!r} is not one of {VARIANTS}")
        for name in ("n_z", "n_y", "action_dim", "visual_pool", "tactile_pool", "lstm_hidden",
                     "mlp_hidden", "num_objects", "embed_dim"):
            v = getattr(self, name)
            if not isinstance(v, int) or v <= 0:
                raise ModelConfigError(f"config field {name!r} must be a positive int, got {v!r}")
        if len(self.visual_shape) != 3 or len(self.tactile_shape) != 2:
            raise ModelConfigError("config fields 'visual_shape' (C,H,W) / 'tactile_shape' (H,W) have the wrong rank")
        c, h, w = self.visual_shape
        if h % self.visual_pool or w % self.visual_pool:
            raise ModelConfigError("config field 'visual_pool' must divide the visual image size")
        th, tw = self.tactile_shape
        if th % self.tactile_pool or tw % self.tactile_pool:
            raise ModelConfigError("config field 'tactile_pool' must divide the tactile window size")
        if self.align_on not in ("y", "zy"):
            raise ModelConfigError(f"config field 'align_on': {self.align_on!r} is not 'y' or 'zy'")
        if not self.visual_channels or not self.tactile_channels:
            raise ModelConfigError("config fields 'visual_channels' / 'tactile_channels' must be non-empty")

    # ---------------------------------------------------------------- I/O
    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k, v in d.items():
            if isinstance(v, tuple):
                d[k] = list(v)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "config") -> "ModelConfig":
        if not isinstance(d, dict):
            raise ModelConfigError(f"{source}: model config must be a JSON object")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ModelConfigError(f"{source}: unknown model config field(s) {unknown}")
        try:
            return cls(**d)
        except ModelConfigError as e:
            raise ModelConfigError(f"{source}: {e}") from None
        except (TypeError, ValueError) as e:
            raise ModelConfigError(f"{source}: invalid model config: {e}") from None

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def preset(name: str, variant: str = "w-cm", **overrides: Any) -> ModelConfig:
    """``paper`` (published widths, full resolution), ``small`` (2-core CPU) or ``tiny`` (tests)."""
    if name == "paper":
        base: dict[str, Any] = dict(visual_pool=1, tactile_pool=1, visual_channels=(32, 64, 128, 256),
                                    tactile_channels=(32, 64, 128, 256), lstm_hidden=32, mlp_hidden=128)
    elif name == "small":
        base = dict(visual_pool=4, tactile_pool=2, visual_channels=(8, 16, 32, 32),
                    tactile_channels=(8, 16, 32), lstm_hidden=32, mlp_hidden=64)
    elif name == "tiny":
        base = dict(visual_pool=8, tactile_pool=4, visual_channels=(4, 8), tactile_channels=(4, 8),
                    lstm_hidden=8, mlp_hidden=16, n_z=4, n_y=4, embed_dim=4)
    else:
        raise ModelConfigError(f"unknown preset {name!r} (paper, small, tiny)")
    base.update(overrides)
    return ModelConfig(variant=variant, preset=name, **base)
