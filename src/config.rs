//! A run's configuration, read from TOML or JSON (`dino-sd train --config FILE`) and stored in
//! every checkpoint's metadata, so that training, inference and the checkpoint module share one
//! definition of it. The recipe chooses between the paper's text and the authors' code where they
//! differ (runner_dinosd.py, augmentation/).

use crate::data::preprocess::{Denoise, Equalize, Pipeline};
use crate::error::{Error, Result};
use crate::model::dinosd::DinoSdConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Bounds on declared sizes: generous for any real model (ViT-g is 1536 wide and 40 deep) and run,
/// small enough that a typo cannot size an allocation beyond memory.
pub const MAX_WIDTH: usize = 8192;
pub const MAX_LAYERS: usize = 128;
pub const MAX_COUNT: usize = 4096;
pub const MAX_EPOCHS: u64 = 1_000_000;
/// The largest learning rate, weight decay or eta_min accepted: AdamW steps above 1 move every
/// weight by about the rate, which no schedule of this model wants (the recipes use 5e-6 to 5e-5).
pub const MAX_RATE: f32 = 1.0;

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
    /// The weights to start from (`model::published::load_init`): a DINOv2 encoder, a Depth
    /// Anything encoder and DPT, the authors' runner files or a dino-sd checkpoint, as a file,
    /// a folder or a Hugging Face repo id; the parts it lacks start fresh. None: everything
    /// starts fresh.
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
    /// CosineAnnealingWarmRestarts T_0 in steps; None: half an epoch (the authors'
    /// `len(loader) // 2`), resolved from the data set's size when training starts.
    pub restart_steps: Option<u64>,
    pub eta_min: f32,
    pub augmix: bool,
    /// The authors' random crop (588 x 1064 of 900 x 1600, scaled to the source size) shown at
    /// the model input size (`train::augment`). On in both recipes.
    pub augment_crop: bool,
    /// The random horizontal flip of the rig, ground truth and camera ring included. On in both
    /// recipes.
    pub augment_flip: bool,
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
            augment_crop: false,
            augment_flip: false,
            max_bad_steps: 5,
            seed: 0,
        }
    }
}

impl Recipe {
    /// The decoder's learning rate: the paper's 2e-5, or 5e-5 in the authors' train_dinosd.sh.
    pub fn lr_decoder(self) -> f32 {
        match self {
            Recipe::Paper => 2e-5,
            Recipe::Reference => 5e-5,
        }
    }

    /// The recipe's test-time pipeline: the paper's Donoho wavelet shrinkage behind the authors'
    /// noise gate, or the authors' gated NL-means; then per-channel histogram equalisation (both).
    pub fn pipeline(self) -> Pipeline {
        Pipeline {
            denoise: match self {
                Recipe::Paper => Denoise::WaveletVisuGated,
                Recipe::Reference => Denoise::Nlm,
            },
            equalize: Equalize::Cv2,
        }
    }

    /// Everything the recipe sets, before a config file's own fields (`TrainConfig::from_file`).
    ///
    /// `reference`, the authors' code (runner_dinosd.py, train_dinosd.sh, networks/): SimpleAdj
    /// attention with 8 heads, BatchNorm in the DPT, raw [0, 1] input, the [256, 512, 1024, 1024]
    /// neck with 256 features, encoder 5e-6 and decoder 5e-5, their SILog, AugMix width 2.
    ///
    /// `paper`, what the paper states, and the authors' code for what it does not: the adjacent
    /// attention of its Eq. 2 (8 heads, as the code), ImageNet normalisation, no BatchNorm, the
    /// code's neck, encoder 5e-6 and decoder 2e-5, SILog with lambda 0.85, AugMix width 3.
    ///
    /// Both: ViT-B/14 initialised from DINOv2 (set `init`) with a fresh DPT, 4 samples per
    /// optimizer step by gradient accumulation (the authors' 4 GPUs x 1 sample), T_0 of half an
    /// epoch, and the crop and flip augmentation.
    pub fn defaults(self) -> TrainConfig {
        let model = match self {
            Recipe::Paper => DinoSdConfig {
                attention: crate::model::mdpt::AttentionMode::Adjacent,
                attention_heads: 8,
                batch_norm: false,
                normalize: true,
                ..DinoSdConfig::default()
            },
            Recipe::Reference => DinoSdConfig {
                attention: crate::model::mdpt::AttentionMode::Reference,
                attention_heads: 8,
                batch_norm: true,
                normalize: false,
                ..DinoSdConfig::default()
            },
        };
        TrainConfig {
            model: DinoSdConfig {
                neck: vec![256, 512, 1024, 1024],
                features: 256,
                ..model
            },
            recipe: self,
            lr_encoder: 5e-6,
            lr_decoder: Some(self.lr_decoder()),
            grad_accum: 4,
            restart_steps: None,
            augmix: true,
            augment_crop: true,
            augment_flip: true,
            ..TrainConfig::default()
        }
    }
}

/// A deserialisation error with the key it is about (`model.features: invalid type ...`).
fn keyed<E: std::fmt::Display>(e: &serde_path_to_error::Error<E>) -> String {
    match e.path().to_string().as_str() {
        "." | "" => e.inner().to_string(),
        path => format!("{path}: {}", e.inner()),
    }
}

/// JSON read into a `serde_json::Value`, refusing a key given twice in one object (a JSON map
/// would keep the last silently; TOML refuses it too).
struct StrictJson(serde_json::Value);

impl<'de> Deserialize<'de> for StrictJson {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = StrictJson;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON value")
            }
            fn visit_bool<E>(self, v: bool) -> std::result::Result<StrictJson, E> {
                Ok(StrictJson(v.into()))
            }
            fn visit_i64<E>(self, v: i64) -> std::result::Result<StrictJson, E> {
                Ok(StrictJson(v.into()))
            }
            fn visit_u64<E>(self, v: u64) -> std::result::Result<StrictJson, E> {
                Ok(StrictJson(v.into()))
            }
            fn visit_f64<E>(self, v: f64) -> std::result::Result<StrictJson, E> {
                Ok(StrictJson(v.into()))
            }
            fn visit_str<E>(self, v: &str) -> std::result::Result<StrictJson, E> {
                Ok(StrictJson(v.into()))
            }
            fn visit_unit<E>(self) -> std::result::Result<StrictJson, E> {
                Ok(StrictJson(serde_json::Value::Null))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> std::result::Result<StrictJson, A::Error> {
                let mut out = Vec::new();
                while let Some(StrictJson(v)) = seq.next_element()? {
                    out.push(v);
                }
                Ok(StrictJson(out.into()))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> std::result::Result<StrictJson, A::Error> {
                let mut out = serde_json::Map::new();
                while let Some((k, StrictJson(v))) = map.next_entry::<String, StrictJson>()? {
                    if out.contains_key(&k) {
                        return Err(serde::de::Error::custom(format!(
                            "the key {k:?} is given twice in one table; keep one"
                        )));
                    }
                    out.insert(k, v);
                }
                Ok(StrictJson(out.into()))
            }
        }
        d.deserialize_any(Visit)
    }
}

/// [`overlay`] for TOML tables.
fn overlay_toml(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => overlay_toml(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// `over` laid over `base`: objects merge key by key (recursively), anything else replaces.
fn overlay(base: &mut serde_json::Value, over: serde_json::Value) {
    match (base, over) {
        (serde_json::Value::Object(b), serde_json::Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => overlay(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

impl TrainConfig {
    pub fn lr_decoder(&self) -> f32 {
        self.lr_decoder.unwrap_or(self.recipe.lr_decoder())
    }

    /// T_0 in steps: `restart_steps`, else half the run (before `resolve_schedule` has set it
    /// from the data set's size).
    pub fn t0(&self) -> u64 {
        self.restart_steps.unwrap_or(self.steps / 2).max(1)
    }

    /// Optimizer steps in one pass over `samples` training samples.
    pub fn steps_per_epoch(&self, samples: usize) -> u64 {
        (samples as u64).div_ceil((self.samples_per_step * self.grad_accum).max(1) as u64)
    }

    /// Sets an unset T_0 to half an epoch of `samples` (the authors' `len(loader) // 2`).
    pub fn resolve_schedule(&mut self, samples: usize) {
        if self.restart_steps.is_none() {
            self.restart_steps = Some((self.steps_per_epoch(samples) / 2).max(1));
        }
    }

    /// Reads TOML (`.toml`) or JSON (anything else).
    pub fn from_file(path: &Path) -> Result<TrainConfig> {
        let text = crate::data::io::read_text_bounded(
            path,
            crate::data::io::MAX_CONFIG_BYTES,
            "the config",
        )?;
        let bad = |m: String| Error::BadFile {
            path: path.display().to_string(),
            message: m,
        };
        // The file's own fields over its recipe's (`Recipe::defaults`). TOML stays TOML (it has
        // NaN and infinities, which a JSON round trip would turn into nulls).
        let invalid = |e: String| bad(format!("not a valid training config: {e}"));
        let recipe_of = |r: Option<Result<Recipe, String>>| match r {
            Some(r) => r.map_err(|e| invalid(format!("recipe: {e}"))),
            None => Ok(Recipe::default()),
        };
        let cfg: TrainConfig = if path.extension().is_some_and(|e| e == "toml") {
            let file: toml::Value = toml::from_str(&text).map_err(|e| invalid(e.to_string()))?;
            let recipe = recipe_of(
                file.get("recipe")
                    .map(|r| r.clone().try_into::<Recipe>().map_err(|e| e.to_string())),
            )?;
            let mut resolved = toml::Value::try_from(recipe.defaults())
                .map_err(|e| bad(format!("cannot lay out the recipe's defaults: {e}")))?;
            overlay_toml(&mut resolved, file);
            serde_path_to_error::deserialize(resolved).map_err(|e| invalid(keyed(&e)))?
        } else {
            let file: serde_json::Value = serde_json::from_str::<StrictJson>(&text)
                .map_err(|e| invalid(e.to_string()))?
                .0;
            if !file.is_object() {
                return Err(invalid("expected a table of settings".into()));
            }
            let recipe =
                recipe_of(file.get("recipe").map(|r| {
                    serde_json::from_value::<Recipe>(r.clone()).map_err(|e| e.to_string())
                }))?;
            let mut resolved = serde_json::to_value(recipe.defaults())
                .map_err(|e| bad(format!("cannot lay out the recipe's defaults: {e}")))?;
            overlay(&mut resolved, file);
            serde_path_to_error::deserialize(resolved).map_err(|e| invalid(keyed(&e)))?
        };
        cfg.validate()
            .and_then(|()| cfg.validate_rates())
            .map_err(|e| match e {
                Error::Config(m) => bad(m),
                other => other,
            })?;
        Ok(cfg)
    }

    /// Checks the values serde cannot: counts of at least one, sizes the model can be built at,
    /// and bounds that keep a declared size from sizing an allocation. A file is held to finite
    /// rates as well ([`TrainConfig::validate_rates`]); a config built in code may use an infinite
    /// rate, as the tests of the non-finite-step guard do.
    pub fn validate(&self) -> Result<()> {
        self.validate_model()?;
        let bad = |m: String| Err(Error::Config(m));
        if self.samples_per_step == 0 || self.grad_accum == 0 {
            return bad("samples_per_step and grad_accum must be at least 1".into());
        }
        if self.samples_per_step > MAX_COUNT || self.grad_accum > MAX_COUNT {
            return bad(format!(
                "samples_per_step {} and grad_accum {} must be at most {MAX_COUNT}",
                self.samples_per_step, self.grad_accum
            ));
        }
        if self.steps == 0 && self.epochs.is_none_or(|e| e == 0) {
            return bad("steps (or epochs) must be at least 1".into());
        }
        if self.epochs.is_some_and(|e| e == 0 || e > MAX_EPOCHS) {
            return bad(format!(
                "epochs is {}; it must be from 1 to {MAX_EPOCHS} (or left out for `steps`)",
                self.epochs.unwrap_or_default()
            ));
        }
        if !(self.lr_encoder >= 0.0 && self.lr_decoder() > 0.0) {
            return bad(format!(
                "lr_decoder must be positive and lr_encoder at least 0, got lr_encoder {} lr_decoder {}",
                self.lr_encoder,
                self.lr_decoder()
            ));
        }
        if self.max_bad_steps == 0 {
            return bad("max_bad_steps must be at least 1".into());
        }
        if let Some(DataSource::Dir {
            size: Some((w, h)), ..
        }) = self.data
        {
            crate::data::dataset::check_input_size(w, h)
                .map_err(|m| Error::Config(format!("data.size: {m}")))?;
        }
        Ok(())
    }

    /// Learning rates, weight decay and the schedule floor: finite and non-negative, with a
    /// positive decoder rate.
    pub fn validate_rates(&self) -> Result<()> {
        let rates = [
            ("lr_encoder", self.lr_encoder),
            ("lr_decoder", self.lr_decoder()),
            ("weight_decay", self.weight_decay),
            ("eta_min", self.eta_min),
        ];
        if let Some((name, v)) = rates
            .iter()
            .find(|(_, v)| !(v.is_finite() && (0.0..=MAX_RATE).contains(v)))
        {
            return Err(Error::Config(format!(
                "{name} is {v}; it must be a finite number from 0 to {MAX_RATE}"
            )));
        }
        if self.lr_decoder() == 0.0 {
            return Err(Error::Config("lr_decoder must be positive".into()));
        }
        Ok(())
    }

    /// The model section: its own checks, the encoder preset (or custom sizes), and widths small
    /// enough that building the model cannot exhaust memory on a typo.
    pub(crate) fn validate_model(&self) -> Result<()> {
        let m = &self.model;
        m.validate()?;
        if !(m.min_depth.is_finite() && m.max_depth.is_finite()) {
            return Err(Error::Config(format!(
                "model.min_depth {} and model.max_depth {} must be finite (metres)",
                m.min_depth, m.max_depth
            )));
        }
        let custom = m.encoder == "custom";
        if custom && !(1..=MAX_WIDTH).contains(&m.heads) {
            return Err(Error::Config(format!(
                "model.heads {} must be from 1 to {MAX_WIDTH} for a custom encoder",
                m.heads
            )));
        }
        let max_side = crate::data::dataset::MAX_INPUT_SIDE as usize;
        if custom && !(14..=max_side).contains(&m.image_size) {
            return Err(Error::Config(format!(
                "model.image_size {} must be from 14 to {max_side} for a custom encoder",
                m.image_size
            )));
        }
        if custom && m.layers > MAX_LAYERS {
            return Err(Error::Config(format!(
                "model.layers {} is above {MAX_LAYERS}",
                m.layers
            )));
        }
        let encoder = custom.then_some(("hidden_size", m.hidden_size));
        let widths = [("features", m.features), ("head_hidden", m.head_hidden)];
        let necks = m.neck.iter().map(|&w| ("neck", w));
        let mut all = encoder.into_iter().chain(widths).chain(necks);
        if let Some((name, w)) = all.find(|&(_, w)| w == 0 || w > MAX_WIDTH) {
            return Err(Error::Config(format!(
                "model.{name} width {w} must be from 1 to {MAX_WIDTH}"
            )));
        }
        m.encoder_config().map(|_| ())
    }
}
