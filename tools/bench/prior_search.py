"""The search for the prior: training hours on this machine against held-out and real-object accuracy.

    python -m tools.bench.prior_search DATA --runs RUNS --minutes 12 --out tools/results/prior_search/latest
    python -m tools.bench.prior_search DATA --runs RUNS --candidates standard,curriculum --x5 DATA5 ...
    python -m tools.bench.prior_search DATA --runs RUNS --baseline tools/baselines/standard-canonical-3000
    python -m tools.bench.prior_search DATA --runs RUNS --candidates curriculum --seed 1   # a second training seed

DATA is the sampled ``datasets/standard.toml`` set (``--x5``: the sampled ``standard_x5.toml`` set,
``--primitives``: the sampled ``standard_primitives.toml`` set, for the candidates that train on them;
all hold the same held-out shapes). Each candidate (``CANDIDATES``)
is one lever of the field on the cost of a prior, as ``sdfnet train`` flags; it is trained into
``RUNS/<name>-<minutes>min`` for the epochs that fit ``--minutes`` of training on this machine (its
seconds per epoch measured first by a short probe training), unless that folder already holds a
run trained that far (``sdfnet train --resume`` continues a cut one: the bench goes on across
sessions). Each run, and each ``--baseline`` run, is then scored by two benches as subprocesses
(their reports kept in ``RUN/scores/``, a baseline's in ``RUNS/baseline-<name>/``):

- **held out**: ``tools.bench.pose --methods given-depth`` on the held-out shapes (canonical depth
  captures, the pose given: the prior alone is compared): median F@1 % (longest edge) and the
  worst family's median;
- **real**: ``tools.bench.real`` on 17 real objects never trained on, ``ours depth`` (each placed at
  its family's size: cheap, for every candidate) or with ``--real-user`` ``user depth`` (the user
  path: about 20 min a run).

Every run is scored from its best training codes (``--set init=best``; candidates train with
``--no-encoder``), so a baseline's encoder does not count for it. Cost is the training's hours on
this machine: ``quiet hours`` = epochs x the fastest tenth of its epochs' seconds (what it takes
with nothing beside it; ``wall hours``, the log's sum, is beside it). Writes OUT.md (the table, the
Pareto front on held-out accuracy per hour, the commands), OUT.csv and OUT_pareto.png.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import shlex
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from sdfnet.errors import SdfnetError
from sdfnet.io import read_json
from tools.bench.provenance import ROOT, header


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One way to spend training compute: ``flags`` for ``sdfnet train``, on ``data`` ("standard":
    DATA; else the dataset of ``OTHER_DATA``'s flag). ``same_cost_as``: a candidate whose epochs cost the same (same model,
    data and batch): it trains for that one's epochs, not its own probe's (two probes of one step
    cost on one day read 2.57 s and 1.99 s an epoch)."""
    name: str
    lever: str
    flags: tuple[str, ...] = ()
    data: str = "standard"
    same_cost_as: str = ""


CANDIDATES = (
    Candidate("standard", "today's settings: the shipped prior's recipe"),
    Candidate("curriculum", "Curriculum DeepSDF's shrinking tolerance and hard-sample weights (--curriculum)",
              ("--curriculum",), same_cost_as="standard"),
    Candidate("fourier6-half-samples", "MetaSDF's lever: 6 Fourier bands (2 today), half the samples per shape "
              "per step", ("--fourier", "6", "--samples-per-scene", "256")),
    Candidate("curriculum-fourier6", "the two leads together: --curriculum with 6 Fourier bands and half the "
              "samples", ("--curriculum", "--fourier", "6", "--samples-per-scene", "256"),
              same_cost_as="fourier6-half-samples"),
    Candidate("wide", "--preset wide: 512 wide (256 today), about 3x the time per epoch", ("--preset", "wide")),
    Candidate("x5-shapes", "5x the shapes (datasets/standard_x5.toml), so 1/5 of the epochs", data="x5"),
    Candidate("x5-curriculum-fourier6", "5x the shapes with the step's two leads (--curriculum, 6 Fourier bands, "
              "half the samples): the data lever on the cheaper step", ("--curriculum", "--fourier", "6",
              "--samples-per-scene", "256"), data="x5"),
    Candidate("primitives", "wider procedural geometry: standard.toml and 60 shapes of random primitives with "
              "boolean cuts, thin bars and height fields (datasets/standard_primitives.toml; LRM-Zero's Zeroverse)",
              data="primitives"),
    Candidate("hybrid", "global + local codes (DeepLS, LIG): a 4^3 grid of 8-D local codes beside the 64-D "
              "global one (--preset hybrid)", ("--preset", "hybrid")),
)
BY_NAME = {c.name: c for c in CANDIDATES}

OTHER_DATA = {"x5": ("--x5", "standard_x5.toml"), "primitives": ("--primitives", "standard_primitives.toml")}
"""A candidate's ``data`` other than DATA: the flag that gives it and the recipe it is sampled from."""

PROBE_EPOCHS = 6
"""Epochs of the probe training that times a candidate's epoch (the first pays the start-up)."""

QUIET_SHARE = 0.1
"""The quiet epoch time is the fastest tenth of a run's epochs: a run that shared the machine for
part of its time (the baseline: 2.49 wall hours, 1.55 quiet) is charged what it costs alone."""

HELDOUT_SHAPES = 48
"""``tools.bench.pose --shapes``: 48 asks for all 46 held-out shapes of ``standard.toml``."""


def sdfnet_cmd() -> list[str]:
    return [sys.executable, "-m", "sdfnet"]


def split_hashes(data: Path, split: str) -> set[str]:
    """The mesh SHA-256 of every ``split`` ("train" or "test") shape of a generated dataset."""
    return {s["mesh_sha256"] for s in read_json(data / "dataset.json")["shapes"] if s.get("split") == split}


def check_unseen(train_data: Path, heldout: Path, what: str) -> None:
    """Refuse to score ``what`` on held-out shapes it trained on (the same mesh in its training split:
    ``standard_x5.toml`` holds ``standard.toml``'s shapes and splits them otherwise)."""
    seen = split_hashes(train_data, "train") & split_hashes(heldout, "test")
    if seen:
        raise SdfnetError(f"{what} trains on {len(seen)} of {heldout}'s held-out shapes: score it on a set "
                          f"none of its shapes are in (--heldout)")


def epoch_seconds(log_csv: Path) -> list[float]:
    """The seconds of every epoch in a run's ``log.csv``."""
    with log_csv.open() as f:
        return [float(r["seconds"]) for r in csv.DictReader(f)]


def quiet_epoch_seconds(seconds: list[float]) -> float:
    """The median of the fastest ``QUIET_SHARE`` of ``seconds`` (at least one)."""
    fast = sorted(seconds)[:max(1, round(QUIET_SHARE * len(seconds)))]
    return statistics.median(fast)


def run_cmd(cmd: list[str], log) -> None:
    """``cmd`` from the repository root, its output to ``log``; SdfnetError naming it on failure."""
    log(f"$ {shlex.join(cmd)}")
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        raise SdfnetError(f"{shlex.join(cmd[:4])} ... failed (exit {done.returncode}): {' | '.join(tail)}")


def probe_epoch_seconds(candidate: Candidate, data: Path, log) -> float:
    """Seconds of one epoch of ``candidate`` on ``data``: the fastest of a ``PROBE_EPOCHS`` training's
    epochs after the first."""
    with tempfile.TemporaryDirectory() as tmp:
        run_cmd([*sdfnet_cmd(), "train", str(data), "--out", tmp, "--no-encoder", "--epochs", str(PROBE_EPOCHS),
                 "--checkpoint-every", str(PROBE_EPOCHS), *candidate.flags], log)
        return min(epoch_seconds(Path(tmp) / "log.csv")[1:])


def trained_epochs(run: Path) -> int:
    log_csv = run / "log.csv"
    return len(epoch_seconds(log_csv)) if (run / "checkpoints" / "latest.pt").is_file() and log_csv.is_file() else 0


def train_candidate(candidate: Candidate, data: Path, run: Path, minutes: float, log, seed: int = 0) -> int:
    """Train ``candidate`` into ``run`` (at training ``seed``) for the epochs that fit ``minutes``
    (``run/budget.txt`` keeps the number, so a cut run continues to the same end; another seed
    takes seed 0's, and ``same_cost_as`` that one's, from beside ``run``, where budgeted); the epochs."""
    budget = run / "budget.txt"
    seed0 = run.parent / run.name.removesuffix(f"-seed{seed}") if seed else run
    twin = run.parent / seed0.name.replace(candidate.name, candidate.same_cost_as, 1)
    known = [(seed0 / "budget.txt", "as seed 0")] if seed else []
    known += [(twin / "budget.txt", f"as {candidate.same_cost_as}")] if candidate.same_cost_as else []
    if budget.is_file():
        epochs = int(budget.read_text().split()[0])
    elif any(path.is_file() for path, _ in known):
        path, why = next((path, why) for path, why in known if path.is_file())
        epochs = int(path.read_text().split()[0])
        run.mkdir(parents=True, exist_ok=True)
        budget.write_text(f"{epochs} epochs for {minutes:g} min of training, {why}\n")
    else:
        epochs = max(1, int(minutes * 60 / probe_epoch_seconds(candidate, data, log)))
        run.mkdir(parents=True, exist_ok=True)
        budget.write_text(f"{epochs} epochs for {minutes:g} min of training\n")
    done = trained_epochs(run)
    if done < epochs:
        resume = ["--resume"] if done else ["--force"]
        run_cmd([*sdfnet_cmd(), "train", str(data), "--out", str(run), "--no-encoder", "--epochs", str(epochs),
                 "--seed", str(seed), *resume, *candidate.flags], log)
    return epochs


def score(run: Path, data: Path, real_method: str, reports: Path, log) -> dict:
    """The held-out and real-object medians of ``run``, each bench's report written to
    ``reports/{heldout,real_*}.{md,csv}`` (reused when newer than the run's checkpoint)."""
    ckpt = run / "checkpoints" / "latest.pt"
    reports.mkdir(parents=True, exist_ok=True)
    out: dict = {}
    held = reports / "heldout"
    if not _fresh(held.with_suffix(".csv"), ckpt):
        run_cmd([sys.executable, "-m", "tools.bench.pose", str(run), str(data), "--shapes", str(HELDOUT_SHAPES),
                 "--methods", "given-depth", "--set", "init=best", "--out", str(held)], log)
    rows = _rows(held.with_suffix(".csv"))
    f = [float(r["fscore@0.01"]) for r in rows]
    fams = sorted({r["family"] for r in rows})
    per = {fam: statistics.median(float(r["fscore@0.01"]) for r in rows if r["family"] == fam) for fam in fams}
    worst = min(per, key=per.get)
    out.update(heldout_f=statistics.median(f), heldout_shapes=len(f), worst_family=worst, worst_f=per[worst])
    tag = real_method.replace(" ", "_")
    real = reports / f"real_{tag}"
    if not _fresh(real.with_suffix(".csv"), ckpt):
        run_cmd([sys.executable, "-m", "tools.bench.real", str(run), "--methods", real_method, "--set", "init=best",
                 "--out", str(real)], log)
    rows = [r for r in _rows(real.with_suffix(".csv")) if r["method"] == real_method]
    out.update(real_f=statistics.median(float(r["f1_diagonal"]) for r in rows), real_objects=len(rows),
               real_method=real_method)
    return out


def _fresh(result: Path, ckpt: Path) -> bool:
    return result.is_file() and result.stat().st_mtime >= ckpt.stat().st_mtime


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


IGNORED_SETTINGS = {"epochs", "seed", "device", "checkpoint_every", "threads", "precision"}
"""Training settings that do not say what a baseline's recipe was (its length is its epochs column)."""


def baseline_lever(run: Path) -> str:
    """What a ``--baseline`` run was trained with: its recorded model and training settings that
    differ from the small preset's and ``TrainConfig``'s defaults (``config.json``), e.g.
    ``"as trained: fourier 6, samples_per_scene 256, curriculum"``."""
    from sdfnet.config import PRESETS, TrainConfig

    recorded = read_json(run / "config.json")
    # through JSON, as config.json holds them: tuples compare as lists
    defaults = json.loads(json.dumps({**dataclasses.asdict(PRESETS["small"]), **dataclasses.asdict(TrainConfig())}))
    given = {**recorded.get("model", {}), **recorded.get("train", {})}
    changed = [k if v is True else f"{k} {v}" for k, v in given.items()
               if k not in IGNORED_SETTINGS and k in defaults and v != defaults[k]]
    return "as trained: " + (", ".join(changed) if changed else "the standard settings")


def cost(run: Path) -> dict:
    """``epochs``, ``quiet_hours`` and ``wall_hours`` of a run's training (its ``log.csv``)."""
    seconds = epoch_seconds(run / "log.csv")
    return {"epochs": len(seconds), "quiet_hours": len(seconds) * quiet_epoch_seconds(seconds) / 3600,
            "wall_hours": sum(seconds) / 3600}


def pareto(entries: list[dict], key: str) -> list[dict]:
    """The entries no other beats on both fewer ``quiet_hours`` and a higher ``key``, by hours
    (``sdfnet.bench.report.pareto_front`` on the negated ``key``)."""
    from sdfnet.bench.report import pareto_front

    return pareto_front([{**e, "_neg": -e[key]} for e in entries], x="quiet_hours", y="_neg")


COLUMNS = ("name", "lever", "epochs", "quiet_hours", "wall_hours", "heldout_f", "worst_family", "worst_f",
           "real_f", "real_method", "heldout_shapes", "real_objects", "run")


def table(entries: list[dict]) -> str:
    front = {e["name"] for e in pareto(entries, "heldout_f")}
    real_front = {e["name"] for e in pareto(entries, "real_f")}
    lines = ["| prior | lever | epochs | quiet h | wall h | held-out F@1 % | worst family | real F@1 % (diag) "
             "| Pareto (held out / real) |", "|---|---|---|---|---|---|---|---|---|"]
    for e in sorted(entries, key=lambda e: e["quiet_hours"]):
        mark = " / ".join("yes" if e["name"] in f else "" for f in (front, real_front))
        lines.append(f"| {e['name']} | {e['lever']} | {e['epochs']} | {e['quiet_hours']:.2f} | {e['wall_hours']:.2f} "
                     f"| {e['heldout_f']:.3f} | {e['worst_family']} {e['worst_f']:.3f} | {e['real_f']:.3f} | {mark} |")
    return "\n".join(lines)


def plot(path: Path, entries: list[dict]) -> None:
    """Held-out and real-object F@1 % against quiet training hours, the Pareto front joined."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    from sdfnet.viz import save_figure

    fig = Figure(figsize=(10, 4.2))
    for ax, key, title in zip(fig.subplots(1, 2), ("heldout_f", "real_f"),
                              ("held-out shapes, pose given", "real objects")):
        front = pareto(entries, key)
        ax.plot([e["quiet_hours"] for e in front], [e[key] for e in front], "-", color="C0", alpha=0.6,
                label="Pareto front")
        for e in entries:
            ax.plot(e["quiet_hours"], e[key], "o", ms=7)
            ax.annotate(e["name"], (e["quiet_hours"], e[key]), fontsize=7, xytext=(4, 3), textcoords="offset points")
        ax.set(xscale="log", xlabel="training hours on this machine, quiet (2-core CPU)",
               ylabel="median F@1 %", title=title)
        ax.xaxis.set_major_formatter(ScalarFormatter())  # plain hours; the minor labels overlapped
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def write(out: Path, entries: list[dict], command: str, minutes: float, heldout: str) -> None:
    """OUT.md, OUT.csv and OUT_pareto.png, each written whole (a temporary file, then renamed)."""
    from sdfnet.io import atomic_path

    with atomic_path(out.with_suffix(".csv")) as tmp:
        with tmp.open("w", newline="") as f:
            w = csv.DictWriter(f, COLUMNS, extrasaction="ignore")
            w.writeheader()
            w.writerows(entries)
    plot(out.parent / f"{out.name}_pareto.png", entries)
    md = ["# The search for the prior: training hours against accuracy", "", header(), "",
          f"`{command}`: each candidate trained for {minutes:g} min on this machine (its epochs from a "
          f"{PROBE_EPOCHS}-epoch probe), no encoder, every run scored from its best training codes "
          "(`init=best`). Held out: `tools.bench.pose --methods given-depth` on the held-out shapes of the "
          f"`{heldout}` set, which no candidate trained on (median F@1 %, longest edge; the worst family's median). Real: `tools.bench.real` "
          "on 17 real objects (median F@1 %, bbox diagonal). Quiet hours: epochs x the fastest tenth of the "
          "run's epoch seconds.", "", table(entries), "", f"![Pareto]({out.name}_pareto.png)", ""]
    with atomic_path(out.with_suffix(".md")) as tmp:
        tmp.write_text("\n".join(md))


def training_data(candidate: Candidate, args: argparse.Namespace) -> Path:
    """The sampled dataset ``candidate`` trains on: DATA, or the one its ``OTHER_DATA`` flag gives
    (a one-line error where that flag is missing or names no sampled dataset)."""
    if candidate.data == "standard":
        return args.data
    flag, recipe = OTHER_DATA[candidate.data]
    path = getattr(args, flag.lstrip("-"))
    if path is None or not (path / "dataset.json").is_file():
        raise SdfnetError(f"{candidate.name} trains on the {recipe} set: give {flag} DATA (a sampled dataset)")
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.bench.prior_search", description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path, help="the sampled standard.toml dataset")
    ap.add_argument("--runs", type=Path, required=True, help="folder of the candidates' runs (kept: reruns resume)")
    ap.add_argument("--minutes", type=float, default=12.0, help="training minutes per candidate on this machine")
    ap.add_argument("--candidates", default=",".join(BY_NAME), help="comma-separated: " + ", ".join(BY_NAME))
    ap.add_argument("--x5", type=Path, help="the sampled standard_x5.toml dataset (for the x5 candidates)")
    ap.add_argument("--primitives", type=Path, help="the sampled standard_primitives.toml dataset (for primitives)")
    ap.add_argument("--heldout", type=Path, help="the sampled dataset whose test split is scored (default: DATA)")
    ap.add_argument("--baseline", type=Path, action="append", default=[], help="a trained run scored as it is")
    ap.add_argument("--seed", type=int, default=0,
                    help="training seed (0: RUNS/<name>-<minutes>min; else ...-seed<N>, at seed 0's epochs where known)")
    ap.add_argument("--real-user", action="store_true", help="score real objects through the user path (slow)")
    ap.add_argument("--out", type=Path, default=Path("tools/results/prior_search/latest"))
    a = ap.parse_args(argv)
    try:
        names = [n.strip() for n in a.candidates.split(",") if n.strip()]
        unknown = sorted(set(names) - set(BY_NAME))
        if unknown:
            raise SdfnetError(f"--candidates: unknown {', '.join(unknown)} (known: {', '.join(BY_NAME)})")
        if a.seed < 0:
            raise SdfnetError(f"--seed must be >= 0, got {a.seed}")
        if not 0 < a.minutes <= 24 * 60:
            raise SdfnetError(f"--minutes must be in (0, 1440], got {a.minutes:g}")
        data_of = {name: training_data(BY_NAME[name], a) for name in names}
        heldout = a.heldout or a.data
        for d in (a.data, heldout):
            if not (d / "dataset.json").is_file():
                raise SdfnetError(f"{d}: not a sampled dataset (no dataset.json)")
        for name in names:
            c = BY_NAME[name]
            check_unseen(data_of[name], heldout, name)
        real_method = "user depth" if a.real_user else "ours depth"
        command = " ".join(["python -m tools.bench.prior_search", *(argv or sys.argv[1:])])
        recipe = read_json(heldout / "dataset.json").get("recipe", {}).get("name", heldout.name)
        entries = []
        for base in a.baseline:
            print(f"baseline {base}", flush=True)
            entries.append({"name": base.name, "lever": baseline_lever(base), "run": str(base),
                            **cost(base), **score(base, heldout, real_method, a.runs / f"baseline-{base.name}", print)})
        for name in names:
            c = BY_NAME[name]
            run = a.runs / (f"{c.name}-{a.minutes:g}min" + (f"-seed{a.seed}" if a.seed else ""))
            print(f"candidate {c.name}: {c.lever}", flush=True)
            train_candidate(c, data_of[name], run, a.minutes, print, a.seed)
            entries.append({"name": c.name, "lever": c.lever, "run": str(run), **cost(run),
                            **score(run, heldout, real_method, run / "scores", print)})
            write(a.out, entries, command, a.minutes, recipe)  # after each candidate: a cut search keeps its table
        write(a.out, entries, command, a.minutes, recipe)
    except SdfnetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(table(entries))
    print(f"wrote {a.out.with_suffix('.md')}, .csv, _pareto.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
