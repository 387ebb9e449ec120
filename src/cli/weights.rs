//! The weights arguments shared by `infer`, `eval`, `submit` and `convert`, and `dino-sd convert`.

use crate::infer::Predictor;
use crate::model::published::LoadOptions;
use crate::Device;
use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args, Clone)]
pub struct WeightsArgs {
    /// The model: a dino-sd checkpoint, the authors' runner folder `weights_N/` (or its
    /// encoder.pth and depth.pth, each after its own --weights), a Depth Anything checkpoint
    /// (.pth or transformers folder, run per view), or a Hugging Face repo id ORG/NAME[@REV].
    #[arg(long = "weights", required = true)]
    pub weights: Vec<PathBuf>,
    /// Load even when the checkpoint holds tensors no module uses (listed in a warning); without
    /// it such a load fails naming them.
    #[arg(long)]
    pub allow_unused_keys: bool,
}

impl WeightsArgs {
    pub fn options(&self) -> LoadOptions {
        LoadOptions {
            allow_unused: self.allow_unused_keys,
        }
    }

    /// The predictor of these weights; the load's notes go to stderr.
    pub fn predictor(&self, dev: &Device) -> Result<Predictor> {
        let (p, notes) = Predictor::from_weights(dev, &self.weights, self.options())?;
        for n in notes {
            eprintln!("{n}");
        }
        Ok(p)
    }
}
