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

    /// Fails early, before other arguments are read, on a weights argument that is neither a
    /// path that exists nor a hub repo id.
    pub fn check(&self) -> Result<()> {
        for w in &self.weights {
            let text = w.to_string_lossy();
            if !w.exists() && crate::weights::hub::RepoId::parse(&text).is_none() {
                anyhow::bail!(
                    "--weights {text}: no such file or folder, and not a hub repo id (ORG/NAME); \
                     pass a checkpoint written by `dino-sd train` or `dino-sd convert`, the \
                     authors' runner folder weights_N/, a Depth Anything checkpoint, or a repo id"
                );
            }
        }
        Ok(())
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
