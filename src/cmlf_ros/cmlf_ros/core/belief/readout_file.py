"""``belief.npz``: the evidence read-out's arrays on disk (``np.load(allow_pickle=False)``).

Format ``cmlf-belief-readout/6``: per property ``<name>__weights`` (groups, basis),
``<name>__sigma`` (bins, n_max + 1), ``<name>__edges`` (VALUE_BINS - 1,) and ``<name>__measured``
(bins,) (the most evidence each std table measured); ``shape_error_rate``;
``spans`` (6,) and ``ranges`` (6, 2) of the training truth (SI); ``friction__bound`` (3,);
``features__lo`` / ``features__hi`` (the basis columns' training range, to which a reading is
clamped before the regression); ``size_std_fraction`` (the size std's floor as a fraction of
the size); ``rig_shrinkage`` (6,) (the pseudo-episodes of a rig calibration). /3 adds the last
four to /2; /4 reads texture through the scene references (``VISUAL_FEATURE_NAMES``), so a /3
file's texture regression does not apply; /5 counts each episode once per evidence count in
every std table (``readout_fit._envelope``) and adds ``__measured``; /6 adds the pillar
quantiles of the peak ratio to the friction basis (``touch_evidence``) and places the value
bins' edges between clusters of predictions (``readout_fit.value_edges``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .friction_bound import NO_BOUND

FORMAT = "cmlf-belief-readout/6"


def save_readout(ro, path: str | Path) -> None:
    arrays = {"shape_error_rate": np.array(ro.shape_error_rate), "spans": np.asarray(ro.spans, float),
              "ranges": np.asarray(ro.ranges, float), "friction__bound": np.asarray(ro.friction_bound, float),
              "features__lo": np.asarray(ro.feature_lo, float), "features__hi": np.asarray(ro.feature_hi, float),
              "size_std_fraction": np.array(float(ro.size_std_fraction)),
              "rig_shrinkage": np.asarray(ro.rig_shrinkage, float)}
    for name in ro.weights:
        arrays[f"{name}__weights"] = ro.weights[name]
        arrays[f"{name}__sigma"] = ro.sigma[name]
        arrays[f"{name}__edges"] = ro.edges[name]
        arrays[f"{name}__measured"] = np.asarray(ro.measured[name], np.int64)
    np.savez(path, format=np.array(FORMAT), **arrays)


def _field(z, path, key: str, shape: tuple | None = None) -> np.ndarray:
    if key not in z:
        raise ValueError(f"belief read-out {path}: field {key!r} missing")
    a = np.asarray(z[key], np.float64)
    if shape is not None and a.shape != shape:
        raise ValueError(f"belief read-out {path}: field {key!r} has shape {a.shape}, expected {shape}")
    return a


def load_readout(cls, path: str | Path):
    """An ``cls`` (EvidenceReadout) from `path`; ValueError naming the file and the field when it is
    not a belief read-out of this format."""
    from .readout import BASES, NUM_FEATURE_COLUMNS, PROPERTY_NAMES, VALUE_BINS, basis_size, num_groups, \
        num_sigma_rows
    try:
        z = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ValueError(f"belief read-out {path}: not a readable .npz ({e})") from None
    with z:
        if "format" not in z or str(z["format"]) != FORMAT:
            found = str(z["format"]) if "format" in z else "missing"
            raise ValueError(f"belief read-out {path}: field 'format' is {found!r}, expected {FORMAT!r} "
                             f"(refit it with python -m cmlf_ros.training.fit_belief)")
        weights, sigma, edges, measured = {}, {}, {}, {}
        for name in BASES:
            weights[name] = _field(z, path, f"{name}__weights", (num_groups(name), basis_size(name)))
            sigma[name] = _field(z, path, f"{name}__sigma")
            edges[name] = _field(z, path, f"{name}__edges")
            rows = num_sigma_rows(name)
            measured[name] = _field(z, path, f"{name}__measured", (rows,)).astype(np.int64)
            if sigma[name].ndim != 2 or sigma[name].shape[0] != rows or edges[name].shape != (VALUE_BINS - 1,):
                raise ValueError(f"belief read-out {path}: fields '{name}__sigma' / '{name}__edges' have shapes "
                                 f"{sigma[name].shape} / {edges[name].shape}, expected ({rows}, n) / "
                                 f"({VALUE_BINS - 1},)")
        n = len(PROPERTY_NAMES)
        spans = _field(z, path, "spans", (n,))
        if not (spans > 0).all():
            raise ValueError(f"belief read-out {path}: field 'spans' must be {n} positive numbers")
        return cls(weights, sigma, edges, float(_field(z, path, "shape_error_rate", ())), spans,
                   friction_bound=_field(z, path, "friction__bound", NO_BOUND.shape),
                   ranges=_field(z, path, "ranges", (n, 2)),
                   feature_lo=_field(z, path, "features__lo", (NUM_FEATURE_COLUMNS,)),
                   feature_hi=_field(z, path, "features__hi", (NUM_FEATURE_COLUMNS,)),
                   size_std_fraction=float(_field(z, path, "size_std_fraction", ())),
                   rig_shrinkage=_field(z, path, "rig_shrinkage", (n,)), measured=measured)
