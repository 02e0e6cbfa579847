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
import sys
import textwrap
from pathlib import Path
from typing import Any, Sequence

from sdfnet import __version__
from sdfnet.errors import SdfnetError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints usage too by default)
        self.exit(2, f"sdfnet: error: {message}\n")


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass (read from its source)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body
    docs = {}
    for a, b in zip(body, body[1:]):
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant):
            docs[a.target.id] = " ".join(str(b.value.value).split())
    return docs


def _tuple_of(kind):
    def parse(s: str):
        try:
            return tuple(kind(x) for x in s.split(",") if x.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {kind.__name__}s, got '{s}'") from None
    return parse


def add_config_args(parser: argparse.ArgumentParser, cls, skip: Sequence[str] = (), group: str | None = None) -> None:
    """Add ``--field-name`` for every field of dataclass ``cls`` (default None = keep the dataclass default)."""
    g = parser.add_argument_group(group or cls.__name__)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        flag = "--" + f.name.replace("_", "-")
        helptext = f"{docs.get(f.name, '')} (default: {default})".replace("%", "%%")
        if isinstance(default, bool):
            g.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=None, help=helptext)
        elif isinstance(default, tuple):
            kind = type(default[0]) if default else int
            g.add_argument(flag, dest=f.name, type=_tuple_of(kind), default=None, metavar="A,B,..", help=helptext)
        elif dataclasses.is_dataclass(default):
            continue
        else:
            g.add_argument(flag, dest=f.name, type=type(default), default=None, help=helptext)


def config_from_args(cls, args: argparse.Namespace, base=None):
    """``base`` (or the defaults) with every flag the user gave applied."""
    base = base if base is not None else cls()
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls)
             if getattr(args, f.name, None) is not None}
    return dataclasses.replace(base, **given)


def _vec3(s: str):
    try:
        v = [float(x) for x in s.split(",")]
    except ValueError:
        v = []
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"expected X,Y,Z, got '{s}'")
    return v


def _shard(s: str):
    try:
        i, n = (int(x) for x in s.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N, got '{s}'") from None
    return i, n


def _bar(desc: str):
    from tqdm import tqdm

    bar = None

    def update(k, n, name):
        nonlocal bar
        if bar is None:
            bar = tqdm(total=n, desc=desc, unit="shape", dynamic_ncols=True)
        bar.set_postfix_str(name)
        bar.update(1)
        if k == n:
            bar.close()
    return update


def _print_json(obj: Any) -> None:
    from sdfnet.files import _json_default

    print(json.dumps(obj, default=_json_default))


# --- verbs -------------------------------------------------------------------------------------

def cmd_families(args) -> int:
    from sdfnet.shapes import FAMILIES, Choice

    for fam in FAMILIES.values():
        print(f"{fam.name}: {fam.doc}")
        for name, spec in fam.params.items():
            kind = "choice" if isinstance(spec, Choice) else "range"
            print(f"    {name:<18} {kind:<6} {spec.describe()}")
    return 0


def cmd_generate(args) -> int:
    from sdfnet.data import Recipe, generate_dataset, load_recipe

    if args.recipe:
        recipe = load_recipe(args.recipe)
        if args.seed is not None:
            recipe = dataclasses.replace(recipe, seed=args.seed)
    else:
        if not args.families:
            raise SdfnetError("give a recipe file or --families (e.g. --families chair,table,mug --count 10)")
        from sdfnet.shapes import family

        names = [n.strip() for n in args.families.split(",") if n.strip()]
        for n in names:
            family(n)
        if args.count < 1:
            raise SdfnetError(f"--count must be at least 1, got {args.count}")
        recipe = Recipe(families={n: args.count for n in names}, seed=args.seed or 0,
                        test_fraction=args.test_fraction, segments=args.segments)
    m = generate_dataset(recipe, args.out, progress=_bar("generate"))
    print(f"wrote {len(m['shapes'])} meshes and {Path(args.out) / 'dataset.json'}")
    return 0


def cmd_sample(args) -> int:
    from sdfnet.config import SampleConfig, config_from_dict

    target = Path(args.target)
    if target.is_dir():
        from sdfnet.data import read_manifest, sample_dataset

        base = config_from_dict(SampleConfig, read_manifest(target).get("recipe", {}).get("sampling", {}))
        cfg = config_from_args(SampleConfig, args, base)
        sample_dataset(target, cfg, workers=args.workers, shard=args.shard, progress=_bar("sample"))
        print(f"sampled {target}: {cfg.points} points per shape into {target / 'samples'}")
        return 0
    if not args.out:
        raise SdfnetError(f"{target}: sampling one mesh needs --out FILE.npz")
    from sdfnet.sampling import sample_file

    s = sample_file(target, args.out, config_from_args(SampleConfig, args), seed=args.seed)
    r = s["report"]
    if not r.clean:
        print(f"warning: {target}: cleaned before sampling ({r})", file=sys.stderr)
    print(f"wrote {len(s['sdf'])} samples ({s['sign']} sign) to {args.out}")
    return 0


def _load_train_toml(path: str) -> dict:
    import tomllib

    p = Path(path)
    if not p.is_file():
        raise SdfnetError(f"{p}: no such file")
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SdfnetError(f"{p}: not valid TOML ({e})") from None


def cmd_train(args) -> int:
    from sdfnet.data import load_samples
    from sdfnet.config import ModelConfig, TrainConfig, config_from_dict
    from sdfnet.model import PRESETS
    from sdfnet.train import train

    if args.preset not in PRESETS:
        raise SdfnetError(f"unknown preset '{args.preset}' (known: {', '.join(PRESETS)})")
    model_cfg, train_cfg = PRESETS[args.preset], TrainConfig()
    if args.config:
        raw = _load_train_toml(args.config)
        model_cfg = config_from_dict(ModelConfig, {**dataclasses.asdict(model_cfg), **raw.get("model", {})})
        train_cfg = config_from_dict(TrainConfig, {**dataclasses.asdict(train_cfg), **raw.get("train", {})})
    model_cfg = config_from_args(ModelConfig, args, model_cfg)
    train_cfg = config_from_args(TrainConfig, args, train_cfg)
    samples = load_samples(args.dataset, "train")
    r = train(samples, args.out, model_cfg, train_cfg, resume=args.resume,
              extra={"dataset": str(Path(args.dataset).resolve()), "preset": args.preset})
    if r.get("rank", 0) == 0:
        print(f"trained {r['epochs']} epochs, final loss {r['final_loss']:.5f}, {r['seconds']:.1f} s -> {r['checkpoint']}")
    return 0


def cmd_scan(args) -> int:
    from sdfnet.config import ScanConfig
    from sdfnet.scan import scan_file

    pts = scan_file(args.mesh, args.viewpoint, args.out, config_from_args(ScanConfig, args))
    print(f"wrote {len(pts)} points seen from {args.viewpoint} to {args.out}")
    return 0


def cmd_reconstruct(args) -> int:
    from sdfnet.config import ExtractConfig, InferConfig
    from sdfnet.pipeline import reconstruct

    from sdfnet.pipeline import deepsdf_protocol

    if args.protocol == "deepsdf":
        infer_base, extract_base = deepsdf_protocol()
    else:
        infer_base, extract_base = InferConfig(), ExtractConfig()
    infer_cfg = config_from_args(InferConfig, args, infer_base)
    extract_cfg = config_from_args(ExtractConfig, args, extract_base)
    if args.extract:
        extract_cfg = dataclasses.replace(extract_cfg, method=args.extract)
    log = None if args.json else (lambda s: print(s))
    rep = reconstruct(args.run, args.cloud, args.out, args.viewpoint, infer_cfg, extract_cfg,
                      device=args.device, log=log, budget=args.budget)
    if args.json:
        _print_json(rep)
    else:
        print(f"wrote {rep['faces']} faces to {args.out} ({rep['iters_run']} iterations, "
              f"{rep['decoder_queries']} extraction queries)")
    return 0


def cmd_evaluate(args) -> int:
    from sdfnet.metrics import evaluate_files

    scores = evaluate_files(args.pred, args.gt, n=args.samples, seed=args.seed)
    if args.json:
        _print_json(scores)
    else:
        for k, v in scores.items():
            print(f"{k:<20} {v:.6g}")
    return 0


def cmd_view(args) -> int:
    from sdfnet.viz import view_files

    view_files([args.mesh, *args.clouds], compare=args.compare, screenshot=args.screenshot)
    if args.screenshot:
        print(f"wrote {args.screenshot}")
    return 0


def cmd_demo(args) -> int:
    from sdfnet.config import DemoConfig
    from sdfnet.pipeline import demo

    demo(args.out, config_from_args(DemoConfig, args))
    return 0


def cmd_bench(args) -> int:
    from sdfnet.bench import bench
    from sdfnet.config import BenchConfig

    cfg = config_from_args(BenchConfig, args)
    bench(args.out, cfg, run=args.run)
    return 0


def cmd_plot(args) -> int:
    import csv

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sdfnet.files import atomic_path

    log = Path(args.run) / "log.csv"
    if not log.is_file():
        raise SdfnetError(f"{log}: no such file (is {args.run} a training run?)")
    rows = list(csv.DictReader(log.open()))
    if not rows:
        raise SdfnetError(f"{log}: no epochs logged yet")
    out = Path(args.out or Path(args.run) / "loss.png")
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot([int(r["epoch"]) for r in rows], [float(r["loss"]) for r in rows])
    ax.set(xlabel="epoch", ylabel="clamped L1 loss", yscale="log", title=str(args.run))
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from sdfnet.config import (BenchConfig, DemoConfig, ExtractConfig, InferConfig, ModelConfig,
                               SampleConfig, ScanConfig, TrainConfig)

    p = _Parser(prog="sdfnet", description="Reconstruct 3D shapes from partial point clouds with a learned SDF prior.")
    p.add_argument("--version", action="version", version=f"sdfnet {__version__}")
    sub = p.add_subparsers(dest="verb", required=True, parser_class=_Parser)

    s = sub.add_parser("families", help="list the procedural shape families and their parameters")
    s.set_defaults(func=cmd_families)

    s = sub.add_parser("generate", help="build a synthetic shape set (manifold3d CSG meshes + dataset.json)")
    s.add_argument("recipe", nargs="?", help="a recipe TOML (datasets/*.toml); or use --families/--count")
    s.add_argument("--families", help="comma-separated family names")
    s.add_argument("--count", type=int, default=10, help="shapes per family (default: 10)")
    s.add_argument("--seed", type=int, default=None, help="dataset seed (default: the recipe's, or 0)")
    s.add_argument("--test-fraction", type=float, default=0.2, help="held-out fraction per family (default: 0.2)")
    s.add_argument("--segments", type=int, default=48, help="circular segments of round parts (default: 48)")
    s.add_argument("--out", required=True, help="output dataset directory")
    s.set_defaults(func=cmd_generate)

    s = sub.add_parser("sample", help="sample (point, sdf) pairs from a dataset directory or one mesh file")
    s.add_argument("target", help="a dataset directory, or a mesh file (PLY/OBJ/STL/OFF)")
    s.add_argument("--out", help="output .npz (for a single mesh)")
    s.add_argument("--seed", type=int, default=0, help="sampling seed for a single mesh (default: 0)")
    s.add_argument("--workers", type=int, default=None, help="processes for a dataset (default: all cores)")
    s.add_argument("--shard", type=_shard, default=(0, 1), help="process shard I of N shapes, as I/N")
    add_config_args(s, SampleConfig)
    s.set_defaults(func=cmd_sample)

    s = sub.add_parser("train", help="train the auto-decoder on a sampled dataset")
    s.add_argument("dataset", help="a sampled dataset directory")
    s.add_argument("--out", required=True, help="run directory (config.json, log.csv, checkpoints/)")
    s.add_argument("--config", help="TOML with [model] and [train] tables (flags override it)")
    s.add_argument("--preset", default="small", help="model preset: small | wide | deepsdf (default: small)")
    s.add_argument("--resume", action="store_true", help="continue from RUN_DIR/checkpoints/latest.pt")
    add_config_args(s, TrainConfig)
    add_config_args(s, ModelConfig)
    s.set_defaults(func=cmd_train)

    s = sub.add_parser("scan", help="virtual depth scan of a mesh from one viewpoint")
    s.add_argument("mesh")
    s.add_argument("--viewpoint", type=_vec3, required=True, help="camera position X,Y,Z")
    s.add_argument("--out", required=True, help="output cloud (.ply/.xyz/.npy); viewpoint goes to CLOUD.json")
    add_config_args(s, ScanConfig)
    s.set_defaults(func=cmd_scan)

    s = sub.add_parser("reconstruct", help="fit a latent code to a cloud and extract a mesh")
    s.add_argument("run", help="training run directory (or a checkpoint file)")
    s.add_argument("cloud", help="point cloud in the dataset frame (.ply/.xyz/.npy/.npz)")
    s.add_argument("--out", required=True, help="output mesh (.ply/.obj/.stl/.off)")
    s.add_argument("--viewpoint", type=_vec3, default=None, help="sensor position X,Y,Z (default: from CLOUD.json)")
    s.add_argument("--extract", choices=("dense", "sparse"), default=None, help="extraction grid (default: sparse)")
    s.add_argument("--device", default="auto", help="auto | cpu | cuda | mps")
    s.add_argument("--json", action="store_true", help="print one JSON object with settings and per-stage seconds")
    s.add_argument("--protocol", choices=("ours", "deepsdf"), default="ours",
                   help="ours (default) or deepsdf: 800 iterations x 8000 samples, lr 5e-3, dense 256^3")
    s.add_argument("--budget", type=float, default=None, metavar="SECONDS",
                   help="choose iterations and resolution to finish within this wall time")
    add_config_args(s, InferConfig, skip=("clamp",))
    add_config_args(s, ExtractConfig, skip=("method",))
    s.set_defaults(func=cmd_reconstruct)

    s = sub.add_parser("evaluate", help="Chamfer, F-score and normal consistency of a mesh against ground truth")
    s.add_argument("pred")
    s.add_argument("gt")
    s.add_argument("--samples", type=int, default=30_000, help="surface samples per mesh (default: 30000)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_evaluate)

    s = sub.add_parser("view", help="view meshes and clouds in pyvista, or render them to PNG")
    s.add_argument("mesh")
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
    s.add_argument("run")
    s.add_argument("--out", help="PNG path (default: RUN/loss.png)")
    s.set_defaults(func=cmd_plot)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sdfnet`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except SdfnetError as e:
        print(f"sdfnet: error: {e}", file=sys.stderr)
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError, NotADirectoryError) as e:
        print(f"sdfnet: error: {e.filename or ''}: {e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("sdfnet: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
