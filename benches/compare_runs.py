#!/usr/bin/env python3
"""Compare the tables of two reachflow runs of the same pipeline, row for row.

    python3 benches/compare_runs.py RUN_A RUN_B

For every table in RUN_A's manifest.json: the same table must exist in RUN_B with the same
schema and the same rows (as a multiset: rows are sorted by every compared column before the
comparison, so the order of files and row groups does not matter). Columns that measure time
(`oracle_ns`, `fit_ms`, `score_ms`, the filter evaluation's measured costs and savings) are
left out by name; every other column must be equal, floats bit for bit (NaN equal to NaN).
Paths of files a node writes beside its tables are compared from the run directory on; the
files themselves (figures, models) are not compared.

Exit code 0 when every table matches, 1 otherwise (each difference is listed).
Needs pyarrow and pandas (`pip install pyarrow pandas`).
"""

import json
import re
import sys
from pathlib import Path

import pyarrow.dataset as ds

# Columns whose values are measured durations: they differ between any two runs.
TIMING = re.compile(
    r"(^oracle_ns$|^fit_ms|^score_ms|_us_|_us$|ms_saved|^ik_ms_per_frame|^seconds$)"
)
# Files a stage writes beside its table are named by path, under the run directory: compared
# from the run directory's own folder (`_previews/…`) on.
RUN_PATH = re.compile(r"^.*?/(_[a-z_]+/)")


def relative_paths(df):
    for c in df.columns:
        if df[c].map(lambda v: isinstance(v, str) and "/_" in v).any():
            df[c] = df[c].map(lambda v: RUN_PATH.sub(r"\1", v) if isinstance(v, str) else v)
    return df


def load(run: Path, rec: dict):
    path = run / rec["path"]
    part = "hive" if rec.get("by_session") else None
    return ds.dataset(str(path), format="parquet", partitioning=part).to_table()


def compare(a: Path, b: Path) -> int:
    ma = json.loads((a / "manifest.json").read_text())
    mb = json.loads((b / "manifest.json").read_text())
    tb = {t: r for s in mb["stages"].values() for t, r in s["tables"].items()}
    problems = []
    compared = 0
    for stage, s in sorted(ma["stages"].items()):
        for name, rec in sorted(s["tables"].items()):
            if name not in tb:
                problems.append(f"{name}: missing from {b}")
                continue
            if rec["schema"] != tb[name]["schema"]:
                problems.append(f"{name}: schemas differ")
                continue
            x = relative_paths(load(a, rec).to_pandas())
            y = relative_paths(load(b, tb[name]).to_pandas())
            cols = [c for c in x.columns if not TIMING.search(c)]
            left_out = [c for c in x.columns if TIMING.search(c)]
            if len(x) != len(y):
                problems.append(f"{name}: {len(x)} rows against {len(y)}")
                continue
            x = x[cols].sort_values(cols, kind="stable").reset_index(drop=True)
            y = y[cols].sort_values(cols, kind="stable").reset_index(drop=True)
            diff = [c for c in cols if not x[c].equals(y[c])]
            compared += 1
            if diff:
                problems.append(f"{name}: columns differ: {', '.join(diff)}")
            else:
                note = f" (timing columns left out: {', '.join(left_out)})" if left_out else ""
                print(f"same  {name}: {len(x)} rows{note}")
    for p in problems:
        print(f"DIFF  {p}")
    print(f"{compared} tables compared, {len(problems)} differences")
    return 1 if problems else 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print(__doc__)
        sys.exit(2)
    sys.exit(compare(Path(sys.argv[1]), Path(sys.argv[2])))
