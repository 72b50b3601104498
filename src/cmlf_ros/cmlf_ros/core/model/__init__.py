"""CMLF model (torch): config, networks, variants, online filter, alignment, artifacts."""
from .alignment import AlignmentError, PropertyAlignment
from .artifact import LoadedModel, ModelArtifactError, default_model_dir, load_model, save_model
from .cmlf import CMLF, FilterState
from .config import VARIANTS, ModelConfig, ModelConfigError, preset
from .filter import CMLFFilter, ObservationError, StepOutput
from .gaussian import gaussian_product, kl_diag

__all__ = ["AlignmentError", "PropertyAlignment", "LoadedModel", "ModelArtifactError", "default_model_dir",
           "load_model", "save_model", "CMLF", "FilterState", "VARIANTS", "ModelConfig", "ModelConfigError",
           "preset", "CMLFFilter", "ObservationError", "StepOutput", "gaussian_product", "kl_diag"]
