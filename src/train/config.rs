//! Training configuration, read from TOML or JSON (`dino-sd train --config FILE`). The recipe
//! chooses between the paper's text and the authors' code where they differ (runner_dinosd.py,
//! augmentation/).

use crate::error::{Error, Result};
use crate::model::dinosd::DinoSdConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Recipe {
    /// The paper: SILog lambda 0.85 on the clean depth, decoder lr 2e-5, AugMix width 3.
    #[default]
    Paper,
    /// The authors' code: sqrt SILog lambda 0.5 on the mean of clean and AugMix depths, decoder lr
    /// 5e-5, AugMix width 2 with their normalisation quirk.
    Reference,
}

/// Where training samples come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DataSource {
    /// A SurroundDepth-layout directory (`dino-sd synth` writes one) and its split.
    Dir {
        path: PathBuf,
        #[serde(default = "default_split")]
        split: String,
        /// Model input (width, height), multiples of 14; None keeps the stored image size.
        #[serde(default)]
        size: Option<(u32, u32)>,
    },
}

fn default_split() -> String {
    "train".into()
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    pub data: Option<DataSource>,
    pub model: DinoSdConfig,
    /// A DINOv2 or Depth Anything checkpoint (file or directory) for the encoder and DPT; the
    /// attention blocks start fresh. None: everything starts fresh.
    pub init: Option<PathBuf>,
    pub recipe: Recipe,
    pub steps: u64,
    /// Passes over the data; when set, steps = epochs * ceil(samples / samples_per_step).
    pub epochs: Option<u64>,
    pub samples_per_step: usize,
    pub grad_accum: usize,
    pub checkpoint_every: u64,
    pub out: PathBuf,
    pub lr_encoder: f32,
    /// None: the recipe's (paper 2e-5, reference 5e-5).
    pub lr_decoder: Option<f32>,
    pub weight_decay: f32,
    /// CosineAnnealingWarmRestarts T_0 in steps; None: half the steps (the authors' len(loader)//2).
    pub restart_steps: Option<u64>,
    pub eta_min: f32,
    pub augmix: bool,
    /// Consecutive non-finite steps before the run stops.
    pub max_bad_steps: u32,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            data: None,
            model: DinoSdConfig::default(),
            init: None,
            recipe: Recipe::Paper,
            steps: 1000,
            epochs: None,
            samples_per_step: 1,
            grad_accum: 1,
            checkpoint_every: 500,
            out: PathBuf::from("out/train"),
            lr_encoder: 5e-6,
            lr_decoder: None,
            weight_decay: 0.01,
            restart_steps: None,
            eta_min: 0.0,
            augmix: true,
            max_bad_steps: 5,
            seed: 0,
        }
    }
}

impl TrainConfig {
    pub fn lr_decoder(&self) -> f32 {
        self.lr_decoder.unwrap_or(match self.recipe {
            Recipe::Paper => 2e-5,
            Recipe::Reference => 5e-5,
        })
    }

    pub fn t0(&self) -> u64 {
        self.restart_steps.unwrap_or(self.steps / 2).max(1)
    }

    /// Reads TOML (`.toml`) or JSON (anything else).
    pub fn from_file(path: &Path) -> Result<TrainConfig> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::BadFile {
            path: path.display().to_string(),
            message: format!("cannot read: {e}"),
        })?;
        let bad = |m: String| Error::BadFile {
            path: path.display().to_string(),
            message: m,
        };
        let cfg: TrainConfig = if path.extension().is_some_and(|e| e == "toml") {
            toml::from_str(&text).map_err(|e| bad(format!("not a valid training config: {e}")))?
        } else {
            serde_json::from_str(&text)
                .map_err(|e| bad(format!("not a valid training config: {e}")))?
        };
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        self.model.validate()?;
        let bad = |m: String| Err(Error::Config(m));
        if self.samples_per_step == 0 || self.grad_accum == 0 {
            return bad("samples_per_step and grad_accum must be at least 1".into());
        }
        if self.steps == 0 && self.epochs.is_none() {
            return bad("steps (or epochs) must be at least 1".into());
        }
        if !(self.lr_encoder >= 0.0 && self.lr_decoder() > 0.0) {
            return bad(format!(
                "learning rates must be positive, got encoder {} decoder {}",
                self.lr_encoder,
                self.lr_decoder()
            ));
        }
        if self.max_bad_steps == 0 {
            return bad("max_bad_steps must be at least 1".into());
        }
        Ok(())
    }
}
