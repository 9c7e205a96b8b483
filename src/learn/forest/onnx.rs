//! A forest as an ONNX-ML model, for any ONNX runtime (onnxruntime in C++ or Python, tract).
//!
//! The model is one `ai.onnx.ml` `TreeEnsembleClassifier` node (opset 3), as scikit-learn's
//! converter writes a random forest:
//! - input `features`: float32 `[N, d]`, the features in the order the forest was fitted on
//!   (named in the metadata, `feature_names`);
//! - outputs `label`: int64 `[N]` (the most probable class) and `probabilities`: float32
//!   `[N, n_classes]`.
//!
//! Each tree's nodes keep their ids (depth-first, a split's left child right after it); a split
//! is `BRANCH_LEQ` on its `f32` threshold with the left child as the true branch, and NaN goes
//! to the false branch (`nodes_missing_value_tracks_true` 0), as in reachflow's walks. A leaf
//! adds its class fractions divided by the number of trees (aggregate `SUM`, no post-transform),
//! so the probabilities are the mean of the trees' leaves: reachflow's up to float32 rounding.
//!
//! Written with the ONNX protobuf types tract ships (`tract_onnx::pb`) and `prost`.

use prost::Message;
use tract_onnx::pb;

use super::{Forest, ForestError, LEAF};

/// The ONNX IR version written (onnxruntime ≥ 1.10 and tract read it).
const IR_VERSION: i64 = 8;
/// The `ai.onnx.ml` opset of the classifier node.
const ML_OPSET: i64 = 3;
/// The default domain's opset (the graph uses none of its operators).
const ONNX_OPSET: i64 = 17;

fn ints(name: &str, v: Vec<i64>) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Ints as i32,
        ints: v,
        ..Default::default()
    }
}

fn floats(name: &str, v: Vec<f32>) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Floats as i32,
        floats: v,
        ..Default::default()
    }
}

fn strings(name: &str, v: Vec<&str>) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::Strings as i32,
        strings: v.into_iter().map(|s| s.as_bytes().to_vec()).collect(),
        ..Default::default()
    }
}

fn string(name: &str, v: &str) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: pb::attribute_proto::AttributeType::String as i32,
        s: v.as_bytes().to_vec(),
        ..Default::default()
    }
}

/// A tensor value of element type `elem` and shape `dims` (`None`: the batch, named `N`).
fn value(name: &str, elem: pb::tensor_proto::DataType, dims: &[Option<i64>]) -> pb::ValueInfoProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    let dim = dims
        .iter()
        .map(|d| Dimension {
            value: Some(match d {
                Some(n) => Value::DimValue(*n),
                None => Value::DimParam("N".into()),
            }),
            ..Default::default()
        })
        .collect();
    pb::ValueInfoProto {
        name: name.into(),
        r#type: Some(pb::TypeProto {
            value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
                elem_type: elem as i32,
                shape: Some(pb::TensorShapeProto { dim }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

impl Forest {
    /// The forest as an ONNX model (the module's layout), its input features named
    /// `feature_names` (one per feature), `producer_version` recorded as the producer's.
    pub fn to_onnx(
        &self,
        feature_names: &[String],
        producer_version: &str,
    ) -> Result<Vec<u8>, ForestError> {
        if feature_names.len() != self.n_features {
            return Err(ForestError::Predict(format!(
                "the model takes {} features, {} names were given",
                self.n_features,
                feature_names.len()
            )));
        }
        let k = self.n_classes;
        let scale = 1.0 / self.trees.len() as f64;
        let (mut tree_ids, mut node_ids, mut feature_ids) = (vec![], vec![], vec![]);
        let (mut modes, mut values, mut true_ids, mut false_ids) = (vec![], vec![], vec![], vec![]);
        let (mut c_trees, mut c_nodes, mut c_ids, mut c_weights) = (vec![], vec![], vec![], vec![]);
        for (ti, t) in self.trees.iter().enumerate() {
            let weights_before = c_trees.len();
            for (ni, n) in t.nodes.iter().enumerate() {
                tree_ids.push(ti as i64);
                node_ids.push(ni as i64);
                if n.feature == LEAF {
                    modes.push("LEAF");
                    feature_ids.push(0);
                    values.push(0.0);
                    true_ids.push(0);
                    false_ids.push(0);
                    let leaf = n.next as usize;
                    let fractions = &t.values[leaf * k..(leaf + 1) * k];
                    if k == 2 {
                        // Two classes as onnxruntime and tract read them (scikit-learn's
                        // converter writes them so too): one weight a leaf, p(class 1), under
                        // class id 0; left out where it is 0, so every weight is positive and
                        // the label is p(class 1) > 0.5, the probabilities [1 − p, p].
                        if fractions[1] != 0.0 {
                            c_trees.push(ti as i64);
                            c_nodes.push(ni as i64);
                            c_ids.push(0);
                            c_weights.push((fractions[1] * scale) as f32);
                        }
                    } else {
                        for (c, v) in fractions.iter().enumerate() {
                            c_trees.push(ti as i64);
                            c_nodes.push(ni as i64);
                            c_ids.push(c as i64);
                            c_weights.push((v * scale) as f32);
                        }
                    }
                } else {
                    modes.push("BRANCH_LEQ");
                    feature_ids.push(n.feature as i64);
                    values.push(n.threshold);
                    true_ids.push(ni as i64 + 1);
                    false_ids.push(n.next as i64);
                }
            }
            if c_trees.len() == weights_before {
                // A tree of class-0 leaves only: tract wants every tree among the weights' trees.
                let leaf = t.nodes.iter().position(|n| n.feature == LEAF).unwrap_or(0);
                c_trees.push(ti as i64);
                c_nodes.push(leaf as i64);
                c_ids.push(0);
                c_weights.push(0.0);
            }
        }
        let n_nodes = tree_ids.len();
        // Two classes: the label is computed from the probabilities (p(class 1) > 0.5) by the
        // graph itself, as runtimes disagree on the classifier's own label for two classes
        // (tract takes the larger of its two raw scores, which for this layout is class 0).
        let own_label = if k == 2 { "forest_label" } else { "label" };
        let node = pb::NodeProto {
            input: vec!["features".into()],
            output: vec![own_label.into(), "probabilities".into()],
            name: "forest".into(),
            op_type: "TreeEnsembleClassifier".into(),
            domain: "ai.onnx.ml".into(),
            attribute: vec![
                ints("classlabels_int64s", (0..k as i64).collect()),
                ints("nodes_treeids", tree_ids),
                ints("nodes_nodeids", node_ids),
                ints("nodes_featureids", feature_ids),
                strings("nodes_modes", modes),
                floats("nodes_values", values),
                ints("nodes_truenodeids", true_ids),
                ints("nodes_falsenodeids", false_ids),
                ints("nodes_missing_value_tracks_true", vec![0; n_nodes]),
                ints("class_treeids", c_trees),
                ints("class_nodeids", c_nodes),
                ints("class_ids", c_ids),
                floats("class_weights", c_weights),
                string("post_transform", "NONE"),
            ],
            ..Default::default()
        };
        use pb::tensor_proto::DataType;
        let d = self.n_features as i64;
        let mut nodes = vec![node];
        let mut initializer = Vec::new();
        if k == 2 {
            let op = |op: &str, input: &[&str], output: &str, attribute| pb::NodeProto {
                input: input.iter().map(|s| s.to_string()).collect(),
                output: vec![output.into()],
                name: output.into(),
                op_type: op.into(),
                attribute,
                ..Default::default()
            };
            nodes.push(op(
                "Gather",
                &["probabilities", "class_1"],
                "p_class_1",
                vec![pb::AttributeProto {
                    name: "axis".into(),
                    r#type: pb::attribute_proto::AttributeType::Int as i32,
                    i: 1,
                    ..Default::default()
                }],
            ));
            nodes.push(op("Greater", &["p_class_1", "half"], "is_class_1", vec![]));
            nodes.push(op(
                "Cast",
                &["is_class_1"],
                "label",
                vec![pb::AttributeProto {
                    name: "to".into(),
                    r#type: pb::attribute_proto::AttributeType::Int as i32,
                    i: DataType::Int64 as i64,
                    ..Default::default()
                }],
            ));
            initializer.push(pb::TensorProto {
                name: "class_1".into(),
                data_type: DataType::Int64 as i32,
                int64_data: vec![1],
                ..Default::default()
            });
            initializer.push(pb::TensorProto {
                name: "half".into(),
                data_type: DataType::Float as i32,
                float_data: vec![0.5],
                ..Default::default()
            });
        }
        let graph = pb::GraphProto {
            node: nodes,
            initializer,
            name: "reachflow_forest".into(),
            input: vec![value("features", DataType::Float, &[None, Some(d)])],
            output: vec![
                value("label", DataType::Int64, &[None]),
                value("probabilities", DataType::Float, &[None, Some(k as i64)]),
            ],
            doc_string: format!(
                "reachflow random forest: {} trees, {} features, {} classes; probabilities are \
                 the mean of the trees' leaf class fractions",
                self.trees.len(),
                self.n_features,
                k
            ),
            ..Default::default()
        };
        let meta = |key: &str, value: String| pb::StringStringEntryProto {
            key: key.into(),
            value,
        };
        let model = pb::ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![
                pb::OperatorSetIdProto {
                    domain: "".into(),
                    version: ONNX_OPSET,
                },
                pb::OperatorSetIdProto {
                    domain: "ai.onnx.ml".into(),
                    version: ML_OPSET,
                },
            ],
            producer_name: "reachflow".into(),
            producer_version: producer_version.into(),
            graph: Some(graph),
            metadata_props: vec![
                meta("feature_names", feature_names.join(",")),
                meta("reachflow_version", producer_version.into()),
                meta("n_trees", self.trees.len().to_string()),
                meta(
                    "classes",
                    (0..k).map(|c| c.to_string()).collect::<Vec<_>>().join(","),
                ),
            ],
            ..Default::default()
        };
        Ok(model.encode_to_vec())
    }
}

#[cfg(test)]
mod tests {
    use crate::learn::forest::tests::circle;
    use crate::learn::forest::{Dataset, Forest, ForestConfig};
    use tract_onnx::prelude::*;

    #[test]
    fn tract_runs_the_exported_forest_to_reachflows_probabilities() {
        let (x, y) = circle(300, 31);
        let data = Dataset {
            x: &x,
            n_features: 4,
            y: &y,
        };
        let f = Forest::fit(data, 2, &ForestConfig::default()).unwrap();
        let names: Vec<String> = ["a", "b", "c", "d"].map(String::from).to_vec();
        let bytes = f.to_onnx(&names, "test").unwrap();
        let (rows, _) = circle(500, 32);
        let n = rows.len() / 4;
        let model = tract_onnx::onnx()
            .model_for_read(&mut bytes.as_slice())
            .unwrap()
            .with_input_fact(0, f32::fact([n, 4]).into())
            .unwrap()
            .into_optimized()
            .unwrap()
            .into_runnable()
            .unwrap();
        let input: Tensor =
            tract_ndarray::Array2::from_shape_vec((n, 4), rows.iter().map(|&v| v as f32).collect())
                .unwrap()
                .into();
        let out = model.run(tvec!(input.into())).unwrap();
        // tract may hand int64 back as its dimension type.
        let labels = out[0].cast_to::<i64>().unwrap().into_owned();
        let labels = labels.to_plain_array_view::<i64>().unwrap();
        let probs = out[1].to_plain_array_view::<f32>().unwrap();
        let want = f.predict_proba(&rows).unwrap();
        let classes = f.predict(&rows).unwrap();
        let mut worst = 0.0f64;
        for r in 0..n {
            for c in 0..2 {
                worst = worst.max((probs[[r, c]] as f64 - want[2 * r + c]).abs());
            }
            // Ties (p = 0.5) may break either way in float32.
            if (want[2 * r + 1] - 0.5).abs() > 1e-6 {
                assert_eq!(labels[r], classes[r] as i64, "row {r}");
            }
        }
        assert!(worst <= 1e-6, "largest difference {worst}");
    }
}
