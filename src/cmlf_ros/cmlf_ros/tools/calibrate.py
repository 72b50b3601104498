"""calibrate: fit what depends on a rig from a few labelled episodes of that rig.

    ros2 run cmlf_ros calibrate --bags recordings/ --labels labels.yaml --model models/cmlf_w-cm \\
        --out models/my_rig

Every bag is read and pre-processed as ``infer_bag`` does; its final-step evidence goes through
the model's evidence read-out, and the read-out's error on the labelled properties is fitted per
property (``core/belief/rig_calibration.py``: an offset from one episode on, a slope and the std
from five). ``--out`` receives a copy of the model with ``rig_calibration.json``, which
``filter_node``, ``infer_bag`` and every other tool load with it.

``labels.yaml`` maps a bag (its directory or file name, without ``.mcap``) or an object name
(every bag named ``<object>__...``) to the properties known of it, in SI units
(``docs/rigs.md``)::

    cylinder_h120_t0__c05__r0: {mass: 0.30, friction: 0.10}
    calibration_weight: {mass: 0.500}          # bags calibration_weight__c00__r0, ...

Partial labels are fine: a property no bag labels keeps the trained read-out. A label that names
no bag, an unknown property, a value outside its physical range or a property with fewer than
``--min-episodes`` labelled usable episodes stops with one line (exit 2).
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np

from ..core.belief.bounds import PHYSICAL_RANGES, PROPERTY_NAMES
from ..core.belief.rig_calibration import AFFINE_MIN, RigCalibration
from ..core.width_joint import WidthJoint
from .bag_cli import BAG_PROBLEMS, add_width_joint_args, warn, width_joint_of

PROG = "calibrate"
LOG_TARGET = ("stiffness",)


class LabelError(ValueError):
    """labels.yaml does not fit the bags (message: what, where, what was expected)."""


def read_labels(path: Path) -> dict[str, dict[str, float]]:
    import yaml
    try:
        d = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise LabelError(f"--labels {path}: cannot read it ({str(e).splitlines()[0]})") from None
    if not isinstance(d, dict) or not d:
        raise LabelError(f"--labels {path}: expected a mapping of bag or object names to properties")
    out: dict[str, dict[str, float]] = {}
    for key, props in d.items():
        if not isinstance(props, dict) or not props:
            raise LabelError(f"--labels {path}: '{key}' must map to properties, e.g. {{mass: 0.3}}")
        out[str(key)] = {}
        for name, value in props.items():
            if name not in PROPERTY_NAMES:
                raise LabelError(f"--labels {path}: '{key}': unknown property '{name}'; expected one of "
                                 f"{', '.join(PROPERTY_NAMES)}")
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise LabelError(f"--labels {path}: '{key}.{name}' is {value!r}, expected a number") from None
            lo, hi = PHYSICAL_RANGES[PROPERTY_NAMES.index(name)]
            if not lo <= v <= hi:
                raise LabelError(f"--labels {path}: '{key}.{name}' = {v:g} is outside its physical range "
                                 f"[{lo:g}, {hi:g}] (SI units: m, Pa, kg)")
            out[str(key)][name] = v
    return out


def bag_label(bag: Path, labels: dict[str, dict[str, float]]) -> dict[str, float]:
    """The labels of `bag`: its own key, over the keys of its object (``<object>__...``)."""
    name = bag.name[:-5] if bag.name.endswith(".mcap") else bag.name
    out: dict[str, float] = {}
    for key, props in labels.items():
        if name.startswith(key + "__"):
            out.update(props)
    out.update(labels.get(name, {}))
    return out


def episode_measurement(loaded, bag: Path, width_joint: WidthJoint | None = None,
                        notes: list[str] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(z (6,), sig (6,) in target space, evidence (NUM_EVIDENCE,)) of the bag's final step, from
    the model's uncalibrated read-out; `width_joint` how the bag's joint states carry the finger
    opening; the reader's notes on the bag are appended to `notes`."""
    from ..bagio.episode_reader import read_episode_checked
    from ..core.belief import episode_evidence
    from ..core.episode_features import episode_features
    read = read_episode_checked(bag, False, None, width_joint)
    if notes is not None:
        notes += [f"{bag}: {n}" for n in read.notes]
    f = episode_features(read.episode)
    E = episode_evidence(f["vision"], f["tactile"], f["action"], f["phase"], f["mask_v"], f["mask_t"],
                         f["info"]["superquadric"], f["vis_ref"])
    mean, std, _ = loaded.belief.predict(E[-1])
    return (*to_target_space(mean, std), E[-1])


def to_target_space(mean: np.ndarray, std: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """SI (6,) -> the read-out's target space (log Pa for stiffness)."""
    z, s = np.array(mean, float), np.array(std, float)
    for name in LOG_TARGET:
        j = PROPERTY_NAMES.index(name)
        m = max(z[j], 1e-9)
        z[j], s[j] = np.log(m), s[j] / m
    return z, s


def labels_in_target_space(lab: dict[str, float]) -> np.ndarray:
    """(6,) the labelled properties in the read-out's target space, NaN where not labelled."""
    t = np.full(6, np.nan)
    for name, v in lab.items():
        j = PROPERTY_NAMES.index(name)
        t[j] = np.log(max(v, 1e-9)) if name in LOG_TARGET else v
    return t


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0],
                                 epilog="Exit codes: 0 done, 1 model error, 2 labels or usage, 3 bags not found.")
    ap.add_argument("--bags", required=True, nargs="+", help="episode bags of the rig (bags or directories of bags)")
    ap.add_argument("--labels", required=True, type=Path, help="YAML: bag or object name -> known properties (SI)")
    ap.add_argument("--model", default=None, help="the model to calibrate (default: the shipped default model)")
    ap.add_argument("--out", required=True, type=Path, help="new model directory (refused if it exists, unless "
                                                            "--overwrite)")
    ap.add_argument("--min-episodes", type=int, default=1, help="labelled episodes each labelled property needs")
    ap.add_argument("--overwrite", action="store_true")
    add_width_joint_args(ap)
    a = ap.parse_args(argv)
    width_joint = width_joint_of(PROG, a)
    if width_joint is None:
        return 2
    from ..core.model import load_model
    from ..training.build_dataset import find_bags
    from ..training.dataset import DatasetError
    try:
        labels = read_labels(a.labels)
        bags = find_bags(a.bags)
    except LabelError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except DatasetError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 3
    names = {b.name[:-5] if b.name.endswith(".mcap") else b.name for b in bags}
    unknown = [k for k in labels if k not in names and not any(n.startswith(k + "__") for n in names)]
    if unknown:
        print(f"{PROG}: error: --labels {a.labels}: {', '.join(repr(k) for k in unknown)} name(s) no bag of "
              f"--bags (a bag name, or an object name that bags are named <object>__...)", file=sys.stderr)
        return 2
    if a.out.exists() and not a.overwrite:
        print(f"{PROG}: error: --out {a.out} exists; pass --overwrite to replace it", file=sys.stderr)
        return 2
    try:
        loaded = load_model(a.model)
    except (OSError, ValueError, RuntimeError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    if loaded.belief is None:
        print(f"{PROG}: error: model {loaded.path} has no belief.npz (fit_belief first)", file=sys.stderr)
        return 1
    loaded.belief.calibration = None          # calibrate from the trained read-out, not a previous calibration
    from tqdm import tqdm
    rows, used, skipped, notes = [], [], [], []
    for bag in tqdm(bags, desc="bags", unit="bag", file=sys.stderr):
        lab = bag_label(bag, labels)
        if not lab:
            continue
        try:
            z, s, e = episode_measurement(loaded, bag, width_joint, notes)
        except BAG_PROBLEMS as err:
            skipped.append(str(err))
            continue
        rows.append((z, s, labels_in_target_space(lab), e))
        used.append(str(bag))
    for s in notes:
        warn(PROG, s)
    for s in skipped:
        warn(PROG, f"skipped: {s}")
    labelled = {n for props in labels.values() for n in props}
    counts = {n: sum(1 for r in rows if np.isfinite(r[2][PROPERTY_NAMES.index(n)])) for n in labelled}
    few = {n: c for n, c in counts.items() if c < a.min_episodes}
    if few:
        print(f"{PROG}: error: too few labelled usable episodes for "
              + ", ".join(f"{n} ({c} < --min-episodes {a.min_episodes})" for n, c in sorted(few.items())),
              file=sys.stderr)
        return 2
    command = "calibrate " + " ".join(argv if argv is not None else sys.argv[1:])
    cal = fit_from_rows(rows, loaded.belief.rig_shrinkage, loaded.belief.size_std_fraction, bags=used,
                        model=str(loaded.path), command=command)
    if a.out.exists():
        shutil.rmtree(a.out)
    shutil.copytree(loaded.path, a.out, ignore=shutil.ignore_patterns("rig_calibration.json"))
    cal.save(a.out / "rig_calibration.json")
    print(f"{PROG}: {len(rows)} labelled episode(s) of {len(bags)} bag(s); " + ", ".join(
        f"{n}: {counts[n]} ep, offset {cal.offset[PROPERTY_NAMES.index(n)]:+.3g}, slope "
        f"{cal.slope[PROPERTY_NAMES.index(n)]:.3g}, std x{cal.std_scale[PROPERTY_NAMES.index(n)]:.2f}"
        for n in PROPERTY_NAMES if n in counts) + f" -> {a.out}")
    return 0


def fit_from_rows(rows: list, shrinkage: np.ndarray | None = None, size_std_fraction: float | None = None,
                  **meta) -> RigCalibration:
    """A calibration from (z, sig, truth, evidence) rows (target space, truth NaN = unlabelled)
    with `shrinkage` (6,) pseudo-episodes (the read-out's ``rig_shrinkage``), and the rig limits
    the rig check compares later episodes against: twice the worst noise, drift and offset of the
    calibration episodes; texture read without scene references is this rig's normal state when
    the calibration's texture labels were read so; so is the longest loading curve of five or more
    stiffness episodes."""
    from ..core.belief.evidence import index
    from ..core.belief.rig_check import LIMITS, REFERENCE, rig_signals, texture_unreferenced
    z, sig, truth, ev = (np.stack([r[k] for r in rows]) for k in range(4))
    size = z[:, PROPERTY_NAMES.index("size")]
    limits = {}
    signals = [rig_signals(e) for e in ev]
    for key in ("noise_n", "drift_n", "offset_n"):
        v = np.array([s[key] for s in signals])
        v = v[np.isfinite(v)]
        limits[key] = float(min(max(2.0 * v.max(), REFERENCE[key]), LIMITS[key])) if v.size else LIMITS[key]
    textured = np.isfinite(truth[:, PROPERTY_NAMES.index("visual_texture")])
    limits["unreferenced_texture"] = float(bool(textured.any()) and all(texture_unreferenced(e) for e in ev[textured]))
    # a loading curve as long as the calibration's stiffness episodes' had is this rig's protocol,
    # once they were enough to rescale the std
    stiff = np.isfinite(truth[:, PROPERTY_NAMES.index("stiffness")])
    if stiff.sum() >= AFFINE_MIN:
        limits["grasp_windows"] = float(ev[stiff, index("n_grasp")].max())
    return RigCalibration.fit(z, sig, truth, size, shrinkage, size_std_fraction, rig_limits=limits,
                              episodes_used=len(rows), **meta)


if __name__ == "__main__":
    sys.exit(main())
