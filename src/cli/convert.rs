//! `dino-sd convert --weights ... --out model.safetensors [--f16]`: any weights `infer` reads to
//! one safetensors file with complete metadata. DINO-SD networks (the authors' runner files, a
//! dino-sd checkpoint) become a dino-sd checkpoint (`dino_sd` metadata: the whole model
//! configuration, the recipe, the input size); a Depth Anything model becomes a per-view
//! checkpoint (`dino_sd_per_view` metadata). Tensors keep their published names and layouts.

use super::weights::WeightsArgs;
use crate::checkpoint::{self, Meta, FORMAT, META_KEY, PER_VIEW_KEY};
use crate::config::Recipe;
use crate::model::published::{self, Network};
use crate::weights::layout::{per_view_json, DepthAnythingKind};
use crate::Device;
use anyhow::{bail, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct ConvertArgs {
    #[command(flatten)]
    pub weights: WeightsArgs,
    /// The checkpoint to write (.safetensors; written atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// Store the tensors as IEEE f16 (half the bytes; loads as f32).
    #[arg(long)]
    pub f16: bool,
}

pub fn run(a: ConvertArgs) -> Result<()> {
    if a.weights.weights.iter().any(|w| w == &a.out) {
        bail!(
            "--out {} is one of the --weights; write the conversion to another file",
            a.out.display()
        );
    }
    let dev = Device::new()?;
    let loaded = published::load(&dev, &a.weights.weights, a.weights.options())?;
    for n in &loaded.notes {
        eprintln!("{n}");
    }
    let (what, count) = match &loaded.network {
        Network::Surround(model) => {
            let recipe = loaded.recipe.unwrap_or_default();
            let meta = match loaded.meta.clone() {
                Some(m) => m,
                None => Meta {
                    format: FORMAT,
                    step: 0,
                    optimizer_steps: 0,
                    skipped_total: 0,
                    rng: None,
                    train: crate::config::TrainConfig {
                        model: model.cfg.clone(),
                        ..recipe.defaults()
                    },
                    model: model.cfg.clone(),
                    input_size: loaded.input_size.map(|(h, w)| [h, w]),
                },
            };
            let mut tensors: Vec<(String, crate::tensor::Tensor)> =
                model.params().into_iter().map(|(_, n, t)| (n, t)).collect();
            tensors.extend(model.buffers());
            let json = serde_json::to_value(&meta)?;
            checkpoint::save_weights(&a.out, &tensors, META_KEY, &json, a.f16)?;
            let recipe = match recipe {
                Recipe::Paper => "paper",
                Recipe::Reference => "reference",
            };
            (
                format!("a dino-sd checkpoint (recipe {recipe})"),
                tensors.len(),
            )
        }
        Network::PerView(pv) => {
            let cfg = &pv.model.backbone.cfg;
            let l = cfg.num_hidden_layers;
            let kind = match (
                pv.metric,
                cfg.out_indices == (l.saturating_sub(3)..=l).collect::<Vec<_>>(),
            ) {
                (true, _) => DepthAnythingKind::V2Metric {
                    max_depth: pv.model.cfg.max_depth,
                },
                (false, true) => DepthAnythingKind::V1,
                (false, false) => DepthAnythingKind::V2,
            };
            let mut tensors = pv.model.params();
            tensors.extend(pv.model.buffers());
            checkpoint::save_weights(&a.out, &tensors, PER_VIEW_KEY, &per_view_json(&kind), a.f16)?;
            (
                "a per-view Depth Anything checkpoint".to_string(),
                tensors.len(),
            )
        }
    };
    println!(
        "{}",
        serde_json::json!({
            "out": a.out.display().to_string(),
            "as": what,
            "tensors": count,
            "dtype": if a.f16 { "f16" } else { "f32" },
        })
    );
    Ok(())
}
