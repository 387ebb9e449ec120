//! A path-scoped view of a checkpoint, after candle's `VarBuilder`: each module names its keys
//! relative to its own path once (`vars.pp("encoder").pp("layer").pp(i)`), and every tensor it
//! hands out is recorded under its full key. The record of a load is the model's parameter list
//! (for the optimizer and for saving) and its buffer list (BatchNorm running statistics), so a key
//! path is written in one place only: where the module loads it. The record names each tensor as
//! the file does ([`WeightStore::file_name`]): a model saves under the names it was loaded from.

use super::Named;
use crate::device::Device;
use crate::error::Result;
use crate::tensor::Tensor;
use crate::weights::WeightStore;
use std::sync::{Arc, Mutex};

/// A non-trained tensor that a module replaces as it runs (a BatchNorm running statistic): the
/// module and the record share the cell, so a save reads the current value.
pub type BufferCell = Arc<Mutex<Tensor>>;

/// What a load handed out, in load order.
#[derive(Clone, Default)]
pub struct Record {
    pub params: Named,
    pub buffers: Vec<(String, BufferCell)>,
}

impl Record {
    /// The buffers' current values under their keys.
    pub fn buffer_values(&self) -> Named {
        self.buffers
            .iter()
            .map(|(k, c)| (k.clone(), lock(c).clone()))
            .collect()
    }
}

/// The value of a buffer cell (a poisoned lock still holds a whole tensor).
pub fn lock(c: &BufferCell) -> std::sync::MutexGuard<'_, Tensor> {
    c.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// `ws` seen from the key path `path`, recording into a record shared by all its sub-paths.
#[derive(Clone)]
pub struct Vars<'a> {
    ws: &'a WeightStore,
    dev: &'a Device,
    path: String,
    record: Arc<Mutex<Record>>,
}

impl<'a> Vars<'a> {
    /// The root path of `ws` (keys as the file names them).
    pub fn new(ws: &'a WeightStore, dev: &'a Device) -> Vars<'a> {
        Vars {
            ws,
            dev,
            path: String::new(),
            record: Default::default(),
        }
    }

    /// The sub-path `name` ("encoder", a layer index, or a dotted "attention.output").
    pub fn pp(&self, name: impl std::fmt::Display) -> Vars<'a> {
        let name = name.to_string();
        Vars {
            path: match self.path.is_empty() {
                true => name,
                false => format!("{}.{name}", self.path),
            },
            ..self.clone()
        }
    }

    /// The sub-path given by a key prefix that ends with a dot ("backbone."), or the root for "".
    pub fn prefixed(&self, prefix: &str) -> Vars<'a> {
        match prefix.strip_suffix('.') {
            Some(p) => self.pp(p),
            None if prefix.is_empty() => self.clone(),
            None => self.pp(prefix),
        }
    }

    pub fn device(&self) -> &'a Device {
        self.dev
    }

    /// The full key of `name` under this path.
    pub fn key(&self, name: &str) -> String {
        match self.path.is_empty() {
            true => name.to_string(),
            false => format!("{}.{name}", self.path),
        }
    }

    /// Whether the file holds `name` under this path.
    pub fn contains(&self, name: &str) -> bool {
        self.ws.contains(&self.key(name))
    }

    /// The parameter `name` of `shape` (missing keys name the closest present one; wrong shapes
    /// give both shapes).
    pub fn get(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let key = self.key(name);
        let t = self.ws.tensor(self.dev, &key, shape)?;
        let stored = self.ws.file_name(&key).to_string();
        self.lock().params.push((stored, t.clone()));
        Ok(t)
    }

    /// `get` where the file holds `name`, None where it does not.
    pub fn get_opt(&self, name: &str, shape: &[usize]) -> Result<Option<Tensor>> {
        match self.contains(name) {
            true => self.get(name, shape).map(Some),
            false => Ok(None),
        }
    }

    /// The buffer `name` of `shape`: loaded like a parameter, recorded as a buffer.
    pub fn buffer(&self, name: &str, shape: &[usize]) -> Result<BufferCell> {
        let key = self.key(name);
        let cell = Arc::new(Mutex::new(self.ws.tensor(self.dev, &key, shape)?));
        let stored = self.ws.file_name(&key).to_string();
        self.lock().buffers.push((stored, cell.clone()));
        Ok(cell)
    }

    /// Everything handed out so far, by every path of this load.
    pub fn record(&self) -> Record {
        self.lock().clone()
    }

    /// How many parameters the load has handed out so far (for `params_since`).
    pub fn mark(&self) -> usize {
        self.lock().params.len()
    }

    /// The parameters handed out since `mark`: what one module's load took.
    pub fn params_since(&self, mark: usize) -> Named {
        self.lock().params[mark..].to_vec()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Record> {
        self.record
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}
