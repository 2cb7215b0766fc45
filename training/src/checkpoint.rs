//! Training checkpoints, shared by every trainer: the network's and the optimizer's records
//! (burn's format) and a JSON state of the trainer's choosing (its settings and history),
//! which a resume checks before it loads the records.

use crate::{Error, Result};
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::store::ModuleRecord;
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::Path;

const NET_FILE: &str = "field.bpk";
const OPTIM_FILE: &str = "optimizer.bpk";
const STATE_FILE: &str = "state.json";

/// Writes the network, the optimizer and `state` into `dir` (created if missing).
pub fn save<M: Module>(
    dir: &Path,
    net: &M,
    optim: &ModuleOptimizer,
    state: &impl Serialize,
) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::Io(dir.display().to_string(), e))?;
    net.clone()
        .save_file(dir.join(NET_FILE))
        .map_err(|e| record_err(dir, e))?;
    optim
        .save(dir.join(OPTIM_FILE))
        .map_err(|e| record_err(dir, e))?;
    let path = dir.join(STATE_FILE);
    let text = serde_json::to_string_pretty(state).map_err(|e| Error::Model(e.to_string()))?;
    std::fs::write(&path, text).map_err(|e| Error::Io(path.display().to_string(), e))
}

/// The JSON state of the checkpoint in `dir`.
pub fn read_state<S: DeserializeOwned>(dir: &Path) -> Result<S> {
    let path = dir.join(STATE_FILE);
    let text =
        std::fs::read_to_string(&path).map_err(|e| Error::Io(path.display().to_string(), e))?;
    serde_json::from_str(&text).map_err(|e| {
        Error::Model(format!(
            "{}: line {}, column {}: {e}",
            path.display(),
            e.line(),
            e.column()
        ))
    })
}

/// `net` and `optim` with the records of the checkpoint in `dir` loaded into them.
pub fn load<M: Module>(dir: &Path, net: M, optim: ModuleOptimizer) -> Result<(M, ModuleOptimizer)> {
    let record = ModuleRecord::load(dir.join(NET_FILE)).map_err(|e| record_err(dir, e))?;
    let net = net
        .try_load_record(record)
        .map_err(|e| record_err(dir, e))?;
    let optim = optim
        .load(dir.join(OPTIM_FILE))
        .map_err(|e| record_err(dir, e))?;
    Ok((net, optim))
}

fn record_err(dir: &Path, e: impl std::fmt::Display) -> Error {
    Error::Model(format!("checkpoint {}: {e}", dir.display()))
}
