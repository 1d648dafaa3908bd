//! Command bodies of the `pickcell` binary, one module per area.
//! Each returns `anyhow::Result<ExitCode>`; `main` prints errors.

pub mod arm;
pub mod cell;
pub mod firmware;
pub mod link;
pub mod unet;
pub mod vision;

use std::path::Path;

use anyhow::Result;
use pickcell::config::CellConfig;

/// Load the cell config named by `--config`, or the embedded default.
pub fn load_config(path: Option<&Path>) -> Result<CellConfig> {
    Ok(match path {
        Some(p) => CellConfig::load(p)?,
        None => CellConfig::default_cell()?,
    })
}
