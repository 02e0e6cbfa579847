"""The verbs: each a thin shell that turns flags into configs, calls one documented function and
prints what it did. Heavy libraries are imported inside them so ``sdfnet --help`` is instant.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from sdfnet.cli.flags import config_from_args, given_flags, prefixed_config
from sdfnet.errors import SdfnetError
from sdfnet.io import check_writable, resolved
from sdfnet.runtime import progress_bar


class _LazyBar:
    """A progress bar opened when its total is known (the first callback) and closable early."""

    def __init__(self, **kw):
        self.kw, self.bar = kw, None

    def open(self, total: int) -> None:
        self.close()
        self.bar = progress_bar(total=total, **self.kw)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _item_bar(desc: str, unit: str = "shape", leave: bool = True):
    """``progress(k, n, name)`` for the per-item callbacks (generate, sample, import, objects): a
    bar opened at the first item and closed at the last; ``.close()`` ends it early (a refusal)."""
    lazy = _LazyBar(desc=desc, unit=unit, leave=leave)

    def update(k: int, n: int, name: str) -> None:
        if lazy.bar is None:
            lazy.open(n)
        lazy.bar.set_postfix_str(name, refresh=False)
        lazy.bar.update(1)
        if k == n:
            lazy.close()
    update.close = lazy.close
    return update


def _print_json(obj: Any) -> None:
    from sdfnet.io import json_default

    print(json.dumps(obj, default=json_default))


def cmd_families(args) -> int:
    from sdfnet.shapes import FAMILIES, Choice

    for fam in FAMILIES.values():
        print(f"{fam.name}: {fam.doc}")
        for name, spec in fam.params.items():
            kind = "choice" if isinstance(spec, Choice) else "range"
            print(f"    {name:<18} {kind:<6} {spec.describe():<34} {spec.doc}".rstrip())
        print(f"    {'real height':<18} {'metres':<6} {fam.height_m.describe():<34} {fam.height_m.doc}".rstrip())
    return 0


def cmd_models(args) -> int:
    """``sdfnet models``: the priors shipped with sdfnet (``prior.shipped.list_priors``), each
    checkpoint checked against its card; nothing is downloaded."""
    from sdfnet.prior.shipped import DEFAULT_PRIOR, list_priors

    priors = list_priors()
    if args.json:
        _print_json(priors)
        return 0
    if not priors:
        print("no priors are shipped with this install: train one (sdfnet train)")
    for p in priors:
        check = "SHA-256 ok" if p["verified"] else f"NOT USABLE: {p['error']}"
        default = " (default)" if p["name"] == DEFAULT_PRIOR else ""
        print(f"{p['name']}{default}  {p.get('version', '')}  {p['bytes'] / 1e6:.1f} MB  {check}")
        print(f"    {p['summary']}")
        print(f"    families: {', '.join(p['families'])}")
        print(f"    model card: {Path(p['folder']) / p['card']}")
    return 0 if all(p["verified"] for p in priors) else 1


RECIPE_FILE_ONLY = ("families", "name", "sampling")
"""Recipe fields set only in a recipe file (on the command line: --families and --count)."""


def cmd_generate(args) -> int:
    from sdfnet.config import GenerateConfig, Recipe, read_toml
    from sdfnet.data.dataset import MANIFEST, generate_dataset, load_recipe
    from sdfnet.shapes import family

    if args.recipe and "scenes" in read_toml(args.recipe):
        return _generate_scenes(args)
    if args.recipe:
        recipe = load_recipe(args.recipe)
        recipe = config_from_args(Recipe, args, recipe, skip=RECIPE_FILE_ONLY)
    else:
        gen = config_from_args(GenerateConfig, args)
        if not gen.families:
            raise SdfnetError("give a recipe file or --families (e.g. --families chair,table,mug --count 10)")
        names = [n.strip() for n in gen.families.split(",") if n.strip()]
        for n in names:
            family(n)
        recipe = config_from_args(Recipe, args, Recipe(families={n: gen.count for n in names}), skip=RECIPE_FILE_ONLY)
    check_writable(Path(args.out) / MANIFEST)
    m = generate_dataset(recipe, args.out, progress=_item_bar("generate"), force=args.force)
    print(f"wrote {len(m['shapes'])} meshes and {Path(args.out) / 'dataset.json'}")
    return 0


def _generate_scenes(args) -> int:
    """``sdfnet generate`` of a scene recipe (one with ``scenes = N``): ``scenes.generate_scenes``."""
    from sdfnet.config import Recipe, SceneRecipe
    from sdfnet.data.scenes import SCENES_MANIFEST, generate_scenes, load_scene_recipe

    recipe = load_scene_recipe(args.recipe)
    flags = given_flags(Recipe, args, skip=RECIPE_FILE_ONLY)
    unusable = sorted(set(flags) - {f.name for f in dataclasses.fields(SceneRecipe)})
    if unusable:
        raise SdfnetError(f"{args.recipe}: a scene recipe takes no --{unusable[0].replace('_', '-')}")
    recipe = dataclasses.replace(recipe, **flags)
    check_writable(Path(args.out) / SCENES_MANIFEST)
    m = generate_scenes(recipe, args.out, progress=_item_bar("generate scenes", "scene"))
    print(f"wrote {len(m['scenes'])} scenes ({sum(s['objects'] for s in m['scenes'])} objects) and "
          f"{Path(args.out) / SCENES_MANIFEST}")
    return 0


def cmd_import(args) -> int:
    from sdfnet.config import ImportConfig
    from sdfnet.data.ingest import import_meshes, summary_line

    cfg = config_from_args(ImportConfig, args)
    progress = _item_bar("import", "file", leave=False)  # cleared when closed: a refusal after some files stays one line
    try:
        m = import_meshes(args.dir, args.out, cfg, progress=progress, force=args.force)
    finally:
        progress.close()
    for r in m["import"]["rejected"]:
        print(f"warning: {Path(args.dir) / r['source']}: rejected ({r['reason']}): {r['message']}", file=sys.stderr)
    print(f"{summary_line(m)} -> {Path(args.out) / 'dataset.json'}")
    return 0


def cmd_sample(args) -> int:
    from sdfnet.config import SampleConfig, config_from_dict

    target = Path(args.target)
    if target.is_dir():
        from sdfnet.data.dataset import read_manifest, sample_dataset

        base = config_from_dict(SampleConfig, read_manifest(target).get("recipe", {}).get("sampling", {}))
        cfg = config_from_args(SampleConfig, args, base)
        sample_dataset(target, cfg, workers=args.workers, shard=args.shard, progress=_item_bar("sample"))
        print(f"sampled {target}: {cfg.points} points per shape into {target / 'samples'}")
        return 0
    if not args.out:
        raise SdfnetError(f"{target}: sampling one mesh needs --out FILE.npz")
    from sdfnet.data.sampling import sample_file
    from sdfnet.io import check_outputs

    check_outputs([args.out], [target])
    s = sample_file(target, args.out, config_from_args(SampleConfig, args), seed=args.seed)
    r = s["report"]
    if not r.clean:
        print(f"warning: {target}: cleaned before sampling ({r})", file=sys.stderr)
    print(f"wrote {len(s['sdf'])} samples ({s['sign']} sign) to {args.out}")
    return 0


def _recorded_encoder(ckpt: Path):
    """The ``EncoderConfig`` a run's checkpoint recorded (None: no checkpoint or no encoder), so
    ``--resume`` keeps the run's encoder settings as it keeps its training settings."""
    from sdfnet.prior.model import load_checkpoint, recorded_encoder_config

    return recorded_encoder_config(load_checkpoint(ckpt)) if ckpt.is_file() else None


def cmd_train(args) -> int:
    from sdfnet.config import EncoderConfig, ModelConfig, TrainConfig, train_configs

    overrides = {**given_flags(ModelConfig, args), **given_flags(TrainConfig, args)}
    ckpt = Path(args.out) / "checkpoints" / "latest.pt"
    base = None
    if args.resume and ckpt.is_file():  # resume continues the run as it was
        from sdfnet.prior.model import load_checkpoint, recorded_configs

        base = recorded_configs(load_checkpoint(ckpt))
    model_cfg, train_cfg = train_configs(args.preset, args.config, overrides, base)
    recorded = _recorded_encoder(ckpt) if args.resume else None  # before training replaces the checkpoint
    enc_cfg = prefixed_config(EncoderConfig, args, "encoder_", recorded)
    check_writable(Path(args.out) / "config.json")
    if args.resume and not ckpt.is_file():
        print(f"note: {args.out}: no run there to continue (no checkpoints/latest.pt): starting a new one",
              file=sys.stderr)
    from sdfnet.data.dataset import load_samples, merge_samples
    from sdfnet.prior.train import train

    samples = merge_samples([load_samples(d, "train") for d in args.dataset], [Path(d).name for d in args.dataset])
    datasets = [str(resolved(d)) for d in args.dataset]
    r = train(samples, args.out, model_cfg, train_cfg, resume=args.resume, force=args.force,
              extra={"dataset": datasets[0] if len(datasets) == 1 else datasets,
                     "preset": args.preset or ("as recorded" if base else "small")})
    if r.get("rank", 0) != 0:
        return 0
    start = r.get("start", 0)
    done = (f"{r['epochs']} epochs" if not start else f"epochs {start + 1}-{r['epochs']} (resumed)"
            if start < r["epochs"] else f"no epoch (the run already has {start})")
    print(f"trained {done}, final loss {r['final_loss']:.5f}, {r['seconds']:.1f} s -> {r['checkpoint']}")
    if not args.no_encoder:
        from sdfnet.prior.encoder import train_encoder

        train_encoder(args.out, samples, enc_cfg, log=print)
    elif recorded is not None and r.get("start", 0) < r["epochs"]:
        print(f"warning: {args.out}: kept the run's encoder, trained before these epochs (its proposals lag the "
              f"codes that moved since); leave out --no-encoder to retrain it", file=sys.stderr)
    return 0


def cmd_scan(args) -> int:
    from sdfnet.config import ScanConfig
    from sdfnet.data.scenes import read_scene, scene_file, scene_viewpoint_of
    from sdfnet.sensing.scan import scan_file

    mesh, viewpoint = args.mesh, args.viewpoint
    scene = scene_file(mesh)
    if scene is not None:  # a generated scene: its mesh, and its viewpoint unless given
        doc = read_scene(scene)
        if not doc.get("mesh"):
            raise SdfnetError(f"{scene}: the scene has no objects to scan")
        mesh, viewpoint = scene.parent / doc["mesh"], viewpoint if viewpoint is not None else scene_viewpoint_of(doc, scene)
    if viewpoint is None:
        raise SdfnetError("give --viewpoint X,Y,Z (a scene.json brings its own)")
    pts = scan_file(mesh, viewpoint, args.out, config_from_args(ScanConfig, args))
    if Path(args.out).suffix.lower() == ".png":
        seen = f"pixels seen, as a depth capture (camera in {Path(args.out).with_suffix('.json')})"
    else:
        seen = "points seen"
    where = ",".join(f"{float(x):g}" for x in viewpoint)
    print(f"wrote {len(pts)} {seen} from {where} to {args.out}")
    return 0


def _fit_bar():
    """``progress(it, iters, loss)`` over the latent fit's iterations (a refit starts a new bar)."""
    lazy = _LazyBar(desc="fit", unit="it", leave=False)

    def update(it: int, iters: int, loss: float) -> None:
        if lazy.bar is None or it == 1:
            lazy.open(iters)
        lazy.bar.update(1)
        lazy.bar.set_postfix(loss=f"{loss:.4f}", refresh=False)
    update.close = lazy.close
    return update


def cmd_reconstruct(args) -> int:
    from sdfnet.config import CaptureConfig, ExtractConfig, InferConfig
    from sdfnet.pipelines.cloud import deepsdf_protocol
    from sdfnet.pipelines.reconstruct import reconstruct
    from sdfnet.prior.shipped import resolve_prior

    infer_base, extract_base = deepsdf_protocol() if args.protocol == "deepsdf" else (InferConfig(), ExtractConfig())
    infer_cfg = config_from_args(InferConfig, args, infer_base)
    extract_cfg = config_from_args(ExtractConfig, args, extract_base)
    if args.extract:
        extract_cfg = dataclasses.replace(extract_cfg, method=args.extract)
    capture_cfg = config_from_args(CaptureConfig, args, CaptureConfig(seed=infer_cfg.seed), skip=("seed",))
    run, prior = resolve_prior(args.run, args.model)
    if "ignored_shipped" in prior and not args.json:
        print(f"using the run {args.run}, not the shipped prior {args.model!r}", file=sys.stderr)
    if args.scene:
        return _reconstruct_scene(args, run, prior, infer_cfg, extract_cfg, capture_cfg)
    if args.max_objects is not None:
        raise SdfnetError("--max-objects only applies with --scene")
    log = None if args.json else (lambda s: print(s))
    bar = None if args.json else _fit_bar()
    warnings: list[str] = []  # printed once the bar is gone, on stderr
    try:
        rep = reconstruct(run, args.cloud, args.out, args.viewpoint, infer_cfg, extract_cfg,
                          device=args.device, log=log, budget=args.budget, column_normals=args.column_normals,
                          progress=bar, camera=args.camera, capture_cfg=capture_cfg, pose=args.pose or "auto", up=args.up,
                          floor=args.floor, warn=None if args.json else warnings.append)
    finally:
        if bar is not None:
            bar.close()
    for w in warnings:
        print(w, file=sys.stderr)
    rep["prior"] = prior
    if args.json:
        _print_json(rep)
    else:
        print(f"wrote {rep['faces']} faces to {args.out} ({rep['iters_run']} iterations, "
              f"{rep['decoder_queries']} extraction queries)")
    return 0


def _reconstruct_scene(args, run, prior: dict, infer_cfg, extract_cfg, capture_cfg) -> int:
    """``reconstruct --scene``: ``pipelines.scene.reconstruct_scene_file`` of the prior ``run``
    (``prior``: which, ``shipped.resolve_prior``'s report) into the folder ``--out``."""
    from sdfnet.config import SceneConfig
    from sdfnet.pipelines.scene import OBJECTS_FILE, reconstruct_scene_file

    for flag, value in (("--pose given", args.pose == "given" or None), ("--viewpoint", args.viewpoint),
                        ("--floor", args.floor), ("--budget", args.budget), ("--column-normals", args.column_normals)):
        if value is not None and value is not False:
            raise SdfnetError(f"{flag} does not apply with --scene (a depth capture, every object posed)")
    if args.protocol != "ours":
        raise SdfnetError("--protocol deepsdf does not apply with --scene")
    scene_cfg = config_from_args(SceneConfig, args)
    bar = None if args.json else _item_bar("objects", "object")
    doc = reconstruct_scene_file(run, args.cloud, args.out, infer_cfg, extract_cfg, capture_cfg, scene_cfg,
                                 args.camera, args.up, args.device, progress=bar)
    doc["prior"] = prior
    if args.json:
        _print_json(doc)
        return 0
    for w in doc["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    for o in doc["objects"]:
        print(f"object {o['id']}: {o['family']:<8} {o['points']:>6} points  scale {o['scale']:.3g}  "
              f"loss {o['loss']:.2e}  {o['seconds']['total']:.1f} s  -> {Path(args.out) / o['mesh']}")
    ratio = doc["query_ratio"]
    print(f"wrote {len(doc['objects'])} objects to {Path(args.out) / OBJECTS_FILE} in {doc['seconds']['total']:.1f} s "
          f"({doc['queries']} extraction queries" +
          (f", {100 * ratio:.3g} % of a dense grid over the scene as fine as its finest object's)" if ratio else ")"))
    return 0


def cmd_evaluate(args) -> int:
    from sdfnet.config import EvalConfig
    from sdfnet.eval.metrics import evaluate_files

    cfg = config_from_args(EvalConfig, args)
    if args.scene:
        return _evaluate_scene(args, cfg)
    from sdfnet.data.scenes import scene_file

    for path in (args.pred, args.gt):
        if scene_file(path) is not None:
            raise SdfnetError(f"{path}: a scene, not a mesh: evaluate --scene PRED_MAP TRUE_SCENE.json scores scenes")
    scores = evaluate_files(args.pred, args.gt, n=cfg.samples, seed=cfg.seed)
    if args.json:
        _print_json(scores)
    else:
        for k, v in scores.items():
            print(f"{k:<20} {v:.6g}")
    return 0


def _evaluate_scene(args, cfg) -> int:
    """``evaluate --scene PRED_DIR GT_SCENE.json``: ``pipelines.scene.evaluate_scene``."""
    from sdfnet.pipelines.scene import evaluate_scene

    rep = evaluate_scene(args.pred, args.gt, cfg)
    if args.json:
        _print_json(rep)
        return 0
    for m in rep["matches"]:
        print(f"object {m['pred']} -> true {m['true']} ({m['family']}, fitted as {m['pred_family']}): "
              f"chamfer-L1 {m['chamfer_l1']:.4f}  F@1% {m['fscore@0.01']:.3f}  centre off {m['centre_error']:.3f}")
    print(f"matched {rep['matched']} of {rep['objects_true']} true objects; missed {rep['missed']}, "
          f"invented {rep['invented']}")
    if "scene" in rep:
        print(f"scene: chamfer-L1 {rep['scene']['chamfer_l1']:.4f}  F@1% {rep['scene']['fscore@0.01']:.3f}")
    return 0


def cmd_view(args) -> int:
    from sdfnet.io import check_outputs
    from sdfnet.viz import view_files

    check_outputs([args.screenshot], [args.mesh, *args.clouds, args.compare])
    view_files([args.mesh, *args.clouds], compare=args.compare, screenshot=args.screenshot)
    if args.screenshot:
        print(f"wrote {args.screenshot}")
    return 0


def cmd_demo(args) -> int:
    from sdfnet.config import DemoConfig
    from sdfnet.pipelines.demo import demo

    cfg = config_from_args(DemoConfig, args)
    check_writable(Path(args.out) / "summary.json")
    demo(args.out, cfg)
    return 0


def cmd_bench(args) -> int:
    from sdfnet.bench.sweep import bench
    from sdfnet.config import BenchConfig

    cfg = config_from_args(BenchConfig, args)
    check_writable(Path(args.out) / "report.md")
    bench(args.out, cfg, run=args.run)
    return 0


def cmd_plot(args) -> int:
    from sdfnet.viz import plot_loss

    check_writable(args.out or Path(args.run) / "loss.png")
    print(f"wrote {plot_loss(args.run, args.out)}")
    return 0
