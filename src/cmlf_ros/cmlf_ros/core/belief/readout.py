"""Evidence vector -> per-property measurement (mean, std), learned from training episodes.

Each property has a small ridge regression on a fixed physical basis of the evidence
(:data:`BASES`), for stiffness one per superquadric shape class and number of force levels the
loading curve has crossed (a partial curve reads differently from a whole one), in a target
space where its
errors are homoscedastic (log for stiffness). Its std is the cross-validated RMS error at the
same amount of evidence ``n`` (windows of the loading curve for stiffness, held windows for
mass and friction, frames for texture): the scale that holds 68 % of the held-out errors within
1 std and at least 92 % within 2 std (errors have heavier tails than a Gaussian), made
non-increasing in ``n`` by the upper envelope ``sigma[n] = max_{n' >= n} scale[n']``: more
evidence never claims more than the data showed for any larger amount. The scale is kept per
quartile of the predicted value (``VALUE_BINS``, edges moved between clusters of predictions:
``readout_fit.value_edges``; a black texture is read far more precisely
than a white one), the friction's per slip group (a slipping grasp reads the coefficient, one
that held only bounds it) and the size's per superquadric shape class (an ellipsoid's height
is the hardest to fit). With no evidence (``n = 0``) a property has no measurement.

The shape class is the superquadric's nearest primitive; its std is that of the class index
under the cross-validated confusion rate (Laplace-smoothed), so a wrong class is one the
model admits it can make.

Arrays live in ``belief.npz`` (``np.load(allow_pickle=False)``) next to the model's weights.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .evidence import index
from .bounds import DEPTH_SCALE_STD
from .friction_bound import NO_BOUND, lower_bound, truncate_below
from .readout_file import FORMAT  # noqa: F401  (the file format is part of the read-out's interface)
from .rig_calibration import RigCalibration

PROPERTY_NAMES: tuple[str, ...] = ("shape", "size", "visual_texture", "stiffness", "mass", "friction")
NUM_SHAPES = 5
VALUE_BINS = 4
RIDGE = 1e-3


def _col(E: np.ndarray, name: str) -> np.ndarray:
    return E[:, index(name)]


# name -> (evidence columns of the basis after its constant, evidence count column (None: the
# superquadric), log target; the regression groups are GROUPING's); POLY lists the properties whose
# basis also holds each column's square and log (friction's slip statistics, texture's gray levels
# and the loading curve, whose foam law stiffens with strain and whose pillars add a series
# compliance, relate to the truth non-linearly)
POLY = ("friction", "visual_texture", "stiffness")
# regressions per superquadric shape class ("shape"), per shape and force levels reached
# ("shape_levels") or per "slip" (did the grip tighten while held, the reflex to a gross slip:
# a slip reads the friction coefficient, no slip only bounds it); the others pool all rows
GROUPING = {"stiffness": "shape_levels", "visual_texture": "shape", "friction": "slip"}
# std tables per shape or per slip group; the others per value bin (about a quartile) of the prediction
SIGMA_GROUPING = {"size": "shape", "friction": "slip"}
SLIP_GROWTH = 1.05             # held normal force / its first held value beyond which the grasp slipped
BASES: dict[str, tuple[tuple[str, ...], str | None, bool]] = {
    "size": (("sq_a3",), None, False),   # one regression: the bias is the same for every shape
    "visual_texture": (("gray_median", "gray_q25", "gray_q75"), "n_frames", False),
    "stiffness": (tuple(f"log_k_at_{lv}N" for lv in ("0.5", "1", "2", "3", "4"))
                  + tuple(f"log_slope_{a}_{b}N" for a, b in (("0.5", "1"), ("1", "2"), ("2", "3"), ("3", "4")))
                  + ("log_grasp_force",),
                  "n_grasp", True),
    "mass": (("held_load_kg",), "n_held", False),
    "friction": (("ratio_p90_max", "ratio_p99_max", "ratio_max", "ratio_mean_p90", "global_ratio_max", "demand",
                  "index_max", "index_mean_p90", "torque_ratio_max", "normal_growth", "pillar_ratio_p50",
                  "pillar_ratio_p75"),
                 "n_held", False),
}
_COLS = {name: np.array([index(c) for c in cols]) for name, (cols, *_) in BASES.items()}
# the per-step path computes every basis column once: the union of the columns, then their
# squares and logs; _ROW[name] picks a property's basis (after its constant) out of that vector
_ALL = np.unique(np.concatenate(list(_COLS.values())))
_POS = {int(c): k for k, c in enumerate(_ALL)}
NUM_FEATURE_COLUMNS = len(_ALL)
_PROP_POS = {name: np.array([_POS[int(c)] for c in cols]) for name, cols in _COLS.items()}


def _row_index(name: str) -> np.ndarray:
    pos = np.array([_POS[int(c)] for c in _COLS[name]])
    return np.concatenate([pos, pos + len(_ALL), pos + 2 * len(_ALL)]) if name in POLY else pos


_ROW = {name: _row_index(name) for name in BASES}
_I_CLASS, _I_A3, _I_LEVELS = index("sq_shape_class"), index("sq_a3"), index("levels_reached")
_I_GROWTH = index("normal_growth")
_I_COUNT = {name: index(c) for name, (_, c, _) in BASES.items() if c is not None}
NUM_LEVELS = 6          # force levels crossed: 0..5
NUM_GROUPS = NUM_SHAPES * NUM_LEVELS


def basis(E: np.ndarray, name: str) -> np.ndarray:
    """(N, basis_size(name)) design matrix of property `name`: a constant and its columns (and
    their squares and logs for the POLY properties)."""
    X = E[:, _COLS[name]]
    parts = [np.ones((len(E), 1)), X] + ([X * X, np.log(np.abs(X) + 1e-3)] if name in POLY else [])
    return np.concatenate(parts, axis=1)


def basis_size(name: str) -> int:
    return 1 + len(BASES[name][0]) * (3 if name in POLY else 1)


def shape_group(E: np.ndarray) -> np.ndarray:
    """(N,) regression group per row: shape class x force levels reached (shape 0 without a fit)."""
    c = _col(E, "sq_shape_class")
    shape = np.where(np.isfinite(c), c, 0).astype(np.int64).clip(0, NUM_SHAPES - 1)
    return shape * NUM_LEVELS + _col(E, "levels_reached").astype(np.int64).clip(0, NUM_LEVELS - 1)


def _groups(E: np.ndarray, kind: str | None) -> np.ndarray:
    g = shape_group(E)
    if kind == "shape_levels":
        return g
    if kind == "shape":
        return g // NUM_LEVELS
    if kind == "slip":
        return (_col(E, "normal_growth") > SLIP_GROWTH).astype(np.int64)
    return np.zeros(len(E), np.int64)


def _num(kind: str | None) -> int:
    return {"shape_levels": NUM_GROUPS, "shape": NUM_SHAPES, "slip": 2}.get(kind, 1)


def num_sigma_rows(name: str) -> int:
    """Rows of property `name`'s std table (see SIGMA_GROUPING)."""
    kind = SIGMA_GROUPING.get(name)
    return VALUE_BINS if kind is None else _num(kind)


def sigma_row(E: np.ndarray, name: str, value_bin: np.ndarray) -> np.ndarray:
    """(N,) row of property `name`'s std table for evidence rows `E` whose predictions fall in
    `value_bin` (N,) (the value bin of the prediction, about its quartile)."""
    kind = SIGMA_GROUPING.get(name)
    return value_bin if kind is None else _groups(E, kind)


def group_index(E: np.ndarray, name: str) -> np.ndarray:
    """(N,) regression group of each row for property `name` (see GROUPING)."""
    return _groups(E, GROUPING.get(name))


def num_groups(name: str) -> int:
    return _num(GROUPING.get(name))


def evidence_count(E: np.ndarray, name: str) -> np.ndarray:
    """(N,) how much evidence row i has for property `name` (0 = none)."""
    if name in ("shape", "size"):
        return np.isfinite(_col(E, "sq_a3")).astype(np.int64)
    return _col(E, BASES[name][1]).astype(np.int64)


@dataclass
class EvidenceReadout:
    """Per-property regressions and their calibrated std tables (see module doc)."""

    weights: dict[str, np.ndarray]            # name -> (groups, basis) coefficients
    sigma: dict[str, np.ndarray]              # name -> (bins, n_max + 1) std in target space, [:, 0] = inf
    edges: dict[str, np.ndarray] = field(default_factory=dict)   # name -> (VALUE_BINS - 1,) bin edges
    shape_error_rate: float = 0.0
    spans: np.ndarray = field(default_factory=lambda: np.ones(len(PROPERTY_NAMES)))  # (6,) training max - min, SI
    meta: dict = field(default_factory=dict)
    friction_bound: np.ndarray = field(default_factory=lambda: NO_BOUND.copy())   # (3,) see .friction_bound
    ranges: np.ndarray | None = None          # (6, 2) training truth min / max, SI (None: unknown)
    # (NUM_FEATURE_COLUMNS,) training range of the basis columns: a reading outside it (a rig the
    # read-out was not fitted on) is clamped, so the squares and logs of the basis cannot run away
    feature_lo: np.ndarray = field(default_factory=lambda: np.full(NUM_FEATURE_COLUMNS, -np.inf))
    feature_hi: np.ndarray = field(default_factory=lambda: np.full(NUM_FEATURE_COLUMNS, np.inf))
    size_std_fraction: float = DEPTH_SCALE_STD   # the size std's floor, a fraction of the size (.bounds)
    calibration: RigCalibration | None = None    # a rig's correction of the read-out (.rig_calibration)
    # (6,) within-rig over between-rig error variance of the final read-out: the pseudo-episodes a
    # rig calibration shrinks by (.rig_calibration; fit_belief --rig-groups measures them)
    rig_shrinkage: np.ndarray = field(default_factory=lambda: np.ones(len(PROPERTY_NAMES)))
    # name -> (bins,) the most evidence a std table's own episodes had (beyond it the table keeps
    # that count's std: .readout_fit._envelope); the rig check names a reading beyond it
    measured: dict[str, np.ndarray] = field(default_factory=dict)

    # ---------------------------------------------------------------- prediction
    def predict(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(NUM_EVIDENCE,) evidence -> (mean (6,), std (6,), evidence count (6,)) SI in
        PROPERTY_NAMES order; std = inf where a property has no evidence yet. The per-step path
        of the filter, in scalar arithmetic (a few microseconds); :meth:`predict_rows` gives the
        same numbers for many rows."""
        e = np.asarray(e, np.float64)
        key = e.tobytes()
        if key != self._cache[0]:        # unchanged evidence (e.g. after the release) reads the same
            self._cache = (key, self._predict_lists(e))
        mean, std, count, _ = self._cache[1]
        return np.array(mean), np.array(std), np.array(count, np.int64)

    def beyond_measured(self, e: np.ndarray) -> dict[str, tuple[int, int]]:
        """Per property whose evidence count in `e` (NUM_EVIDENCE,) exceeds the most its std table
        measured: (count, most measured). Empty when the read-out has no ``measured`` counts."""
        self.predict(e)
        _, _, count, most = self._cache[1]
        return {name: (count[j], most[j]) for j, name in enumerate(PROPERTY_NAMES) if 0 < most[j] < count[j]}

    def _predict_lists(self, e: np.ndarray) -> tuple[list[float], list[float], list[int], list[int]]:
        """:meth:`predict` for evidence `e` (float64), as lists, and per property the most evidence
        its std table measured (0: unknown)."""
        x = np.minimum(np.maximum(e[_ALL], self.feature_lo), self.feature_hi)
        rows = np.concatenate((x, x * x, np.log(np.abs(x) + 1e-3)))
        mean = [0.0] * len(PROPERTY_NAMES)
        std = [math.inf] * len(PROPERTY_NAMES)
        count = [0] * len(PROPERTY_NAMES)
        most = [0] * len(PROPERTY_NAMES)
        cls = float(e[_I_CLASS])
        fitted = math.isfinite(cls) and math.isfinite(float(e[_I_A3]))
        shape = min(max(int(cls), 0), NUM_SHAPES - 1) if math.isfinite(cls) else 0
        groups = {"shape": shape, "shape_levels": shape * NUM_LEVELS + min(max(int(e[_I_LEVELS]), 0), NUM_LEVELS - 1),
                  "slip": int(float(e[_I_GROWTH]) > SLIP_GROWTH), None: 0}
        if fitted:
            mean[0], std[0], count[0] = cls, shape_std(self.shape_error_rate), 1
        for j, name in enumerate(PROPERTY_NAMES[1:], start=1):
            _, count_col, log = BASES[name]
            n = int(fitted) if count_col is None else int(e[_I_COUNT[name]])
            if n <= 0:
                continue
            W = self.weights[name][groups[GROUPING.get(name)]]
            z = float(W[0] + W[1:] @ rows[_ROW[name]])
            kind = SIGMA_GROUPING.get(name)
            row = groups[kind] if kind else bisect.bisect_left(self._edge_lists[name], z)
            table = self.sigma[name][row]
            if name in self.measured:
                most[j] = int(self.measured[name][row])
            sig = float(table[min(n, len(table) - 1)])
            if self.calibration is not None:
                z, sig = self.calibration.correct(j, z, sig)
            count[j] = n
            if log:   # delta method: the std of E = exp(z) is E * std(z)
                mean[j] = math.exp(z)
                std[j] = mean[j] * sig
            elif name == "friction" and not groups["slip"]:   # a grasp that held bounds the coefficient
                mean[j], std[j] = truncate_below(z, sig, lower_bound(self.friction_bound, e))
            else:
                mean[j], std[j] = z, sig
        return mean, std, count, most

    def __post_init__(self) -> None:
        self._cache: tuple[bytes | None, tuple] = (None, ())
        self._edge_lists = {name: [float(v) for v in edges] for name, edges in self.edges.items()}
        self._feature_span = np.maximum(np.asarray(self.feature_hi) - np.asarray(self.feature_lo), 1e-12)

    def predict_rows(self, E: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, NUM_EVIDENCE) -> (N, 6) means and stds."""
        E = self.clamp(E)
        n = len(E)
        mean = np.zeros((n, len(PROPERTY_NAMES)))
        std = np.full((n, len(PROPERTY_NAMES)), np.inf)
        cls = _col(E, "sq_shape_class")
        has = np.isfinite(cls) & np.isfinite(_col(E, "sq_a3"))
        mean[has, 0] = cls[has]
        std[has, 0] = shape_std(self.shape_error_rate)
        for j, name in enumerate(PROPERTY_NAMES[1:], start=1):
            log = BASES[name][2]
            cnt = evidence_count(E, name)
            ok = cnt > 0
            if not ok.any():
                continue
            gi = group_index(E[ok], name)
            X = np.nan_to_num(basis(E[ok], name))
            W = self.weights[name]
            z = (X * W[gi]).sum(axis=1)
            table = self.sigma[name]
            row = sigma_row(E[ok], name, np.searchsorted(self.edges[name], z))
            sig = table[row, np.minimum(cnt[ok], table.shape[1] - 1)]
            if self.calibration is not None:
                z, sig = self.calibration.correct_rows(j, z, sig)
            if log:   # delta method: the std of E = exp(z) is E * std(z)
                mean[ok, j], std[ok, j] = np.exp(z), np.exp(z) * sig
            else:
                mean[ok, j], std[ok, j] = z, sig
            if name == "friction":
                for i in np.flatnonzero(ok)[_groups(E[ok], "slip") == 0]:   # held grasps: see .friction_bound
                    lb = lower_bound(self.friction_bound, E[i])
                    mean[i, j], std[i, j] = truncate_below(mean[i, j], std[i, j], lb)
        return mean, std

    def clamp(self, E: np.ndarray) -> np.ndarray:
        """(N, NUM_EVIDENCE) a copy of `E` with the basis columns clamped to their training range."""
        E = np.array(E, np.float64)
        E[:, _ALL] = np.minimum(np.maximum(E[:, _ALL], self.feature_lo), self.feature_hi)
        return E

    def outside_training(self, e: np.ndarray) -> dict[str, float]:
        """Per property, how far (in spans of the training range) the furthest of its basis
        columns in evidence `e` (NUM_EVIDENCE,) lies outside that range (0: inside)."""
        x = np.asarray(e, np.float64)[_ALL]
        excess = np.maximum(self.feature_lo - x, x - self.feature_hi) / self._feature_span
        excess[~(excess > 0.0)] = 0.0           # inside the range, or not a number
        return {name: float(excess[pos].max()) for name, pos in _PROP_POS.items()}

    # ---------------------------------------------------------------- fitting
    @classmethod
    def fit(cls, E: np.ndarray, Y: np.ndarray, episode: np.ndarray, folds: int = 5, seed: int = 0,
            std_rows: np.ndarray | None = None, mean_rows: dict[str, np.ndarray] | None = None,
            fold_groups: np.ndarray | None = None) -> "EvidenceReadout":
        """See :func:`.readout_fit.fit_readout`."""
        from .readout_fit import fit_readout
        return fit_readout(cls, E, Y, episode, folds, seed, std_rows, mean_rows, fold_groups)

    # ---------------------------------------------------------------- files
    def save(self, path: str | Path) -> None:
        from .readout_file import save_readout
        save_readout(self, path)

    @classmethod
    def load(cls, path: str | Path) -> "EvidenceReadout":
        """Raises ValueError naming the file and the field when it is not a belief read-out."""
        from .readout_file import load_readout
        return load_readout(cls, path)


def shape_std(error_rate: float) -> float:
    """Std of the class index when the class is wrong with probability `error_rate` by one class."""
    return float(np.sqrt(max(error_rate, 0.0)))
