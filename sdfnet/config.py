"""Configuration: every stage's settings as typed dataclasses, the single source of defaults.

Kept free of heavy imports so the CLI (whose flags are generated from these) starts instantly.
Each field's docstring is its documentation and its ``--help`` text.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from sdfnet.errors import SdfnetError

T = TypeVar("T")


def config_from_dict(cls: type[T], d: dict[str, Any]) -> T:
    """Build config ``cls`` from a JSON/TOML dict (lists become tuples where the field is a
    tuple); an unknown key is a one-line user error."""
    d = dict(d)
    for f in dataclasses.fields(cls):
        if f.name in d and isinstance(f.default, tuple):
            d[f.name] = tuple(d[f.name])
    try:
        return cls(**d)
    except TypeError as e:
        raise SdfnetError(f"bad {cls.__name__}: {e}") from None

@dataclasses.dataclass
class SampleConfig:
    """How point/SDF pairs are drawn from one mesh (lengths in units of half the sampling box)."""
    points: int = 40_000
    """Total (point, sdf) pairs per shape."""
    near_fraction: float = 0.9
    """Fraction drawn near the surface (split evenly over the two Gaussian scales); the rest is
    uniform in the box. The clamped loss only sees |sdf| < delta, so the budget goes there."""
    sigma_coarse: float = 0.05
    """Std of the coarse Gaussian offset from surface points; about the clamp delta (0.1)."""
    sigma_fine: float = 0.008
    """Std of the fine offset; resolves detail at about 1/100 of the frame."""
    surface_points: int = 20_000
    """Dense surface points with normals stored for evaluation and scans."""
    sign: str = "auto"
    """auto | pseudonormal | winding. auto = pseudonormal on clean watertight meshes (exact and
    fastest), else exact distance with a generalized-winding-number sign (robust on soups)."""
    padding: float = 0.1
    """For a single mesh file: the box is the mesh's bounding cube grown by this fraction."""


@dataclasses.dataclass
class ScanConfig:
    """A pinhole depth camera looking at the mesh's bounding-box centre."""
    points: int = 3000
    """Points kept (a random subset of the hit pixels)."""
    noise: float = 0.0
    """Std of Gaussian depth noise along each ray, in mesh units."""
    seed: int = 0


@dataclasses.dataclass
class ModelConfig:
    """Decoder architecture (DeepSDF-style MLP on [latent, xyz])."""
    latent_dim: int = 64
    """Size of each shape's latent code."""
    hidden: int = 256
    """Width of every hidden layer."""
    layers: int = 6
    """Number of hidden layers."""
    skip: tuple[int, ...] = (3,)
    """Hidden layers whose input is concatenated again with [latent, xyz] (DeepSDF: layer 4)."""
    fourier: int = 2
    """Fourier-feature frequencies per axis for xyz (0 = raw xyz); sin/cos of 2^k * pi * x.
    Two frequencies cut the demo's training loss 3x and lifted held-out F@1 % from 0.44 to 0.74."""
    weight_norm: bool = False
    """Weight normalisation on every linear layer (DeepSDF)."""
    dropout: float = 0.0
    """Dropout after every hidden layer (DeepSDF: 0.2)."""
    activation: str = "relu"
    """relu | softplus (IGR uses Softplus beta=100)."""
    output: str = "none"
    """Output activation: none | tanh. (DeepSDF's release always applies tanh, whatever its
    use_tanh flag says; here it is an explicit choice.)"""


@dataclasses.dataclass
class TrainConfig:
    """Optimisation settings (DeepSDF's values in brackets)."""
    epochs: int = 3000
    """Passes over all training shapes [2000]. 3000 x the small preset on datasets/standard.toml
    (144 training shapes) takes 15.5 min on 2 CPU cores; 1000 took 7.5 min and gave held-out
    F@1% 0.848 instead of 0.868."""
    scenes_per_batch: int = 8
    """Shapes per batch [64]."""
    samples_per_scene: int = 512
    """Samples drawn per shape per batch [16384]. Small batches mean more optimiser steps per
    second of CPU: at 2048 the same wall time gave 4x fewer steps and 4x the loss."""
    clamp: float = 0.1
    """Clamp delta of the L1 loss [0.1]."""
    lr_decoder: float = 1e-3
    """Adam lr of the decoder [5e-4]."""
    lr_codes: float = 5e-3
    """Adam lr of the codes [1e-3]."""
    lr_milestones: tuple[float, ...] = (0.5, 0.75, 0.9)
    """Fractions of the run at which both lrs are halved [every 500 of 2000 epochs]."""
    code_reg: float = 1e-4
    """Weight of the code prior mean ||z||^2 [1e-4]."""
    code_reg_warmup: int = 20
    """Epochs over which the prior ramps up linearly [100]."""
    code_init_std: float = 0.01
    """Std of the initial codes [1/sqrt(latent)]."""
    grad_clip: float = 1.0
    """Max global grad norm of the decoder (0 = off)."""
    eikonal: float = 0.0
    """Weight of the IGR eikonal term mean (|grad_x f| - 1)^2 (0 = off). It asks the field to be
    a distance (unit gradient) also where the clamped L1 loss is flat; costs a double backward.
    On standard.toml at 0.1: 1.7x the time per epoch and held-out F@1% 0.848 -> 0.767 (exact
    near-surface targets need no such prior), so off by default."""
    eikonal_fraction: float = 0.25
    """Fraction of each scene's batch samples the eikonal term is evaluated on."""
    seed: int = 0
    device: str = "auto"
    """auto | cpu | cuda | mps."""
    checkpoint_every: int = 25
    """Epochs between checkpoints (and always at the end)."""
    threads: int = 0
    """torch intra-op threads on the CPU (0 = torch's default)."""
    precision: str = "auto"
    """auto | bf16 | fp32 (autocast of the decoder's forward). auto = bf16 on CUDA and on CPUs
    with AMX tiles (2-3x faster here at the same loss), fp32 elsewhere."""


@dataclasses.dataclass
class InferConfig:
    """Test-time latent optimisation (DeepSDF's protocol in brackets)."""
    iters: int = 300
    """Adam iterations [800]."""
    lr: float = 1e-2
    """Adam learning rate [5e-3]."""
    lr_drop_at: float = 0.75
    """Fraction of the iterations after which the lr is divided by 10 [0.5]."""
    batch: int = 4096
    """Constraints evaluated per iteration [8000]."""
    code_reg: float = 1e-4
    """Weight of the code prior mean(z^2) [1e-4]."""
    eta: float = 0.01
    """Offset along normals for the +-eta constraints (frame units)."""
    free_space: int = 1
    """Free-space samples per observed point, on its camera ray."""
    free_weight: float = 1.0
    """Weight of the free-space loss."""
    max_points: int = 20_000
    """Clouds with more points are subsampled (at random, seeded) to this many."""
    normals_k: int = 10
    """Neighbours for normal estimation (pymeshlab)."""
    init: str = "best"
    """Initial code: best (the training code, or their mean, that fits the cloud best at the
    start: on the demo's held-out chair F@1 % 0.56 -> 0.80 against mean) | mean | zero |
    random (DeepSDF's N(0, 0.01^2))."""
    clamp: float = 0.1
    """Clamp of the L1 loss; use the training value."""
    precision: str = "auto"
    """auto | bf16 | fp32 for the optimisation's forward pass (auto = bf16 on CUDA and on CPUs
    with AMX: 3.3x faster per iteration here). Extraction always queries in fp32."""
    patience: int = 60
    """Stop when the loss has not improved by 0.1 % for this many iterations (0 = never)."""
    seed: int = 0


@dataclasses.dataclass
class ExtractConfig:
    """Grid and clean-up settings."""
    resolution: int = 128
    """Grid points per axis (the grid includes both bounds exactly)."""
    method: str = "sparse"
    """dense | sparse. sparse refines blocks from a coarse grid and gives the same mesh."""
    coarse_stride: int = 16
    """Fine-grid steps per block of the coarsest sparse level (a power of two)."""
    safety: float = 1.5
    """A block without a sign change is pruned when some corner has |sdf| > safety * block
    diagonal: exact for any field whose gradient norm is below ``safety`` (a trained SDF's stays
    near 1)."""
    query_batch: int = 1 << 16
    """Field queries per call (memory budget)."""
    min_component: float = 0.05
    """Drop connected components with fewer than this fraction of the faces (floaters); 0 keeps
    all. (Keeping only the largest one cut real parts off: a partly fitted chair can come out in
    two large pieces.)"""


@dataclasses.dataclass
class DemoConfig:
    """The embedded demo: a tiny dataset, a small model, one held-out scan (≈ 5 min on 2 cores)."""
    recipe: str = "demo"
    """A recipe name in datasets/ (or a path to a TOML recipe)."""
    epochs: int = 1500
    viewpoint: tuple[float, float, float] = (1.6, 1.2, 2.0)
    scan_points: int = 3000
    resolution: int = 128
    seed: int = 0
    device: str = "auto"


@dataclasses.dataclass
class BenchConfig:
    """``sdfnet bench``: the speed-against-error sweep and its baselines."""
    recipe: str = "standard"
    """Recipe name in datasets/ or a TOML path (quick mode: demo)."""
    quick: bool = False
    """Small and fast (<= 10 min on 2 cores): demo recipe, short training, fewer shapes/settings."""
    shapes: int = 12
    """Held-out shapes used (spread over the families; quick: 3)."""
    viewpoints: int = 2
    """Scans per shape, from viewpoints spread around it (quick: 1)."""
    scan_points: int = 3000
    iters: tuple[int, ...] = (50, 150, 300)
    """Inference iterations swept."""
    resolutions: tuple[int, ...] = (64, 128, 192)
    """Extraction resolutions swept (quick: 64, 128)."""
    budget: float = 10.0
    """Seconds given to the --budget mode."""
    deepsdf_shapes: int = 1
    """Shapes reconstructed with the full DeepSDF protocol (expensive: minutes each)."""
    oracle_shapes: int = 4
    """Training shapes meshed from their own training code (prior error, no inference error)."""
    epochs: int = 0
    """Training epochs when no --run is given (0 = the TrainConfig default; quick: 600)."""
    seed: int = 0
