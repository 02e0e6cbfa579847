"""Configuration: every stage's settings as typed dataclasses, the single source of defaults
and of bounds.

Kept free of heavy imports so the CLI (whose flags are generated from these) starts instantly.
Each field's docstring is its documentation and its ``--help`` text. Every config checks its
own fields when it is built (types, ranges, and sizes against this machine's memory), so a bad
value is refused before any work, whether it came from a flag, a TOML file or a Python caller.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Callable, TypeVar

from sdfnet.errors import SdfnetError

T = TypeVar("T")


def bounded(default: Any, *, lo: float | None = None, hi: float | None = None, gt: float | None = None,
            lt: float | None = None, choices: tuple | None = None, length: int | None = None,
            bytes_each: Callable[[Any], float] | None = None) -> Any:
    """A dataclass field with its rules: ``lo <= v <= hi``, ``gt < v < lt``, ``v in choices``;
    for a tuple the rules apply to every element and ``length`` fixes its size; ``bytes_each(v)``
    is the memory the value makes the program allocate, refused beyond half of this machine's
    available memory (a size bound, checked before anything is allocated)."""
    meta = {k: v for k, v in dict(lo=lo, hi=hi, gt=gt, lt=lt, choices=choices, length=length,
                                  bytes_each=bytes_each).items() if v is not None}
    return dataclasses.field(default=default, metadata=meta)


def available_memory() -> int:
    """Bytes of memory this process can still use (``MemAvailable``, else physical memory)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # not POSIX: do not bound by memory
        return 1 << 62


def _fmt_bytes(n: float) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / 2**20:.0f} MiB"


ALWAYS_FITS = 256 * 2**20
"""Sizes below this are never refused, so the common case reads no /proc file (configs are
rebuilt by every ``dataclasses.replace``)."""


def check_memory(what: str, need: float) -> None:
    """Refuse (one line) an allocation of ``need`` bytes beyond half of the available memory."""
    if need <= ALWAYS_FITS:
        return
    have = available_memory() / 2
    if need > have:
        raise SdfnetError(f"{what} would need about {_fmt_bytes(need)} of memory; "
                          f"this machine has {_fmt_bytes(have)} to spare")


def _coerce(name: str, value: Any, default: Any) -> Any:
    """``value`` as the type of ``default`` (ints are accepted for floats), or a one-line error."""
    flag = "--" + name.replace("_", "-")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise SdfnetError(f"{flag} must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise SdfnetError(f"{flag} must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SdfnetError(f"{flag} must be a number, got {value!r}")
        if not math.isfinite(value):
            raise SdfnetError(f"{flag} must be a finite number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise SdfnetError(f"{flag} must be a string, got {value!r}")
        return value
    return value


def _check_rules(flag: str, v: Any, meta: dict) -> None:
    rules = [("lo", lambda x, b: x >= b, "at least {}"), ("hi", lambda x, b: x <= b, "at most {}"),
             ("gt", lambda x, b: x > b, "greater than {}"), ("lt", lambda x, b: x < b, "less than {}")]
    for key, ok, words in rules:
        if key in meta and not ok(v, meta[key]):
            raise SdfnetError(f"{flag} must be {words.format(meta[key])}, got {v!r}")
    if "choices" in meta and v not in meta["choices"]:
        raise SdfnetError(f"{flag} must be one of {', '.join(map(str, meta['choices']))}, got {v!r}")


def check_config(cfg: Any) -> None:
    """Coerce and check every field of dataclass ``cfg`` in place against its ``bounded`` rules."""
    for f in dataclasses.fields(cfg):
        flag = "--" + f.name.replace("_", "-")
        v, default, meta = getattr(cfg, f.name), f.default, f.metadata
        if isinstance(default, tuple):
            if isinstance(v, list):
                v = tuple(v)
            if not isinstance(v, tuple):
                raise SdfnetError(f"{flag} must be a list of values, got {v!r}")
            if "length" in meta and len(v) != meta["length"]:
                raise SdfnetError(f"{flag} must have {meta['length']} values, got {len(v)}: {v!r}")
            elem = default[0] if default else 0
            v = tuple(_coerce(f.name, x, elem) for x in v)
            for x in v:
                _check_rules(flag, x, meta)
        elif default is not dataclasses.MISSING and not dataclasses.is_dataclass(default):
            v = _coerce(f.name, v, default)
            _check_rules(flag, v, meta)
        if "bytes_each" in meta:
            check_memory(f"{flag} {v}", meta["bytes_each"](v))
        object.__setattr__(cfg, f.name, v)


class Checked:
    """Base of every config: fields are checked whenever one is built (also by ``replace``)."""

    def __post_init__(self) -> None:
        check_config(self)


def config_from_dict(cls: type[T], d: dict[str, Any], where: str = "") -> T:
    """Build config ``cls`` from a JSON/TOML dict; an unknown key or a bad value is a one-line
    user error (prefixed with ``where``, e.g. the file and table it came from)."""
    prefix = f"{where}: " if where else ""
    if not isinstance(d, dict):
        raise SdfnetError(f"{prefix}expected a table of {cls.__name__} settings, got {d!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise SdfnetError(f"{prefix}unknown setting(s) {', '.join(unknown)} (known: {', '.join(sorted(names))})")
    try:
        return cls(**d)
    except SdfnetError as e:
        msg = str(e)
        if where and msg.startswith("--"):  # a file's reader writes keys, not flags
            flag = msg.split()[0]
            msg = flag[2:].replace("-", "_") + msg[len(flag):]
        raise SdfnetError(f"{prefix}{msg}") from None


# Size bounds: bytes a value makes the program allocate (measured orders, rounded up).
_BYTES_PER_SAMPLE = 120
"""Sampling holds each point as float64 xyz, its sdf, Morton keys and libigl outputs (~15 doubles)."""
_BYTES_PER_GRID_POINT = 48
"""Extraction: dense grid indices (3 int64) + float64 values + float32 volume; sparse: less."""
_BYTES_PER_BATCH_ROW = 4 * 4096
"""A decoder batch row keeps about 8 layers x 512 activations x fp32 for the backward pass."""

SCAN_MAX_GRID = 2048
"""Largest pixel grid side of a virtual scan: 4.2 M rays per cast, ~1.4 s at embree's ~3 M
rays/s (trimesh with embreex, measured on the 2-core dev machine); so a scan keeps at most 2048^2 points."""
RESOLUTION_MIN = 4
"""Fewest grid points per axis: 3 cells, the least that can hold a closed surface off the bounds."""
RESOLUTION_MAX = 2048
"""Most grid points per axis: beyond, a grid (8.6 G points) outgrows any workstation; memory is
checked too."""

DEVICES = ("auto", "cpu", "cuda", "mps")
PRECISIONS = ("auto", "bf16", "fp32")
SEED_MAX = 2**32 - 1
"""numpy's and torch's generators both accept seeds in [0, 2^32)."""


@dataclasses.dataclass
class SampleConfig(Checked):
    """How point/SDF pairs are drawn from one mesh (lengths in units of half the sampling box)."""
    points: int = bounded(40_000, lo=1, bytes_each=lambda v: v * _BYTES_PER_SAMPLE)
    """Total (point, sdf) pairs per shape."""
    near_fraction: float = bounded(0.9, lo=0.0, hi=1.0)
    """Fraction drawn near the surface (split evenly over the two Gaussian scales); the rest is
    uniform in the box. The clamped loss only sees |sdf| < delta, so the budget goes there."""
    sigma_coarse: float = bounded(0.05, gt=0.0, hi=1.0)
    """Std of the coarse Gaussian offset from surface points; about the clamp delta (0.1)."""
    sigma_fine: float = bounded(0.008, gt=0.0, hi=1.0)
    """Std of the fine offset; resolves detail at about 1/100 of the frame."""
    surface_points: int = bounded(20_000, lo=1, bytes_each=lambda v: v * _BYTES_PER_SAMPLE)
    """Dense surface points with normals stored for evaluation and scans."""
    sign: str = bounded("auto", choices=("auto", "pseudonormal", "winding"))
    """auto | pseudonormal | winding. auto = pseudonormal on clean watertight meshes (exact and
    fastest), else exact distance with a generalized-winding-number sign (robust on soups)."""
    padding: float = bounded(0.1, lo=0.0, hi=10.0)
    """For a single mesh file: the box is the mesh's bounding cube grown by this fraction."""


@dataclasses.dataclass
class ScanConfig(Checked):
    """A pinhole depth camera looking at the mesh's bounding-box centre."""
    points: int = bounded(3000, lo=1, hi=SCAN_MAX_GRID ** 2)
    """Points kept (a random subset of the hit pixels; at most SCAN_MAX_GRID^2)."""
    noise: float = bounded(0.0, lo=0.0, hi=1.0)
    """Std of Gaussian depth noise along each ray, in mesh units."""
    seed: int = bounded(0, lo=0, hi=SEED_MAX)
    width: int = bounded(160, lo=8, hi=SCAN_MAX_GRID)
    """Depth-image outputs (.png/.npy): image width in pixels (4:3 like most depth sensors)."""
    height: int = bounded(120, lo=8, hi=SCAN_MAX_GRID)
    """Depth-image outputs: image height in pixels."""
    fov: float = bounded(0.0, lo=0.0, lt=170.0)
    """Depth-image outputs: vertical field of view in degrees (0 = just contain the mesh's
    bounding sphere, as cloud scans do)."""
    floor: bool = False
    """Depth-image outputs: also see the floor the mesh stands on (the plane y = its lowest y),
    as a real capture does."""
    depth_scale: float = bounded(1000.0, gt=0.0, hi=1e6)
    """Depth-image outputs: PNG value per unit of depth (Open3D's default 1000: millimetres)."""


@dataclasses.dataclass
class ModelConfig(Checked):
    """Decoder architecture (DeepSDF-style MLP on [latent, xyz])."""
    latent_dim: int = bounded(64, lo=1, hi=4096)
    """Size of each shape's latent code."""
    hidden: int = bounded(256, lo=2, hi=8192)
    """Width of every hidden layer."""
    layers: int = bounded(6, lo=1, hi=64)
    """Number of hidden layers."""
    skip: tuple[int, ...] = bounded((3,), lo=1, hi=63)
    """Hidden layers whose input is concatenated again with [latent, xyz] (DeepSDF: layer 4)."""
    fourier: int = bounded(2, lo=0, hi=16)
    """Fourier-feature frequencies per axis for xyz (0 = raw xyz); sin/cos of 2^k * pi * x.
    Two frequencies cut the demo's training loss 3x and lifted held-out F@1 % from 0.44 to 0.74.
    (Beyond 16 the period falls below float32 resolution of the frame.)"""
    weight_norm: bool = False
    """Weight normalisation on every linear layer (DeepSDF)."""
    dropout: float = bounded(0.0, lo=0.0, lt=1.0)
    """Dropout after every hidden layer (DeepSDF: 0.2)."""
    activation: str = bounded("relu", choices=("relu", "softplus"))
    """relu | softplus (IGR uses Softplus beta=100)."""
    output: str = bounded("none", choices=("none", "tanh"))
    """Output activation: none | tanh. (DeepSDF's release always applies tanh, whatever its
    use_tanh flag says; here it is an explicit choice.)"""
    local_grid: int = bounded(0, lo=0, hi=16)
    """Global + local codes (a hybrid decoder, after DeepLS and LIG, on one coarse grid): the last
    ``local_features * local_grid**3`` entries of each code are a ``local_grid**3`` grid of local
    codes over the cube [-1, 1]^3, read by trilinear interpolation at each point and fed to the MLP
    beside the global part (the rest of the code). 0: a global code only, as DeepSDF."""
    local_features: int = bounded(8, lo=1, hi=64)
    """Size of each local code of ``local_grid``."""

    @property
    def local_dim(self) -> int:
        """The entries of a code that are the local grid (0 without one)."""
        return self.local_features * self.local_grid ** 3 if self.local_grid else 0

    def __post_init__(self) -> None:
        super().__post_init__()
        bad = [k for k in self.skip if k >= self.layers]
        if bad:
            raise SdfnetError(f"--skip {bad[0]} must name a hidden layer below --layers {self.layers}")
        if self.local_grid == 1:
            raise SdfnetError("--local-grid must be 0 (none) or at least 2 (trilinear reads need two cells an axis)")
        if self.latent_dim - self.local_dim < 1:
            raise SdfnetError(f"--latent-dim {self.latent_dim} leaves no global code beside the local grid's "
                              f"{self.local_dim} entries ({self.local_grid}^3 x {self.local_features}): raise it")
        params = self.layers * self.hidden * (self.hidden + self.latent_dim + 3 + 6 * self.fourier)
        check_memory(f"a {self.layers} x {self.hidden} decoder", params * 4 * 4)  # weights, grads, Adam's moments


@dataclasses.dataclass
class TrainConfig(Checked):
    """Optimisation settings (DeepSDF's values in brackets)."""
    epochs: int = bounded(3000, lo=1, hi=10_000_000)
    """Passes over all training shapes [DeepSDF: 2000]. Held-out accuracy still rises past 2000
    on the standard recipe (docs/training.md gives the costs)."""
    scenes_per_batch: int = bounded(8, lo=1, hi=4096)
    """Shapes per batch [DeepSDF: 64]."""
    samples_per_scene: int = bounded(512, lo=1, hi=1 << 20)
    """Samples drawn per shape per batch [DeepSDF: 16384]. Small batches mean more optimiser
    steps per second of CPU: at 2048 the same wall time gave 4x fewer steps and 4x the loss."""
    clamp: float = bounded(0.1, gt=0.0, hi=2.0)
    """Clamp delta of the L1 loss [DeepSDF: 0.1]."""
    lr_decoder: float = bounded(1e-3, gt=0.0, hi=1.0)
    """Adam lr of the decoder [DeepSDF: 5e-4]."""
    lr_codes: float = bounded(5e-3, gt=0.0, hi=1.0)
    """Adam lr of the codes [DeepSDF: 1e-3]."""
    lr_milestones: tuple[float, ...] = bounded((0.5, 0.75, 0.9), gt=0.0, lt=1.0)
    """Fractions of the run at which both lrs are halved [DeepSDF: every 500 of 2000 epochs]."""
    code_reg: float = bounded(1e-4, lo=0.0)
    """Weight of the code prior mean ||z||^2 [DeepSDF: 1e-4]."""
    code_reg_warmup: int = bounded(20, lo=0)
    """Epochs over which the prior ramps up linearly [DeepSDF: 100]."""
    code_init_std: float = bounded(0.01, lo=0.0, hi=10.0)
    """Std of the initial codes [DeepSDF: 1/sqrt(latent)]."""
    grad_clip: float = bounded(1.0, lo=0.0)
    """Max global grad norm of the decoder (0 = off)."""
    curriculum: bool = False
    """Curriculum DeepSDF's schedule (Duan et al., ECCV 2020) on the clamped L1 loss: errors within
    a tolerance of the target cost nothing, the tolerance shrinking to 0 over the run, and samples
    predicted nearer the surface than their target, or across it, weigh more as it goes
    (``prior.train.CURRICULUM``). Off: the plain clamped L1 [DeepSDF]."""
    eikonal: float = bounded(0.0, lo=0.0)
    """Weight of the IGR eikonal term mean (|grad_x f| - 1)^2 (0 = off). It asks the field to be
    a distance (unit gradient) also where the clamped L1 loss is flat, at the cost of a double
    backward; off by default, as exact near-surface targets need no such prior."""
    eikonal_fraction: float = bounded(0.25, gt=0.0, hi=1.0)
    """Fraction of each scene's batch samples the eikonal term is evaluated on."""
    seed: int = bounded(0, lo=0, hi=SEED_MAX)
    device: str = bounded("auto", choices=DEVICES)
    """auto | cpu | cuda | mps."""
    checkpoint_every: int = bounded(25, lo=1)
    """Epochs between checkpoints (and always at the end)."""
    threads: int = bounded(0, lo=0, hi=1024)
    """torch intra-op threads on the CPU (0 = auto: the cores not busy with other work,
    re-checked every epoch; see sdfnet/runtime.py)."""
    precision: str = bounded("auto", choices=PRECISIONS)
    """auto | bf16 | fp32 (autocast of the decoder's forward). auto = bf16 on CUDA and on CPUs
    with AMX tiles (2-3x faster here at the same loss), fp32 elsewhere."""

    def __post_init__(self) -> None:
        super().__post_init__()
        rows = self.scenes_per_batch * self.samples_per_scene
        check_memory(f"a batch of {self.scenes_per_batch} x {self.samples_per_scene} samples",
                     rows * _BYTES_PER_BATCH_ROW)


INITS = ("auto", "encoder", "proposal", "best", "mean", "zero", "random")
"""``InferConfig.init``'s choices."""
ENCODER_INITS = ("encoder", "proposal")
"""The inits that need the run's encoder."""


@dataclasses.dataclass
class EncoderConfig(Checked):
    """The point encoder that proposes a code from one view (amortised inference), trained after
    the decoder on synthetic scans of the training shapes (``sdfnet/prior/encoder.py``)."""
    width: int = bounded(128, lo=8, hi=2048)
    """Per-point features of the first PointNet stage; the second stage has twice as many."""
    points: int = bounded(512, lo=8, hi=65_536)
    """Points the encoder sees per view: a cloud is subsampled to this many (or repeated up to it:
    a max-pool is blind to repeats). Training draws between ``points // 8`` and this many."""
    views: int = bounded(32, lo=1, hi=4096)
    """Training views scanned per training shape, from random directions above the floor."""
    steps: int = bounded(12_000, lo=1, hi=10_000_000)
    """Adam steps of the encoder's training (on standard.toml: the held-out proposal's SDF loss
    still fell from 3000 to 6000 steps)."""
    shapes_per_batch: int = bounded(16, lo=1, hi=4096)
    """Views per step, each of another training shape."""
    samples_per_shape: int = bounded(512, lo=1, hi=1 << 16)
    """SDF samples of each view's shape on which the proposed code is scored through the frozen
    decoder."""
    lr: float = bounded(1e-3, gt=0.0, hi=1.0)
    """Adam learning rate, divided by 10 for the last quarter of the steps."""
    loss: str = bounded("code", choices=("sdf", "code", "both"))
    """code: squared distance to the shape's auto-decoded code | sdf: the proposed code's clamped
    L1 through the frozen decoder on the shape's SDF samples | both: their sum. code by default:
    as good on held-out SDF loss, and its proposals stay near the training codes the fit starts
    from."""
    noise: float = bounded(0.005, lo=0.0, hi=0.5)
    """Largest std (frame units) of the depth noise added to a training view, drawn per view."""
    outliers: float = bounded(0.1, lo=0.0, hi=0.9)
    """Largest share of a training view replaced by points drawn uniformly in the frame cube.
    (Seed, device and precision are the run's: ``TrainConfig``.)"""

    def __post_init__(self) -> None:
        super().__post_init__()
        # a step holds each view's points through the encoder (4 layers of up to 2 x width
        # features) and each shape's sdf samples through the decoder
        check_memory(f"an encoder batch of {self.shapes_per_batch} views x {self.points} points",
                     self.shapes_per_batch * self.points * 4 * 2 * self.width * 4 * 3)
        check_memory(f"an encoder batch of {self.shapes_per_batch} x {self.samples_per_shape} sdf samples",
                     self.shapes_per_batch * self.samples_per_shape * _BYTES_PER_BATCH_ROW)


@dataclasses.dataclass
class FitConfig(Checked):
    """The latent-code fit: Adam on the code against the observation's constraints (DeepSDF's
    protocol in brackets)."""
    iters: int = bounded(100, lo=0, hi=1_000_000)
    """Adam iterations [DeepSDF: 800]; 0 = keep the best start. Few, from good starts: the
    adaptation after the fit recovers what more iterations would add."""
    lr: float = bounded(2e-2, gt=0.0, hi=10.0)
    """Adam learning rate [DeepSDF: 5e-3]: higher than DeepSDF's, as the fit is 8x shorter."""
    lr_drop_at: float = bounded(0.75, lo=0.0, hi=1.0)
    """Fraction of the iterations after which the lr is divided by 10 [DeepSDF: 0.5]."""
    batch: int = bounded(1024, lo=1, bytes_each=lambda v: v * _BYTES_PER_BATCH_ROW)
    """Constraints evaluated per iteration, shared by the starts [DeepSDF: 8000]: more small steps
    beat fewer exact ones at the same cost."""
    code_reg: float = bounded(1e-4, lo=0.0)
    """Weight of the code prior mean(z^2) [DeepSDF: 1e-4]."""
    eta: float = bounded(0.01, gt=0.0, hi=0.5)
    """Offset along normals for the +-eta constraints (frame units)."""
    free_space: int = bounded(1, lo=0, hi=100)
    """Free-space samples per observed point, on its camera ray."""
    free_weight: float = bounded(0.3, lo=0.0)
    """Weight of the free-space loss: below 1, so that rays graze thin parts without erasing them."""
    empty_rays: int = bounded(1, lo=0, hi=100)
    """Depth captures: samples on rays a pixel proves empty end to end (no return, or the floor
    or background behind the object) per object point; 0 = none."""
    max_points: int = bounded(20_000, lo=3, hi=10_000_000)
    """Clouds with more points are subsampled (at random, seeded) to this many."""
    normals_k: int = bounded(10, lo=3, hi=1000)
    """Neighbours for normal estimation (pymeshlab; a plane needs at least 3 points)."""
    clamp: float = bounded(0.1, gt=0.0, hi=2.0)
    """Clamp of the L1 loss; reconstruct takes the training value from the run."""
    patience: int = bounded(60, lo=0)
    """Stop when the loss has not improved by 0.1 % for this many iterations (0 = never; only
    once a single start is left)."""


@dataclasses.dataclass
class StartConfig(Checked):
    """Where the fit starts: which training codes (or the encoder's proposal), and how many at once."""
    init: str = bounded("auto", choices=INITS)
    """Initial codes: auto (encoder when the run has one, else best) | encoder (half the starts
    are the training codes nearest the encoder's proposal, the rest the best-fitting others) |
    proposal (the encoder's code itself) | best (the training codes that fit the observation best
    at the start) | mean | zero | random (DeepSDF's N(0, 0.01^2))."""
    starts: int = bounded(8, lo=1, hi=64)
    """Codes fitted at once, sharing each iteration's batch (the cost of one start per step); the
    one with the lowest loss is kept, as one view often fits several modes at first."""
    family_starts: int = bounded(0, lo=0, hi=64)
    """Of the ``starts``, this many go to the best-fitting code of each family not yet among them:
    one view of a box's front fits any family's front."""
    family: str = ""
    """A category hint: start only from the training codes of this family (``sdfnet families``;
    the run's ``config.json`` lists what it trained on). Empty: every training code. The fit
    itself is not restricted."""
    prune_at: float = bounded(1.0, lo=0.0, hi=1.0)
    """Fraction of the iterations after which only the best start continues (1 = all run to the
    end: a start's loss half-way does not yet tell the right mode)."""


@dataclasses.dataclass
class PoseConfig(Checked):
    """``--pose auto``: the joint fit of a similarity pose (yaw, place, scale) and the code."""
    pose_iters: int = bounded(600, lo=1, hi=1_000_000)
    """Iterations of the joint fit: more than a code fit's, for the pose's four more degrees of
    freedom to settle."""
    pose_batch: int = bounded(4096, lo=1, bytes_each=lambda v: v * _BYTES_PER_BATCH_ROW)
    """Constraints per iteration of the posed fit, shared by its starts."""
    pose_lr: float = bounded(1e-2, gt=0.0, hi=10.0)
    """The code's Adam learning rate in the posed fit (the pose's own are fixed:
    ``fit.pose.POSE_LR_*``)."""
    pose_start_rows: int = bounded(256, lo=1, hi=1_000_000)
    """Rows on which every (yaw, training code) hypothesis is scored before the fit, at the code's
    height-matched scale: one decoder pass of 12 yaws x codes x these rows (x 200 codes x 256 =
    0.6 M rows, the rows of 150 steps of the joint fit; 90 % of the starts' time)."""
    pose_start_coarse_rows: int = bounded(32, lo=0, hi=1_000_000)
    """Score every hypothesis first on this many of the ``pose_start_rows`` rows and rescore on
    all of them only the coarse ranking's best (``fit.pose.START_REFINE`` per kept start, per
    yaw and per family); 0 = every hypothesis on every row. 32 of 256 on 46 held-out captures,
    two seeds of moves: the starts 3.7-3.9 s against 20-23 s, paired -0.008 (se 0.006) and
    -0.004 (0.005), 36-37 of 46 shapes unchanged
    (tools/results/pose/archive/2026-12-25_coarse-starts.md, ..._seed1.md); 16 of 128 on the
    fast settings: -0.000 (0.008), 1.38 s against 8.41 s."""
    pose_start_codes: int = bounded(0, lo=0, hi=1_000_000)
    """Score at most this many of the training codes as the posed fit's starts and in its second
    round: each family its share, the codes nearest k-means centres of its codes
    (``fit.pose.representative_codes``); 0 = every training code. The starts' cost grows with
    the codes, and a prior trained on 960 shapes has 5x the codes of one trained on 194. 194 of
    960 on 48 held-out captures (fast settings, two seeds of moves): paired -0.025 (se 0.025) and
    -0.004 (0.024), medians 0.03-0.04 lower, the starts 2.1 s against 7.9 s and 0.83x the time:
    a point on the speed-accuracy curve, so off by default
    (tools/results/pose/archive/2026-12-25_x5-split-fast-x5-194codes.md, ..._seed1.md)."""
    pose_depth_starts: int = bounded(3, lo=1, hi=16)
    """Guesses of the object's centre along the view, spread evenly from 0.1 to 0.4 model units
    behind the visible points' centroid (one: 0.25; ``pipelines.posed.START_DEPTHS``), each a set
    of hypotheses scored as ``pose_start_rows`` says (the starts' cost grows with them). One view
    sees only the near side: from a single guess a fatter copy set farther back fitted the front
    as well, and the joint fit did not walk out of it. Three against one on 46 held-out captures,
    two seeds of moves: median F@1 % 0.616 against 0.537 (paired +0.068, se 0.022) and 0.571
    against 0.535 (+0.058, se 0.021), 54.4 s against 39.6 s alone
    (tools/results/pose/archive/2026-12-23_depth-starts.md, ..._seed1-three-guesses.md)."""
    pose_refit_iters: int = bounded(300, lo=0, hi=1_000_000)
    """A second round of this many iterations after the joint fit: every training code scored
    again at the fitted yaw and its half turn, on a 3 x 3 grid of places around the fitted one
    (``fit.pose.refit_places``), at its own height-matched scale, and the best ``starts`` fitted
    beside the first round's winner (``fit.pose.second_round``); 0 = off. With the size found, the
    first round's place was 1-6 % of the object off where the true pose had the lower loss. 300
    against off on 46 held-out captures, two seeds of moves: median F@1 % 0.670 against 0.616
    (paired +0.034, se 0.013) and 0.627 against 0.571 (+0.028, se 0.015), for 1.46x the time
    (94.9 s against 65 s; tools/results/pose/archive/2026-12-24_place-grid.md, ..._seed1-place-grid.md)."""
    pose_keep_at: float = bounded(0.5, lo=0.0, hi=1.0)
    """Fraction of the posed fit's iterations (the joint fit's and the second round's) after
    which only its best ``pose_keep`` starts go on (ranked on shared rows, as after the pose-only
    share), each with its rows per step as before: the steps after it cost ``pose_keep /
    starts`` of the ones before. 1 = every start to the end. 0.5: the path 0.62x the time of
    1 for -0.006 F@1 % (se 0.005) on 46 held-out captures, two seeds of moves (docs/results.md,
    unknown pose)."""
    pose_keep: int = bounded(2, lo=1, hi=64)
    """Starts the posed fit keeps after ``pose_keep_at`` (the final pick is among them)."""
    size_prior: float = bounded(1e-6, lo=0.0, hi=1.0)
    """Weight of the family size prior on each start's log scale (DSP-SLAM damps its Sim(3)
    scale alike): weight x ((log size - mu) / sigma)^2 is added to the start's mean constraint
    loss, the log-normal (mu, sigma) of the run's training shapes of the start's family; 0 = off.
    A tie-breaker: at 3 sigma a hundredth of a good fit's loss (about 1e-3), so it decides
    between scales the view leaves open, never against what it shows (at 1e-4 it pulled a 20 cm
    chair to its 1.5x bound)."""
    units: str = bounded("m", choices=("m", "cm", "mm"))
    """The input's length unit (a cloud's own; a capture's after --depth-scale): what the run's
    size prior, in metres, is read in."""


@dataclasses.dataclass
class AdaptConfig(Checked):
    """Test-time adaptation: after the code fit, fine-tune a copy of the decoder's weights on the
    same constraints, anchored to the prior where nothing was observed (``fit.adapt``)."""
    adapt_iters: int = bounded(50, lo=0, hi=1_000_000)
    """Adam steps of the adaptation (0 = off): they make a short code fit as good as a long one,
    and recover detail no training code has."""
    adapt_lr: float = bounded(1e-3, gt=0.0, hi=1.0)
    """Adam learning rate of the adaptation."""
    adapt_layers: int = bounded(0, lo=0, hi=65)
    """How many of the decoder's last linear layers adapt, its output layer counted (0 = all).
    The frozen ones below run once, and each step runs the head alone: about half the stage's
    time for about half its gain."""
    adapt_anchor: float = bounded(1.0, lo=0.0)
    """Weight of the anchor term: |change| of the clamped field at unobserved points."""
    adapt_radius: float = bounded(0.1, gt=0.0, hi=2.0)
    """Points farther than this from every constraint row (frame units) count as unobserved and
    anchor the field to the fitted prior."""


@dataclasses.dataclass
class ComputeConfig(Checked):
    """Precision, threads and the seed of the fit, the adaptation and the extraction."""
    precision: str = bounded("auto", choices=PRECISIONS)
    """auto | bf16 | fp32 autocast for the fit, the adaptation and the extraction (auto = bf16 on
    CUDA and on CPUs with AMX, where it is several times faster per iteration)."""
    seed: int = bounded(0, lo=0, hi=SEED_MAX)
    threads: int = bounded(0, lo=0, hi=1024)
    """torch intra-op threads on the CPU (0 = auto: the cores not busy with other work,
    re-checked every 25 fit iterations; see ``sdfnet.runtime``)."""


@dataclasses.dataclass
class InferConfig(ComputeConfig, AdaptConfig, PoseConfig, StartConfig, FitConfig):
    """Test-time inference, one flat config of five concerns (each a base class above: fit,
    starts, pose, adaptation, compute), so every flag keeps its one name (``--adapt-iters``)."""


@dataclasses.dataclass
class CaptureConfig(Checked):
    """Reading a depth capture: scale, which pixels count as evidence, the support plane."""
    depth_scale: float = bounded(0.0, lo=0.0, hi=1e6)
    """PNG depth value per unit; 0 = the scale the camera file records (``sdfnet scan`` writes
    it), else Open3D's default 1000 (millimetres; TUM RGB-D: 5000). A .npy holds depth in units."""
    misses: str = bounded("free", choices=("free", "ignore"))
    """Pixels without a return: free (the ray saw nothing, so it is empty) | ignore (real sensors
    also return 0 on dark, shiny or too-near surfaces)."""
    flying_jump: float = bounded(0.03, gt=0.0, hi=1.0)
    """A pixel more than this fraction of its depth behind its nearest and in front of its
    farthest neighbour is a flying pixel (mixed foreground and background) and is dropped."""
    plane_threshold: float = bounded(0.01, gt=0.0, hi=1.0)
    """Support-plane inlier distance (units): above the depth noise of a sensor at 1-3 m (~1 cm
    at 1000 units per metre) and below the thinnest part the families have off the floor; it
    widens to 3 sigma of the plane's own measured noise, at most 5x."""
    floor_tolerance: float = bounded(0.05, gt=0.0, hi=10.0)
    """A support plane farther than this from the dataset floor (y = -0.75) is reported as a
    sign of a wrong extrinsic or depth scale, and its points are kept."""
    seed: int = bounded(0, lo=0, hi=SEED_MAX)
    """RANSAC seed."""


@dataclasses.dataclass
class ExtractConfig(Checked):
    """Grid and clean-up settings."""
    resolution: int = bounded(96, lo=RESOLUTION_MIN, hi=RESOLUTION_MAX, bytes_each=lambda v: v ** 3 * _BYTES_PER_GRID_POINT)
    """Grid points per axis (the grid includes both bounds exactly). 96: the held-out F@1 % of 128
    in half the extraction time."""
    method: str = bounded("sparse", choices=("dense", "sparse"))
    """dense | sparse. sparse refines blocks from a coarse grid and gives the same mesh."""
    coarse_stride: int = bounded(16, choices=(2, 4, 8, 16, 32, 64, 128, 256))
    """Fine-grid steps per block of the coarsest sparse level (a power of two)."""
    safety: float = bounded(1.5, lo=1.0, hi=100.0)
    """A block without a sign change is pruned when some corner has |sdf| > safety * block
    diagonal: exact for any field whose gradient norm is below ``safety`` (a trained SDF's stays
    near 1; below 1 even an exact distance field would be pruned wrongly)."""
    query_batch: int = bounded(1 << 14, lo=1, bytes_each=lambda v: v * _BYTES_PER_BATCH_ROW)
    """Field queries per call: 16 k rows keep a 256-wide decoder's activations in cache (1.3-2.1 us
    a row under bf16 on the dev machine against 3.1 us at 64 k)."""
    min_component: float = bounded(0.05, lo=0.0, lt=1.0)
    """Drop connected components with fewer than this fraction of the faces (floaters); 0 keeps
    all. (Keeping only the largest one cut real parts off: a partly fitted chair can come out in
    two large pieces.)"""


@dataclasses.dataclass
class EvalConfig(Checked):
    """``sdfnet evaluate``: ConvONet's protocol (``sdfnet.metrics``), its sample counts included."""
    samples: int = bounded(100_000, lo=100, bytes_each=lambda v: v * 400)
    """Points sampled area-uniformly on each surface: ONet/ConvONet's 100 000 (DeepSDF used
    30 000). At least 100 so an F-score means something; each point costs ~400 bytes across
    trimesh sampling, two KD-trees and winding-number IoU."""
    seed: int = bounded(0, lo=0, hi=SEED_MAX)


@dataclasses.dataclass
class DemoConfig(Checked):
    """The embedded demo: a tiny dataset, a small model, one held-out scan (a few minutes on 2
    cores: docs/results.md gives the measured time)."""
    recipe: str = "demo"
    """A recipe name in datasets/ (or a path to a TOML recipe)."""
    epochs: int = bounded(1500, lo=1, hi=10_000_000)
    viewpoint: tuple[float, float, float] = bounded((1.6, 1.2, 2.0), length=3)
    scan_points: int = bounded(3000, lo=1, hi=SCAN_MAX_GRID ** 2)
    resolution: int = bounded(128, lo=RESOLUTION_MIN, hi=RESOLUTION_MAX, bytes_each=lambda v: v ** 3 * _BYTES_PER_GRID_POINT)
    seed: int = bounded(0, lo=0, hi=SEED_MAX)
    device: str = bounded("auto", choices=DEVICES)


@dataclasses.dataclass
class BenchConfig(Checked):
    """``sdfnet bench``: the speed-against-error sweep and its baselines."""
    recipe: str = "standard"
    """Recipe name in datasets/ or a TOML path (quick mode: demo)."""
    quick: bool = False
    """Small and fast (<= 10 min on 2 cores): demo recipe, short training, fewer shapes/settings."""
    shapes: int = bounded(12, lo=1, hi=10_000)
    """Held-out shapes used (spread over the families; quick: 3)."""
    viewpoints: int = bounded(2, lo=1, hi=64)
    """Scans per shape, from viewpoints spread around it (quick: 1)."""
    scan_points: int = bounded(3000, lo=1, hi=SCAN_MAX_GRID ** 2)
    iters: tuple[int, ...] = bounded((50, 150, 300), lo=1, hi=1_000_000)
    """Inference iterations swept."""
    resolutions: tuple[int, ...] = bounded((64, 128, 192), lo=RESOLUTION_MIN, hi=RESOLUTION_MAX,
                                           bytes_each=lambda v: max(v, default=0) ** 3 * _BYTES_PER_GRID_POINT)
    """Extraction resolutions swept (quick: 64, 128)."""
    budget: float = bounded(10.0, gt=0.0)
    """Seconds given to the --budget mode."""
    deepsdf_shapes: int = bounded(1, lo=0)
    """Shapes reconstructed with the full DeepSDF protocol (expensive: minutes each)."""
    oracle_shapes: int = bounded(4, lo=0)
    """Training shapes meshed from their own training code (prior error, no inference error)."""
    epochs: int = bounded(0, lo=0, hi=10_000_000)
    """Training epochs when no --run is given (0 = the TrainConfig default; quick: 600)."""
    encoder_steps: int = bounded(0, lo=0, hi=10_000_000)
    """Encoder training steps when no --run is given (0 = the EncoderConfig default; quick: 1500)."""
    scenes: int = bounded(0, lo=0, hi=10_000)
    """The scene section: this many scenes of --scene-recipe, one depth capture each, mapped with
    ``reconstruct --scene`` (0: none; about a minute a scene of 4 objects on 2 cores)."""
    scene_recipe: str = "scenes"
    """Scene recipe name in datasets/ or a TOML path."""
    scene_singles: int = bounded(2, lo=0, hi=1000)
    """Objects per scene also captured and reconstructed alone (largest first): the single-object
    posed result the scene's per-object F@1 % and time are compared with."""
    seed: int = bounded(0, lo=0, hi=SEED_MAX)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("iters", "resolutions"):
            if not getattr(self, name):
                raise SdfnetError(f"--{name} needs at least one value")


@dataclasses.dataclass
class GenerateConfig(Checked):
    """``sdfnet generate --families A,B --count N``: a recipe made on the command line."""
    families: str = ""
    """Comma-separated family names (see ``sdfnet families``)."""
    count: int = bounded(10, lo=1, hi=100_000)
    """Shapes per family."""


_BYTES_PER_ENTRY = 4096
"""A shape's manifest entry (reports, 4x4 transform) as Python objects and as JSON."""
BYTES_PER_MESH_FILE_BYTE = 32
"""Reading a mesh file with trimesh and cleaning it held 10-27 bytes per byte of file (peak RSS
on pymeshlab's sample meshes): ``sdfnet import`` rejects a file that would need more than half of
the memory to spare, before reading it."""


@dataclasses.dataclass
class ImportConfig(Checked):
    """``sdfnet import DIR --out D``: a folder of meshes turned into a dataset like generate's."""
    up: str = bounded("y", choices=("y", "z"))
    """The meshes' up axis: y (kept) | z (rotated about x to +y, right-handed: +z -> +y, +y -> -z)."""
    family_from: str = bounded("folder", choices=("folder", "name"))
    """folder: the top-level folder under DIR (files directly in DIR: the stem's leading letters,
    else 'mesh') | name: the file stem's leading letters (chair_012.obj -> chair)."""
    scale: str = bounded("shape", choices=("set", "shape"))
    """shape: each mesh scaled into the canonical frame (its height; its footprint where wider) |
    set: one scale for all (the largest mesh fits; relative sizes kept)."""
    units: str = bounded("unknown", choices=("m", "cm", "mm", "unknown"))
    """The meshes' length unit: m | cm | mm (each shape's real size is recorded, and a model trained
    on the set keeps a size prior per family) | unknown (no size prior for the set's families)."""
    seed: int = bounded(0, lo=0, hi=SEED_MAX)
    """Seeds the train/test split and each shape's sampling seed."""
    test_fraction: float = bounded(0.2, lo=0.0, lt=1.0)
    """Per family, round(count * test_fraction) shapes (at least one when count > 1), drawn with
    --seed, are test."""
    max_meshes: int = bounded(100_000, lo=1, hi=1_000_000, bytes_each=lambda v: v * _BYTES_PER_ENTRY)
    """Most mesh files under DIR (more is refused before any is read)."""
    max_faces: int = bounded(1_000_000, lo=1, hi=100_000_000)
    """A mesh with more faces is rejected (skipped with a warning): sampling builds a distance
    tree and normals per face."""
    max_file_mib: int = bounded(256, lo=1, hi=65_536)
    """A mesh file larger than this (MiB) is rejected without being read; so is one that would
    need more than half the free memory to read (about 32 bytes per byte of file)."""


@dataclasses.dataclass
class Recipe(Checked):
    """Which shapes a dataset holds. Same recipe -> byte-identical meshes."""
    families: dict = dataclasses.field(default_factory=dict)
    """Shapes per family (name = count)."""
    seed: int = bounded(0, lo=0, hi=SEED_MAX)
    test_fraction: float = bounded(0.2, lo=0.0, lt=1.0)
    """Per family, the last round(count * test_fraction) shapes (at least one when count > 1) are test."""
    segments: int = bounded(48, lo=3, hi=512)
    """Circular segments of every round primitive (tessellation); past 512 meshes grow large and
    sampling slows with no gain visible at the grids we extract."""
    stretch: float = bounded(0.0, lo=0.0, hi=0.5)
    """Train-time augmentation: each shape is scaled per axis by exp(U(-stretch, stretch)),
    drawn from its own seed after its parameters (so 0 gives the unstretched shapes), before it
    is fitted into the frame; real objects vary in proportion beyond any one family's ranges."""
    name: str = "custom"
    sampling: SampleConfig = dataclasses.field(default_factory=SampleConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.families, dict) or not self.families:
            raise SdfnetError("a recipe needs a [families] table of name = count")
        for name, count in self.families.items():
            if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 100_000:
                raise SdfnetError(f"family '{name}' count must be an integer in [1, 100000], got {count!r}")
        if isinstance(self.sampling, dict):
            self.sampling = config_from_dict(SampleConfig, self.sampling, "[sampling]")


@dataclasses.dataclass
class SceneConfig(Checked):
    """``sdfnet reconstruct --scene``: the object-level map of a capture."""
    max_objects: int = bounded(64, lo=1, hi=10_000)
    """Objects reconstructed at most, largest first (each costs about one posed fit); the rest
    are named in a warning."""


ON_TOP_FAMILIES = ("mug", "bottle", "lamp")
"""Families a scene may stand on another object's flat top."""

SUPPORT_FAMILIES = ("table", "cabinet", "stool", "shelf")
"""Families whose flat top (at their highest point) may hold an object of ``ON_TOP_FAMILIES``."""


@dataclasses.dataclass
class SceneRecipe(Checked):
    """Which scenes a scene set holds (``sdfnet generate`` of a recipe with ``scenes = N``): each of
    ``min_objects``-``max_objects`` objects drawn from ``families`` (name = relative weight), built
    as a dataset's shape at its real size in metres (or the recipe's ``[metres]``), turned
    by a random yaw and placed on one floor (y = 0, +y up) without touching, or on a flat top. Same
    recipe -> byte-identical scenes."""
    families: dict = dataclasses.field(default_factory=dict)
    """Relative frequency of each family among a scene's objects (name = weight > 0)."""
    scenes: int = bounded(20, lo=1, hi=100_000)
    min_objects: int = bounded(2, lo=0, hi=200)
    max_objects: int = bounded(6, lo=1, hi=200)
    """Objects per scene, drawn uniformly in [min_objects, max_objects] (200 at most: generation
    checks every pair for overlap)."""
    seed: int = bounded(0, lo=0, hi=SEED_MAX)
    segments: int = bounded(48, lo=3, hi=512)
    stretch: float = bounded(0.0, lo=0.0, hi=0.5)
    """As a dataset recipe's: per-axis scaling by exp(U(-stretch, stretch)) of each object."""
    floor_half: float = bounded(1.5, gt=0.0, hi=1000.0)
    """Objects' centres are drawn on a square floor of this half-side (metres)."""
    gap: float = bounded(0.05, lo=0.0, hi=10.0)
    """Least distance between objects on the floor (metres; 0 lets them touch)."""
    on_top: float = bounded(0.5, lo=0.0, hi=1.0)
    """Chance that an object of ``ON_TOP_FAMILIES`` goes on a free flat top when the scene has one."""
    metres: dict = dataclasses.field(default_factory=dict)
    """Overrides of the shapes' real sizes (family = metres per canonical unit, every object of it)."""
    name: str = "scenes"

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.families, dict) or not self.families:
            raise SdfnetError("a scene recipe needs a [families] table of name = weight")
        for table, values in (("families", self.families), ("metres", self.metres)):
            for name, w in values.items():
                if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0 < w <= 1e6:
                    raise SdfnetError(f"[{table}] {name} must be a number in (0, 1e6], got {w!r}")
        if self.min_objects > self.max_objects:
            raise SdfnetError(f"min_objects ({self.min_objects}) is more than max_objects ({self.max_objects})")

    def object_metres(self, family: str, real: float) -> float:
        """Metres per canonical unit of an object of ``family`` whose real size is ``real``: the
        recipe's ``[metres]`` for the family where it gives one."""
        return float(self.metres.get(family, real))


# Presets: measured on datasets/standard.toml, 2 CPU cores, 18 held-out shapes from one view
# (closing note of the training issue): small x 3000 epochs (15.5 min) F@1% 0.868 at 3.8 s per
# reconstruction; wide x 1000 epochs (15 min) F@1% 0.908 at 9.0 s. small is the default: it
# meets the reconstruction goals with room under the 10 s budget.
PRESETS: dict[str, ModelConfig] = {
    "small": ModelConfig(),
    "wide": ModelConfig(hidden=512),
    # 64 global entries and a 4^3 grid of 8-D local codes (issue 30's hybrid candidate; at 10 min of
    # training it lost 0.096 held out to small, docs/results.md): 4^3 is the coarsest grid with inner cells
    "hybrid": ModelConfig(latent_dim=64 + 8 * 4 ** 3, local_grid=4, local_features=8),
    "deepsdf": ModelConfig(latent_dim=256, hidden=512, layers=8, skip=(4,), fourier=0, weight_norm=True,
                           dropout=0.2, output="tanh"),
}


def read_toml(path: str | Path) -> dict:
    """A TOML file as a dict, with one-line errors for a missing, binary or malformed file."""
    import tomllib

    p = Path(path)
    if not p.is_file():
        raise SdfnetError(f"{p}: no such file")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise SdfnetError(f"{p}: not a text file (expected TOML)") from None
    except tomllib.TOMLDecodeError as e:
        raise SdfnetError(f"{p}: not valid TOML ({e})") from None


def train_configs(preset: str | None = "small", toml: str | Path | None = None,
                  overrides: dict[str, Any] | None = None,
                  base: tuple[ModelConfig, TrainConfig] | None = None) -> tuple[ModelConfig, TrainConfig]:
    """The model and training configs of a run: ``base`` (a resumed run's recorded configs) or
    ``preset`` (``small`` when neither is given), then the ``[model]`` / ``[train]`` tables of a
    TOML file, then ``overrides`` (field name -> value, each field belonging to ModelConfig or
    TrainConfig). A ``preset`` given with a ``base`` replaces the base's model. Unknown presets,
    tables and keys are one-line errors."""
    if preset is not None and preset not in PRESETS:
        raise SdfnetError(f"unknown preset '{preset}' (known: {', '.join(PRESETS)})")
    if base is not None:
        model, train = dataclasses.asdict(base[0]), dataclasses.asdict(base[1])
        if preset is not None:
            model = dataclasses.asdict(PRESETS[preset])
    else:
        model, train = dataclasses.asdict(PRESETS[preset or "small"]), dataclasses.asdict(TrainConfig())
    if toml is not None:
        raw = read_toml(toml)
        unknown = sorted(set(raw) - {"model", "train"})
        if unknown:
            raise SdfnetError(f"{toml}: unknown table or key {', '.join(unknown)} (known tables: [model], [train])")
        model_cfg = config_from_dict(ModelConfig, {**model, **raw.get("model", {})}, f"{toml} [model]")
        train_cfg = config_from_dict(TrainConfig, {**train, **raw.get("train", {})}, f"{toml} [train]")
        model, train = dataclasses.asdict(model_cfg), dataclasses.asdict(train_cfg)
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(model) - set(train))
    if unknown:
        raise SdfnetError(f"unknown training setting(s) {', '.join(unknown)}")
    model.update({k: v for k, v in overrides.items() if k in model})
    train.update({k: v for k, v in overrides.items() if k in train})
    return ModelConfig(**model), TrainConfig(**train)
