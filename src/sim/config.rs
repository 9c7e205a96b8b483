//! Orchard configurations: the named parameter sets the simulator plants a row from.
//!
//! A configuration gives, for every quantity a grower would tell orchards apart by, the range a
//! session draws it from (uniformly, once a session): the fruiting wall's distance from the
//! platform, how far it drifts and undulates along the row, tree spacing and height, leaf
//! density, crop load and colour, the distance to the next row, and the platform's advance a
//! frame. [`OrchardConfig::standard`] is the built-in orchard (docs/design.md §3.3) and draws
//! exactly what the simulator drew before configurations existed, so its recordings are
//! unchanged. The others ([`BUILT_IN`]) change what the grower would see, and all stay in the
//! paper's regime (a large share of the fruit outside the arm's envelope):
//!
//! | name | what differs from `standard` |
//! |---|---|
//! | `young_narrow` | young trees in a narrow wall: low canopy (0.6–0.8 m above the camera), sparse leaves, a light crop of 4–7 apples a tree, trees 0.6–0.75 m apart, the wall a little nearer (1.10–1.22 m) |
//! | `tall_dense` | a tall dense wall: canopy 1.45–1.7 m above the camera (much of it above the arm's reach), dense leaves, a heavy crop of 20–28 apples a tree, mostly red fruit |
//! | `varying_distance` | the wall's distance swings widely: mean 1.15–1.40 m, drifting ±0.30–0.42 m over 3–5 m of row, so a session passes from too near to out of reach |
//!
//! A file of parameters (YAML, the fields of [`OrchardConfig`]) gives any other configuration;
//! `reachflow simulate --config NAME|FILE` and the `configs:` list of `generate:` take either.
//! The configuration is recorded in each session's `session` metadata record (`config`, and the
//! parameters as JSON in `config_json`) and read back into the `<source>_sessions` table's
//! `config` column.

use std::path::Path;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A range `[low, high]` a session draws a quantity from, uniformly.
pub type Range = [f64; 2];

/// The parameters of an orchard configuration: the ranges a session's row is drawn from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct OrchardConfig {
    /// Its name: letters, digits, `_` and `-` (it names the recorded files and sessions).
    pub name: String,
    /// What it is, in a grower's words.
    #[serde(default)]
    pub description: String,
    /// Mean distance from the camera to the fruiting wall's plane (m).
    pub wall_distance_m: Range,
    /// Amplitude of the wall's slow drift toward and away from the platform along the row (m).
    pub wall_drift_m: Range,
    /// Length of row over which the drift repeats (m).
    pub wall_drift_period_m: Range,
    /// Amplitude of the wall's shorter undulation (m).
    pub wall_undulation_m: Range,
    /// Lean of the wall: its distance changes by this much a metre of height.
    pub wall_lean: Range,
    /// Distance between trees along the row (m).
    pub tree_spacing_m: Range,
    /// Height of the canopy's top above the camera (m; the camera is 1.0–1.2 m above ground).
    pub canopy_top_m: Range,
    /// Leaf density (1 ≈ a mature fruiting wall).
    pub leaf_density: Range,
    /// Apples a tree (each tree draws 0.6–1.4 times the session's value).
    pub apples_per_tree: Range,
    /// Share of red apples (the rest are blush-yellow).
    pub red_share: Range,
    /// Distance from the camera to the next row's wall (m; beyond the depth range at ≥ 4.5).
    pub next_row_distance_m: Range,
    /// The platform's advance between frames (m).
    pub station_step_m: f64,
}

/// The configurations reachflow ships, by name.
pub const BUILT_IN: [&str; 4] = ["standard", "young_narrow", "tall_dense", "varying_distance"];

/// Why a configuration cannot be used: what is wrong, and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// Neither a built-in name nor a readable file.
    #[error(
        "`{0}` is neither a built-in orchard configuration ({built_in}) nor a file of parameters",
        built_in = BUILT_IN.join(", ")
    )]
    Unknown(String),
    /// The file could not be read or parsed.
    #[error("orchard configuration {file}: {message}")]
    File {
        /// The file.
        file: String,
        /// What went wrong (with the line, when the parser gives one).
        message: String,
    },
    /// A parameter is out of its bounds.
    #[error("orchard configuration `{name}`: `{field}` {message}")]
    Invalid {
        /// The configuration.
        name: String,
        /// The parameter.
        field: &'static str,
        /// What is wrong, with the bounds.
        message: String,
    },
}

impl OrchardConfig {
    /// The built-in orchard (docs/design.md §3.3), as recorded before configurations existed.
    pub fn standard() -> Self {
        OrchardConfig {
            name: "standard".into(),
            description: "a mature fruiting wall at 1.19–1.31 m whose distance drifts \
                          ±0.14–0.24 m along the row; canopy 1.0–1.25 m above the camera"
                .into(),
            wall_distance_m: [1.19, 1.31],
            wall_drift_m: [0.14, 0.24],
            wall_drift_period_m: [4.0, 8.0],
            wall_undulation_m: [0.0, 0.06],
            wall_lean: [-0.06, 0.06],
            tree_spacing_m: [0.8, 1.0],
            canopy_top_m: [1.0, 1.25],
            leaf_density: [1.0, 1.3],
            apples_per_tree: [12.0, 18.0],
            red_share: [0.35, 0.95],
            next_row_distance_m: [4.7, 5.2],
            station_step_m: super::scene::DEFAULT_STATION_STEP_M,
        }
    }

    /// A built-in configuration by name ([`BUILT_IN`]).
    pub fn named(name: &str) -> Option<Self> {
        let s = Self::standard();
        let c = match name {
            "standard" => s,
            "young_narrow" => OrchardConfig {
                name: name.into(),
                description: "young trees in a narrow wall: low sparse canopy, light crop, \
                              trees close together"
                    .into(),
                wall_distance_m: [1.10, 1.22],
                canopy_top_m: [0.6, 0.8],
                leaf_density: [0.55, 0.75],
                apples_per_tree: [4.0, 7.0],
                tree_spacing_m: [0.6, 0.75],
                ..s
            },
            "tall_dense" => OrchardConfig {
                name: name.into(),
                description: "a tall dense wall: canopy well above the arm's reach, dense \
                              leaves, heavy crop of mostly red fruit"
                    .into(),
                canopy_top_m: [1.45, 1.7],
                leaf_density: [1.5, 1.8],
                apples_per_tree: [20.0, 28.0],
                red_share: [0.7, 0.95],
                ..s
            },
            "varying_distance" => OrchardConfig {
                name: name.into(),
                description: "a wall whose distance swings widely along the row, from too \
                              near to out of reach"
                    .into(),
                wall_distance_m: [1.15, 1.40],
                wall_drift_m: [0.30, 0.42],
                wall_drift_period_m: [3.0, 5.0],
                ..s
            },
            _ => return None,
        };
        Some(c)
    }

    /// A built-in configuration by name, or else the parameters in the YAML file `spec`;
    /// checked.
    pub fn resolve(spec: &str) -> Result<Self, ConfigError> {
        let c = match Self::named(spec) {
            Some(c) => c,
            None => {
                let path = Path::new(spec);
                if !path.is_file() {
                    return Err(ConfigError::Unknown(spec.to_string()));
                }
                let text = std::fs::read_to_string(path).map_err(|e| ConfigError::File {
                    file: spec.to_string(),
                    message: e.to_string(),
                })?;
                parse(&text).map_err(|message| ConfigError::File {
                    file: spec.to_string(),
                    message,
                })?
            }
        };
        c.check()?;
        Ok(c)
    }

    /// Whether every parameter is finite, ordered and within what the simulator can plant.
    pub fn check(&self) -> Result<(), ConfigError> {
        let bad = |field: &'static str, message: String| {
            Err(ConfigError::Invalid {
                name: self.name.clone(),
                field,
                message,
            })
        };
        let name_ok = !self.name.is_empty()
            && self.name.len() <= 64
            && self
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !name_ok {
            return bad(
                "name",
                format!(
                    "`{}` must be 1–64 letters, digits, `_` or `-` (it names files)",
                    self.name
                ),
            );
        }
        let ranges: [(&'static str, Range, f64, f64); 11] = [
            ("wall_distance_m", self.wall_distance_m, 0.6, 3.0),
            ("wall_drift_m", self.wall_drift_m, 0.0, 1.0),
            ("wall_drift_period_m", self.wall_drift_period_m, 0.5, 100.0),
            ("wall_undulation_m", self.wall_undulation_m, 0.0, 0.3),
            ("wall_lean", self.wall_lean, -0.5, 0.5),
            ("tree_spacing_m", self.tree_spacing_m, 0.3, 5.0),
            ("canopy_top_m", self.canopy_top_m, 0.2, 3.0),
            ("leaf_density", self.leaf_density, 0.0, 4.0),
            ("apples_per_tree", self.apples_per_tree, 0.0, 80.0),
            ("red_share", self.red_share, 0.0, 1.0),
            ("next_row_distance_m", self.next_row_distance_m, 2.0, 20.0),
        ];
        for (field, [lo, hi], min, max) in ranges {
            if !(lo.is_finite() && hi.is_finite()) || lo > hi || lo < min || hi > max {
                return bad(
                    field,
                    format!(
                        "is [{lo}, {hi}]; it must be [low, high] with {min} ≤ low ≤ high ≤ {max}"
                    ),
                );
            }
        }
        let step = self.station_step_m;
        if !(step.is_finite() && (0.01..=1.0).contains(&step)) {
            return bad(
                "station_step_m",
                format!("is {step}; it must lie in 0.01–1.0 m"),
            );
        }
        if self.next_row_distance_m[0] <= self.wall_distance_m[1] + self.wall_drift_m[1] + 1.0 {
            return bad(
                "next_row_distance_m",
                "must lie at least 1 m beyond the front wall's farthest reach \
                 (wall_distance_m + wall_drift_m)"
                    .into(),
            );
        }
        Ok(())
    }

    /// Whether this is the built-in orchard, whose recordings keep their pre-configuration
    /// names and seeds.
    pub fn is_standard(&self) -> bool {
        *self == Self::standard()
    }

    /// The seed a session of this configuration plants from: the run's seed for `standard`,
    /// else mixed with the name, so that two configurations' sessions do not share their draws.
    pub fn scene_seed(&self, seed: u64) -> u64 {
        if self.is_standard() {
            return seed;
        }
        let h = self.name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
        super::scene::splitmix64(seed ^ h)
    }

    /// The parameters as one line of JSON (the `config_json` metadata entry).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// The configuration in YAML `text` (JSON is YAML too).
fn parse(text: &str) -> Result<OrchardConfig, String> {
    let node = crate::yaml::parse(text).map_err(|errors| {
        errors
            .iter()
            .map(|e| e.to_string())
            .collect::<Vec<_>>()
            .join("; ")
    })?;
    let (value, _) = crate::yaml::to_json(&node);
    serde_json::from_value(value).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_built_in_configuration_is_valid_and_named_as_listed() {
        for name in BUILT_IN {
            let c = OrchardConfig::named(name).expect(name);
            assert_eq!(c.name, name);
            c.check().expect(name);
            assert_eq!(OrchardConfig::resolve(name).unwrap(), c);
        }
        assert!(OrchardConfig::standard().is_standard());
        assert!(!OrchardConfig::named("tall_dense").unwrap().is_standard());
        assert_eq!(OrchardConfig::standard().scene_seed(7), 7);
        assert_ne!(OrchardConfig::named("tall_dense").unwrap().scene_seed(7), 7);
    }

    #[test]
    fn a_file_of_parameters_is_read_and_a_bad_one_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = OrchardConfig::named("tall_dense").unwrap();
        c.name = "my_block".into();
        let p = dir.path().join("block.yaml");
        std::fs::write(&p, serde_json::to_string_pretty(&c).unwrap()).unwrap();
        assert_eq!(OrchardConfig::resolve(p.to_str().unwrap()).unwrap(), c);

        c.canopy_top_m = [1.8, 1.2];
        std::fs::write(&p, serde_json::to_string_pretty(&c).unwrap()).unwrap();
        let e = OrchardConfig::resolve(p.to_str().unwrap()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "orchard configuration `my_block`: `canopy_top_m` is [1.8, 1.2]; it must be [low, \
             high] with 0.2 ≤ low ≤ high ≤ 3"
        );
        std::fs::write(&p, "name: x\nwall_distance_m: [1, 2]\nbogus: 3\n").unwrap();
        let e = OrchardConfig::resolve(p.to_str().unwrap()).unwrap_err();
        assert!(
            e.to_string()
                .starts_with(&format!("orchard configuration {}:", p.display())),
            "{e}"
        );
        let e = OrchardConfig::resolve("no_such_orchard").unwrap_err();
        assert!(e.to_string().contains("young_narrow"), "{e}");
    }
}
