"""Training: the auto-decoder loop (one latent code per training shape, optimised jointly with
the decoder; clamped L1 loss; code prior), atomic checkpoints and resume."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from sdfnet.data import SampleSet
from sdfnet.config import TrainConfig
from sdfnet.errors import SdfnetError
from sdfnet.files import atomic_path, versions, write_json
from sdfnet.model import Decoder, ModelConfig, model_config_from_dict, resolve_device

CKPT_FORMAT = "sdfnet-checkpoint/1"




def train_config_from_dict(d: dict) -> TrainConfig:
    d = dict(d)
    if "lr_milestones" in d:
        d["lr_milestones"] = tuple(d["lr_milestones"])
    try:
        return TrainConfig(**d)
    except TypeError as e:
        raise SdfnetError(f"bad train config: {e}") from None


def save_checkpoint(path: Path, state: dict) -> None:
    """Write a checkpoint atomically (temp file + rename): a kill never leaves a torn file."""
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_checkpoint(path: str | Path) -> dict:
    """Load a checkpoint without unpickling arbitrary objects; one-line error if it is not ours."""
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoints" / "latest.pt"
    if not path.is_file():
        raise SdfnetError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise SdfnetError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != CKPT_FORMAT:
        raise SdfnetError(f"{path}: not an sdfnet checkpoint")
    return state


def decoder_from_checkpoint(state: dict, device: torch.device | str = "cpu") -> tuple[Decoder, torch.Tensor]:
    """Rebuild ``(decoder, codes (s, latent))`` from a checkpoint dict alone."""
    cfg = model_config_from_dict(json.loads(state["model_config"]))
    dec = Decoder(cfg)
    dec.load_state_dict(state["decoder"])
    return dec.to(device).eval(), state["codes"].to(device)


def _lr_factor(epoch: int, cfg: TrainConfig) -> float:
    return 0.5 ** sum(epoch >= m * cfg.epochs for m in cfg.lr_milestones)


def train(samples: SampleSet, out: str | Path, model_cfg: ModelConfig = ModelConfig(),
          cfg: TrainConfig = TrainConfig(), resume: bool = False, progress: bool = True,
          extra: dict | None = None) -> dict:
    """Train an auto-decoder on ``samples`` and write the run to ``out``.

    Writes ``out/config.json`` (configs, seed, versions), ``out/log.csv``
    (``epoch,loss,seconds,samples_per_s``) and ``out/checkpoints/latest.pt`` every
    ``cfg.checkpoint_every`` epochs and at the end. With ``resume`` it continues from
    ``latest.pt``. Returns a summary dict. Raises SdfnetError on a non-finite loss.
    """
    out = Path(out)
    ckpt_path = out / "checkpoints" / "latest.pt"
    device = resolve_device(cfg.device)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    n_scenes, n_per = samples.sdf.shape
    if not (np.isfinite(samples.points).all() and np.isfinite(samples.sdf).all()):
        bad = np.where(~(np.isfinite(samples.points).all(-1) & np.isfinite(samples.sdf)))
        raise SdfnetError(f"non-finite training sample: shape {samples.ids[bad[0][0]]}, sample {bad[1][0]}")
    points = torch.from_numpy(samples.points).to(device)
    sdf = torch.from_numpy(samples.sdf).to(device)

    decoder = Decoder(model_cfg).to(device)
    codes = nn.Embedding(n_scenes, model_cfg.latent_dim, max_norm=None).to(device)
    nn.init.normal_(codes.weight, 0.0, cfg.code_init_std)
    opt = torch.optim.Adam([{"params": decoder.parameters(), "lr": cfg.lr_decoder},
                            {"params": codes.parameters(), "lr": cfg.lr_codes}])
    start = 0
    if resume and ckpt_path.is_file():
        state = load_checkpoint(ckpt_path)
        if state["codes"].shape != codes.weight.shape:
            raise SdfnetError(f"{ckpt_path}: checkpoint has {state['codes'].shape[0]} codes, dataset has {n_scenes} shapes")
        decoder.load_state_dict(state["decoder"])
        codes.weight.data.copy_(state["codes"])
        opt.load_state_dict(state["optimizer"])
        gen.set_state(state["rng"])
        start = int(state["epoch"])
    out.mkdir(parents=True, exist_ok=True)
    run_info = {"model": dataclasses.asdict(model_cfg), "train": dataclasses.asdict(cfg),
                "shapes": samples.ids, "samples_per_shape": n_per, "device": str(device),
                "versions": versions(), **(extra or {})}
    write_json(out / "config.json", run_info)
    log_path = out / "log.csv"
    rows = []
    if start and log_path.is_file():
        rows = [r for r in csv.DictReader(log_path.open()) if int(r["epoch"]) <= start]

    def checkpoint(epoch: int) -> None:
        save_checkpoint(ckpt_path, {
            "format": CKPT_FORMAT, "epoch": epoch, "model_config": json.dumps(dataclasses.asdict(model_cfg)),
            "train_config": json.dumps(dataclasses.asdict(cfg)), "shape_ids": json.dumps(samples.ids),
            "decoder": decoder.state_dict(), "codes": codes.weight.detach().cpu(),
            "optimizer": opt.state_dict(), "rng": gen.get_state()})
        with atomic_path(log_path) as tmp:
            with tmp.open("w", newline="") as f:
                w = csv.DictWriter(f, ["epoch", "loss", "seconds", "samples_per_s"])
                w.writeheader()
                w.writerows(rows)

    B, M = min(cfg.scenes_per_batch, n_scenes), cfg.samples_per_scene
    autocast = torch.autocast("cuda", dtype=torch.bfloat16) if device.type == "cuda" else torch.autocast("cpu", enabled=False)
    bar = _progress(range(start, cfg.epochs), progress, initial=start, total=cfg.epochs)
    loss_value = math.nan
    for epoch in bar:
        t0 = time.perf_counter()
        for g, base in zip(opt.param_groups, (cfg.lr_decoder, cfg.lr_codes)):
            g["lr"] = base * _lr_factor(epoch, cfg)
        reg_w = cfg.code_reg * min(1.0, (epoch + 1) / max(cfg.code_reg_warmup, 1))
        order = torch.randperm(n_scenes, generator=gen)
        total, count = 0.0, 0
        decoder.train()
        for b, s in enumerate(range(0, n_scenes, B)):
            scene = order[s:s + B].to(device)
            idx = torch.randint(n_per, (len(scene), M), generator=gen).to(device)
            xyz = points[scene[:, None], idx].reshape(-1, 3)
            target = sdf[scene[:, None], idx].reshape(-1)
            z = codes(scene)
            with autocast:
                pred = decoder(z.repeat_interleave(M, dim=0), xyz).float()
            data_loss = (pred.clamp(-cfg.clamp, cfg.clamp) - target.clamp(-cfg.clamp, cfg.clamp)).abs().mean()
            loss = data_loss + reg_w * z.pow(2).sum(-1).mean()
            if not torch.isfinite(loss):
                raise SdfnetError(f"training diverged: non-finite loss at epoch {epoch + 1}, batch {b + 1} "
                                  f"(check the samples and lower the learning rates)")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(decoder.parameters(), cfg.grad_clip)
            opt.step()
            total += data_loss.item() * len(scene)
            count += len(scene)
        dt = time.perf_counter() - t0
        loss_value = total / count
        rows.append({"epoch": epoch + 1, "loss": f"{loss_value:.6g}", "seconds": f"{dt:.4g}",
                     "samples_per_s": f"{count * M / dt:.6g}"})
        if hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{loss_value:.4f}", samples_s=f"{count * M / dt:.3g}")
        if (epoch + 1) % cfg.checkpoint_every == 0 or epoch + 1 == cfg.epochs:
            checkpoint(epoch + 1)
    if start >= cfg.epochs and not ckpt_path.is_file():
        checkpoint(start)
    secs = sum(float(r["seconds"]) for r in rows)
    return {"epochs": cfg.epochs, "final_loss": float(rows[-1]["loss"]) if rows else loss_value,
            "seconds": secs, "checkpoint": str(ckpt_path)}


def _progress(it, enabled: bool, **kw):
    if not enabled:
        return it
    from tqdm import tqdm

    return tqdm(it, desc="train", unit="epoch", dynamic_ncols=True, **kw)
