"""Scenes: the object-level map of one depth capture per scene, against the truth and against the
same objects captured alone (issue 15's targets; ``sdfnet bench --scenes N`` runs the same section).

    python -m tools.bench.scene RUN_DIR [--recipe datasets/scenes.toml] [--scenes 20] [--seed S]
                                [--single 2] [--out tools/results/scene/latest] [--gallery 0] [--device auto]

Per scene of the recipe (``sdfnet generate``'s scenes; ``--seed`` draws others than the recipe's
own, on which the segmentation's constants were tuned): one 640x480 depth capture from the scene's
own viewpoint, floor in view, extrinsic into the scene's frame; ``pipelines.scene.reconstruct_scene``
with the defaults, then ``pipelines.scene.evaluate_scene`` (``sdfnet.bench.sweep.scene_section``). An object
counts as visible with its number of capture pixels within 5 mm of its mesh. Compared: recall of
the objects with >= 200 visible pixels, invented objects, per-object F@1 % against the same
object captured alone from the same viewpoint and reconstructed with ``--pose auto`` (``--single``
objects per scene, largest first: the pose issue's single-object result, side by side), time per
scene against (1 + 1.2 K) single-object reconstructions, and extraction queries against a dense
grid over the scene as fine as its finest object's. Writes OUT.md (the provenance line under its
title), OUT.csv, OUT.json and OUT_gallery.png (scene ``--gallery``: capture, map coloured by
object, truth).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

from sdfnet.bench.report import scene_markdown, write_scene_results
from sdfnet.bench.sweep import scene_section
from sdfnet.data.scenes import load_scene_recipe
from sdfnet.prior.model import TrainedModel
from tools.bench.provenance import header, titled


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.scene", description=__doc__.split("\n")[0])
    ap.add_argument("run")
    ap.add_argument("--recipe", default="datasets/scenes.toml")
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=None, help="the recipe's seed instead of its own")
    ap.add_argument("--single", type=int, default=2, help="objects per scene also reconstructed alone (largest first)")
    ap.add_argument("--out", default="tools/results/scene/latest", help="writes OUT.md, OUT.csv, OUT.json (+ OUT_gallery.png)")
    ap.add_argument("--gallery", type=int, default=0, help="scene index drawn to OUT_gallery.png (-1: none)")
    ap.add_argument("--device", default="auto")
    args = ap.parse_args(argv)
    recipe = dataclasses.replace(load_scene_recipe(args.recipe), scenes=args.scenes)
    if args.seed is not None:
        recipe = dataclasses.replace(recipe, seed=args.seed)
    model = TrainedModel.load(args.run, args.device)
    command = (f"python -m tools.bench.scene {args.run} --recipe {args.recipe} --scenes {args.scenes}"
               + (f" --seed {args.seed}" if args.seed is not None else "") + f" --single {args.single}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        scenes = scene_section(model, recipe, args.single, Path(tmp))
        write_scene_results(out, scenes, command, args.gallery if args.gallery >= 0 else None,
                            provenance={"recipe": dataclasses.asdict(recipe), "run": args.run})
    line = header()
    md = out.with_suffix(".md")  # sdfnet's writer knows no provenance line: put it under the title
    md.write_text(titled(md.read_text(), line))
    print(titled(scene_markdown(scenes, command), line))
    return 0


if __name__ == "__main__":
    sys.exit(main())
