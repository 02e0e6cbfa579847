"""The ``sdfnet`` command: thin verbs over documented functions, flags generated from the
stages' config dataclasses (their defaults are the only defaults).

Heavy libraries are imported inside the verbs so ``sdfnet --help`` is instant.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import math
import os
import re
import sys
import textwrap
from pathlib import Path
from typing import Any, Sequence

from sdfnet import __version__
from sdfnet.errors import SdfnetError
from sdfnet.io import check_writable
from sdfnet.runtime import progress_bar


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints usage too by default)
        self.exit(2, f"sdfnet: error: {message}\n")


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass and of its dataclass bases (read from source)."""
    docs: dict[str, str] = {}
    for part in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(part):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(part)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body
        for a, b in zip(body, body[1:]):
            if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant):
                docs[a.target.id] = " ".join(str(b.value.value).split())
    return docs


def config_parts(cls) -> list[type]:
    """The dataclasses that declare ``cls``'s fields, in field order: ``cls`` alone, or the
    concerns it is composed of (``InferConfig``: fit, starts, pose, adaptation, compute)."""
    return [part for part in reversed(cls.__mro__)
            if dataclasses.is_dataclass(part) and part.__dict__.get("__annotations__")]


def _tuple_of(kind):
    def parse(s: str):
        try:
            return tuple(kind(x) for x in s.split(",") if x.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {kind.__name__}s, got '{s}'") from None
    return parse


def show_default(value: Any) -> str:
    """A default as a user would type it: ``3`` not ``(3,)``, ``0.5,0.75`` not ``(0.5, 0.75)``."""
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple):
        return ",".join(show_default(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value) if value != "" else "none"


def add_config_args(parser: argparse.ArgumentParser, cls, skip: Sequence[str] = (), group: str | None = None,
                    prefix: str = "") -> None:
    """Add ``--field-name`` for every field of dataclass ``cls`` (default None = keep the dataclass
    default); with ``prefix`` (e.g. ``encoder_``) ``--encoder-field-name``, read back by
    ``given_flags(cls, args, prefix=prefix)``."""
    docs = field_docs(cls)
    parts = config_parts(cls)
    groups = {}
    for part in parts:  # one --help section per concern, its docstring as the description
        g = (parser.add_argument_group(group or cls.__name__) if len(parts) == 1 else
             parser.add_argument_group(part.__name__, " ".join(part.__doc__.split())))
        groups.update(dict.fromkeys(part.__dict__["__annotations__"], g))
    for f in dataclasses.fields(cls):
        if f.name in skip or f.default is dataclasses.MISSING:
            continue
        g = groups[f.name]
        default = f.default
        dest = prefix + f.name
        flag = "--" + dest.replace("_", "-")
        choices = f.metadata.get("choices")
        rule = f" One of: {', '.join(map(str, choices))}." if choices and isinstance(default, str) else ""
        helptext = f"{docs.get(f.name, '')}{rule} (default: {show_default(default)})".replace("%", "%%")
        if isinstance(default, bool):
            g.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, default=None, help=helptext)
        elif isinstance(default, tuple):
            kind = type(default[0]) if default else int
            g.add_argument(flag, dest=dest, type=_tuple_of(kind), default=None, metavar="A,B,..", help=helptext)
        elif dataclasses.is_dataclass(default):
            continue
        else:
            g.add_argument(flag, dest=dest, type=type(default), default=None, help=helptext)


def given_flags(cls, args: argparse.Namespace, skip: Sequence[str] = (), prefix: str = "") -> dict[str, Any]:
    """The fields of ``cls`` the user set on the command line (as ``--PREFIX-field``)."""
    return {f.name: getattr(args, prefix + f.name) for f in dataclasses.fields(cls)
            if f.name not in skip and getattr(args, prefix + f.name, None) is not None}


def prefixed_config(cls, args: argparse.Namespace, prefix: str, base=None):
    """``base`` (or the defaults) with the ``--PREFIX-field`` flags the user gave; a bad value's
    error names the flag as given."""
    try:
        return dataclasses.replace(base if base is not None else cls(), **given_flags(cls, args, prefix=prefix))
    except SdfnetError as e:
        msg = str(e)
        if msg.startswith("--"):
            msg = "--" + prefix.replace("_", "-") + msg[2:]
        raise SdfnetError(msg) from None


def config_from_args(cls, args: argparse.Namespace, base=None, skip: Sequence[str] = ()):
    """``base`` (or the defaults) with every flag the user gave applied (and checked)."""
    base = base if base is not None else cls()
    return dataclasses.replace(base, **given_flags(cls, args, skip))


_NEGATIVE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--viewpoint -1.5,-1,-1.8`` -> ``--viewpoint=-1.5,-1,-1.8``: argparse takes a value that
    starts with ``-`` (and is not a plain number) for an option, so both spellings work."""
    out: list[str] = []
    for tok in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE.match(tok):
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def _bounded_int(lo: int, hi: int):
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got '{s}'") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {v}")
        return v
    return parse


def _vec3(s: str):
    try:
        v = [float(x) for x in s.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise argparse.ArgumentTypeError(f"expected three finite numbers X,Y,Z, got '{s}'")
    return v


def _direction(s: str):
    v = _vec3(s)
    if not any(v):
        raise argparse.ArgumentTypeError(f"expected a direction X,Y,Z (not all zero), got '{s}'")
    return v


def _shard(s: str):
    try:
        i, n = (int(x) for x in s.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N, got '{s}'") from None
    return i, n


def _item_bar(desc: str, unit: str = "shape", leave: bool = True):
    """``progress(k, n, name)`` for the per-item callbacks (generate, sample, import, objects): a
    bar opened at the first item and closed at the last; ``.close()`` ends it early (a refusal)."""
    bar = None

    def update(k: int, n: int, name: str) -> None:
        nonlocal bar
        if bar is None:
            bar = progress_bar(desc=desc, unit=unit, total=n, leave=leave)
        bar.set_postfix_str(name, refresh=False)
        bar.update(1)
        if k == n:
            close()

    def close() -> None:
        nonlocal bar
        if bar is not None:
            bar.close()
            bar = None
    update.close = close
    return update


def _print_json(obj: Any) -> None:
    from sdfnet.io import json_default

    print(json.dumps(obj, default=json_default))


# --- verbs -------------------------------------------------------------------------------------

def cmd_families(args) -> int:
    from sdfnet.shapes import FAMILIES, Choice

    for fam in FAMILIES.values():
        print(f"{fam.name}: {fam.doc}")
        for name, spec in fam.params.items():
            kind = "choice" if isinstance(spec, Choice) else "range"
            print(f"    {name:<18} {kind:<6} {spec.describe():<34} {spec.doc}".rstrip())
    return 0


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
    m = generate_dataset(recipe, args.out, progress=_item_bar("generate"))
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
        m = import_meshes(args.dir, args.out, cfg, progress=progress)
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
    from sdfnet.io import check_outputs
    from sdfnet.data.sampling import sample_file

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
    enc_cfg = prefixed_config(EncoderConfig, args, "encoder_", _recorded_encoder(ckpt) if args.resume else None)
    check_writable(Path(args.out) / "config.json")
    from sdfnet.data.dataset import load_samples, merge_samples
    from sdfnet.prior.train import train

    samples = merge_samples([load_samples(d, "train") for d in args.dataset], [Path(d).name for d in args.dataset])
    datasets = [str(Path(d).resolve()) for d in args.dataset]
    r = train(samples, args.out, model_cfg, train_cfg, resume=args.resume, force=args.force,
              extra={"dataset": datasets[0] if len(datasets) == 1 else datasets,
                     "preset": args.preset or ("as recorded" if base else "small")})
    if r.get("rank", 0) != 0:
        return 0
    print(f"trained {r['epochs']} epochs, final loss {r['final_loss']:.5f}, {r['seconds']:.1f} s -> {r['checkpoint']}")
    if not args.no_encoder:
        from sdfnet.prior.encoder import train_encoder

        train_encoder(args.out, samples, enc_cfg, log=print)
    return 0


def cmd_scan(args) -> int:
    from sdfnet.config import ScanConfig
    from sdfnet.sensing.scan import scan_file

    from sdfnet.data.scenes import read_scene, scene_file, scene_viewpoint_of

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
    """A tqdm bar over the latent fit's iterations (on stderr; sparse updates when redirected)."""
    bar = None

    def update(it: int, iters: int, loss: float) -> None:
        nonlocal bar
        if bar is None or it == 1:  # a refit starts a new bar
            update.close()
            bar = progress_bar(desc="fit", unit="it", total=iters, leave=False)
        bar.update(1)
        bar.set_postfix(loss=f"{loss:.4f}", refresh=False)

    def close() -> None:
        nonlocal bar
        if bar is not None:
            bar.close()
            bar = None
    update.close = close
    return update


def cmd_reconstruct(args) -> int:
    from sdfnet.config import CaptureConfig, ExtractConfig, InferConfig
    from sdfnet.pipelines.cloud import deepsdf_protocol
    from sdfnet.pipelines.reconstruct import reconstruct

    infer_base, extract_base = deepsdf_protocol() if args.protocol == "deepsdf" else (InferConfig(), ExtractConfig())
    infer_cfg = config_from_args(InferConfig, args, infer_base)
    extract_cfg = config_from_args(ExtractConfig, args, extract_base)
    if args.extract:
        extract_cfg = dataclasses.replace(extract_cfg, method=args.extract)
    capture_cfg = config_from_args(CaptureConfig, args, CaptureConfig(seed=infer_cfg.seed), skip=("seed",))
    if args.scene:
        return _reconstruct_scene(args, infer_cfg, extract_cfg, capture_cfg)
    if args.max_objects is not None:
        raise SdfnetError("--max-objects only applies with --scene")
    log = None if args.json else (lambda s: print(s))
    bar = None if args.json else _fit_bar()
    try:
        rep = reconstruct(args.run, args.cloud, args.out, args.viewpoint, infer_cfg, extract_cfg,
                          device=args.device, log=log, budget=args.budget, column_normals=args.column_normals,
                          progress=bar, camera=args.camera, capture_cfg=capture_cfg, pose=args.pose or "given", up=args.up,
                          floor=args.floor)
    finally:
        if bar is not None:
            bar.close()
    if args.json:
        _print_json(rep)
    else:
        print(f"wrote {rep['faces']} faces to {args.out} ({rep['iters_run']} iterations, "
              f"{rep['decoder_queries']} extraction queries)")
    return 0


def _reconstruct_scene(args, infer_cfg, extract_cfg, capture_cfg) -> int:
    """``reconstruct --scene``: ``objectmap.reconstruct_scene_file`` into the folder ``--out``."""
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
    doc = reconstruct_scene_file(args.run, args.cloud, args.out, infer_cfg, extract_cfg, capture_cfg, scene_cfg,
                                 args.camera, args.up, args.device, progress=bar)
    if args.json:
        _print_json(doc)
        return 0
    for w in doc["warnings"]:
        print(f"warning: {w}")
    for o in doc["objects"]:
        print(f"object {o['id']}: {o['family']:<8} {o['points']:>6} points  scale {o['scale']:.3g}  "
              f"loss {o['loss']:.2e}  {o['seconds']['total']:.1f} s  -> {Path(args.out) / o['mesh']}")
    ratio = doc["query_ratio"]
    print(f"wrote {len(doc['objects'])} objects to {Path(args.out) / OBJECTS_FILE} in {doc['seconds']['total']:.1f} s "
          f"({doc['queries']} extraction queries" +
          (f", {100 * ratio:.3g} % of a dense grid over the scene as fine as its finest object's)" if ratio else ")"))
    return 0


def cmd_evaluate(args) -> int:
    from sdfnet.eval.metrics import evaluate_files

    from sdfnet.config import EvalConfig

    cfg = config_from_args(EvalConfig, args)
    if args.scene:
        return _evaluate_scene(args, cfg)
    scores = evaluate_files(args.pred, args.gt, n=cfg.samples, seed=cfg.seed)
    if args.json:
        _print_json(scores)
    else:
        for k, v in scores.items():
            print(f"{k:<20} {v:.6g}")
    return 0


def _evaluate_scene(args, cfg) -> int:
    """``evaluate --scene PRED_DIR GT_SCENE.json``: ``objectmap.evaluate_scene``."""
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


FRAME_HELP = ("The dataset frame: right-handed, +y up, the floor at y = -0.75, every training shape "
              "inside the cube [-1, 1]^3, units = half the cube's side (what `sdfnet generate` builds).")


def build_parser() -> argparse.ArgumentParser:
    from sdfnet.config import (BenchConfig, CaptureConfig, DemoConfig, EncoderConfig, EvalConfig, ExtractConfig, GenerateConfig, ImportConfig,
                               InferConfig, ModelConfig, PRESETS, Recipe, SampleConfig, ScanConfig, SceneConfig,
                               TrainConfig)

    p = _Parser(prog="sdfnet", description="Reconstruct 3D shapes from partial point clouds with a learned SDF prior.")
    p.add_argument("--version", action="version", version=f"sdfnet {__version__}")
    sub = p.add_subparsers(dest="verb", required=True, parser_class=_Parser)

    s = sub.add_parser("families", help="list the procedural shape families and their parameters")
    s.set_defaults(func=cmd_families)

    s = sub.add_parser("generate", help="build a synthetic shape set (manifold3d CSG meshes + dataset.json)",
                       description=FRAME_HELP)
    s.add_argument("recipe", nargs="?", help="a recipe TOML (datasets/*.toml; one with scenes = N builds a scene set, scenes.json); or use --families/--count")
    s.add_argument("--out", required=True, help="output dataset directory")
    add_config_args(s, GenerateConfig)
    add_config_args(s, Recipe, skip=RECIPE_FILE_ONLY)
    s.set_defaults(func=cmd_generate)

    s = sub.add_parser("import", help="turn a folder of meshes (OBJ/PLY/STL/OFF/GLB) into a dataset like generate's",
                       description=FRAME_HELP)
    s.add_argument("dir", help="folder of mesh files, searched recursively (families from sub-folders or names)")
    s.add_argument("--out", required=True, help="output dataset directory (meshes/ + dataset.json)")
    add_config_args(s, ImportConfig)
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("sample", help="sample (point, sdf) pairs from a dataset directory or one mesh file")
    s.add_argument("target", help="a dataset directory, or a mesh file (PLY/OBJ/STL/OFF)")
    s.add_argument("--out", help="output .npz (for a single mesh)")
    s.add_argument("--seed", type=int, default=0, help="sampling seed for a single mesh (default: 0)")
    s.add_argument("--workers", type=_bounded_int(1, 1024), default=None,
                   help="processes for a dataset (default: the dataset sampler's choice)")
    s.add_argument("--shard", type=_shard, default=(0, 1), help="process shard I of N shapes, as I/N")
    add_config_args(s, SampleConfig)
    s.set_defaults(func=cmd_sample)

    s = sub.add_parser("train", help="train the auto-decoder on a sampled dataset")
    s.add_argument("dataset", nargs="+", help="sampled dataset directories (sdfnet generate or import, then sample); "
                                               "several are trained on together (e.g. families + your own meshes)")
    s.add_argument("--out", required=True, help="run directory (config.json, log.csv, checkpoints/)")
    s.add_argument("--config", help="TOML with [model] and [train] tables (flags override it)")
    s.add_argument("--preset", default=None,
                   help=f"model preset: {' | '.join(PRESETS)} (default: small; with --resume, the run's own)")
    s.add_argument("--resume", action="store_true",
                   help="continue from RUN/checkpoints/latest.pt with the run's recorded settings (flags "
                        "override training settings; another model is refused)")
    s.add_argument("--force", action="store_true", help="replace a trained run already in --out")
    s.add_argument("--no-encoder", action="store_true",
                   help="do not train the point encoder after the decoder (reconstruct then starts from the "
                        "best training codes; a run that already has an encoder keeps it: --init best ignores it)")
    add_config_args(s, TrainConfig)
    add_config_args(s, ModelConfig)
    add_config_args(s, EncoderConfig, group="EncoderConfig (after the decoder; --encoder-*)", prefix="encoder_")
    s.set_defaults(func=cmd_train)

    s = sub.add_parser("scan", help="virtual depth scan of a mesh from one viewpoint", description=FRAME_HELP)
    s.add_argument("mesh", help="mesh to scan (PLY/OBJ/STL/OFF), in its own frame, or a generated scene's scene.json")
    s.add_argument("--viewpoint", type=_vec3, default=None,
                   help="camera position X,Y,Z (negative values fine; a scene.json's own by default)")
    s.add_argument("--out", required=True,
                   help="output cloud (.ply/.xyz/.txt/.npy; the viewpoint goes to CLOUD.json) or depth capture "
                        "(.png: 16-bit depth x --depth-scale, with its Open3D camera file CAP.json)")
    add_config_args(s, ScanConfig)
    s.set_defaults(func=cmd_scan)

    s = sub.add_parser("reconstruct", help="fit a latent code to a cloud or depth capture and extract a mesh",
                       description=FRAME_HELP)
    s.add_argument("run", help="training run directory (or a checkpoint file)")
    s.add_argument("cloud", metavar="CLOUD_OR_CAPTURE",
                   help="point cloud in the dataset frame (.ply/.xyz/.txt/.npy/.npz) or depth capture (16-bit .png, "
                        "or float .npy with a camera file) whose camera's world is the dataset frame")
    s.add_argument("--camera", default=None, metavar="CAM.json",
                   help="Open3D camera file of a depth capture (default: CAP.json beside the image)")
    s.add_argument("--out", required=True, help="output mesh (.ply/.obj/.stl/.off/.glb)")
    s.add_argument("--viewpoint", type=_vec3, default=None, help="sensor position X,Y,Z (default: from CLOUD.json)")
    s.add_argument("--column-normals", action="store_true",
                   help="columns 4-6 of a .xyz/.txt/.npy cloud are normals (default: extra columns, e.g. "
                        "RGB, are ignored; PLY nx/ny/nz and an .npz 'normals' key are always read)")
    s.add_argument("--extract", choices=("dense", "sparse"), default=None, help="extraction grid (default: sparse)")
    s.add_argument("--pose", choices=("given", "auto"), default=None,
                   help="given (default): the cloud or capture is in the dataset frame; auto: in its own frame and "
                        "units, the object standing on a floor at any yaw, place and size: fit the pose with the code "
                        "and write the mesh in the input's frame (implied by a camera file without an extrinsic)")
    s.add_argument("--up", type=_direction, default=None,
                   help="with --pose auto: the floor's normal X,Y,Z in the input's frame (a cloud needs it; a capture "
                        "finds its floor near it, default its world +y, or the image's up without an extrinsic)")
    s.add_argument("--floor", type=float, default=None,
                   help="with --pose auto, a cloud: the floor's height along --up (default: its lowest point)")
    s.add_argument("--scene", action="store_true",
                   help="the capture holds several objects: find them all (the floor removed, what stands on a top "
                        "split off it) and fit each with its own pose and code; --out is a folder: scene.ply, "
                        "objects/<k>.ply, objects.json (transforms model -> capture, scales, families)")
    add_config_args(s, SceneConfig)
    s.add_argument("--device", default="auto", choices=("auto", "cpu", "cuda", "mps"), help="(default: auto)")
    s.add_argument("--json", action="store_true", help="print one JSON object with settings and per-stage seconds")
    s.add_argument("--protocol", choices=("ours", "deepsdf"), default="ours",
                   help="ours (default) or deepsdf: DeepSDF's 800 iterations x 8000 samples, lr 5e-3, dense 256^3")
    s.add_argument("--budget", type=float, default=None, metavar="SECONDS",
                   help="choose iterations and resolution to finish within this wall time")
    add_config_args(s, InferConfig, skip=("clamp",))
    add_config_args(s, ExtractConfig, skip=("method",))
    add_config_args(s, CaptureConfig, skip=("seed",))
    s.set_defaults(func=cmd_reconstruct)

    s = sub.add_parser("evaluate", help="Chamfer, F-score and normal consistency of a mesh against ground truth")
    s.add_argument("pred", help="predicted mesh (with --scene: a reconstruct --scene folder)")
    s.add_argument("gt", help="ground-truth mesh (with --scene: a generated scene's scene.json)")
    s.add_argument("--scene", action="store_true",
                   help="score a scene map: objects matched to the truth by centre, per-object metrics, objects "
                        "missed and invented, and the whole scene")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    add_config_args(s, EvalConfig)
    s.set_defaults(func=cmd_evaluate)

    s = sub.add_parser("view", help="view meshes and clouds in pyvista, or render them to PNG")
    s.add_argument("mesh", help="a mesh or cloud file, or a scene (a reconstruct --scene folder, a generated "
                                "scene.json): its objects in one panel, coloured apart")
    s.add_argument("clouds", nargs="*", metavar="MESH_OR_CLOUD",
                   help="more files: meshes go side by side (linked cameras), clouds are overlaid")
    s.add_argument("--compare", metavar="GT_MESH", help="colour each mesh by its distance to this ground truth")
    s.add_argument("--screenshot", help="render off-screen to this PNG instead of opening a window")
    s.set_defaults(func=cmd_view)

    s = sub.add_parser("demo", help="the whole pipeline on a tiny dataset (a few minutes on 2 cores)")
    s.add_argument("--out", default="demo_out", help="output directory (default: demo_out)")
    add_config_args(s, DemoConfig)
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("bench", help="speed against error: sweep, baselines, report.md, pareto.png, gallery.png")
    s.add_argument("--out", required=True, help="output directory")
    s.add_argument("--run", help="reuse this trained run instead of training one")
    add_config_args(s, BenchConfig)
    s.set_defaults(func=cmd_bench)

    s = sub.add_parser("plot", help="plot a run's loss curve to PNG (matplotlib)")
    s.add_argument("run", help="training run directory (reads RUN/log.csv)")
    s.add_argument("--out", help="PNG path (default: RUN/loss.png)")
    s.set_defaults(func=cmd_plot)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sdfnet`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(join_negative_values(sys.argv[1:] if argv is None else argv))
    try:
        status = args.func(args)
        sys.stdout.flush()  # a reader that went away shows here, in the handlers, not at exit
        return status
    except BrokenPipeError:  # output piped into `head` and the like: the reader has what it wanted
        # Python's documented recipe: point stdout at devnull so the exit's flush cannot fail again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except SdfnetError as e:
        print(f"sdfnet: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # missing files, read-only folders, a file where a folder should be, a full disk
        where = f"{e.filename}: " if e.filename else ""
        print(f"sdfnet: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except MemoryError:
        print("sdfnet: error: out of memory (lower the sizes: --resolution, --points, --batch ...)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sdfnet: interrupted", file=sys.stderr)
        return 130
