"""Scenes: the object-level map of one depth capture per scene, against the truth and against the
same objects captured alone (issue 15's targets; ``sdfnet bench --scenes N`` runs the same section).

    python tools/bench_scene.py RUN_DIR [--recipe datasets/scenes.toml] [--scenes 20] [--seed S]
                                [--single 2] [--out tools/results/bench_scene] [--gallery 0] [--device auto]

Per scene of the recipe (``sdfnet generate``'s scenes; ``--seed`` draws others than the recipe's
own, on which the segmentation's constants were tuned): one 640x480 depth capture from the scene's
own viewpoint, floor in view, extrinsic into the scene's frame; ``objectmap.reconstruct_scene``
with the defaults, then ``objectmap.evaluate_scene`` (``sdfnet.bench.bench_scene``). An object
counts as visible with its number of capture pixels within 5 mm of its mesh. Compared: recall of
the objects with >= 200 visible pixels, invented objects, per-object F@1 % against the same
object captured alone from the same viewpoint and reconstructed with ``--pose auto`` (``--single``
objects per scene, largest first: the pose issue's single-object result, side by side), time per
scene against (1 + 1.2 K) single-object reconstructions, and extraction queries against a dense
grid over the scene as fine as its finest object's. Writes OUT.md, OUT.csv and OUT_gallery.png
(scene ``--gallery``: capture, map coloured by object, truth).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sdfnet.bench import scene_section  # noqa: E402
from sdfnet.model import TrainedModel  # noqa: E402
from sdfnet.report import scene_markdown, write_scene_results  # noqa: E402
from sdfnet.scenes import load_scene_recipe  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run")
    ap.add_argument("--recipe", default="datasets/scenes.toml")
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=None, help="the recipe's seed instead of its own")
    ap.add_argument("--single", type=int, default=2, help="objects per scene also reconstructed alone (largest first)")
    ap.add_argument("--out", default="tools/results/bench_scene")
    ap.add_argument("--gallery", type=int, default=0, help="scene index drawn to OUT_gallery.png (-1: none)")
    ap.add_argument("--device", default="auto")
    args = ap.parse_args()
    recipe = dataclasses.replace(load_scene_recipe(args.recipe), scenes=args.scenes)
    if args.seed is not None:
        recipe = dataclasses.replace(recipe, seed=args.seed)
    model = TrainedModel.load(args.run, args.device)
    command = (f"python tools/bench_scene.py {args.run} --recipe {args.recipe} --scenes {args.scenes}"
               + (f" --seed {args.seed}" if args.seed is not None else "") + f" --single {args.single}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        scenes = scene_section(model, recipe, args.single, Path(tmp))
        write_scene_results(Path(args.out), scenes, command, args.gallery if args.gallery >= 0 else None,
                            provenance={"recipe": dataclasses.asdict(recipe), "run": args.run})
    print(scene_markdown(scenes, command))


if __name__ == "__main__":
    main()
