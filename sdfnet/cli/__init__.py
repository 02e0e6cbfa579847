"""The ``sdfnet`` command: thin verbs over documented functions, flags generated from the
stages' config dataclasses (their defaults are the only defaults).

Heavy libraries are imported inside the verbs so ``sdfnet --help`` is instant.
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Sequence

from sdfnet import __version__
from sdfnet.cli.flags import Parser, add_config_args, bounded_int, direction, join_negative_values, shard, vec3
from sdfnet.cli.verbs import (
    RECIPE_FILE_ONLY,
    cmd_bench,
    cmd_demo,
    cmd_evaluate,
    cmd_families,
    cmd_generate,
    cmd_import,
    cmd_models,
    cmd_plot,
    cmd_reconstruct,
    cmd_sample,
    cmd_scan,
    cmd_train,
    cmd_view,
)
from sdfnet.errors import SdfnetError


FRAME_HELP = ("The canonical frame: right-handed, +y up, the floor at y = -0.75, each shape centred and 1 tall "
              "(its footprint inside [-0.92, 0.92] where wider): proportions only. Each shape's real size is data "
              "(metres_per_unit in dataset.json); generate also writes it in metres, on the floor y = 0, to metric/.")


def _add_data_verbs(sub) -> None:
    """families, generate, import, sample: the shape sets and their samples."""
    from sdfnet.config import GenerateConfig, ImportConfig, Recipe, SampleConfig

    s = sub.add_parser("families", help="list the procedural shape families and their parameters")
    s.set_defaults(func=cmd_families)

    s = sub.add_parser("models", help="list the priors shipped with sdfnet (reconstruct uses one when no run is "
                                      "given), each checked against its model card")
    s.add_argument("--json", action="store_true", help="print the cards as one JSON list")
    s.set_defaults(func=cmd_models)

    s = sub.add_parser("generate", help="build a synthetic shape set (manifold3d CSG meshes + dataset.json)",
                       description=FRAME_HELP)
    s.add_argument("recipe", nargs="?", help="a recipe TOML (datasets/*.toml; one with scenes = N builds a scene set, scenes.json); or use --families/--count")
    s.add_argument("--out", required=True, help="output dataset directory")
    s.add_argument("--force", action="store_true",
                   help="replace another dataset already in --out (its meshes and samples are deleted); the same "
                        "recipe again needs no --force")
    add_config_args(s, GenerateConfig)
    add_config_args(s, Recipe, skip=RECIPE_FILE_ONLY)
    s.set_defaults(func=cmd_generate)

    s = sub.add_parser("import", help="turn a folder of meshes (OBJ/PLY/STL/OFF/GLB) into a dataset like generate's",
                       description=FRAME_HELP)
    s.add_argument("dir", help="folder of mesh files, searched recursively (families from sub-folders or names)")
    s.add_argument("--out", required=True, help="output dataset directory (meshes/ + dataset.json)")
    s.add_argument("--force", action="store_true",
                   help="replace another dataset already in --out (its meshes and samples are deleted); the same "
                        "folder and settings again need no --force")
    add_config_args(s, ImportConfig)
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("sample", help="sample (point, sdf) pairs from a dataset directory or one mesh file")
    s.add_argument("target", help="a dataset directory, or a mesh file (PLY/OBJ/STL/OFF)")
    s.add_argument("--out", help="output .npz (for a single mesh)")
    s.add_argument("--seed", type=int, default=0, help="sampling seed for a single mesh (default: 0)")
    s.add_argument("--workers", type=bounded_int(1, 1024), default=None,
                   help="processes for a dataset (default: the dataset sampler's choice)")
    s.add_argument("--shard", type=shard, default=(0, 1), help="process shard I of N shapes, as I/N")
    add_config_args(s, SampleConfig)
    s.set_defaults(func=cmd_sample)


def _add_train_verb(sub) -> None:
    """train: the prior."""
    from sdfnet.config import EncoderConfig, ModelConfig, PRESETS, TrainConfig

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


def _add_observe_verbs(sub) -> None:
    """scan and reconstruct: an observation, and a mesh from it."""
    from sdfnet.config import CaptureConfig, ExtractConfig, InferConfig, ScanConfig, SceneConfig

    s = sub.add_parser("scan", help="virtual depth scan of a mesh from one viewpoint", description=FRAME_HELP)
    s.add_argument("mesh", help="mesh to scan (PLY/OBJ/STL/OFF), in its own frame, or a generated scene's scene.json")
    s.add_argument("--viewpoint", type=vec3, default=None,
                   help="camera position X,Y,Z (negative values fine; a scene.json's own by default)")
    s.add_argument("--out", required=True,
                   help="output cloud (.ply/.xyz/.txt/.npy; the viewpoint goes to CLOUD.json) or depth capture "
                        "(.png: 16-bit depth x --depth-scale, with its Open3D camera file CAP.json)")
    add_config_args(s, ScanConfig)
    s.set_defaults(func=cmd_scan)

    s = sub.add_parser("reconstruct", help="fit a latent code to a cloud or depth capture and extract a mesh",
                       description=FRAME_HELP)
    s.add_argument("run", nargs="?", default=None, metavar="RUN",
                   help="training run directory (or a checkpoint file); default: the shipped prior --model")
    s.add_argument("cloud", metavar="CLOUD_OR_CAPTURE",
                   help="point cloud in the dataset frame (.ply/.xyz/.txt/.npy/.npz) or depth capture (16-bit .png, "
                        "or float .npy with a camera file) whose camera's world is the dataset frame")
    s.add_argument("--camera", default=None, metavar="CAM.json",
                   help="Open3D camera file of a depth capture (default: CAP.json beside the image)")
    s.add_argument("--out", required=True, help="output mesh (.ply/.obj/.stl/.off/.glb)")
    s.add_argument("--model", default=None, metavar="NAME",
                   help="a prior shipped with sdfnet (sdfnet models), used when no RUN is given (default: standard); "
                        "a RUN given as well wins")
    s.add_argument("--viewpoint", type=vec3, default=None, help="sensor position X,Y,Z (default: from CLOUD.json)")
    s.add_argument("--column-normals", action="store_true",
                   help="columns 4-6 of a .xyz/.txt/.npy cloud are normals (default: extra columns, e.g. "
                        "RGB, are ignored; PLY nx/ny/nz and an .npz 'normals' key are always read)")
    s.add_argument("--extract", choices=("dense", "sparse"), default=None, help="extraction grid (default: sparse)")
    s.add_argument("--pose", choices=("auto", "given"), default=None,
                   help="auto (default): the cloud or capture is in a frame of its own, in metres (--units), the "
                        "object standing on a floor at any yaw, place and size: fit the pose with the code and write "
                        "the mesh in the input's frame; given: the input lies in the model's canonical frame "
                        "(centred, on its floor, 1 tall: what sdfnet generate writes to meshes/)")
    s.add_argument("--up", type=direction, default=None,
                   help="with --pose auto: the floor's normal X,Y,Z in the input's frame (a cloud: default +y; a "
                        "capture finds its floor near it, default its world +y, or the image's up without an extrinsic)")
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


def _add_result_verbs(sub) -> None:
    """evaluate, view, demo, bench, plot: scores, pictures and the benchmark."""
    from sdfnet.config import BenchConfig, DemoConfig, EvalConfig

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


def build_parser() -> argparse.ArgumentParser:
    """The ``sdfnet`` parser: one sub-command a verb, its flags generated from the configs."""
    p = Parser(prog="sdfnet", description="Reconstruct 3D shapes from partial point clouds with a learned SDF prior.")
    p.add_argument("--version", action="version", version=f"sdfnet {__version__}")
    sub = p.add_subparsers(dest="verb", required=True, parser_class=Parser)

    _add_data_verbs(sub)
    _add_train_verb(sub)
    _add_observe_verbs(sub)
    _add_result_verbs(sub)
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
