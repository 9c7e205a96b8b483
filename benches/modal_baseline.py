#!/usr/bin/env python3
"""modAL + scikit-learn baseline for reachflow's active-learning experiment.

What it does
    Re-runs reachflow's pool-based active-learning protocols with modAL's ``ActiveLearner``
    around scikit-learn's ``RandomForestClassifier`` (100 trees, gini, unlimited depth, bootstrap,
    sqrt features: the defaults reachflow's own forest follows), on exactly the features, oracle
    labels and per-repetition splits that a reachflow run exported, and prints reachflow's results
    and the baseline's side by side, for accuracy and for speed.

How to run it
    pip install -r benches/requirements.txt
    python3 benches/modal_baseline.py runs/quickstart
    python3 benches/modal_baseline.py runs/orchard --reps 10 --strategies random,entropy \\
        --protocols A,B --out baseline.md

    RUN_DIR is a finished ``reachflow run`` directory holding ``features/``, ``labels/`` and the
    experiment's ``<id>_splits/``, ``<id>_curves/``, ``<id>_summary/`` tables (``--experiment``,
    default ``al``). Defaults: every repetition in the splits table, strategies random, entropy
    and uncertainty, protocol A. ``--jobs`` loops run at once in worker processes (default: the
    core count); each forest uses ``--n-jobs`` threads (default 1).

    Time: a protocol A loop is 101 scikit-learn rounds of ~100 ms each (the 100-tree fit is
    ~90 ms of it, however few the rows): ~10 s a loop on one core of the idle 2-core development
    machine, and two loops run side by side without slowing each other. The default (3
    strategies × 3 initial sizes = 9 loops per rep) is then ~4 min on runs/quickstart (5 reps)
    and ~23 min on runs/orchard (30 reps, 270 loops); ``--reps 15`` (~12 min) or
    ``--strategies random,entropy`` (~15 min) brings orchard within a quarter of an hour.
    Progress and the time to go are printed on stderr.

What it compares
    The protocol's sizes (initial sizes, budgets, batch sizes) are read from the run's own tables
    (al_curves / al_summary) and checked against the pipeline file named in manifest.json.
    Protocol A: the initial set is the first k train rows (``train_order < k``), the pool the other
    train rows, one query a round up to the largest budget. Protocol B: all train rows to start,
    role ``pool`` as the pool, batches as in the run. A row is predicted reachable when
    p(reachable) > 0.5; accuracy is on role ``test``, held-out accuracy on role ``heldout``.
    Strategies: modAL's ``uncertainty_sampling``, ``margin_sampling``, ``entropy_sampling``
    (ties broken at random, as reachflow does), ``random`` as a uniform draw from a seeded numpy
    Generator, and ``qbc`` as a modAL ``Committee`` of bagged forests with
    ``vote_entropy_sampling`` (the 100-tree learner is still the one evaluated, as in reachflow).
    Each round's forest gets its own ``random_state``, derived from the repetition's seed and the
    round, the same for every strategy of a repetition (reachflow pairs its loops the same way).

    Per cell (protocol, strategy, initial size, budget) the table gives reachflow's test accuracy
    mean and 95 % CI (al_summary), the baseline's mean and 95 % Student-t interval over the same
    repetitions, the mean paired difference and a paired Wilcoxon p (scipy) between the two per
    repetition (reachflow's per-repetition values come from al_curves at the budget), held-out
    accuracy for both, and the mean fit and query milliseconds per round for both. A last line
    times one round of protocol B in scikit-learn (fit on the train rows, predict_proba on the
    pool, entropy, top 50; median of 5) with n_jobs=1 and n_jobs=2. A second table compares the
    learners alone, without the loop: scikit-learn forests fit on each loop's starting rows
    (``--forest-check`` of them per repetition) against reachflow's round-0 evaluations.

    modAL 0.4.2.1 (the last release) calls scikit-learn's ``check_X_y`` with ``force_all_finite``,
    which scikit-learn 1.8 removed (modAL-python/modAL#196); the script renames that one argument
    at import so ``teach`` works on current scikit-learn.

Not part of the tests
    Nothing in ``cargo test`` or ``.ci/run`` runs this script; it is a benchmark to run by hand
    after ``reachflow run``. The baseline's randomness differs from reachflow's (another RNG,
    another forest implementation), so the two agree in distribution, not loop by loop: the paired
    test asks whether they differ systematically on the same splits.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import datetime as _dt
import functools
import importlib.metadata as _md
import inspect
import json
import math
import os
import platform
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

REQUIREMENTS = "pip install -r benches/requirements.txt"

try:
    import numpy as np
    import pandas as pd
    import pyarrow.dataset as pads
    import scipy
    from scipy import stats
    import sklearn
    from sklearn.ensemble import RandomForestClassifier
    import sklearn.utils as _skutils
    import modAL.models.learners as _modal_learners
    from modAL.disagreement import max_disagreement_sampling, vote_entropy_sampling
    from modAL.models import ActiveLearner, Committee
    from modAL.uncertainty import entropy_sampling, margin_sampling, uncertainty_sampling
except ImportError as e:  # pragma: no cover - depends on the machine
    sys.exit(f"modal_baseline: {e}; install the dependencies with `{REQUIREMENTS}`")

FEATURES = [
    "f_x",
    "f_y",
    "f_z",
    "f_norm",
    "f_azimuth",
    "f_elevation",
    "f_sigma_z",
    "f_bbox_area",
    "f_d_local",
]
ALL_STRATEGIES = ["random", "uncertainty", "margin", "entropy", "qbc"]
# reachflow's stage defaults (src/stages/active_learning.rs), used only to cross-check the run's
# tables against its pipeline file.
STAGE_DEFAULTS = {
    "repetitions": 30,
    "labelled": 1000,
    "test_fraction": 0.2,
    "heldout": 2000,
    "trees": 100,
    "protocol_a": {"initial_sizes": [10, 30, 50], "budgets": [50, 100], "batch": 1},
    "protocol_b": {"pool": 24000, "batch": 50, "rounds": 20},
    "committee": {"members": 5, "trees": 20, "disagreement": "vote_entropy"},
}
TIE_STREAM = 0x71E5


# --------------------------------------------------------------------------------------------
# modAL 0.4.2.1 passes `force_all_finite` to sklearn's check_X_y, which scikit-learn 1.8 removed
# (renamed `ensure_all_finite` in 1.6; modAL-python/modAL#196): without this shim `teach` raises
# TypeError. The shim renames the argument and changes nothing else.
# --------------------------------------------------------------------------------------------
def _check_X_y_compat(*args, **kwargs):
    if "force_all_finite" in kwargs:
        kwargs["ensure_all_finite"] = kwargs.pop("force_all_finite")
    return _skutils.check_X_y(*args, **kwargs)


try:
    if "force_all_finite" not in inspect.signature(_skutils.check_X_y).parameters:
        _modal_learners.check_X_y = _check_X_y_compat
except (TypeError, ValueError):  # pragma: no cover
    pass


# --------------------------------------------------------------------------------------------
# Reading the run
# --------------------------------------------------------------------------------------------
def read_table(run: Path, name: str, columns=None) -> pd.DataFrame:
    path = run / name
    if not path.is_dir():
        sys.exit(f"modal_baseline: {path} is missing (is {run} a finished reachflow run?)")
    ds = pads.dataset(str(path), format="parquet", partitioning="hive")
    return ds.to_table(columns=columns).to_pandas()


@dataclass
class Data:
    x: np.ndarray  # (n, 9) float64
    y: np.ndarray  # (n,) int 0/1
    ids: np.ndarray  # candidate_id per row
    dropped: int  # rows left out for a non-finite feature


def load_candidates(run: Path) -> Data:
    f = read_table(run, "features", ["candidate_id", *FEATURES])
    lab = read_table(run, "labels", ["candidate_id", "reachable"])
    df = f.merge(lab, on="candidate_id", how="inner").sort_values("candidate_id")
    if df["candidate_id"].duplicated().any():
        sys.exit("modal_baseline: candidate_id is not unique in the features/labels join")
    finite = np.isfinite(df[FEATURES].to_numpy()).all(axis=1)
    dropped = int((~finite).sum())
    df = df[finite]
    return Data(
        x=np.ascontiguousarray(df[FEATURES].to_numpy(dtype=np.float64)),
        y=df["reachable"].to_numpy().astype(np.int64),
        ids=df["candidate_id"].to_numpy(),
        dropped=dropped,
    )


@dataclass
class Split:
    rep: int
    seed: int
    train: np.ndarray  # row indices in train_order
    test: np.ndarray
    heldout: np.ndarray
    pool: np.ndarray


def load_splits(run: Path, exp: str, data: Data, problems: list[str]) -> dict[int, Split]:
    sp = read_table(run, f"{exp}_splits")
    index = pd.Index(data.ids)
    rows = index.get_indexer(sp["candidate_id"].to_numpy())
    if (rows < 0).any():
        sys.exit(
            f"modal_baseline: {int((rows < 0).sum())} candidate_ids of {exp}_splits are not in "
            "the features/labels join"
        )
    sp = sp.assign(row=rows)
    out = {}
    for rep, g in sp.groupby("rep", sort=True):
        seeds = g["seed"].unique()
        if len(seeds) != 1:
            problems.append(f"rep {rep}: {len(seeds)} different seeds in {exp}_splits")
        tr = g[g.role == "train"].sort_values("train_order")
        order = tr["train_order"].to_numpy()
        if not np.array_equal(order, np.arange(len(order))):
            problems.append(f"rep {rep}: train_order is not 0..{len(order) - 1}")
        role = {r: g[g.role == r]["row"].to_numpy() for r in ("test", "heldout", "pool")}
        s = Split(int(rep), int(seeds[0]), tr["row"].to_numpy(), role["test"], role["heldout"],
                  role["pool"])
        every = np.concatenate([s.train, s.test, s.heldout, s.pool])
        if len(np.unique(every)) != len(every):
            problems.append(f"rep {rep}: a candidate has two roles")
        if len(s.train) >= 2 and data.y[s.train[0]] == data.y[s.train[1]]:
            problems.append(f"rep {rep}: the first two train rows hold one class")
        out[int(rep)] = s
    sizes = {(len(s.train), len(s.test), len(s.heldout), len(s.pool)) for s in out.values()}
    if len(sizes) > 1:
        problems.append(f"the reps' split sizes differ: {sorted(sizes)}")
    return out


@dataclass
class Protocols:
    a_inits: list[int] = field(default_factory=list)
    a_budgets: list[int] = field(default_factory=list)
    a_batch: int = 1
    b_batch: int = 50
    b_budget: int = 0
    committee: dict = field(default_factory=lambda: dict(STAGE_DEFAULTS["committee"]))
    source: str = ""


def read_protocols(run: Path, exp: str, curves: pd.DataFrame, summary: pd.DataFrame,
                   problems: list[str]) -> Protocols:
    """The sizes the run used, from its own tables; checked against its pipeline file."""
    p = Protocols(source=f"{exp}_curves / {exp}_summary")
    ca, sa = curves[curves.protocol == "A"], summary[summary.protocol == "A"]
    cb, sb = curves[curves.protocol == "B"], summary[summary.protocol == "B"]
    if len(ca):
        p.a_inits = sorted(int(k) for k in ca.init_size.unique())
        p.a_budgets = sorted(int(b) for b in sa.budget.unique())
        batches = ca.batch.unique()
        p.a_batch = int(batches[0])
        if len(batches) > 1:
            problems.append(f"protocol A curves carry several batch sizes {sorted(batches)}")
    if len(cb):
        p.b_batch = int(cb.batch.unique()[0])
        p.b_budget = int(sb.budget.max()) if len(sb) else int(cb.queries.max())
    before = len(problems)
    cfg = pipeline_config(run, exp, problems)
    if cfg is not None:
        p.committee.update(cfg.get("committee") or {})
        a = {**STAGE_DEFAULTS["protocol_a"], **(cfg.get("protocol_a") or {})}
        b = {**STAGE_DEFAULTS["protocol_b"], **(cfg.get("protocol_b") or {})}
        protos = cfg.get("protocols", ["A", "B"])
        n_rep = cfg.get("repetitions", STAGE_DEFAULTS["repetitions"])
        n_split = curves.rep.nunique()
        if n_rep != n_split:
            problems.append(f"pipeline file repetitions {n_rep} but the curves hold {n_split}")
        if "A" in protos and len(ca):
            if sorted(a["initial_sizes"]) != p.a_inits:
                problems.append(f"pipeline file initial_sizes {a['initial_sizes']} but the "
                                f"curves hold {p.a_inits}")
            if sorted(a["budgets"]) != p.a_budgets:
                problems.append(f"pipeline file budgets {a['budgets']} but the summary holds "
                                f"{p.a_budgets}")
            if a["batch"] != p.a_batch:
                problems.append(f"pipeline file protocol_a.batch {a['batch']}, curves {p.a_batch}")
        if "B" in protos and len(cb):
            if b["batch"] * b["rounds"] != p.b_budget or b["batch"] != p.b_batch:
                problems.append(f"pipeline file protocol B {b['rounds']} × {b['batch']} but the "
                                f"tables hold batch {p.b_batch}, budget {p.b_budget}")
        if ("A" in protos) != bool(len(ca)) or ("B" in protos) != bool(len(cb)):
            problems.append(f"pipeline file protocols {protos} differ from the tables'")
        if len(problems) == before:
            p.source += ", matching the pipeline file"
    return p


def pipeline_config(run: Path, exp: str, problems: list[str]):
    """The experiment's config in the pipeline file named by manifest.json, or None."""
    try:
        import yaml
    except ImportError:
        problems.append("PyYAML missing: the pipeline file was not cross-checked")
        return None
    try:
        manifest = json.loads((run / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    name = manifest.get("pipeline_file")
    if not name:
        return None
    candidates = [Path(name), run.parent.parent / name, Path(__file__).parent.parent / name]
    path = next((c for c in candidates if c.is_file()), None)
    if path is None:
        problems.append(f"the pipeline file {name} (manifest.json) was not found: the protocol "
                        "sizes were not cross-checked")
        return None
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        problems.append(f"{path}: {e}")
        return None
    for section in ("experiments", "stages"):
        for st in doc.get(section) or []:
            if isinstance(st, dict) and st.get("id") == exp:
                return st
    return None


# --------------------------------------------------------------------------------------------
# The loops (run in worker processes)
# --------------------------------------------------------------------------------------------
_X: np.ndarray | None = None
_Y: np.ndarray | None = None


def _init_worker(x, y):
    global _X, _Y
    _X, _Y = x, y
    warnings.filterwarnings("ignore", category=FutureWarning)


@dataclass
class Task:
    protocol: str
    rep: int
    seed: int
    strategy: str
    init: int
    initial: np.ndarray  # row indices
    pool: np.ndarray
    test: np.ndarray
    heldout: np.ndarray
    batch: int
    budget: int
    eval_at: tuple  # evaluate test and held-out accuracy after these numbers of queries
    trees: int
    n_jobs: int
    committee: tuple  # (members, trees, disagreement)


def _state(*words: int) -> int:
    """A 32-bit seed derived from (rep seed, stream, …): the same for every strategy of a rep."""
    return int(np.random.SeedSequence([w & 0xFFFF_FFFF_FFFF_FFFF for w in words])
               .generate_state(1)[0])


def random_sampling(classifier, X_pool, n_instances=1, rng=None):
    """Uniform random queries from a seeded numpy Generator (modAL's query-strategy signature)."""
    idx = rng.choice(X_pool.shape[0], size=n_instances, replace=False)
    return idx, X_pool[idx]


def _p_one(model, X) -> np.ndarray:
    proba = model.predict_proba(X)
    classes = list(model.classes_)
    return proba[:, classes.index(1)] if 1 in classes else np.zeros(len(X))


def run_loop(t: Task) -> dict:
    """One active-learning loop: modAL's learner (and committee) refit every round, the test and
    held-out accuracy at the budgets, and every round's fit and query times."""
    x, y = _X, _Y
    initial, pool = t.initial, t.pool.copy()
    tx, ty = x[t.test], y[t.test]
    hx, hy = x[t.heldout], y[t.heldout]
    np.random.seed(_state(t.seed, TIE_STREAM))  # modAL's tie breaks and bagging use np.random

    def forest(rnd: int, trees: int):
        return RandomForestClassifier(n_estimators=trees, random_state=_state(t.seed, 1 + rnd),
                                      n_jobs=t.n_jobs)

    if t.strategy == "random":
        strategy = functools.partial(random_sampling,
                                     rng=np.random.default_rng(_state(t.seed, TIE_STREAM, 1)))
    elif t.strategy == "qbc":
        strategy = (vote_entropy_sampling if t.committee[2] == "vote_entropy"
                    else max_disagreement_sampling)
    else:
        strategy = {"uncertainty": uncertainty_sampling, "margin": margin_sampling,
                    "entropy": entropy_sampling}[t.strategy]
    kwargs = {} if t.strategy == "random" else {"random_tie_break": True}
    members, member_trees = t.committee[0], t.committee[1]

    t0 = time.perf_counter()
    learner = ActiveLearner(estimator=forest(0, t.trees), query_strategy=strategy,
                            X_training=x[initial], y_training=y[initial])
    committee = None
    if t.strategy == "qbc":
        committee = Committee(
            learner_list=[ActiveLearner(
                estimator=RandomForestClassifier(n_estimators=member_trees,
                                                 random_state=_state(t.seed, 1, 1 + m),
                                                 n_jobs=t.n_jobs),
                X_training=x[initial], y_training=y[initial], bootstrap_init=True)
                for m in range(members)],
            query_strategy=strategy)
    fit_s = time.perf_counter() - t0
    xp = x[pool]
    points = []
    queries, rnd, labelled = 0, 0, len(initial)
    while True:
        last = queries >= t.budget or len(pool) == 0
        # Only the budgets are reported, so only they are evaluated (it saves a tenth of a loop).
        evaluate = last or queries in t.eval_at
        acc = (float(np.mean((_p_one(learner.estimator, tx) > 0.5) == ty)) if evaluate
               else math.nan)
        hacc = (float(np.mean((_p_one(learner.estimator, hx) > 0.5) == hy))
                if len(hy) and evaluate else math.nan)
        point = {"queries": queries, "labelled": labelled, "accuracy": acc,
                 "heldout_accuracy": hacc, "fit_ms": fit_s * 1e3, "score_ms": 0.0}
        points.append(point)
        if last:
            break
        take = min(t.batch, t.budget - queries, len(pool))
        t1 = time.perf_counter()
        asker = committee if committee is not None else learner
        idx, _ = asker.query(xp, n_instances=take, **kwargs)
        point["score_ms"] = (time.perf_counter() - t1) * 1e3
        idx = np.asarray(idx).reshape(-1)
        rows = pool[idx]
        pool, xp = np.delete(pool, idx), np.delete(xp, idx, axis=0)
        rnd += 1
        t2 = time.perf_counter()
        learner.estimator.set_params(random_state=_state(t.seed, 1 + rnd))
        learner.teach(x[rows], y[rows])
        if committee is not None:
            for m, member in enumerate(committee.learner_list):
                member.estimator.set_params(random_state=_state(t.seed, 1 + rnd, 1 + m))
            committee.teach(x[rows], y[rows], bootstrap=True)
        fit_s = time.perf_counter() - t2
        queries += len(rows)
        labelled += len(rows)
    return {"protocol": t.protocol, "rep": t.rep, "strategy": t.strategy, "init": t.init,
            "points": points}


def forest_check(rep: int, seed: int, k: int, rows: np.ndarray, test: np.ndarray,
                 heldout: np.ndarray, repeats: int, trees: int, n_jobs: int) -> dict:
    """The learner alone: forests fit on the same rows a loop starts from, no queries."""
    x, y = _X, _Y
    acc, hacc = [], []
    for r in range(repeats):
        rf = RandomForestClassifier(n_estimators=trees, random_state=_state(seed, 1, 1000 + r),
                                    n_jobs=n_jobs).fit(x[rows], y[rows])
        acc.append(float(np.mean((_p_one(rf, x[test]) > 0.5) == y[test])))
        if len(heldout):
            hacc.append(float(np.mean((_p_one(rf, x[heldout]) > 0.5) == y[heldout])))
    return {"rep": rep, "init": k, "accuracy": float(np.mean(acc)),
            "heldout_accuracy": float(np.mean(hacc)) if hacc else math.nan}


# --------------------------------------------------------------------------------------------
# Statistics and formatting
# --------------------------------------------------------------------------------------------
def nanmean(v) -> float:
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else math.nan


def t_interval(v) -> tuple[float, float, float]:
    """Mean and 95 % Student-t interval of the finite values."""
    v = np.asarray(v, dtype=float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return math.nan, math.nan, math.nan
    m = float(v.mean())
    if len(v) == 1:
        return m, m, m
    half = float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))
    return m, m - half, m + half


def paired(a, b) -> tuple[float, float]:
    """Mean of a − b and the two-sided paired Wilcoxon p over the pairs where both are finite
    (zeros dropped; p = 1 when every pair ties; NaN when there is no pair)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    d = a[ok] - b[ok]
    if len(d) == 0:
        return math.nan, math.nan
    if np.all(d == 0):
        return 0.0, 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        p = float(stats.wilcoxon(a[ok], b[ok], zero_method="wilcox").pvalue)
    return float(d.mean()), p


def at_budget(points: pd.DataFrame, budget: int) -> pd.Series:
    """The last evaluation with queries ≤ budget (reachflow's rule for a cell)."""
    upto = points[points.queries <= budget]
    return upto.iloc[-1] if len(upto) else points.iloc[0]


def round_ms(points: pd.DataFrame, budget: int) -> tuple[float, float]:
    """Mean fit ms over the fits evaluated up to the budget; mean query ms over the rounds that
    asked (queries < budget). The same rule for both tools."""
    upto = points[points.queries <= budget]
    asked = upto[upto.queries < budget]
    return float(upto.fit_ms.mean()), float(asked.score_ms.mean()) if len(asked) else math.nan


def fmt(v, spec=".4f") -> str:
    if v is None or not np.isfinite(v):
        return "–"
    return format(round(float(v), 6) + 0.0, spec).replace("-0.0000", "+0.0000")


def fmt_ci(m, lo, hi) -> str:
    return "–" if not np.isfinite(m) else f"{m:.4f} [{lo:.4f}, {hi:.4f}]"


def fmt_p(p) -> str:
    if p is None or not np.isfinite(p):
        return "–"
    return f"{p:.3f}" if p >= 0.001 else f"{p:.1e}"


# --------------------------------------------------------------------------------------------
# One round of protocol B
# --------------------------------------------------------------------------------------------
def protocol_b_round(x, y, split: Split, batch: int, trees: int, repeats: int = 5) -> list[dict]:
    """Fit on the train rows, predict_proba on the pool, entropy, top `batch`: median of
    `repeats`, with n_jobs 1 and 2. Without pool rows (the run had no protocol B), the
    held-out rows stand in."""
    tr = split.train
    xp = x[split.pool if len(split.pool) else split.heldout]
    out = []
    for nj in (1, 2):
        fit, score = [], []
        for r in range(repeats):
            rf = RandomForestClassifier(n_estimators=trees, random_state=r, n_jobs=nj)
            t0 = time.perf_counter()
            rf.fit(x[tr], y[tr])
            t1 = time.perf_counter()
            entropy_sampling(rf, xp, n_instances=min(batch, len(xp)))
            score.append((time.perf_counter() - t1) * 1e3)
            fit.append((t1 - t0) * 1e3)
        out.append({"n_jobs": nj, "fit": float(np.median(fit)),
                    "score": float(np.median(score)),
                    "total": float(np.median(np.add(fit, score))),
                    "train": len(tr), "pool": len(xp)})
    return out


# --------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------
def versions() -> list[str]:
    def v(dist):
        try:
            return _md.version(dist)
        except _md.PackageNotFoundError:
            return "?"

    return [
        f"- scikit-learn {sklearn.__version__}, modAL-python {v('modAL-python')}, "
        f"numpy {np.__version__}, scipy {scipy.__version__}, pandas {pd.__version__}, "
        f"pyarrow {v('pyarrow')}, Python {platform.python_version()}",
        f"- machine: {platform.platform()}, {platform.machine()}, "
        f"{platform.processor() or 'processor n/a'}, os.cpu_count() = {os.cpu_count()}, "
        f"{load_average()} at start",
    ]


def load_average() -> str:
    try:
        return "load average %.2f %.2f %.2f" % os.getloadavg()
    except OSError:
        return "load average n/a"


def parse_args(argv):
    ap = argparse.ArgumentParser(
        description="Run modAL + scikit-learn on a reachflow run's exported features and splits "
                    "and compare with reachflow's active-learning results.")
    ap.add_argument("run_dir", type=Path, help="a finished reachflow run directory")
    ap.add_argument("--reps", type=int, default=None,
                    help="use the first N repetitions (default: all in the splits table)")
    ap.add_argument("--strategies", default="random,entropy,uncertainty",
                    help=f"comma list of {','.join(ALL_STRATEGIES)} "
                         "(default random,entropy,uncertainty)")
    ap.add_argument("--protocols", default="A",
                    help="comma list of A,B (default A; B is slow in scikit-learn)")
    ap.add_argument("--out", type=Path, default=None, help="also write the Markdown here")
    ap.add_argument("--experiment", default="al",
                    help="the active_learning stage id: tables <id>_splits, <id>_curves, "
                         "<id>_summary (default al)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="loops run at once in worker processes (default: the core count)")
    ap.add_argument("--n-jobs", type=int, default=1,
                    help="threads per forest, scikit-learn's n_jobs (default 1)")
    ap.add_argument("--trees", type=int, default=100, help="trees of the learner (default 100)")
    ap.add_argument("--forest-check", type=int, default=3, metavar="R",
                    help="fit R forests per rep on each loop's starting rows (no queries) to "
                         "compare the learners alone; 0 skips it (default 3)")
    a = ap.parse_args(argv)
    a.strategies = [s.strip() for s in a.strategies.split(",") if s.strip()]
    a.protocols = [p.strip().upper() for p in a.protocols.split(",") if p.strip()]
    bad = [s for s in a.strategies if s not in ALL_STRATEGIES]
    if bad or not a.strategies:
        ap.error(f"unknown strategies {bad}; choose from {', '.join(ALL_STRATEGIES)}")
    if not a.protocols or any(p not in ("A", "B") for p in a.protocols):
        ap.error("--protocols takes A, B or A,B")
    if a.reps is not None and a.reps < 1:
        ap.error("--reps must be at least 1")
    if a.jobs < 1 or a.trees < 1 or a.forest_check < 0:
        ap.error("--jobs and --trees must be at least 1, --forest-check at least 0")
    return a


def build_tasks(args, proto: Protocols, splits: dict[int, Split], reps: list[int],
                problems: list[str]) -> tuple[list[Task], list[tuple]]:
    """The loops to run and the table's cells (protocol, strategy, initial size, budget)."""
    tasks, cells = [], []
    committee = (int(proto.committee.get("members", 5)), int(proto.committee.get("trees", 20)),
                 str(proto.committee.get("disagreement", "vote_entropy")))
    for p in args.protocols:
        if p == "A" and not proto.a_inits or p == "B" and not proto.b_budget:
            problems.append(f"the run has no protocol {p} curves: protocol {p} skipped")
            continue
        budgets = proto.a_budgets if p == "A" else [proto.b_budget]
        batch = proto.a_batch if p == "A" else proto.b_batch
        # The last query count at or below each budget (a multiple of the batch).
        at = tuple(sorted({b // batch * batch for b in budgets} | set(budgets)))
        inits = proto.a_inits if p == "A" else [len(splits[reps[0]].train)]
        for s in args.strategies:
            for k in inits:
                for rep in reps:
                    sp = splits[rep]
                    init, pool = (sp.train[:k], sp.train[k:]) if p == "A" else (sp.train, sp.pool)
                    tasks.append(Task(p, rep, sp.seed, s, k, init, pool, sp.test, sp.heldout,
                                      batch, max(budgets), at, args.trees, args.n_jobs,
                                      committee))
                cells.extend((p, s, k, b) for b in budgets)
    # The long loops first, so the workers stay busy to the end.
    tasks.sort(key=lambda t: (t.protocol != "B", -t.init, t.rep))
    return tasks, cells


def main(argv=None) -> int:
    args = parse_args(argv)
    run, exp = args.run_dir, args.experiment
    warnings.filterwarnings("ignore", category=FutureWarning)
    header = versions()
    problems: list[str] = []
    data = load_candidates(run)
    splits = load_splits(run, exp, data, problems)
    if not splits:
        sys.exit(f"modal_baseline: {run / (exp + '_splits')} holds no repetition")
    curves = read_table(run, f"{exp}_curves")
    summary = read_table(run, f"{exp}_summary")
    proto = read_protocols(run, exp, curves, summary, problems)
    reps = sorted(splits)[: args.reps] if args.reps else sorted(splits)
    if args.reps and args.reps > len(splits):
        problems.append(f"--reps {args.reps} but the splits hold {len(splits)} reps")
    tasks, cells = build_tasks(args, proto, splits, reps, problems)

    # The same-data check: every starting set the run's loops used, per rep.
    check_sizes = list(proto.a_inits)
    if proto.b_budget:
        check_sizes.append(len(splits[reps[0]].train))
    checks = [(rep, splits[rep].seed, k, splits[rep].train[:k], splits[rep].test,
               splits[rep].heldout, args.forest_check, args.trees, args.n_jobs)
              for k in check_sizes for rep in reps] if args.forest_check else []

    fits = sum(t.budget // t.batch + 2 for t in tasks) + len(checks) * args.forest_check
    print(f"modal_baseline: {len(tasks)} loops on {len(reps)} reps (~{fits} forest fits) with "
          f"{args.jobs} worker(s); progress on stderr (--reps N cuts the time)", file=sys.stderr)
    results, checked = [], []
    t_start = time.perf_counter()
    with cf.ProcessPoolExecutor(max_workers=args.jobs, initializer=_init_worker,
                                initargs=(data.x, data.y)) as ex:
        futs = [ex.submit(run_loop, t) for t in tasks]
        futs_check = [ex.submit(forest_check, *c) for c in checks]
        for i, f in enumerate(cf.as_completed(futs), 1):
            results.append(f.result())
            el = time.perf_counter() - t_start
            if i == len(futs) or i % max(1, len(futs) // 20) == 0:
                print(f"  [{i}/{len(futs)} loops] {el:6.0f} s elapsed, "
                      f"~{el / i * (len(futs) - i):.0f} s to go", file=sys.stderr)
        loops_wall = time.perf_counter() - t_start
        checked = [f.result() for f in futs_check]
    wall = time.perf_counter() - t_start

    lines = [f"# modAL + scikit-learn vs reachflow — `{run}`", "",
             _dt.datetime.now().astimezone().isoformat(timespec="seconds"), "", *header,
             f"- data: {len(data.y)} candidates ({data.dropped} left out for a non-finite "
             f"feature), {len(reps)} of {len(splits)} reps; protocol sizes from {proto.source}",
             f"- baseline: modAL ActiveLearner + RandomForestClassifier(n_estimators="
             f"{args.trees}, n_jobs={args.n_jobs}), {args.jobs} loop(s) at once: {len(tasks)} "
             f"loops in {loops_wall:.1f} s wall ({wall:.1f} s with the forest check); "
             f"{load_average()} at the end"]
    try:
        st = json.loads((run / "manifest.json").read_text())["stages"][exp]
        n_rf = curves.groupby(["protocol", "rep", "strategy", "init_size"]).ngroups
        lines.append(f"- reachflow: stage `{exp}` took {st['seconds']:.1f} s wall for all its "
                     f"{n_rf} loops (every strategy and protocol it ran)")
    except (OSError, ValueError, KeyError, TypeError):
        pass
    lines += cell_table(cells, reps, len(splits), results, curves, summary, exp, problems)
    if checked:
        lines += check_table(checked, curves)
    sp0 = splits[reps[0]]
    lines += b_round_line(data, sp0, proto.b_batch or 50, args.trees, curves)
    lines += notes(args)
    if problems:
        lines += ["", "Checks that failed or were skipped:"] + [f"- {m}" for m in problems]
    text = "\n".join(lines) + "\n"
    sys.stdout.write(text)
    if args.out:
        args.out.write_text(text)
    return 0


def cell_table(cells, reps, n_all, results, curves, summary, exp, problems) -> list[str]:
    sk = {(r["protocol"], r["rep"], r["strategy"], r["init"]): pd.DataFrame(r["points"])
          for r in results}
    rf_curves = {key: g.sort_values("queries")
                 for key, g in curves.groupby(["protocol", "rep", "strategy", "init_size"])}
    lines = ["", "| protocol | strategy | k | budget | n | reachflow acc [95 % CI] | "
             "sklearn acc [95 % CI] | Δ rf − sk | Wilcoxon p | reachflow held-out | "
             "sklearn held-out | Δ held-out | p held-out | fit ms rf / sk | query ms rf / sk |",
             "|---|---|--:|--:|--:|---|---|--:|--:|--:|--:|--:|--:|--:|--:|"]
    score_quirk = []
    for (p, s, k, b) in cells:
        v = {n: [] for n in ("rf_acc", "sk_acc", "rf_h", "sk_h", "rf_fit", "rf_q", "rf_q_all",
                             "sk_fit", "sk_q")}
        for rep in reps:
            sc = sk.get((p, rep, s, k))
            if sc is None:
                continue
            e = at_budget(sc, b)
            v["sk_acc"].append(e.accuracy)
            v["sk_h"].append(e.heldout_accuracy)
            f, q = round_ms(sc, b)
            v["sk_fit"].append(f)
            v["sk_q"].append(q)
            rc = rf_curves.get((p, rep, s, k))
            if rc is None:
                v["rf_acc"].append(math.nan)
                v["rf_h"].append(math.nan)
                continue
            e = at_budget(rc, b)
            v["rf_acc"].append(e.accuracy)
            v["rf_h"].append(e.heldout_accuracy)
            f, q = round_ms(rc, b)
            v["rf_fit"].append(f)
            v["rf_q"].append(q)
            v["rf_q_all"].append(float(rc[rc.queries <= b].score_ms.mean()))
        rf_ci, mark = t_interval(v["rf_acc"]), ""
        row = summary[(summary.protocol == p) & (summary.strategy == s)
                      & (summary.init_size == k) & (summary.budget == b)]
        if len(row) and len(reps) == n_all and int(row.n_seeds.iloc[0]) == len(reps):
            r0 = row.iloc[0]
            if abs(r0.accuracy_mean - rf_ci[0]) > 1e-9:
                problems.append(f"{p} {s} k={k} budget {b}: {exp}_summary accuracy_mean "
                                f"{r0.accuracy_mean:.6f} but the curves give {rf_ci[0]:.6f}")
            if abs(r0.fit_ms_mean - nanmean(v["rf_fit"])) > 1e-6:
                problems.append(f"{p} {s} k={k} budget {b}: {exp}_summary fit_ms_mean "
                                f"{r0.fit_ms_mean:.4f} but the curves give "
                                f"{nanmean(v['rf_fit']):.4f}")
            if (abs(r0.score_ms_mean - nanmean(v["rf_q_all"])) < 1e-6
                    and abs(r0.score_ms_mean - nanmean(v["rf_q"])) > 1e-6):
                score_quirk.append((p, s, k, b, r0.score_ms_mean, nanmean(v["rf_q"])))
            rf_ci = (r0.accuracy_mean, r0.accuracy_ci_lo, r0.accuracy_ci_hi)
        elif np.isfinite(rf_ci[0]):
            mark = "*"
        d, pv = paired(v["rf_acc"], v["sk_acc"])
        dh, pvh = paired(v["rf_h"], v["sk_h"])
        lines.append(
            f"| {p} | {s} | {k} | {b} | {len(v['sk_acc'])} | {fmt_ci(*rf_ci)}{mark} | "
            f"{fmt_ci(*t_interval(v['sk_acc']))} | {fmt(d, '+.4f')} | {fmt_p(pv)} | "
            f"{fmt(nanmean(v['rf_h']))} | {fmt(nanmean(v['sk_h']))} | {fmt(dh, '+.4f')} | "
            f"{fmt_p(pvh)} | {fmt(nanmean(v['rf_fit']), '.2f')} / "
            f"{fmt(nanmean(v['sk_fit']), '.1f')} | {fmt(nanmean(v['rf_q']), '.2f')} / "
            f"{fmt(nanmean(v['sk_q']), '.1f')} |")
    worst = max(score_quirk, key=lambda q: q[5] / q[4] if q[4] else 0.0, default=None)
    if worst is not None:
        p, s, k, b, inc, exc = worst
        problems.append(
            f"{exp}_summary.score_ms_mean averages every evaluation up to the budget: at the "
            "largest budget that includes the loop's last evaluation, which asks nothing "
            "(score_ms 0), and at a smaller one the query asked after the budget was reached; "
            f"in {len(score_quirk)} cell(s) it differs from the mean over the rounds that asked, "
            f"most in {p} {s} k={k} budget {b}: {inc:.4g} ms against {exc:.4g} ms (the table "
            "uses the latter rule for both tools)")
    return lines


def check_table(checked, curves) -> list[str]:
    """reachflow's round-0 evaluations against scikit-learn forests on the same rows."""
    df = pd.DataFrame(checked)
    r0 = curves[curves.queries == 0]
    lines = ["", "**The learners alone** (round 0: a forest fit on each loop's starting rows, "
             "no queries; reachflow's from its curves, scikit-learn's the mean of "
             "`--forest-check` forests per rep):", "",
             "| k | n | reachflow acc | sklearn acc | Δ | Wilcoxon p | reachflow held-out | "
             "sklearn held-out | Δ held-out | p held-out |",
             "|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|"]
    for k, g in df.groupby("init"):
        rf_acc, rf_h = [], []
        for rep in g.rep:
            e = r0[(r0.rep == rep) & (r0.init_size == k)]
            # Every strategy of a rep fits the same round-0 forest; take the first.
            rf_acc.append(float(e.accuracy.iloc[0]) if len(e) else math.nan)
            rf_h.append(float(e.heldout_accuracy.iloc[0]) if len(e) else math.nan)
        d, p = paired(rf_acc, g.accuracy)
        dh, ph = paired(rf_h, g.heldout_accuracy)
        lines.append(f"| {k} | {len(g)} | {fmt(nanmean(rf_acc))} | {fmt(g.accuracy.mean())} | "
                     f"{fmt(d, '+.4f')} | {fmt_p(p)} | {fmt(nanmean(rf_h))} | "
                     f"{fmt(g.heldout_accuracy.mean())} | {fmt(dh, '+.4f')} | {fmt_p(ph)} |")
    return lines


def b_round_line(data: Data, sp0: Split, batch: int, trees: int, curves) -> list[str]:
    br = protocol_b_round(data.x, data.y, sp0, batch, trees)
    rf_b = curves[(curves.protocol == "B") & (curves["round"] == 0)
                  & (curves.strategy == "entropy")]
    line = (f"**One round of protocol B** (rep {sp0.rep}: fit on {br[0]['train']} train rows, "
            f"predict_proba on {br[0]['pool']} {'pool' if len(sp0.pool) else 'held-out'} rows, "
            f"entropy, top {batch}; median of 5): "
            + "; ".join(f"sklearn n_jobs={r['n_jobs']}: {r['total']:.1f} ms (fit {r['fit']:.1f} "
                        f"+ query {r['score']:.1f})" for r in br))
    if len(rf_b):
        line += (f"; reachflow, round 0 of its protocol B entropy loops (median over {len(rf_b)} "
                 f"reps): {(rf_b.fit_ms + rf_b.score_ms).median():.1f} ms (fit "
                 f"{rf_b.fit_ms.median():.1f} + query {rf_b.score_ms.median():.1f})")
    else:
        line += "; reachflow: the run has no protocol B entropy loop to compare with"
    return ["", line]


def notes(args) -> list[str]:
    return [
        "", "Notes:",
        "- acc: test accuracy at the budget (the last evaluation with queries ≤ budget), mean "
        "[95 % Student-t interval] over the reps; reachflow's from the summary table (`*`: "
        "recomputed from the curves, because only some reps were used). Δ: mean paired "
        "difference reachflow − sklearn per rep; p: two-sided paired Wilcoxon signed-rank "
        "(scipy, zeros dropped; 1 when every pair ties). Held-out: the same on role `heldout`.",
        "- fit ms: mean over the fits evaluated up to the budget (initial fit included; QBC "
        "includes the committee). query ms: mean over the rounds that asked (predict_proba on "
        "the pool, scoring, selection; modAL's `random` draws without predicting, reachflow's "
        "still predicts the pool). Both tools' figures come from per-round timings with the "
        "same rule. reachflow grows a forest's trees on all cores (rayon) while its loops also "
        f"run in parallel; the baseline runs {args.jobs} loop(s) at once with "
        f"n_jobs={args.n_jobs} per forest. Both are wall-clock times on a shared machine: "
        "compare the load averages above.",
        "- The two tools share the splits, not the randomness (other forest RNGs, tie breaks "
        "and random draws): a Δ near 0 with a large p is agreement. For binary labels "
        "uncertainty, margin and entropy rank the pool alike, so their rows match within each "
        "tool up to tie breaks.",
    ]


if __name__ == "__main__":
    sys.exit(main())
