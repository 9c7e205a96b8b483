#!/usr/bin/env python3
"""scikit-learn's active-learning round, the reference of `cargo bench --bench active_learning -- round`.

The same round as the bench's `whole round`: fit ``RandomForestClassifier(n_estimators=100)`` on
800 labelled rows, ``predict_proba`` on a 24,000-row pool, entropy, top 50. Rows come from a
features CSV (a header, the 9 feature columns, then the 0/1 label: what the bench reads with
``REACHFLOW_BENCH_FEATURES``), shuffled; the first 800 train, the next 24,000 are the pool (fewer
if the file is shorter). Prints the median of ``--repeat`` rounds and its parts.

Run it in the same sitting as the bench, on the same file, and divide::

    python3 benches/sklearn_round.py features.csv
    REACHFLOW_BENCH_FEATURES=features.csv cargo bench --bench active_learning -- round

Issue 26's target is the ratio (scikit-learn's round over reachflow's), never an absolute time.
"""

import argparse
import statistics
import sys
import time

import numpy as np
from sklearn.ensemble import RandomForestClassifier

TRAIN, POOL, TOP = 800, 24_000, 50


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("features", help="CSV: header, 9 feature columns, then the 0/1 label")
    ap.add_argument("--n-jobs", type=int, default=2, help="scikit-learn threads (default 2, the bench's)")
    ap.add_argument("--repeat", type=int, default=9, help="rounds to time (default 9; the median is printed)")
    a = ap.parse_args()
    try:
        data = np.loadtxt(a.features, delimiter=",", skiprows=1)
    except (OSError, ValueError) as e:
        print(f"{a.features}: {e}", file=sys.stderr)
        return 2
    if data.ndim != 2 or data.shape[1] != 10 or len(data) <= TRAIN:
        print(f"{a.features}: expected more than {TRAIN} rows of 9 features and a label, got {data.shape}",
              file=sys.stderr)
        return 2
    rng = np.random.default_rng(12345)
    data = data[rng.permutation(len(data))]
    x, y = data[:TRAIN, :9], data[:TRAIN, 9].astype(int)
    pool = data[TRAIN:TRAIN + POOL, :9]
    fits, predicts, wholes = [], [], []
    for i in range(a.repeat):
        t0 = time.perf_counter()
        model = RandomForestClassifier(n_estimators=100, n_jobs=a.n_jobs, random_state=i).fit(x, y)
        t1 = time.perf_counter()
        p = model.predict_proba(pool)
        t2 = time.perf_counter()
        with np.errstate(divide="ignore", invalid="ignore"):
            h = -np.nansum(np.where(p > 0, p * np.log(p), 0.0), axis=1)
        top = np.argsort(-h, kind="stable")[:TOP]
        t3 = time.perf_counter()
        assert len(top) == min(TOP, len(pool))
        fits.append((t1 - t0) * 1e3)
        predicts.append((t2 - t1) * 1e3)
        wholes.append((t3 - t0) * 1e3)
    print(f"scikit-learn round: {statistics.median(wholes):.1f} ms (median of {a.repeat}; fit "
          f"{statistics.median(fits):.1f} ms, predict_proba {statistics.median(predicts):.1f} ms; "
          f"{TRAIN} train, {len(pool)} pool rows, n_jobs={a.n_jobs})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
