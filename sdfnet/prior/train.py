"""Training: the auto-decoder loop (one latent code per training shape, optimised jointly with
the decoder; clamped L1 loss; code prior), atomic checkpoints, resume, and the run folder's lock."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import fcntl
import importlib
import json
import math
import os
import socket
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from sdfnet.config import ModelConfig, TrainConfig, config_from_dict
from sdfnet.data.dataset import SampleSet
from sdfnet.errors import SdfnetError
from sdfnet.io import atomic_path, read_json, versions, write_json
from sdfnet.prior.model import (
    CKPT_FORMAT,
    Decoder,
    autocast_for,
    load_checkpoint,
    resolve_device,
    save_checkpoint,
)
from sdfnet.runtime import adapt_cpu_threads, progress_bar

LOCK_FILE = ".lock"
"""In the run folder: flocked by the training that owns the folder, holds its pid and host."""
LOG_FIELDS = ["epoch", "loss", "seconds", "samples_per_s"]


@dataclasses.dataclass
class _Run:
    """What the steps update and a checkpoint saves."""
    decoder: Decoder
    codes: nn.Embedding
    opt: torch.optim.Optimizer
    gen: torch.Generator
    """Draws the batches; checkpointed, so a resumed run draws what the uninterrupted one would."""
    kept: dict = dataclasses.field(default_factory=dict)
    """A resumed checkpoint's encoder (weights and config), saved on in every new checkpoint: a run
    resumed with ``--no-encoder`` keeps it. Its report is not kept, so asking for the encoder again
    retrains it on the moved codes."""


THREAD_CHECK_S = 0.5
"""Least seconds between load checks (~0.2 ms each): an epoch of a small dataset takes a few ms."""

CURRICULUM = ((0.0, 0.25, 0.0), (0.1, 0.1, 0.1), (0.3, 0.025, 0.2), (0.5, 0.0, 0.5))
"""``TrainConfig.curriculum``'s stages: (share of the run from which a stage holds, tolerance as a
share of the clamp, hard-sample weight lambda). Curriculum DeepSDF's tolerance 2.5e-2 -> 1e-2 ->
2.5e-3 -> 0 and lambda 0 -> 0.1 -> 0.2 -> 0.5 at epochs 0 / 200 / 600 / 1000 of 2000, with
DeepSDF's clamp 0.1: here as shares of the run and of the clamp, so they follow ``--epochs`` and
``--clamp``."""


def curriculum_stage(epoch: int, cfg: TrainConfig) -> tuple[float, float]:
    """``(tolerance, hard_weight)`` of ``epoch`` (0-based): ``(0, 0)`` without ``cfg.curriculum``."""
    if not cfg.curriculum:
        return 0.0, 0.0
    tolerance, hard = 0.0, 0.0
    for start, share, lam in CURRICULUM:
        if epoch >= start * cfg.epochs:
            tolerance, hard = share * cfg.clamp, lam
    return tolerance, hard


def data_loss_sum(pred: torch.Tensor, target: torch.Tensor, clamp: float, tolerance: float = 0.0,
                  hard_weight: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loss sum, clamped L1 error sum)`` of ``pred`` against ``target`` (both ``(n,)``). The
    loss is Curriculum DeepSDF's ``(1 + hard_weight sgn(t) sgn(t - p)) max(|clamp(p) - clamp(t)|
    - tolerance, 0)``: at ``tolerance = hard_weight = 0`` the clamped L1 error itself."""
    err = (pred.clamp(-clamp, clamp) - target.clamp(-clamp, clamp)).abs()
    if tolerance == 0 and hard_weight == 0:
        total = err.sum()
        return total, total
    loss = (err - tolerance).clamp_min(0.0)
    if hard_weight:  # up-weights a prediction nearer the surface than its target, or across it
        loss = loss * (1 + hard_weight * torch.sign(target) * torch.sign(target - pred))
    return loss.sum(), err.sum()


def train(samples: SampleSet, out: str | Path, model_cfg: ModelConfig = ModelConfig(),
          cfg: TrainConfig = TrainConfig(), resume: bool = False, progress: bool = True,
          extra: dict | None = None, force: bool = False) -> dict:
    """Train an auto-decoder on ``samples`` and write the run to ``out``.

    Writes ``out/config.json`` (configs, seed, versions), ``out/log.csv``
    (``epoch,loss,seconds,samples_per_s``) and ``out/checkpoints/latest.pt`` every
    ``cfg.checkpoint_every`` epochs and at the end. Returns a summary dict.

    ``out`` already holding a checkpoint is refused unless ``resume`` (continue it: refused in
    turn if it was trained on other samples or with another model config) or ``force`` (delete
    it and start afresh). While it runs, the training holds an exclusive lock on ``out/.lock``:
    a second training into the same folder is refused. Every input is checked before anything
    is written; a refusal leaves the run's files as they were. Raises SdfnetError for all of
    these and on a non-finite loss.

    Under ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) it trains data-parallel: every
    rank draws the same batches from the shared seed and takes its share of each batch's
    scenes; gradients of the decoder and the code table are summed over ranks, so every rank
    takes identical Adam steps. Only rank 0 writes files, holds the lock and shows progress.
    """
    out = Path(out)
    _check_request(samples, out, resume, force)
    device = resolve_device(cfg.device)
    autocast = autocast_for(device, cfg.precision)
    device, rank, world, owned = _dist_setup(device)
    try:
        result = _train(samples, out, model_cfg, cfg, resume, force, progress and rank == 0, extra,
                        device, autocast, rank, world)
        if world > 1:
            dist.barrier()  # leave together: rank 0 may still be writing the last checkpoint
        return result
    finally:
        if owned:
            dist.destroy_process_group()


def _train(samples: SampleSet, out: Path, model_cfg: ModelConfig, cfg: TrainConfig, resume: bool, force: bool,
           progress: bool, extra: dict | None, device: torch.device, autocast: torch.autocast, rank: int,
           world: int) -> dict:
    torch.manual_seed(cfg.seed)
    run = _build(model_cfg, cfg, len(samples.ids), device)  # before the folder: a bad model config fails first
    with contextlib.ExitStack() as held:  # rank 0 holds the folder's lock to the end of the run
        start = _agreed(world, _open_run, held, out, samples, model_cfg, resume, force, rank, run)
        if start > cfg.epochs:  # it would record epochs it never trained to
            raise SdfnetError(f"{out}: the run has trained {start} epochs; --epochs {cfg.epochs} would not continue "
                              f"it: give more (or --force to start over)")
        _dist_broadcast([*run.decoder.parameters(), run.codes.weight], world)
        if world > 1:
            torch.manual_seed(cfg.seed + 1 + rank)  # distinct dropout masks per rank
        n_per = samples.sdf.shape[1]
        if rank == 0:
            kept = read_json(out / "config.json").get("encoder") if run.kept and (out / "config.json").is_file() else None
            write_json(out / "config.json", {
                "model": dataclasses.asdict(model_cfg), "train": dataclasses.asdict(cfg), "shapes": samples.ids,
                "samples_per_shape": n_per, "device": str(device), "world_size": world, "versions": versions(),
                **(extra or {}), **({"encoder": kept} if kept else {})})
        rows = _log_rows(out / "log.csv", start)
        table = sample_table(samples, device)
        bar = progress_bar(range(start, cfg.epochs), progress, initial=start, total=cfg.epochs)
        for epoch in bar:
            adapt_cpu_threads(cfg.threads, THREAD_CHECK_S)  # give cores back when others arrive (runtime.py)
            t0 = time.perf_counter()
            loss, n_samples = _epoch(run, epoch, table, n_per, cfg, autocast, rank, world)
            dt = time.perf_counter() - t0
            rows.append({"epoch": epoch + 1, "loss": f"{loss:.6g}", "seconds": f"{dt:.4g}",
                         "samples_per_s": f"{n_samples / dt:.6g}"})
            if hasattr(bar, "set_postfix"):
                bar.set_postfix(loss=f"{loss:.4f}", samples_s=f"{n_samples / dt:.3g}", refresh=False)
            if rank == 0 and ((epoch + 1) % cfg.checkpoint_every == 0 or epoch + 1 == cfg.epochs):
                _save(out, epoch + 1, rows, model_cfg, cfg, samples, run)
        ckpt = out / "checkpoints" / "latest.pt"
        if rank == 0 and start >= cfg.epochs and not ckpt.is_file():  # nothing to train: still a run
            _save(out, start, rows, model_cfg, cfg, samples, run)
    return {"epochs": cfg.epochs, "start": start, "final_loss": float(rows[-1]["loss"]) if rows else math.nan,
            "seconds": sum(float(r["seconds"]) for r in rows), "checkpoint": str(ckpt), "rank": rank,
            "world_size": world}


def _epoch(run: _Run, epoch: int, table: torch.Tensor, n_per: int, cfg: TrainConfig, autocast: torch.autocast,
           rank: int, world: int) -> tuple[float, int]:
    """One pass over all shapes in random batches: ``(mean clamped L1 error, samples seen)``."""
    n_scenes = len(run.codes.weight)
    B, M = min(cfg.scenes_per_batch, n_scenes), cfg.samples_per_scene
    for g, base in zip(run.opt.param_groups, (cfg.lr_decoder, cfg.lr_codes)):
        g["lr"] = base * _lr_factor(epoch, cfg)
    reg_w = cfg.code_reg * min(1.0, (epoch + 1) / max(cfg.code_reg_warmup, 1))
    tolerance, hard_weight = curriculum_stage(epoch, cfg)
    order = torch.randperm(n_scenes, generator=run.gen)
    total = 0.0
    run.decoder.train()
    for b, s in enumerate(range(0, n_scenes, B)):
        scene = order[s:s + B]  # the global batch: the same draws on every rank
        idx = torch.randint(n_per, (len(scene), M), generator=run.gen)
        mine = _dist_share(len(scene), rank, world)
        my_scene = scene[mine].to(table.device)
        xyz, target = gather_samples(table, my_scene, idx[mine].to(table.device), n_per)
        stats = step(run.decoder, run.codes, run.opt, my_scene, xyz, target, cfg, batch_scenes=len(scene),
                     reg_w=reg_w, autocast=autocast, world=world, where=f" at epoch {epoch + 1}, batch {b + 1}",
                     tolerance=tolerance, hard_weight=hard_weight)
        total += stats["err"] / M  # = batch mean data loss x scenes in the batch
    return total / n_scenes, n_scenes * M


def _lr_factor(epoch: int, cfg: TrainConfig) -> float:
    return 0.5 ** sum(epoch >= m * cfg.epochs for m in cfg.lr_milestones)


def step(decoder: nn.Module, codes: nn.Embedding, opt: torch.optim.Optimizer, scene: torch.Tensor,
         xyz: torch.Tensor, target: torch.Tensor, cfg: TrainConfig, *, batch_scenes: int | None = None,
         reg_w: float | None = None, autocast: torch.autocast | None = None, world: int = 1,
         where: str = "", tolerance: float = 0.0, hard_weight: float = 0.0) -> dict[str, float]:
    """One optimiser step on one batch: shapes ``scene (b,)``, their samples ``xyz (b*m, 3)`` and
    ``target (b*m,)`` with ``m = cfg.samples_per_scene``, scene by scene.

    Loss: clamped L1 (with ``tolerance`` and ``hard_weight``, the curriculum's: ``data_loss_sum``)
    + ``reg_w`` (default ``cfg.code_reg``) x the code prior, + the eikonal term if ``cfg.eikonal``. Data-parallel, the batch is this rank's share of a global batch of
    ``batch_scenes`` scenes (default ``b``): the losses are sums over the share normalised by the
    global batch, so the ranks' gradients, summed over ``world`` ranks, are the global batch's.
    Returns the global batch's ``loss`` and ``err`` (sum of clamped L1 errors). A non-finite loss
    raises SdfnetError (``where`` tells the user which batch) before any weight changes.
    """
    M = cfg.samples_per_scene
    n = len(scene) if batch_scenes is None else batch_scenes
    reg_w = cfg.code_reg if reg_w is None else reg_w
    autocast = autocast_for(xyz.device, cfg.precision) if autocast is None else autocast
    z = codes(scene)
    with autocast:
        pred = decoder(z.repeat_interleave(M, dim=0), xyz).float()
    data, err = data_loss_sum(pred, target, cfg.clamp, tolerance, hard_weight)
    loss = data / (n * M) + reg_w * z.pow(2).sum() / n
    if cfg.eikonal > 0:  # its own forward on a subset: the double backward then costs k, not m, samples
        k = max(1, round(cfg.eikonal_fraction * M))
        xe = xyz.reshape(len(scene), M, 3)[:, :k].reshape(-1, 3).requires_grad_(True)
        with autocast:
            pe = decoder(z.repeat_interleave(k, dim=0), xe).float()
        loss = loss + cfg.eikonal * _eikonal_sum(pe, xe) / (n * k)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    params = [*decoder.parameters(), codes.weight]
    loss_sum, err_sum = _dist_sum_grads(params, torch.stack([loss, err]).detach(), world).tolist()
    if not math.isfinite(loss_sum):
        raise SdfnetError(f"training diverged: non-finite loss{where} "
                          f"(check the samples and lower the learning rates)")
    if cfg.grad_clip > 0:
        nn.utils.clip_grad_norm_(decoder.parameters(), cfg.grad_clip)
    opt.step()
    return {"loss": loss_sum, "err": err_sum}


def _eikonal_sum(pred: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
    """Sum over the samples of ``(|grad_x pred| - 1)^2`` (IGR, Gropp et al. 2020).
    ``create_graph`` keeps the term differentiable for the decoder's update."""
    (g,) = torch.autograd.grad(pred.sum(), xyz, create_graph=True)
    return (g.norm(dim=-1) - 1.0).pow(2).sum()


# --- inputs, state, files ----------------------------------------------------------------------

def _check_request(samples: SampleSet, out: Path, resume: bool, force: bool) -> None:
    """The checks that need no file: a bad request fails before the run folder exists."""
    if resume and force:
        raise SdfnetError(f"pass --resume (continue the run in {out}) or --force (replace it), not both")
    if out.exists() and not out.is_dir():
        raise SdfnetError(f"{out}: exists and is not a directory")
    pts, sdf = np.asarray(samples.points), np.asarray(samples.sdf)
    if pts.ndim != 3 or pts.shape[2:] != (3,) or sdf.shape != pts.shape[:2] or len(samples.ids) != len(pts):
        raise SdfnetError(f"bad training samples: points {pts.shape}, sdf {sdf.shape}, {len(samples.ids)} ids "
                          f"(need points (s, n, 3), sdf (s, n) and s ids)")
    if pts.size == 0:
        raise SdfnetError(f"no training samples ({pts.shape[0]} shapes x {pts.shape[1]} samples)")
    if not (np.isfinite(pts).all() and np.isfinite(sdf).all()):
        bad = np.where(~(np.isfinite(pts).all(-1) & np.isfinite(sdf)))
        raise SdfnetError(f"non-finite training sample: shape {samples.ids[bad[0][0]]}, sample {bad[1][0]}")


def _build(model_cfg: ModelConfig, cfg: TrainConfig, n_scenes: int, device: torch.device) -> _Run:
    decoder = Decoder(model_cfg).to(device)
    codes = nn.Embedding(n_scenes, model_cfg.latent_dim, max_norm=None).to(device)
    nn.init.normal_(codes.weight, 0.0, cfg.code_init_std)
    opt = torch.optim.Adam([{"params": decoder.parameters(), "lr": cfg.lr_decoder},
                            {"params": codes.parameters(), "lr": cfg.lr_codes}])
    return _Run(decoder, codes, opt, torch.Generator().manual_seed(cfg.seed))


def sample_table(samples: SampleSet, device: torch.device) -> torch.Tensor:
    """One ``(s * n, 4)`` float32 table of ``[x, y, z, sdf]``: a batch is one row gather (gather_samples)."""
    pts = torch.from_numpy(np.asarray(samples.points, np.float32))
    sdf = torch.from_numpy(np.asarray(samples.sdf, np.float32))
    return torch.cat([pts, sdf[..., None]], -1).reshape(-1, 4).to(device)


def _open_run(held: contextlib.ExitStack, out: Path, samples: SampleSet, model_cfg: ModelConfig, resume: bool,
              force: bool, rank: int, run: _Run) -> int:
    """Take ``out`` for this run (rank 0 locks it into ``held``); the epoch to start from.
    Refuses a folder holding a run that it was asked neither to continue nor to replace."""
    ckpt = out / "checkpoints" / "latest.pt"
    if rank == 0:
        held.enter_context(folder_lock(out))
    if ckpt.is_file() and not (resume or force):
        raise SdfnetError(f"{out} already holds a trained run (epoch {_epoch_of(ckpt)}); "
                          f"pass --resume to continue it or --force to replace it")
    if rank == 0:
        if force:  # the checkpoint first: killed in between, a lone log is what a fresh run overwrites
            ckpt.unlink(missing_ok=True)
            (out / "log.csv").unlink(missing_ok=True)
        # temp files of writes a kill interrupted (the renamed files are whole): under the lock
        # no live writer owns them
        for stale in [*out.glob(".*.tmp-*"), *ckpt.parent.glob(".*.tmp-*")]:
            stale.unlink(missing_ok=True)
    return _restore(ckpt, samples, model_cfg, run) if resume and ckpt.is_file() else 0


def _epoch_of(ckpt: Path) -> str:
    try:
        return str(load_checkpoint(ckpt).get("epoch", "unknown"))
    except SdfnetError:
        return "unknown: the checkpoint is unreadable"


def _restore(ckpt: Path, samples: SampleSet, model_cfg: ModelConfig, run: _Run) -> int:
    """Load ``ckpt`` into ``run``; its epoch. Refuses a checkpoint that is not whole, or that was
    trained on other samples or with another model: continuing it would train something else.
    (Not via ``TrainedModel.from_state``: its second decoder would draw from the global RNG and
    shift a resumed run's dropout masks; loading into ``run`` checks the same fit.)"""
    state = load_checkpoint(ckpt)
    codes = state["codes"]
    if not (isinstance(codes, torch.Tensor) and codes.ndim == 2):
        raise SdfnetError(f"{ckpt}: the checkpoint's codes are not a (shapes, latent_dim) table")
    old_id = state.get("dataset_id")
    if old_id and old_id != samples.dataset_id:
        raise SdfnetError(f"{ckpt}: cannot resume on other samples: trained on dataset {old_id[:12]} "
                          f"({len(codes)} shapes), given dataset {samples.dataset_id[:12]} ({len(samples.ids)} shapes)")
    try:  # parsed as every load parses it: a field the checkpoint predates takes its default
        recorded_cfg = config_from_dict(ModelConfig, json.loads(state["model_config"]), f"{ckpt} model_config")
    except (TypeError, ValueError):
        raise SdfnetError(f"{ckpt}: unreadable model config") from None
    recorded, given = (json.loads(json.dumps(dataclasses.asdict(c))) for c in (recorded_cfg, model_cfg))  # tuples as lists
    differ = [k for k in sorted({*recorded, *given}) if recorded.get(k) != given.get(k)]
    if differ:
        raise SdfnetError(f"{ckpt}: cannot resume with another model config: the checkpoint has "
                          f"{_fields(recorded, differ)}, given {_fields(given, differ)}")
    if codes.shape != run.codes.weight.shape:  # a checkpoint without a dataset id
        raise SdfnetError(f"{ckpt}: checkpoint has {codes.shape[0]} codes, dataset has {len(samples.ids)} shapes")
    missing = [k for k in ("optimizer", "rng", "epoch") if k not in state]
    if missing:
        raise SdfnetError(f"{ckpt}: cannot resume: the checkpoint lacks {', '.join(missing)}")
    for what, load in (("decoder weights do not fit the recorded model config",
                        lambda: run.decoder.load_state_dict(state["decoder"])),
                       ("optimizer state does not fit the model", lambda: run.opt.load_state_dict(state["optimizer"])),
                       ("batch RNG state is unreadable", lambda: run.gen.set_state(state["rng"]))):
        try:
            load()
        except (RuntimeError, ValueError, KeyError, TypeError) as e:
            raise SdfnetError(f"{ckpt}: {what} ({_first_detail(e)})") from None
    run.codes.weight.data.copy_(codes)
    run.kept = {k: state[k] for k in ("encoder", "encoder_config") if k in state}
    return int(state["epoch"])


def _first_detail(e: Exception) -> str:
    """The first line of ``e`` that says something (torch's load errors open with a heading)."""
    lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()] or [type(e).__name__]
    return lines[1] if len(lines) > 1 and lines[0].endswith(":") else lines[0]


def _fields(d: dict, keys: list[str]) -> str:
    return ", ".join(f"{k}={d[k]}" for k in keys)


@contextlib.contextmanager
def folder_lock(out: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on ``out/.lock`` (holder's pid and host inside) or refuse.
    The OS drops a flock when its process dies, so a killed run leaves no stale lock. The file
    stays after the run: unlinking it would let a process still waiting on the old file and one
    that creates a new file both hold "the" lock."""
    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise SdfnetError(f"{out} is in use by another training ({_lock_holder(fd)}); "
                              f"wait for it or choose another --out") from None
        except OSError as e:  # e.g. a file system without locks
            raise SdfnetError(f"{out / LOCK_FILE}: cannot lock ({e.strerror})") from None
        before = os.pread(fd, 4096, 0)
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname()}).encode() + b"\n", 0)
        try:
            yield
        except BaseException:  # a refused or failed command leaves the file as it found it
            os.ftruncate(fd, 0)
            os.pwrite(fd, before, 0)
            raise
    finally:
        os.close(fd)  # releases the lock


def _lock_holder(fd: int) -> str:
    try:
        d = json.loads(os.pread(fd, 4096, 0))
        return f"pid {d['pid']} on {d['host']}"
    except (ValueError, KeyError, TypeError):  # the holder is between taking the lock and writing
        return "pid not yet recorded"


def _log_rows(log_path: Path, start: int) -> list[dict]:
    """The log's rows up to the restored epoch (a kill can leave rows past the checkpoint)."""
    if not start or not log_path.is_file():
        return []
    with log_path.open(newline="") as f:
        return [r for r in csv.DictReader(f) if int(r["epoch"]) <= start]


def _save(out: Path, epoch: int, rows: list[dict], model_cfg: ModelConfig, cfg: TrainConfig, samples: SampleSet,
          run: _Run) -> None:
    # the log first: killed between the two, the log holds rows past the checkpoint (dropped on
    # resume), never a gap
    with atomic_path(out / "log.csv") as tmp:
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, LOG_FIELDS)
            w.writeheader()
            w.writerows(rows)
    save_checkpoint(out / "checkpoints" / "latest.pt", {
        "format": CKPT_FORMAT, "epoch": epoch, "model_config": json.dumps(dataclasses.asdict(model_cfg)),
        "train_config": json.dumps(dataclasses.asdict(cfg)), "shape_ids": json.dumps(samples.ids),
        "shape_families": json.dumps(samples.families), "dataset_id": samples.dataset_id,
        "decoder": run.decoder.state_dict(), "codes": run.codes.weight.detach().cpu(),
        "heights": torch.as_tensor(samples.heights), "sizes": torch.as_tensor(samples.sizes),
        "optimizer": run.opt.state_dict(), "rng": run.gen.get_state(), **run.kept})


def gather_samples(table: torch.Tensor, scene: torch.Tensor, idx: torch.Tensor, n_per: int) -> tuple[torch.Tensor, torch.Tensor]:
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


def _agreed(world: int, fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` on every rank; an error on any rank is raised on all of them (a rank failing
    alone would leave the others waiting in the next collective for ever)."""
    if world == 1:
        return fn(*args)
    result, err = None, None
    try:
        result = fn(*args)
    except Exception as e:
        err = e
    errors: list = [None] * world
    dist.all_gather_object(errors, None if err is None else (str(err) or type(err).__name__).splitlines()[0])
    if err is not None:
        raise err
    for r, msg in enumerate(errors):
        if msg is not None:
            raise SdfnetError(msg if r == 0 else f"rank {r}: {msg}")
    return result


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
