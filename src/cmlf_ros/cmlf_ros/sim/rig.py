"""The rig a simulated episode was recorded on: sensor gains, offsets, noise, rates, camera response.

A real rig differs from the simulator's nominal one in ways no single-rig training set covers
(DESIGN.md section 11; the ranges and their sources are in ``docs/rigs.md``). A :class:`Rig`
holds one rig's parameters; :func:`draw_rig` draws one from the documented ranges by seed,
:func:`nominal_rig` is the simulator's own rig (every parameter neutral), and
:func:`load_rig` / :func:`save_rig` read and write a rig YAML (the file written beside a bag
for analysis; the estimator never reads it). :func:`.rig_apply.apply_rig` records an
episode through a rig.

Units: forces N, drift N/sqrt(s), widths and depths m, rates Hz, times s, pixels px, image
values DN of 8 bit. Arrays are nested lists in the YAML: ``gain`` and ``bias`` (2, 9, 3) per
sensor, pillar and axis (x, y, z); ``crosstalk`` (2, 9, 3, 3) per pillar, the matrix that maps
true to measured force before the gain (identity on the nominal rig).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

NUM_SENSORS, NUM_PILLARS = 2, 9
RATES_HZ = (500, 600, 1000)

# the documented range of each drawn parameter (docs/rigs.md): (low, high) uniform unless noted
RANGES: dict[str, tuple[float, float]] = {
    "gain_sigma": (0.10, 0.10),            # log-normal per pillar-axis gain, sigma (fraction)
    "crosstalk_sigma": (0.03, 0.03),       # off-diagonal cross-talk entries, sigma (fraction)
    "bias_n": (-0.10, 0.10),               # residual after tare, per pillar-axis (N)
    "drift_n_per_sqrt_s": (0.0, 0.025),    # random-walk intensity, per pillar-axis
    "white_noise_n": (0.004, 0.02),
    "lowfreq_noise_n": (0.005, 0.025),     # 1st-order low-pass noise, corner lowfreq_corner_hz
    "lowfreq_corner_hz": (1.0, 10.0),
    "quantum_n": (0.001, 0.01),
    "stamp_jitter_s": (0.0, 0.0005),
    "width_offset_m": (-0.002, 0.002),
    "width_noise_m": (0.0, 0.0003),
    "exposure": (0.8, 1.25),               # linear-light factor
    "gamma": (0.7, 1.4),
    "camera_gain": (0.7, 1.3),
    "white_balance": (0.9, 1.1),           # per colour channel
    "pixel_noise_dn": (0.0, 4.0),
    "focal_error": (-0.02, 0.02),          # fraction of fx, fy in the published camera_info
    "principal_error_px": (-4.0, 4.0),
    "depth_noise_m": (0.001, 0.004),
    "depth_scale_error": (-0.02, 0.02),
    "clock_offset_s": (-0.020, 0.020),     # camera stamps minus tactile stamps
}


@dataclass
class Rig:
    """One rig's parameters (see module doc for units and shapes). The defaults are the nominal rig."""

    name: str = "nominal"
    seed: int | None = None
    # tactile
    gain: list = field(default_factory=lambda: np.ones((NUM_SENSORS, NUM_PILLARS, 3)).tolist())
    crosstalk: list = field(default_factory=lambda: np.tile(np.eye(3), (NUM_SENSORS, NUM_PILLARS, 1, 1)).tolist())
    bias_n: list = field(default_factory=lambda: np.zeros((NUM_SENSORS, NUM_PILLARS, 3)).tolist())
    drift_n_per_sqrt_s: float = 0.0
    white_noise_n: float = 0.0
    lowfreq_noise_n: float = 0.0
    lowfreq_corner_hz: float = 2.0
    quantum_n: float = 0.001
    rate_hz: int = 600
    stamp_jitter_s: float = 0.0
    # gripper
    width_offset_m: float = 0.0
    width_noise_m: float = 0.0
    # camera
    exposure: float = 1.0
    gamma: float = 1.0
    camera_gain: float = 1.0
    white_balance: list = field(default_factory=lambda: [1.0, 1.0, 1.0])
    pixel_noise_dn: float = 0.0
    focal_error: list = field(default_factory=lambda: [0.0, 0.0])
    principal_error_px: list = field(default_factory=lambda: [0.0, 0.0])
    depth_noise_m: float = 0.0
    depth_scale_error: float = 0.0
    clock_offset_s: float = 0.0

    @property
    def is_nominal(self) -> bool:
        return self == nominal_rig()

    def array(self, name: str) -> np.ndarray:
        return np.asarray(getattr(self, name), np.float64)

    def shift_kinds(self) -> list[str]:
        """The kinds of shift this rig has against the nominal rig: ``gain``, ``offset``
        (bias, drift, noise, quantisation), ``camera``, ``rate`` (rate, jitter), ``clock``,
        ``gripper`` (for the per-kind breakdown of the rig benchmark)."""
        n = nominal_rig()
        kinds = {"gain": ("gain", "crosstalk"),
                 "offset": ("bias_n", "drift_n_per_sqrt_s", "white_noise_n", "lowfreq_noise_n", "quantum_n"),
                 "camera": ("exposure", "gamma", "camera_gain", "white_balance", "pixel_noise_dn", "focal_error",
                            "principal_error_px", "depth_noise_m", "depth_scale_error"),
                 "rate": ("rate_hz", "stamp_jitter_s"), "clock": ("clock_offset_s",),
                 "gripper": ("width_offset_m", "width_noise_m")}
        return [k for k, names in kinds.items()
                if any(not np.allclose(self.array(a), n.array(a)) for a in names)]


def nominal_rig() -> Rig:
    """The simulator's own rig: exact gains, zero offsets, noise-free pillars, one exposure."""
    return Rig()


def draw_rig(seed: int, kinds: tuple[str, ...] = ("gain", "offset", "camera", "rate", "clock", "gripper")) -> Rig:
    """A rig drawn from :data:`RANGES` by `seed`; only the parameters of `kinds` (see
    :meth:`Rig.shift_kinds`) differ from the nominal rig, so one kind of shift can be studied alone."""
    unknown = set(kinds) - {"gain", "offset", "camera", "rate", "clock", "gripper"}
    if unknown:
        raise ValueError(f"unknown rig shift kind(s) {sorted(unknown)}; expected gain, offset, camera, rate, "
                         "clock, gripper")
    rng = np.random.default_rng([0x716, int(seed)])

    def u(name: str, size=None):
        lo, hi = RANGES[name]
        return rng.uniform(lo, hi, size)

    shape = (NUM_SENSORS, NUM_PILLARS, 3)
    # every draw happens whatever the kinds, so a rig's gain is the same with or without its camera
    gain = np.clip(np.exp(rng.normal(0.0, RANGES["gain_sigma"][1], shape)), 0.7, 1.3)
    off = rng.normal(0.0, RANGES["crosstalk_sigma"][1], (NUM_SENSORS, NUM_PILLARS, 3, 3))
    cross = np.eye(3) + off * (1.0 - np.eye(3))
    tact = dict(bias_n=u("bias_n", shape), drift_n_per_sqrt_s=u("drift_n_per_sqrt_s"),
                white_noise_n=u("white_noise_n"), lowfreq_noise_n=u("lowfreq_noise_n"),
                lowfreq_corner_hz=u("lowfreq_corner_hz"), quantum_n=u("quantum_n"))
    rate = dict(rate_hz=int(rng.choice(RATES_HZ)), stamp_jitter_s=u("stamp_jitter_s"))
    grip = dict(width_offset_m=u("width_offset_m"), width_noise_m=u("width_noise_m"))
    cam = dict(exposure=u("exposure"), gamma=u("gamma"), camera_gain=u("camera_gain"),
               white_balance=u("white_balance", 3), pixel_noise_dn=u("pixel_noise_dn"),
               focal_error=u("focal_error", 2), principal_error_px=u("principal_error_px", 2),
               depth_noise_m=u("depth_noise_m"), depth_scale_error=u("depth_scale_error"))
    clock = dict(clock_offset_s=u("clock_offset_s"))
    values: dict = {"name": f"random-{int(seed)}", "seed": int(seed)}
    if "gain" in kinds:
        values.update(gain=gain, crosstalk=cross)
    for kind, group in (("offset", tact), ("rate", rate), ("gripper", grip), ("camera", cam), ("clock", clock)):
        if kind in kinds:
            values.update(group)
    return Rig(**{k: (v.tolist() if isinstance(v, np.ndarray) else (float(v) if isinstance(v, np.floating) else v))
                  for k, v in values.items()})


def rig_from_dict(d: dict, where: str = "rig") -> Rig:
    """A :class:`Rig` from a mapping (a rig YAML); unknown keys and wrong shapes are errors that
    name the key. Missing keys keep their nominal value."""
    if not isinstance(d, dict):
        raise ValueError(f"{where}: expected a mapping of rig parameters, got {type(d).__name__}")
    names = {f.name for f in fields(Rig)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{where}: unknown rig parameter(s) {unknown}; known: {sorted(names)}")
    rig = Rig(**d)
    nominal = nominal_rig()
    for f in fields(Rig):
        if f.name in ("name", "seed"):
            continue
        want = np.shape(getattr(nominal, f.name))
        got = np.asarray(getattr(rig, f.name), np.float64)
        if got.shape != want or not np.isfinite(got).all():
            raise ValueError(f"{where}: '{f.name}' must be finite with shape {want or 'scalar'}, got {got.shape}")
    if int(rig.rate_hz) <= 0 or rig.quantum_n < 0 or rig.white_noise_n < 0 or rig.depth_noise_m < 0:
        raise ValueError(f"{where}: rate_hz must be > 0 and noises / quantum >= 0")
    return rig


def load_rig(path: str | Path) -> Rig:
    import yaml
    p = Path(path)
    try:
        d = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f"rig file {p}: cannot read it ({e})") from None
    return rig_from_dict(d, f"rig file {p}")


def save_rig(rig: Rig, path: str | Path) -> Path:
    import yaml
    p = Path(path)
    p.write_text("# the rig this bag was recorded on (for analysis; the estimator never reads it)\n"
                 + yaml.safe_dump(asdict(rig), sort_keys=False, default_flow_style=None, width=120))
    return p


def rig_named(spec: str, seed: int | None = None) -> Rig:
    """`spec` is ``nominal``, ``random`` (needs `seed`), ``random:gain,offset`` (only those kinds)
    or a rig YAML path."""
    if spec == "nominal":
        return nominal_rig()
    if spec == "random" or spec.startswith("random:"):
        if seed is None:
            raise ValueError("a random rig needs a rig seed (--rig-seed S)")
        kinds = tuple(k for k in spec.partition(":")[2].split(",") if k) or \
            ("gain", "offset", "camera", "rate", "clock", "gripper")
        return draw_rig(int(seed), kinds)
    if not Path(spec).exists():
        raise ValueError(f"rig {spec!r}: expected 'nominal', 'random', 'random:KIND,...' or an existing rig YAML")
    return load_rig(spec)


def drift_rms(rig: Rig, seconds: float) -> float:
    """RMS drift (N) of one pillar-axis `seconds` after the tare."""
    return rig.drift_n_per_sqrt_s * math.sqrt(max(seconds, 0.0))
