"""Training: the auto-decoder loop (one latent code per training shape, optimised jointly with
the decoder; clamped L1 loss; code prior), atomic checkpoints and resume."""

from __future__ import annotations

import csv
import importlib
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from sdfnet.data import SampleSet
from sdfnet.config import TrainConfig, config_from_dict
from sdfnet.errors import SdfnetError
from sdfnet.files import atomic_path, versions, write_json
from sdfnet.model import (CKPT_FORMAT, Decoder, ModelConfig, autocast_for, load_checkpoint, resolve_device,
                          save_checkpoint)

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

    Under ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) it trains data-parallel: every
    rank draws the same batches from the shared seed and takes its share of each batch's
    scenes; gradients of the decoder and the code table are summed over ranks, so every rank
    takes identical Adam steps. Only rank 0 writes files and shows progress.
    """
    if not (np.isfinite(samples.points).all() and np.isfinite(samples.sdf).all()):
        bad = np.where(~(np.isfinite(samples.points).all(-1) & np.isfinite(samples.sdf)))
        raise SdfnetError(f"non-finite training sample: shape {samples.ids[bad[0][0]]}, sample {bad[1][0]}")
    device, rank, world, owned = _dist_setup(resolve_device(cfg.device))
    try:
        result = _train(samples, Path(out), model_cfg, cfg, resume, progress and rank == 0, extra,
                        device, rank, world)
        if world > 1:
            dist.barrier()  # leave together: rank 0 may still be writing the last checkpoint
        return result
    finally:
        if owned:
            dist.destroy_process_group()


def _train(samples: SampleSet, out: Path, model_cfg: ModelConfig, cfg: TrainConfig, resume: bool,
           progress: bool, extra: dict | None, device: torch.device, rank: int, world: int) -> dict:
    ckpt_path = out / "checkpoints" / "latest.pt"
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    n_scenes, n_per = samples.sdf.shape
    # one (s * n, 4) table of [x, y, z, sdf]: a batch is a single index_select (see _gather)
    table = torch.cat([torch.from_numpy(samples.points), torch.from_numpy(samples.sdf)[..., None]], -1)
    table = table.reshape(-1, 4).to(device)

    decoder = Decoder(model_cfg).to(device)
    codes = nn.Embedding(n_scenes, model_cfg.latent_dim, max_norm=None).to(device)
    nn.init.normal_(codes.weight, 0.0, cfg.code_init_std)
    params = [*decoder.parameters(), codes.weight]
    opt = torch.optim.Adam([{"params": decoder.parameters(), "lr": cfg.lr_decoder},
                            {"params": codes.parameters(), "lr": cfg.lr_codes}])
    start = 0
    if resume and rank == 0:  # temp files of writes a kill interrupted (the renamed files are whole)
        for stale in ckpt_path.parent.glob(".*.tmp-*"):
            stale.unlink(missing_ok=True)
    if resume and ckpt_path.is_file():
        state = load_checkpoint(ckpt_path)
        if state["codes"].shape != codes.weight.shape:
            raise SdfnetError(f"{ckpt_path}: checkpoint has {state['codes'].shape[0]} codes, dataset has {n_scenes} shapes")
        decoder.load_state_dict(state["decoder"])
        codes.weight.data.copy_(state["codes"])
        opt.load_state_dict(state["optimizer"])
        gen.set_state(state["rng"])
        start = int(state["epoch"])
    _dist_broadcast(params, world)
    if world > 1:
        torch.manual_seed(cfg.seed + 1 + rank)  # distinct dropout masks per rank
    run_info = {"model": dataclasses.asdict(model_cfg), "train": dataclasses.asdict(cfg),
                "shapes": samples.ids, "samples_per_shape": n_per, "device": str(device),
                "world_size": world, "versions": versions(), **(extra or {})}
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "config.json", run_info)
    log_path = out / "log.csv"
    rows = []
    if start and log_path.is_file():
        rows = [r for r in csv.DictReader(log_path.open()) if int(r["epoch"]) <= start]

    def checkpoint(epoch: int) -> None:
        if rank != 0:
            return
        # the log first: killed between the two, the log holds rows past the checkpoint (dropped
        # on resume), never a gap
        with atomic_path(log_path) as tmp:
            with tmp.open("w", newline="") as f:
                w = csv.DictWriter(f, ["epoch", "loss", "seconds", "samples_per_s"])
                w.writeheader()
                w.writerows(rows)
        save_checkpoint(ckpt_path, {
            "format": CKPT_FORMAT, "epoch": epoch, "model_config": json.dumps(dataclasses.asdict(model_cfg)),
            "train_config": json.dumps(dataclasses.asdict(cfg)), "shape_ids": json.dumps(samples.ids),
            "shape_families": json.dumps(samples.families), "dataset_id": samples.dataset_id,
            "decoder": decoder.state_dict(), "codes": codes.weight.detach().cpu(),
            "optimizer": opt.state_dict(), "rng": gen.get_state()})

    B, M = min(cfg.scenes_per_batch, n_scenes), cfg.samples_per_scene
    eik_m = max(1, round(cfg.eikonal_fraction * M)) if cfg.eikonal > 0 else 0
    autocast = autocast_for(device, cfg.precision)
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
            scene = order[s:s + B]  # the global batch: the same draws on every rank
            idx = torch.randint(n_per, (len(scene), M), generator=gen)
            mine = _dist_share(len(scene), rank, world)
            my_scene = scene[mine].to(device)
            xyz, target = _gather(table, my_scene, idx[mine].to(device), n_per)
            z = codes(my_scene)
            with autocast:
                pred = decoder(z.repeat_interleave(M, dim=0), xyz).float()
            # sums over this rank's share, normalised by the global batch: rank losses add up
            err = (pred.clamp(-cfg.clamp, cfg.clamp) - target.clamp(-cfg.clamp, cfg.clamp)).abs().sum()
            loss = err / (len(scene) * M) + reg_w * z.pow(2).sum() / len(scene)
            if eik_m:  # its own forward on the subset: the double backward then costs k, not m, samples
                xe = xyz.reshape(len(my_scene), M, 3)[:, :eik_m].reshape(-1, 3).requires_grad_(True)
                with autocast:
                    pe = decoder(z.repeat_interleave(eik_m, dim=0), xe).float()
                loss = loss + cfg.eikonal * _eikonal_sum(pe, xe, eik_m, eik_m) / (len(scene) * eik_m)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            loss_sum, err_sum = _dist_sum_grads(params, torch.stack([loss, err]).detach(), world).tolist()
            if not math.isfinite(loss_sum):
                raise SdfnetError(f"training diverged: non-finite loss at epoch {epoch + 1}, batch {b + 1} "
                                  f"(check the samples and lower the learning rates)")
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(decoder.parameters(), cfg.grad_clip)
            opt.step()
            total += err_sum / M  # = batch mean data loss x scenes in the batch
            count += len(scene)
        dt = time.perf_counter() - t0
        loss_value = total / count
        rows.append({"epoch": epoch + 1, "loss": f"{loss_value:.6g}", "seconds": f"{dt:.4g}",
                     "samples_per_s": f"{count * M / dt:.6g}"})
        if hasattr(bar, "set_postfix"):
            bar.set_postfix(loss=f"{loss_value:.4f}", samples_s=f"{count * M / dt:.3g}", refresh=False)
        if (epoch + 1) % cfg.checkpoint_every == 0 or epoch + 1 == cfg.epochs:
            checkpoint(epoch + 1)
    if start >= cfg.epochs and not ckpt_path.is_file():
        checkpoint(start)
    secs = sum(float(r["seconds"]) for r in rows)
    return {"epochs": cfg.epochs, "final_loss": float(rows[-1]["loss"]) if rows else loss_value,
            "seconds": secs, "checkpoint": str(ckpt_path), "rank": rank, "world_size": world}


def _eikonal_sum(pred: torch.Tensor, xyz: torch.Tensor, m: int, k: int) -> torch.Tensor:
    """Sum of ``(|grad_x pred| - 1)^2`` over the first ``k`` of every scene's ``m`` samples
    (IGR, Gropp et al. 2020). The samples are drawn at random, so the first ``k`` are a random
    subset. ``create_graph`` keeps the term differentiable for the decoder's update."""
    (g,) = torch.autograd.grad(pred.sum(), xyz, create_graph=True)
    g = g.reshape(-1, m, 3)[:, :k]
    return (g.norm(dim=-1) - 1.0).pow(2).sum()


def _gather(table: torch.Tensor, scene: torch.Tensor, idx: torch.Tensor, n_per: int) -> tuple[torch.Tensor, torch.Tensor]:
    """``xyz (b*m, 3)`` and ``sdf (b*m,)`` of samples ``idx (b, m)`` of shapes ``scene (b,)``
    from the ``(s * n_per, 4)`` table: one row gather (measured on the CPU: 1.2-2x cheaper
    than advanced indexing of separate ``(s, n, 3)`` / ``(s, n)`` arrays on one thread, and
    without its multi-threaded kernel's 100x stalls when the cores are busy)."""
    rows = table.index_select(0, (scene[:, None] * n_per + idx).reshape(-1))
    return rows[:, :3], rows[:, 3]


# --- data parallel (torchrun) ------------------------------------------------------------------

def _dist_setup(device: torch.device) -> tuple[torch.device, int, int, bool]:
    """``(device, rank, world_size, owned)`` from torchrun's environment; joins the process group
    (gloo on the CPU, nccl on CUDA) unless one exists. ``owned``: we created it and destroy it."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if dist.is_available() and dist.is_initialized():
        world, owned = dist.get_world_size(), False
    elif world > 1:
        if not dist.is_available():
            raise SdfnetError("WORLD_SIZE > 1 but this torch build has no torch.distributed")
        owned = True
    else:
        return device, 0, 1, False
    if device.type == "cuda":
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")) % torch.cuda.device_count())
        torch.cuda.set_device(device)
    elif device.type != "cpu":
        raise SdfnetError(f"data-parallel training needs device cpu or cuda, not {device.type}")
    if owned:
        # torch._dynamo (imported lazily by torch.optim) keeps references to a process group that
        # exists when it is first imported: that group then outlives destroy_process_group and
        # its gloo threads can abort the interpreter at exit. Import it before the group exists.
        importlib.import_module("torch._dynamo")  # not `import torch._dynamo`: that would make `torch` local here

        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return device, dist.get_rank(), world, owned


def _dist_share(n: int, rank: int, world: int) -> slice:
    """This rank's contiguous share of ``n`` items (sizes differ by at most one; may be empty)."""
    return slice(rank * n // world, (rank + 1) * n // world)


def _dist_broadcast(params: list[torch.Tensor], world: int) -> None:
    """Start every rank from rank 0's parameters."""
    if world > 1:
        for p in params:
            dist.broadcast(p.data, 0)


def _dist_sum_grads(params: list[torch.Tensor], stats: torch.Tensor, world: int) -> torch.Tensor:
    """Sum the gradients of ``params`` and the vector ``stats`` over ranks in one all-reduce;
    returns the summed ``stats``."""
    if world == 1:
        return stats
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads] + [stats])
    dist.all_reduce(flat)
    for p, g in zip(params, flat[:-len(stats)].split([p.numel() for p in params])):
        p.grad = g.view_as(p)
    return flat[-len(stats):]


def _progress(it, enabled: bool, **kw):
    if not enabled:
        return it
    from tqdm import tqdm

    # redirected to a file or CI log: update every 10 s instead of filling it with \r frames
    interval = 0.1 if sys.stderr.isatty() else 10.0
    return tqdm(it, desc="train", unit="epoch", dynamic_ncols=True, mininterval=interval, **kw)
