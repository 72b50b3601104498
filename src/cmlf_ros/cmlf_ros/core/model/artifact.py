"""Model artifacts on disk: a directory with

* ``config.json``   - format tag, model id, the ModelConfig, input shapes and units,
                      normalisation (per-channel min / max from the training split),
                      property names / units / ranges and training metadata;
* ``weights.pt``    - the torch state_dict (loaded with ``torch.load(weights_only=True)``,
                      so nothing is unpickled beyond tensors);
* ``alignment.npz`` - the property alignment arrays (optional; ``allow_pickle=False``);
* ``belief.npz``    - the evidence read-out of the published belief (optional,
                      :class:`..belief.readout.EvidenceReadout`; ``allow_pickle=False``);
* ``rig_calibration.json`` - a rig's correction of that read-out (optional, written by
                      ``calibrate``; :class:`..belief.rig_calibration.RigCalibration`).

Every failure (missing file, bad JSON, corrupt weights, shape mismatch) raises
:class:`ModelArtifactError` naming the file and the field.
"""
from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..belief.readout import EvidenceReadout
from ..belief.rig_calibration import RigCalibration
from .alignment import PropertyAlignment
from .cmlf import CMLF
from .config import ModelConfig, ModelConfigError

FORMAT = "cmlf-model/1"
CONFIG_FILE, WEIGHTS_FILE, ALIGNMENT_FILE = "config.json", "weights.pt", "alignment.npz"
BELIEF_FILE = "belief.npz"
RIG_CALIBRATION_FILE = "rig_calibration.json"
DEFAULT_MODEL_NAME = "cmlf_w-cm"


class ModelArtifactError(RuntimeError):
    """A model file is missing, corrupt or inconsistent (the message names file and field)."""


@dataclass
class LoadedModel:
    model: CMLF
    alignment: PropertyAlignment | None
    model_id: str
    path: Path
    meta: dict[str, Any] = field(default_factory=dict)
    belief: EvidenceReadout | None = None     # the sensing read-out; None = paper-faithful only

    @property
    def config(self) -> ModelConfig:
        return self.model.cfg


def normalisation_dict(model: CMLF) -> dict[str, list[float]]:
    return {"visual_min": model.vis_min.tolist(),
            "visual_max": (model.vis_min + model.vis_scale).tolist(),
            "tactile_min": model.tac_min.tolist(),
            "tactile_max": (model.tac_min + model.tac_scale).tolist()}


def save_model(path: str | Path, model: CMLF, alignment: PropertyAlignment | None = None,
               model_id: str | None = None, meta: dict[str, Any] | None = None) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    cfg = model.cfg
    doc = {
        "format": FORMAT,
        "model_id": model_id or path.name,
        "model": cfg.to_dict(),
        "inputs": {
            "visual": {"shape": list(cfg.visual_shape), "channels": ["gray", "depth"],
                       "units": ["1 (gray in [0,1])", "m (depth clipped to [0,1])"]},
            "tactile": {"shape": list(cfg.tactile_shape), "layout": "rows = 80 samples at 240 Hz, cols = 80 channels",
                        "units": "N / N*m (SI, as published on /cmlf/tactile_obs)"},
            "action": {"shape": [cfg.action_dim], "fields": ["d (m)", "v_z (m/s)", "v_beta (rad/s)"]},
        },
        "normalisation": normalisation_dict(model),
        "features": {"dim": cfg.latent_dim,
                     "layout": ("[z^V, y^V, z^T, y^T]" if cfg.align_on == "zy" else "[y^V, y^T]") if cfg.separate
                     else (("[z, y] (shared)" if cfg.align_on == "zy" else "y (shared)") if cfg.hierarchical
                           else "z (shared)")},
        "meta": meta or {},
    }
    if alignment is not None:
        doc["properties"] = {"names": list(alignment.names), "units": list(alignment.units),
                             "ranges": alignment.ranges.tolist()}
    tmp = path / (CONFIG_FILE + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2))
    os.replace(tmp, path / CONFIG_FILE)
    torch.save(model.state_dict(), path / WEIGHTS_FILE)
    if alignment is not None:
        alignment.save(path / ALIGNMENT_FILE)
    return path


def _read_config(path: Path) -> dict[str, Any]:
    f = path / CONFIG_FILE
    if not f.is_file():
        raise ModelArtifactError(f"model config not found: {f}")
    try:
        doc = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ModelArtifactError(f"model config {f} is not valid JSON: {e}") from None
    if not isinstance(doc, dict):
        raise ModelArtifactError(f"model config {f}: top level must be an object")
    if doc.get("format") != FORMAT:
        raise ModelArtifactError(f"model config {f}: field 'format' is {doc.get('format')!r}, expected {FORMAT!r}")
    for k in ("model", "normalisation"):
        if k not in doc:
            raise ModelArtifactError(f"model config {f}: missing field {k!r}")
    return doc


def load_model(path: str | Path | None = None, with_alignment: bool = True, threads: int | None = None) -> LoadedModel:
    """Load a model directory (default: :func:`default_model_dir`). Model in eval mode, CPU."""
    if threads:
        torch.set_num_threads(int(threads))
    path = Path(path) if path is not None else default_model_dir()
    if not path.is_dir():
        raise ModelArtifactError(f"model directory not found: {path}")
    doc = _read_config(path)
    cfile = path / CONFIG_FILE
    try:
        cfg = ModelConfig.from_dict(doc["model"], source=f"{cfile} field 'model'")
    except ModelConfigError as e:
        raise ModelArtifactError(str(e)) from None
    inputs = doc.get("inputs", {})
    for name, want in (("visual", list(cfg.visual_shape)), ("tactile", list(cfg.tactile_shape)),
                       ("action", [cfg.action_dim])):
        got = inputs.get(name, {}).get("shape", want)
        if list(got) != want:
            raise ModelArtifactError(f"model config {cfile}: field 'inputs.{name}.shape' = {got} does not match "
                                     f"the model's {want}")
    model = CMLF(cfg)
    wfile = path / WEIGHTS_FILE
    if not wfile.is_file():
        raise ModelArtifactError(f"model weights not found: {wfile}")
    try:
        sd = torch.load(wfile, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ModelArtifactError(f"model weights {wfile} are corrupt or not a weights-only state_dict: "
                                 f"{type(e).__name__}: {str(e)[:200]}") from None
    if not isinstance(sd, dict):
        raise ModelArtifactError(f"model weights {wfile}: expected a state_dict, got {type(sd).__name__}")
    own = model.state_dict()
    missing = sorted(set(own) - set(sd))
    unexpected = sorted(set(sd) - set(own))
    if missing or unexpected:
        raise ModelArtifactError(f"model weights {wfile} do not match config {cfile}: missing {missing[:5]}, "
                                 f"unexpected {unexpected[:5]}")
    for k, v in own.items():
        if tuple(sd[k].shape) != tuple(v.shape):
            raise ModelArtifactError(f"model weights {wfile}: tensor {k!r} has shape {tuple(sd[k].shape)}, "
                                     f"config {cfile} implies {tuple(v.shape)}")
    model.load_state_dict(sd)
    norm = doc["normalisation"]
    try:
        arrs = {k: np.asarray(norm[k], np.float32) for k in ("visual_min", "visual_max", "tactile_min", "tactile_max")}
    except KeyError as e:
        raise ModelArtifactError(f"model config {cfile}: missing field 'normalisation.{e.args[0]}'") from None
    for k, n in (("visual_min", cfg.visual_shape[0]), ("visual_max", cfg.visual_shape[0]),
                 ("tactile_min", cfg.tactile_shape[1]), ("tactile_max", cfg.tactile_shape[1])):
        if arrs[k].shape != (n,) or not np.isfinite(arrs[k]).all():
            raise ModelArtifactError(f"model config {cfile}: field 'normalisation.{k}' must be {n} finite numbers, "
                                     f"got shape {arrs[k].shape}")
    model.set_normalisation(arrs["visual_min"], arrs["visual_max"], arrs["tactile_min"], arrs["tactile_max"])
    model.eval()
    alignment = _optional(path / ALIGNMENT_FILE, PropertyAlignment.load) if with_alignment else None
    if alignment is not None and alignment.feature_dim != cfg.latent_dim:
        raise ModelArtifactError(f"alignment {path / ALIGNMENT_FILE}: latent dim {alignment.feature_dim} does not "
                                 f"match config {cfile} (features.dim {cfg.latent_dim})")
    belief = _optional(path / BELIEF_FILE, EvidenceReadout.load) if with_alignment else None
    if belief is not None:
        belief.calibration = _optional(path / RIG_CALIBRATION_FILE, RigCalibration.load)
    return LoadedModel(model, alignment, str(doc.get("model_id", path.name)), path, doc.get("meta", {}), belief)


def _optional(file: Path, load):
    """`load(file)` when the optional `file` exists, else None; its ValueError (AlignmentError
    included) as a ModelArtifactError naming the file and the field."""
    if not file.exists():
        return None
    try:
        return load(file)
    except ValueError as e:
        raise ModelArtifactError(str(e)) from None


def default_model_dir(name: str = DEFAULT_MODEL_NAME) -> Path:
    """$CMLF_MODEL if set; else models/<name> in the repo ($CMLF_ROOT or above this file);
    else share/cmlf_ros/models/<name> under $AMENT_PREFIX_PATH entries or sys.prefix."""
    env = os.environ.get("CMLF_MODEL")
    if env:
        return Path(env)
    cands: list[Path] = []
    if os.environ.get("CMLF_ROOT"):
        cands.append(Path(os.environ["CMLF_ROOT"]) / "models" / name)
    here = Path(__file__).resolve()
    for p in here.parents:
        cands.append(p / "models" / name)
    for pre in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]:
        if pre:
            cands.append(Path(pre) / "share" / "cmlf_ros" / "models" / name)
    for c in cands:
        if (c / CONFIG_FILE).is_file():
            return c
    raise ModelArtifactError(f"default model {name!r} not found (searched $CMLF_MODEL, {cands[0]}, ... "
                             f"and share/cmlf_ros/models under AMENT_PREFIX_PATH)")
