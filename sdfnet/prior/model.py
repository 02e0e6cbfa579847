"""Model: the conditional SDF decoder f(z, x) -> sdf, the point encoder that proposes a code
from one view, a decoder bound to a latent code as a field, and a trained model (decoder, codes,
encoder and what they were trained with) with its checkpoint format.

Inference needs only this module: it imports neither the trainer (nor ``torch.distributed``)
nor the dataset builder.
"""

from __future__ import annotations

import contextlib

import dataclasses
import functools
import json
import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from sdfnet.config import EncoderConfig, ModelConfig, TrainConfig, config_from_dict
from sdfnet.errors import SdfnetError
from sdfnet.io import atomic_path

CKPT_FORMAT = "sdfnet-checkpoint/1"
"""Checkpoints hold only tensors and JSON strings, so ``torch.load(weights_only=True)`` reads them."""

class Decoder(nn.Module):
    """MLP mapping ``latent (b, latent_dim)`` and ``xyz (b, 3)`` to ``sdf (b,)``."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if cfg.activation not in ("relu", "softplus") or cfg.output not in ("none", "tanh"):
            raise SdfnetError(f"bad model config: activation={cfg.activation!r}, output={cfg.output!r}")
        self.cfg = cfg
        xyz_dim = 3 + 6 * cfg.fourier
        self.global_dim = cfg.latent_dim - cfg.local_dim
        self.in_dim = self.global_dim + xyz_dim + (cfg.local_features if cfg.local_grid else 0)
        self.register_buffer("freqs", (2.0 ** torch.arange(cfg.fourier)) * math.pi, persistent=False)
        # read_local's eight cell corners (8, 3) and the flat index's strides (3,), made once
        r = cfg.local_grid
        self.register_buffer("corners", torch.tensor([[(k >> 2) & 1, (k >> 1) & 1, k & 1] for k in range(8)]),
                             persistent=False)
        self.register_buffer("strides", torch.tensor([r * r, r, 1]), persistent=False)
        self.linears = nn.ModuleList()
        d_in = self.in_dim
        for i in range(cfg.layers):
            # the layer before a skip narrows so the width after concatenation stays `hidden`
            d_out = cfg.hidden - self.in_dim if (i + 1) in cfg.skip else cfg.hidden
            if d_out <= 0:
                raise SdfnetError(f"bad model config: hidden={cfg.hidden} must exceed the input size {self.in_dim}")
            lin = nn.Linear(d_in + (self.in_dim if (i in cfg.skip and i > 0) else 0), d_out)
            self.linears.append(nn.utils.parametrizations.weight_norm(lin) if cfg.weight_norm else lin)
            d_in = d_out
        last = nn.Linear(cfg.hidden, 1)
        self.out = nn.utils.parametrizations.weight_norm(last) if cfg.weight_norm else last
        self.act = nn.ReLU() if cfg.activation == "relu" else nn.Softplus(beta=100)
        self.drop = nn.Dropout(cfg.dropout) if cfg.dropout > 0 else nn.Identity()

    def encode_xyz(self, xyz: torch.Tensor) -> torch.Tensor:
        if self.cfg.fourier == 0:
            return xyz
        a = xyz[..., None] * self.freqs  # (b, 3, k)
        return torch.cat([xyz, torch.sin(a).flatten(-2), torch.cos(a).flatten(-2)], dim=-1)

    def read_local(self, grid: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        """The local codes ``grid (..., local_dim)`` (each row a ``local_grid**3 x local_features``
        grid over [-1, 1]^3, x slowest) read at ``xyz (..., 3)`` by trilinear interpolation:
        ``(..., local_features)``. Outside the cube the nearest border value. Written out as eight
        gathers, not ``grid_sample``, because every row has a grid of its own (and most share one:
        an expanded code costs no copy here)."""
        lead, r, c = xyz.shape[:-1], self.cfg.local_grid, self.cfg.local_features
        xyz = xyz.reshape(-1, 3)
        b = xyz.shape[0]
        cells = grid.reshape(b, r ** 3, c)
        t = (xyz.clamp(-1.0, 1.0) + 1.0) * (0.5 * (r - 1))  # (b, 3) in cell units, [0, r - 1]
        lo = t.detach().floor().clamp(max=r - 2)
        frac, lo = t - lo, lo.long()
        idx = ((lo[:, None, :] + self.corners) * self.strides).sum(-1)  # (b, 8)
        w = torch.where(self.corners.bool(), frac[:, None, :], 1.0 - frac[:, None, :]).prod(-1)  # (b, 8)
        values = cells.gather(1, idx[..., None].expand(b, 8, c))  # (b, 8, c)
        out = (w[..., None].to(values.dtype) * values).sum(1)
        return out.reshape(*lead, c)

    def forward(self, latent: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        return self.head(*self.trunk(latent, xyz, 0), 0)

    def trunk(self, latent: torch.Tensor, xyz: torch.Tensor, first: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The network below hidden layer ``first``: ``(h (b, w), inp (b, in_dim))``, the output of
        layer ``first - 1`` (``inp`` itself at 0) and the input features the skips concatenate.
        ``forward(latent, xyz) == head(*trunk(latent, xyz, first), first)`` for every ``first``."""
        parts = [latent[..., :self.global_dim], self.encode_xyz(xyz)]
        if self.cfg.local_grid:
            parts.append(self.read_local(latent[..., self.global_dim:], xyz))
        inp = torch.cat(parts, dim=-1)
        h = inp
        for i in range(first):
            h = self._layer(i, h, inp)
        return h, inp

    def head(self, h: torch.Tensor, inp: torch.Tensor, first: int) -> torch.Tensor:
        """Hidden layers ``first..`` and the output on ``trunk``'s ``(h, inp)``: ``sdf (b,)``."""
        for i in range(first, len(self.linears)):
            h = self._layer(i, h, inp)
        y = self.out(h).squeeze(-1)
        return torch.tanh(y) if self.cfg.output == "tanh" else y

    def head_parameters(self, first: int) -> list[nn.Parameter]:
        """The weights ``head(.., first)`` uses: hidden layers ``first..`` and the output layer."""
        return [p for lin in self.linears[first:] for p in lin.parameters()] + list(self.out.parameters())

    def _layer(self, i: int, h: torch.Tensor, inp: torch.Tensor) -> torch.Tensor:
        if i in self.cfg.skip and i > 0:
            h = torch.cat([h, inp], dim=-1)
        return self.drop(self.act(self.linears[i](h)))


class PointEncoder(nn.Module):
    """PointNet with one global-feature concatenation (as ConvONet's point encoder): ``points
    (b, n, 3)`` in the model's frame and ``view (b, n, 3)`` (unit direction from each point to
    the camera, zeros where unknown) -> a code ``(b, latent_dim)``. Max-pooled, so the order of
    the points and repeats of them do not matter."""

    def __init__(self, cfg: EncoderConfig, latent_dim: int):
        super().__init__()
        self.cfg, w = cfg, cfg.width
        self.first = nn.Sequential(nn.Linear(6, w), nn.ReLU(), nn.Linear(w, w), nn.ReLU())
        self.second = nn.Sequential(nn.Linear(2 * w, 2 * w), nn.ReLU(), nn.Linear(2 * w, 2 * w), nn.ReLU())
        self.head = nn.Sequential(nn.Linear(2 * w, 2 * w), nn.ReLU(), nn.Linear(2 * w, latent_dim))

    def forward(self, points: torch.Tensor, view: torch.Tensor) -> torch.Tensor:
        h = self.first(torch.cat([points, view], -1))
        h = torch.cat([h, h.amax(1, keepdim=True).expand_as(h)], -1)
        return self.head(self.second(h).amax(1))


def encoder_inputs(cloud: np.ndarray, viewpoint: np.ndarray | None, count: int,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``(points (count, 3), view (count, 3))`` float32 for ``PointEncoder`` from ``cloud (n, 3)``
    seen from ``viewpoint (3,)`` (None: zero view directions): ``count`` points drawn without
    repeats when the cloud has as many, else all of them and repeats."""
    cloud = np.asarray(cloud, dtype=np.float64)
    pick = rng.choice(len(cloud), count, replace=len(cloud) < count)
    pts = cloud[pick]
    if viewpoint is None:
        view = np.zeros_like(pts)
    else:
        view = np.asarray(viewpoint, dtype=np.float64) - pts
        view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-12)
    return pts.astype(np.float32), view.astype(np.float32)


def resolve_device(name: str = "auto") -> torch.device:
    """auto | cpu | cuda | mps -> a torch device that exists here (one-line error otherwise)."""
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        if getattr(torch.backends, "mps", None) and torch.backends.mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    if name not in ("cpu", "cuda", "mps"):
        raise SdfnetError(f"unknown device '{name}' (use auto, cpu, cuda or mps)")
    if name == "cuda" and not torch.cuda.is_available():
        raise SdfnetError("device 'cuda' requested but torch sees no CUDA GPU")
    if name == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise SdfnetError("device 'mps' requested but MPS is not available")
    return torch.device(name)


@functools.lru_cache(maxsize=1)
def cpu_has_fast_bf16() -> bool:
    """Whether this CPU has AMX tiles (bf16 matmuls several times faster than fp32)."""
    try:
        return bool(torch.cpu._is_amx_tile_supported())
    except AttributeError:  # older torch: no probe, stay with fp32
        return False


def autocast_for(device: torch.device, precision: str) -> torch.autocast:
    """auto: bf16 autocast on CUDA and on CPUs with AMX, fp32 elsewhere | bf16: bf16 autocast on
    any device (slow on CPUs without AMX or AVX512-BF16) | fp32: never."""
    if precision not in ("auto", "bf16", "fp32"):
        raise SdfnetError(f"unknown precision '{precision}' (use auto, bf16 or fp32)")
    fast = device.type == "cuda" or (device.type == "cpu" and cpu_has_fast_bf16())
    on = precision == "bf16" or (precision == "auto" and fast)
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=on)


def freeze(module: nn.Module) -> nn.Module:
    """``module`` in eval mode with no weight asking for a gradient: what a fit of codes or poses
    holds fixed. Returns ``module``."""
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    return module


def thaw(module: nn.Module) -> nn.Module:
    """Undo ``freeze``'s gradient switch: every weight asks for a gradient again (the mode is left
    as it is). Returns ``module``."""
    for p in module.parameters():
        p.requires_grad_(True)
    return module


@contextlib.contextmanager
def frozen(module: nn.Module):
    """``with frozen(decoder):`` the module ``freeze``d for the block and ``thaw``ed after it,
    whatever the block raises: what every fit of codes, poses or scales holds fixed."""
    freeze(module)
    try:
        yield module
    finally:
        thaw(module)


class LatentField:
    """A field: the decoder bound to one latent code. ``points (n, 3)`` -> ``sdf (n,)`` numpy.

    Queries run in batches of ``batch`` points under ``torch.no_grad``; ``queries`` counts them.
    ``precision`` as ``autocast_for``: ``fp32`` (the default) is exact; ``auto`` is what the fit
    ran at (bf16 on AMX: 3x faster here; on the standard run's decoder within 1.1e-3 of fp32
    where |sdf| < 0.05, 5 % of a 96^3 extraction cell).
    """

    def __init__(self, decoder: Decoder, code: torch.Tensor, batch: int = 1 << 14, precision: str = "fp32"):
        self.decoder = decoder.eval()
        p = next(decoder.parameters())
        self.device, self.dtype = p.device, p.dtype
        self.code = code.detach().to(self.device, self.dtype).reshape(1, -1)
        self.batch = batch
        self.queries = 0
        self.autocast = autocast_for(self.device, precision)

    @torch.no_grad()
    def __call__(self, points: np.ndarray) -> np.ndarray:
        pts = torch.as_tensor(np.asarray(points, dtype=np.float32), device=self.device).reshape(-1, 3)
        out = torch.empty(len(pts), device=self.device)
        for s in range(0, len(pts), self.batch):
            q = pts[s:s + self.batch]
            with self.autocast:
                out[s:s + len(q)] = self.decoder(self.code.expand(len(q), -1), q).float()
        self.queries += len(pts)
        res = out.cpu().numpy().astype(np.float64)
        if not np.isfinite(res).all():
            raise FloatingPointError("decoder produced non-finite SDF values")
        return res


def save_checkpoint(path: str | Path, state: dict) -> None:
    """Write a checkpoint atomically (temp file + rename): a kill never leaves a torn file."""
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


_REQUIRED_KEYS = ("model_config", "train_config", "decoder", "codes")


def load_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint (a run directory means its ``checkpoints/latest.pt``) without
    unpickling arbitrary objects; one-line error if it is missing, torn or not ours."""
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoints" / "latest.pt"
    if not path.is_file():
        raise SdfnetError(f"{path}: no such checkpoint (is it a training run?)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise SdfnetError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != CKPT_FORMAT:
        raise SdfnetError(f"{path}: not an sdfnet checkpoint")
    missing = [k for k in _REQUIRED_KEYS if k not in state]
    if missing:
        raise SdfnetError(f"{path}: checkpoint lacks {', '.join(missing)}")
    state["path"] = str(path)
    return state


def recorded_encoder_config(state: dict) -> EncoderConfig | None:
    """The ``EncoderConfig`` a checkpoint dict records (None when it has no encoder)."""
    if "encoder_config" not in state:
        return None
    where = state.get("path", "checkpoint")
    try:
        return config_from_dict(EncoderConfig, json.loads(state["encoder_config"]), f"{where} encoder_config")
    except (TypeError, ValueError) as e:
        raise SdfnetError(f"{where}: unreadable encoder config ({type(e).__name__})") from None


def _encoder_of(state: dict, model_cfg: ModelConfig, device: torch.device | str) -> PointEncoder | None:
    """The checkpoint's encoder (None when it has none), or a one-line error if it does not fit."""
    if "encoder" not in state:
        return None
    where = state.get("path", "checkpoint")
    try:
        encoder = PointEncoder(recorded_encoder_config(state), model_cfg.latent_dim)
        encoder.load_state_dict(state["encoder"])
    except (SdfnetError, RuntimeError, ValueError, TypeError, KeyError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise SdfnetError(f"{where}: encoder does not match its recorded config ({msg})") from None
    return encoder.to(device).eval()


def recorded_configs(state: dict) -> tuple[ModelConfig, TrainConfig]:
    """The ``(ModelConfig, TrainConfig)`` a checkpoint dict records (one-line error if unreadable)."""
    where = state.get("path", "checkpoint")
    try:
        return (config_from_dict(ModelConfig, json.loads(state["model_config"]), f"{where} model_config"),
                config_from_dict(TrainConfig, json.loads(state["train_config"]), f"{where} train_config"))
    except (TypeError, ValueError, KeyError) as e:
        raise SdfnetError(f"{where}: unreadable recorded configs ({type(e).__name__})") from None


SIZE_PRIOR_MIN_SIGMA = 0.1
"""The narrowest size prior (std of log size): 10 %, so a family whose training shapes happen to
share one size, or are too few to show its spread, still lets a fit move its scale and warns only
past 35 % (``pipelines.posed.SIZE_WARN_Z`` sigmas). Not measured."""


@dataclasses.dataclass(frozen=True)
class SizePrior:
    """A family's real size (metres per canonical unit) as a log-normal: ``log size ~ N(mu,
    sigma^2)``, from ``count`` training shapes."""
    mu: float
    sigma: float
    count: int

    def interval(self, z: float = 2.0) -> tuple[float, float]:
        """The sizes within ``z`` standard deviations: ``(lo, hi)`` metres per canonical unit."""
        return float(np.exp(self.mu - z * self.sigma)), float(np.exp(self.mu + z * self.sigma))


@dataclasses.dataclass
class TrainedModel:
    """Everything inference needs from a training run: the frozen decoder, the training codes
    ``(s, latent_dim)``, which shape each code belongs to, and the configs it was trained with
    (the loss clamp above all: inference must use the training value)."""
    decoder: Decoder
    codes: torch.Tensor
    shape_ids: list[str]
    families: list[str]
    model_cfg: ModelConfig
    train_cfg: TrainConfig
    epoch: int = 0
    dataset_id: str | None = None
    heights: np.ndarray | None = None
    """Each training shape's height above the floor (frame units, ``data.sample_heights``), or
    None for a checkpoint written before it was stored."""
    encoder: PointEncoder | None = None
    """The code proposer trained after the decoder (``sdfnet/prior/encoder.py``), or None for a run
    trained with ``--no-encoder`` or before encoders existed."""
    sizes: np.ndarray | None = None
    """``(s,)`` each training shape's real size, metres per canonical unit (NaN: unknown), or None
    for a checkpoint written before sizes were kept: what ``size_prior`` is made of."""

    @property
    def clamp(self) -> float:
        return self.train_cfg.clamp

    @property
    def device(self) -> torch.device:
        return self.codes.device

    def code_of(self, shape_id: str) -> torch.Tensor:
        """The training code ``(latent_dim,)`` of a training shape."""
        if shape_id not in self.shape_ids:
            raise SdfnetError(f"shape '{shape_id}' is not a training shape of this run")
        return self.codes[self.shape_ids.index(shape_id)]

    def start_codes(self, family: str = "") -> tuple[torch.Tensor, list[str]]:
        """The training codes ``(c, latent_dim)`` a fit may start from and their families: all,
        or those of the training shapes of ``family`` (a one-line error naming the run's
        families otherwise)."""
        if not family:
            return self.codes, list(self.families)
        mask = [f == family for f in self.families]
        if not any(mask):
            known = ", ".join(dict.fromkeys(self.families))
            raise SdfnetError(f"--family {family}: this run has no training shapes of that family (it has: {known})")
        return self.codes[torch.as_tensor(mask, device=self.codes.device)], [family] * sum(mask)

    def start_heights(self, family: str = "") -> np.ndarray | None:
        """The heights of ``start_codes(family)``'s shapes, or None when the checkpoint has none."""
        if self.heights is None:
            return None
        return self.heights if not family else self.heights[[f == family for f in self.families]]

    def size_prior(self, family: str) -> SizePrior | None:
        """The real size of ``family``'s training shapes as a log-normal (``SizePrior``), or None
        where fewer than two of them have a known size."""
        if self.sizes is None:
            return None
        known = self.sizes[[f == family for f in self.families]]
        known = known[np.isfinite(known)]
        if len(known) < 2:
            return None
        logs = np.log(known)
        return SizePrior(float(logs.mean()), max(float(logs.std(ddof=1)), SIZE_PRIOR_MIN_SIGMA), len(known))

    def require_encoder(self) -> None:
        """A one-line error when the run has no encoder."""
        if self.encoder is None:
            raise SdfnetError("this run has no encoder (trained with --no-encoder or before encoders existed): "
                              "use --init best, or train one with `sdfnet train DATA --out RUN --resume`")

    @torch.no_grad()
    def propose(self, clouds: list[np.ndarray], viewpoints: list[np.ndarray | None], seed: int = 0) -> torch.Tensor:
        """The encoder's codes ``(k, latent_dim)`` for ``clouds`` (each ``(n, 3)``, model frame)
        seen from ``viewpoints`` (each ``(3,)`` or None): one forward for all k."""
        self.require_encoder()
        rng = np.random.default_rng(seed)
        pts, view = zip(*(encoder_inputs(c, v, self.encoder.cfg.points, rng) for c, v in zip(clouds, viewpoints)))
        dev = self.device
        return self.encoder(torch.as_tensor(np.stack(pts), device=dev), torch.as_tensor(np.stack(view), device=dev))

    def field(self, code: torch.Tensor) -> "LatentField":
        """The decoder bound to ``code``: a field ``(n, 3) -> (n,)``."""
        return LatentField(self.decoder, code)

    @classmethod
    def from_state(cls, state: dict, device: torch.device | str = "cpu") -> "TrainedModel":
        """Rebuild from a checkpoint dict alone (one-line error if its parts do not fit)."""
        where = state.get("path", "checkpoint")
        try:
            model_cfg, train_cfg = recorded_configs(state)
            decoder = Decoder(model_cfg)
            decoder.load_state_dict(state["decoder"])
        except (SdfnetError, RuntimeError, ValueError, TypeError, KeyError) as e:
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise SdfnetError(f"{where}: model does not match its recorded config ({msg})") from None
        codes = state["codes"]
        if not (isinstance(codes, torch.Tensor) and codes.ndim == 2 and codes.shape[1] == model_cfg.latent_dim):
            raise SdfnetError(f"{where}: codes do not match latent_dim {model_cfg.latent_dim}")
        ids = json.loads(state.get("shape_ids", "null")) or [f"shape_{i:03d}" for i in range(len(codes))]
        fams = json.loads(state.get("shape_families", "null")) or [i.rsplit("_", 1)[0] for i in ids]
        heights = state.get("heights")
        if heights is not None and not (isinstance(heights, torch.Tensor) and heights.shape == (len(codes),)
                                        and bool(torch.isfinite(heights).all())):
            raise SdfnetError(f"{where}: heights do not match the {len(codes)} codes")
        sizes = state.get("sizes")
        if sizes is not None and not (isinstance(sizes, torch.Tensor) and sizes.shape == (len(codes),)
                                      and bool(((sizes > 0) | sizes.isnan()).all()) and not bool(sizes.isinf().any())):
            raise SdfnetError(f"{where}: sizes do not match the {len(codes)} codes")
        return cls(decoder.to(device).eval(), codes.to(device), list(ids), list(fams), model_cfg, train_cfg,
                   int(state.get("epoch", 0)), state.get("dataset_id"),
                   None if heights is None else heights.double().numpy(), _encoder_of(state, model_cfg, device),
                   None if sizes is None else sizes.double().numpy())

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "auto") -> "TrainedModel":
        """A run directory or checkpoint file, on ``device`` (auto | cpu | cuda | mps)."""
        dev = device if isinstance(device, torch.device) else resolve_device(device)
        return cls.from_state(load_checkpoint(path), dev)

    @classmethod
    def shipped(cls, name: str = "standard", device: str | torch.device = "auto") -> "TrainedModel":
        """The prior ``name`` shipped with sdfnet (``sdfnet models``), its checkpoint checked
        against its model card first (``prior.shipped.verified_checkpoint``)."""
        from sdfnet.prior.shipped import verified_checkpoint

        return cls.load(verified_checkpoint(name), device)
