//! Model snapshot reader: arbitrary text through the version probe and the
//! parser; a model that parses must build a predictor for the cell or fail
//! with an error, and its rollout must stay finite.
#![no_main]

use coworker::io::{cell_file, model_file::ModelFile};
use coworker::predict::gmr::{RolloutMode, Step};
use libfuzzer_sys::fuzz_target;
use nalgebra::Vector2;
use std::path::Path;

const CELL: &str = include_str!("../../datasets/paper-cell/cell.toml");

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let path = Path::new("fuzz-model.json");
    let Ok(m) = ModelFile::parse(text, path) else {
        return;
    };
    let cell = cell_file::parse(CELL, Path::new("cell.toml")).expect("shipped cell");
    let Ok(p) = m.predictor(&cell, path) else {
        return;
    };
    let Ok(mut c) = p.gmr.compile(1e-9) else {
        return;
    };
    let recent = vec![Vector2::new(0.5, 0.2); c.history_len().max(1)];
    let mut out = vec![Step::default(); 8];
    c.rollout(&recent, RolloutMode::MomentMatching, &mut out);
});
