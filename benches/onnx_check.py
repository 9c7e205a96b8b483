#!/usr/bin/env python3
"""reachflow's probabilities against onnxruntime's on the same candidates.

    reachflow model export MODEL.json --out MODEL.onnx
    reachflow export RUN --table features --format parquet --out FEATURES/
    reachflow predict MODEL.json FEATURES/features.parquet --out PRED.csv
    python3 benches/onnx_check.py MODEL.onnx FEATURES/features.parquet PRED.csv

Runs MODEL.onnx with onnxruntime on the features (float32, in the order the model's metadata
`feature_names` gives), matches its p(reachable) with reachflow's by candidate_id, and prints
the largest difference and how many labels differ where reachflow's p is not 0.5. Exits 1 when
a probability differs by more than 1e-6. Needs onnxruntime, pandas and pyarrow (pip install
onnxruntime -r benches/requirements.txt). Also a template for a Python node calling the model.
"""
import sys

import numpy as np
import onnxruntime as ort
import pandas as pd

TOLERANCE = 1e-6


def main(model_path, features_path, predictions_path):
    session = ort.InferenceSession(model_path, providers=["CPUExecutionProvider"])
    meta = session.get_modelmeta().custom_metadata_map
    names = meta["feature_names"].split(",")
    features = pd.read_parquet(features_path)
    x = features[names].to_numpy(dtype=np.float32)
    label, proba = session.run(["label", "probabilities"], {"features": x})
    ours = pd.read_csv(predictions_path, dtype={"candidate_id": "uint64"})
    theirs = pd.DataFrame(
        {"candidate_id": features["candidate_id"].astype("uint64"), "p_onnx": proba[:, 1],
         "label_onnx": label})
    both = ours.merge(theirs, on="candidate_id", how="inner")
    if len(both) != len(ours) or len(both) != len(features):
        print(f"matched {len(both)} of {len(ours)} predictions and {len(features)} candidates")
        return 1
    diff = (both["p_reachable"] - both["p_onnx"]).abs()
    decided = (both["p_reachable"] - 0.5).abs() > 1e-6
    labels_differ = int(((both["p_reachable"] > 0.5) != (both["label_onnx"] == 1))[decided].sum())
    print(f"onnxruntime {ort.__version__}, {model_path} (reachflow "
          f"{meta.get('reachflow_version', '?')}, {meta.get('n_trees', '?')} trees): "
          f"{len(both)} candidates, largest |p difference| {diff.max():.3g} "
          f"(mean {diff.mean():.3g}), labels differing {labels_differ}")
    return 0 if diff.max() <= TOLERANCE and labels_differ == 0 else 1


if __name__ == "__main__":
    if len(sys.argv) != 4:
        print(__doc__)
        sys.exit(2)
    sys.exit(main(*sys.argv[1:]))
