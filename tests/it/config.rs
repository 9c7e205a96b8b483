//! Pipeline-file validation tests (being written).
