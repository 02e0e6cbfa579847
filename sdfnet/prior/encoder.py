"""Amortised inference: train the point encoder (``model.PointEncoder``) of a trained run, after
its decoder, on synthetic single-view scans of the training shapes. The encoder proposes a code
in one forward pass; the auto-decoder's fit refines it (``fit.latent.initial_code``).

The views are scanned once per training (``scan_views``: our scanner, random directions above
the floor) and held in memory; each step draws a view of several shapes, a random number of its
points, depth noise and outliers, and scores the proposed codes through the frozen decoder on the
shapes' own SDF samples (``EncoderConfig.loss``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sdfnet.config import EncoderConfig, ScanConfig, check_memory
from sdfnet.data.dataset import SampleSet
from sdfnet.errors import SdfnetError
from sdfnet.io import load_mesh, read_json, write_json
from sdfnet.prior.model import (PointEncoder, TrainedModel, autocast_for, encoder_inputs, load_checkpoint, recorded_configs,
                          resolve_device, save_checkpoint)
from sdfnet.runtime import adapt_cpu_threads, progress_bar
from sdfnet.sensing.scan import scan_mesh
from sdfnet.prior.train import folder_lock, gather_samples, sample_table

VIEW_ELEVATION_DEG = (5.0, 60.0)
"""Training views look down on the shape from this range of elevations: every bench and demo
viewpoint lies within it (the bench's at 32 degrees, the demo's at 25), and a camera below the
floor sees nothing a user's would."""

VIEW_DISTANCE = (2.0, 3.5)
"""Training cameras lie this far from the frame's centre (frame units): outside the frame cube's
corners (sqrt(3)), as far as a capture whose object fills a third of the image. Not measured."""

ZERO_VIEW_SHARE = 0.1
"""Share of training views shown without their view directions, so a cloud without a
viewpoint still gets a proposal. Not measured."""

OUTLIER_VIEW_SHARE = 0.5
"""Share of training views that get outliers at all (up to ``EncoderConfig.outliers`` of their
points); the rest stay clean. Not measured."""

LR_DROP_AT, LR_DROP_FACTOR = 0.75, 10
"""The learning rate is divided by 10 for the last quarter of the steps (as the latent fit's)."""

LOG_EVERY = 100
"""Steps between checks of the machine's load (sdfnet/runtime.py); the reported final loss is
the mean over the last this-many steps."""


def training_viewpoints(count: int, rng: np.random.Generator) -> np.ndarray:
    """``(count, 3)`` camera positions around the frame's centre: uniform azimuth, elevation in
    ``VIEW_ELEVATION_DEG``, distance in ``VIEW_DISTANCE``."""
    az = rng.uniform(0, 2 * np.pi, count)
    el = np.deg2rad(rng.uniform(*VIEW_ELEVATION_DEG, count))
    r = rng.uniform(*VIEW_DISTANCE, count)
    return np.stack([r * np.cos(el) * np.sin(az), r * np.sin(el), r * np.cos(el) * np.cos(az)], 1)


def scan_views(meshes: list[Path], cfg: EncoderConfig, seed: int = 0,
               progress: Callable[[int, int], None] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``cfg.views`` scans of each mesh: ``(points (s, v, p, 3), viewpoints (s, v, 3))`` float32,
    ``p = cfg.points`` (a scan with fewer hits repeats some: ``model.encoder_inputs``)."""
    # float32 xyz held for every view, and as much again while a step gathers and augments
    check_memory(f"{len(meshes)} shapes x {cfg.views} views x {cfg.points} points",
                 2 * 12 * len(meshes) * cfg.views * cfg.points)
    rng = np.random.default_rng(seed)
    pts = np.zeros((len(meshes), cfg.views, cfg.points, 3), np.float32)
    eyes = np.zeros((len(meshes), cfg.views, 3), np.float32)
    for i, path in enumerate(meshes):
        mesh = load_mesh(path)
        for v, eye in enumerate(training_viewpoints(cfg.views, rng)):
            seen = scan_mesh(mesh, eye, ScanConfig(points=cfg.points, seed=int(rng.integers(2**31))))
            pts[i, v] = encoder_inputs(seen, None, cfg.points, rng)[0]
            eyes[i, v] = eye
        if progress is not None:
            progress(i + 1, len(meshes))
    return pts, eyes


@dataclasses.dataclass
class _Batch:
    """One step's input: ``points``, ``view`` ``(b, m, 3)`` and the shapes ``scene (b,)``."""
    points: torch.Tensor
    view: torch.Tensor
    scene: torch.Tensor


def _draw(views: torch.Tensor, eyes: torch.Tensor, cfg: EncoderConfig, g: torch.Generator) -> _Batch:
    """A random view of ``cfg.shapes_per_batch`` shapes, each with a random subset of its points
    (one count for the batch), depth noise along its rays and uniform outliers."""
    s, v, p, _ = views.shape
    b = min(cfg.shapes_per_batch, s)
    scene = torch.randperm(s, generator=g)[:b]
    which = torch.randint(v, (b,), generator=g)
    m = int(torch.randint(max(1, p // 8), p + 1, (1,), generator=g))
    subset = torch.rand(b, p, generator=g).argsort(1)[:, :m]
    pts = views[scene, which].gather(1, subset[..., None].expand(-1, -1, 3))
    eye = eyes[scene, which][:, None]
    ray = eye - pts
    ray = ray / ray.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    sigma = torch.rand(b, 1, 1, generator=g) * cfg.noise
    pts = pts + ray * torch.randn(b, m, 1, generator=g) * sigma
    share = torch.rand(b, 1, generator=g) * cfg.outliers * (torch.rand(b, 1, generator=g) < OUTLIER_VIEW_SHARE)
    stray = torch.rand(b, m, generator=g) < share
    pts = torch.where(stray[..., None], torch.rand(b, m, 3, generator=g) * 2 - 1, pts)
    view = eye - pts
    view = view / view.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    view = view * (torch.rand(b, 1, 1, generator=g) >= ZERO_VIEW_SHARE)
    return _Batch(pts, view, scene)


def encoder_loss(code: torch.Tensor, batch: _Batch, model: TrainedModel, table: torch.Tensor, n_per: int,
                 cfg: EncoderConfig, g: torch.Generator, autocast) -> torch.Tensor:
    """The loss of proposed codes ``(b, d)`` (``cfg.loss``): the clamped L1 of the frozen decoder
    on ``cfg.samples_per_shape`` of each shape's SDF samples (``table``: ``(s * n_per, 4)`` rows
    of xyz, sdf) plus the training's code prior, and/or the squared distance to the shape's
    auto-decoded code."""
    loss = code.new_zeros(())
    if cfg.loss in ("sdf", "both"):
        k = cfg.samples_per_shape
        scene = batch.scene.to(table.device)
        drawn = torch.randint(n_per, (len(code), k), generator=g).to(table.device)
        xyz, sdf = gather_samples(table, scene, drawn, n_per)
        with autocast:
            pred = model.decoder(code.repeat_interleave(k, 0), xyz).float()
        c = model.clamp
        loss = loss + (pred.clamp(-c, c) - sdf.clamp(-c, c)).abs().mean()
        loss = loss + model.train_cfg.code_reg * code.pow(2).mean()
    if cfg.loss in ("code", "both"):
        loss = loss + (code - model.codes[batch.scene.to(code.device)]).pow(2).sum(1).mean()
    return loss


def train_encoder(run_dir: str | Path, samples: SampleSet, cfg: EncoderConfig = EncoderConfig(),
                  progress: bool = True, log: Callable[[str], None] | None = None) -> dict:
    """Train ``run_dir``'s encoder on views of ``samples``' meshes (the shapes its decoder was
    trained on) and add it to the run's checkpoint (keys ``encoder``, ``encoder_config``,
    ``encoder_report``) and ``config.json`` (``encoder``). A checkpoint that already holds an
    encoder trained with ``cfg`` keeps it (only ``config.json`` is written); a decoder trained
    further later drops it (its checkpoint is rewritten without one). Seed, device and precision
    are the run's (``TrainConfig``). Returns ``{"steps", "seconds", "scan_seconds",
    "final_loss", "retrained"}``."""
    run_dir = Path(run_dir)
    if len(samples.meshes) != len(samples.ids):
        raise SdfnetError("the samples name no meshes to scan the encoder's views from (load them with load_samples)")
    with folder_lock(run_dir):
        state = load_checkpoint(run_dir)
        recorded = json.dumps(dataclasses.asdict(cfg))
        if state.get("encoder_config") == recorded and "encoder_report" in state:
            summary = {**json.loads(state["encoder_report"]), "retrained": False}
        else:
            summary = _train_into(run_dir, state, samples, cfg, progress)
        config = read_json(run_dir / "config.json") if (run_dir / "config.json").is_file() else {}
        write_json(run_dir / "config.json", {**config, "encoder": {**dataclasses.asdict(cfg), **summary}})
    if log and summary["retrained"]:
        log(f"trained the encoder: {cfg.steps} steps, final loss {summary['final_loss']:.5f}, "
            f"{summary['seconds']:.1f} s ({summary['scan_seconds']:.1f} s of it scanning {len(samples.ids)} x "
            f"{cfg.views} views)")
    elif log:
        log("kept the run's encoder (already trained with these settings)")
    return summary


def _train_into(run_dir: Path, state: dict, samples: SampleSet, cfg: EncoderConfig, progress: bool) -> dict:
    """Scan the views, train the encoder, write it into the checkpoint ``state``; its summary."""
    # built without the old encoder: one that no longer fits its config must not block a new one
    device = resolve_device(recorded_configs(state)[1].device)
    model = TrainedModel.from_state({k: v for k, v in state.items() if not k.startswith("encoder")}, device)
    if model.dataset_id and model.dataset_id != samples.dataset_id:
        raise SdfnetError(f"{run_dir}: its decoder was trained on other samples (dataset "
                          f"{model.dataset_id[:12]}); the encoder must learn the same shapes")
    t0 = time.perf_counter()
    bar = progress_bar(None, progress, desc="scan views", unit="shape", total=len(samples.meshes))
    views, eyes = scan_views(samples.meshes, cfg, model.train_cfg.seed, bar and (lambda done, total: bar.update(1)))
    if bar:
        bar.close()
    scan_s = time.perf_counter() - t0
    encoder, losses = fit_encoder(model, samples, torch.from_numpy(views), torch.from_numpy(eyes), cfg, device,
                                   progress)
    summary = {"steps": cfg.steps, "seconds": time.perf_counter() - t0, "scan_seconds": scan_s,
               "final_loss": float(np.mean(losses[-LOG_EVERY:]))}
    state = {k: v for k, v in state.items() if k != "path"}
    state.update(encoder={k: t.cpu() for k, t in encoder.state_dict().items()},
                 encoder_config=json.dumps(dataclasses.asdict(cfg)), encoder_report=json.dumps(summary))
    save_checkpoint(run_dir / "checkpoints" / "latest.pt", state)
    return {**summary, "retrained": True}


def fit_encoder(model: TrainedModel, samples: SampleSet, views: torch.Tensor, eyes: torch.Tensor,
                 cfg: EncoderConfig, device: torch.device, progress: bool) -> tuple[PointEncoder, list[float]]:
    """The training loop: Adam on the encoder, decoder and codes frozen."""
    seed = model.train_cfg.seed
    torch.manual_seed(seed)
    g = torch.Generator().manual_seed(seed)
    encoder = PointEncoder(cfg, model.model_cfg.latent_dim).to(device).train()
    for p in model.decoder.parameters():  # frozen, in whatever mode it is: dropout as the run trained
        p.requires_grad_(False)
    n_per = samples.sdf.shape[1]
    table = sample_table(samples, device)
    opt = torch.optim.Adam(encoder.parameters(), lr=cfg.lr)
    autocast = autocast_for(device, model.train_cfg.precision)
    losses = []
    bar = progress_bar(None, progress, desc="train encoder", unit="step", total=cfg.steps)
    for it in range(cfg.steps):
        if it % LOG_EVERY == 0:
            adapt_cpu_threads(0)
        if it == int(LR_DROP_AT * cfg.steps):
            opt.param_groups[0]["lr"] = cfg.lr / LR_DROP_FACTOR
        batch = _draw(views, eyes, cfg, g)
        with autocast:
            code = encoder(batch.points.to(device), batch.view.to(device)).float()
        loss = encoder_loss(code, batch, model, table, n_per, cfg, g, autocast)
        if not torch.isfinite(loss):
            raise SdfnetError(f"encoder training diverged at step {it + 1} (non-finite loss)")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if bar:
            bar.update(1)
    if bar:
        bar.close()
    return encoder.eval(), losses
