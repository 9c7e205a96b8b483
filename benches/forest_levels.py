#!/usr/bin/env python3
"""How well the 9 features predict a run's labels: reachflow's forest against scikit-learn's.

What it does
    For every repetition of an ``active_learning`` experiment's exported splits it fits
    scikit-learn's ``RandomForestClassifier`` (100 trees, gini, unlimited depth, bootstrap, sqrt
    features: the defaults reachflow's forest follows) on

    * the 800 train candidates (protocol B's starting set), and
    * every candidate but the test and held-out ones ("all the labels": train, pool and the
      candidates no split uses),

    and scores both on the held-out set (2,000 candidates outside every pool) and the test set.
    Beside them: reachflow's own forest on the same 800 rows (protocol B's round 0 in
    ``<id>_curves``), and the majority class of the held-out set. So it answers "how far above
    the majority class can a forest on these features get?" and "is reachflow's forest within a
    point of scikit-learn's on the same rows?".

How to run it
    pip install -r benches/requirements.txt
    python3 benches/forest_levels.py runs/orchard                       # labels, experiment al
    python3 benches/forest_levels.py runs/orchard --labels labels_corridor --experiment al_corridor
    python3 benches/forest_levels.py runs/quickstart --reps 3

    Time: one fit on ~30,000 rows is a few seconds; 30 repetitions take a few minutes on the
    2-core machine (``--reps`` cuts it). Not part of the tests.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.dataset as pads
from scipy import stats
from sklearn.ensemble import RandomForestClassifier

# The featurize stage's columns, in the model's order (src/stages/featurize.rs FEATURES).
FEATURES = ["f_x", "f_y", "f_z", "f_norm", "f_azimuth", "f_elevation", "f_sigma_z", "f_bbox_area",
            "f_d_local"]


def read_table(run: Path, name: str, columns=None) -> pd.DataFrame:
    path = run / name
    if not path.is_dir():
        sys.exit(f"forest_levels: {path} is missing (is {run} a finished reachflow run?)")
    ds = pads.dataset(str(path), format="parquet", partitioning="hive")
    return ds.to_table(columns=columns).to_pandas()


def ci(v: np.ndarray) -> str:
    v = np.asarray(v, dtype=float) * 100.0
    if len(v) < 2:
        return f"{v.mean():.1f}"
    half = stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v))
    return f"{v.mean():.1f} ± {half:.1f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="a finished reachflow run directory")
    ap.add_argument("--labels", default="labels", help="the label table (default: labels)")
    ap.add_argument("--experiment", default="al", help="the active_learning experiment (default: al)")
    ap.add_argument("--reps", type=int, default=None, help="only the first N repetitions")
    ap.add_argument("--n-jobs", type=int, default=2, help="scikit-learn threads (default 2)")
    a = ap.parse_args()

    feats = read_table(a.run, "features")
    missing = [c for c in FEATURES if c not in feats.columns]
    if missing:
        sys.exit(f"forest_levels: the features table has no {', '.join(missing)}")
    names = FEATURES
    lab = read_table(a.run, a.labels, ["candidate_id", "reachable"])
    df = feats[["candidate_id", *names]].merge(lab, on="candidate_id").sort_values("candidate_id")
    df = df[np.isfinite(df[names].to_numpy()).all(axis=1)]
    x = df[names].to_numpy(dtype=np.float64)
    y = df["reachable"].to_numpy().astype(int)
    row = pd.Index(df["candidate_id"].to_numpy())

    sp = read_table(a.run, f"{a.experiment}_splits")
    sp = sp.assign(row=row.get_indexer(sp["candidate_id"].to_numpy()))
    if (sp["row"] < 0).any():
        sys.exit(f"forest_levels: {a.experiment}_splits names candidates missing from {a.labels}")
    curves = read_table(a.run, f"{a.experiment}_curves")
    ours_800 = curves[(curves.protocol == "B") & (curves["round"] == 0)].set_index("rep")

    reps = sorted(sp["rep"].unique())[: a.reps] if a.reps else sorted(sp["rep"].unique())
    out = {k: [] for k in ("majority", "sk800_h", "sk800_t", "ours800_h", "ours800_t", "all_h", "all_t")}
    diffs = []
    t0 = time.time()
    for k, rep in enumerate(reps):
        g = sp[sp.rep == rep]
        seed = int(g["seed"].iloc[0])
        role = {r: g[g.role == r]["row"].to_numpy() for r in ("train", "test", "heldout", "pool")}
        h, te = role["heldout"], role["test"]
        p = y[h].mean()
        out["majority"].append(max(p, 1 - p))
        rest = np.setdiff1d(np.arange(len(y)), np.concatenate([h, te]))
        for name, rows in (("sk800", role["train"]), ("all", rest)):
            rf = RandomForestClassifier(n_estimators=100, random_state=seed, n_jobs=a.n_jobs)
            rf.fit(x[rows], y[rows])
            out[f"{name}_h"].append((rf.predict(x[h]) == y[h]).mean())
            out[f"{name}_t"].append((rf.predict(x[te]) == y[te]).mean())
        if rep in ours_800.index:
            r = ours_800.loc[rep]
            r = r.iloc[0] if isinstance(r, pd.DataFrame) else r
            out["ours800_h"].append(float(r["heldout_accuracy"]))
            out["ours800_t"].append(float(r["accuracy"]))
            diffs.append(out["ours800_h"][-1] - out["sk800_h"][-1])
        print(f"rep {rep}: {k + 1}/{len(reps)} in {time.time() - t0:.0f} s", file=sys.stderr)

    n_all = len(rest)
    print(f"# Forest levels on `{a.labels}` ({a.run}, {len(reps)} repetitions; mean ± 95 % CI, %)\n")
    print("| model | labels | held-out accuracy | test accuracy |")
    print("|---|---|---|---|")
    print(f"| majority class | — | {ci(out['majority'])} | |")
    if out["ours800_h"]:
        print(f"| reachflow forest | {len(role['train'])} | {ci(out['ours800_h'])} | {ci(out['ours800_t'])} |")
    print(f"| scikit-learn RandomForestClassifier | {len(role['train'])} | {ci(out['sk800_h'])} | {ci(out['sk800_t'])} |")
    print(f"| scikit-learn RandomForestClassifier | {n_all} (all but test and held-out) | {ci(out['all_h'])} | {ci(out['all_t'])} |")
    if diffs:
        d = np.asarray(diffs) * 100
        w = stats.wilcoxon(d).pvalue if np.any(d != 0) else 1.0
        print(f"\nreachflow − scikit-learn on the same 800 rows, held-out: {d.mean():+.2f} points "
              f"(paired Wilcoxon p = {w:.3g}); within 1 point: {'yes' if abs(d.mean()) <= 1 else 'no'}")
    print(f"scikit-learn on all labels is {100 * (np.mean(out['all_h']) - np.mean(out['majority'])):.1f} "
          "points above the majority class (held-out)")


if __name__ == "__main__":
    main()
