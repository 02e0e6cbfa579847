"""Per object: F@1 % (diagonal) and Chamfer-L1 of several ``tools/bench_real.py`` results side by
side, with medians and means (a median over 17 objects hides most of what moves).

    python tools/compare_real.py bench_real_before bench_real     # tools/results/<name>.csv
    python tools/compare_real.py bench_real /tmp/variant.csv        # or a path to a CSV

A method that some of the results lack (``bench_real.py --methods``) is left out.
"""
import csv, sys, numpy as np
def load(p):
    return {(r["object"], r["method"]): r for r in csv.DictReader(open(p))}
names = sys.argv[1:]
sets = [load(n if n.endswith(".csv") else f"tools/results/{n}.csv") for n in names]
objs = list(dict.fromkeys(k[0] for k in sets[0]))
for method in ("ours cloud", "ours depth"):
    if not all(any(k[1] == method for k in s) for s in sets):
        continue
    print(f"\n{method}: F@1 % diagonal / CD-L1 per object ({' | '.join(names)} | poisson)")
    print("| object | " + " | ".join(names) + " | poisson |")
    print("|---|" + "---|" * (len(names) + 1))
    cols = [[] for _ in names]; pois = []
    for o in objs:
        vals = [s[(o, method)] for s in sets]
        p = sets[0][(o, "poisson")]
        for c, v in zip(cols, vals): c.append((float(v["f1_diagonal"]), float(v["chamfer_l1"])))
        pois.append((float(p["f1_diagonal"]), float(p["chamfer_l1"])))
        print(f"| {o} | " + " | ".join(f"{float(v['f1_diagonal']):.3f} / {float(v['chamfer_l1']):.4f}" for v in vals)
              + f" | {float(p['f1_diagonal']):.3f} / {float(p['chamfer_l1']):.4f} |")
    for n, c in zip(names + ["poisson"], cols + [pois]):
        a = np.array(c)
        print(f"{n}: median F {np.median(a[:,0]):.3f} mean F {a[:,0].mean():.3f} median CD {np.median(a[:,1]):.4f} mean CD {a[:,1].mean():.4f}")
