//! Models from weights as their users have them ([`crate::weights::layout`]): the model's
//! configuration comes from a dino-sd checkpoint's metadata, or, for a layout without one, from the
//! recipe the layout implies and the tensors' shapes; the load prints one line saying which. Every
//! stored tensor must be read by some module, or be one its layout documents as unused.
//!
//! Shapes a configuration is inferred from (PyTorch layouts): the encoder width D from
//! `pos_embed` [1, 1 + M^2, D] (the native grid M, image size 14 M), its depth from the block
//! count, its heads as D / 64 (DINOv2's head width in every published size), registers from
//! `register_tokens`; the DPT widths from `projects.i` [c_i, D, 1, 1], the fusion width from
//! `scratch.layer1_rn` [F, c_0, 3, 3], the head's from `output_conv2.0` [h, F/2, 3, 3], BatchNorm
//! from the presence of `bn1`; the authors' SimpleAdj has 8 heads (its constructor's default).

use super::config::{Dinov2Config, DptConfig, PosInterp};
use super::dinosd::{DinoSd, DinoSdConfig};
use super::dpt::DepthAnything;
use super::mdpt::AttentionMode;
use crate::checkpoint::{self, Meta};
use crate::config::Recipe;
use crate::device::Device;
use crate::error::{Error, Result};
use crate::weights::layout::{self, DepthAnythingKind, Layout};
use crate::weights::{hub, WeightStore};
use std::path::{Path, PathBuf};

/// How strictly a load treats tensors no module reads.
#[derive(Clone, Copy, Debug, Default)]
pub struct LoadOptions {
    /// Load anyway, with a warning that lists them (default: the load fails naming them).
    pub allow_unused: bool,
}

/// A Depth Anything model run on each view alone, with its input normalisation.
pub struct PerView {
    pub model: DepthAnything,
    /// Metric depth (sigmoid x max depth) rather than relative disparity.
    pub metric: bool,
}

/// A loaded network: DINO-SD over the six views, or a per-view model.
pub enum Network {
    Surround(DinoSd),
    PerView(PerView),
}

/// What a load gives: the network, its settings and what was said about it.
pub struct Loaded {
    pub network: Network,
    pub layout: Layout,
    /// The (height, width) the weights were trained at, where they record it.
    pub input_size: Option<(usize, usize)>,
    /// The recipe (for its test-time pipeline) where the weights record or imply one.
    pub recipe: Option<Recipe>,
    /// The metadata of a dino-sd checkpoint.
    pub meta: Option<Meta>,
    /// Lines for the user: the layout and configuration, what was ignored, unused keys allowed.
    pub notes: Vec<String>,
}

/// A weights argument as a local path: the path itself, or a hub repo id's snapshot folder.
pub fn locate(arg: &Path) -> Result<PathBuf> {
    hub::locate(arg)
}

/// Reads the weights `args` name (files, folders, hub repo ids; several files are one
/// checkpoint) into a store.
pub fn open_store(args: &[PathBuf]) -> Result<WeightStore> {
    let paths = args.iter().map(|a| locate(a)).collect::<Result<Vec<_>>>()?;
    WeightStore::open_all(&paths)
}

fn bad(ws: &WeightStore, message: impl Into<String>) -> Error {
    Error::BadFile {
        path: ws.path().to_string(),
        message: message.into(),
    }
}

fn shape(ws: &WeightStore, key: &str) -> Result<Vec<usize>> {
    ws.shape(key).ok_or_else(|| Error::MissingKey {
        path: ws.path().to_string(),
        key: key.into(),
        closest: ws.closest(key),
    })
}

/// The DINOv2 encoder's configuration from its tensors' shapes, its keys under `prefix`
/// (`backbone.` or ""), with the original hub code's position interpolation (+0.1 offset; the
/// register variants antialiased without offset).
pub fn encoder_from_shapes(ws: &WeightStore, prefix: &str) -> Result<Dinov2Config> {
    let pos = shape(ws, &format!("{prefix}embeddings.position_embeddings"))?;
    let patch = shape(
        ws,
        &format!("{prefix}embeddings.patch_embeddings.projection.weight"),
    )?;
    let (&[1, n, d], &[_, c, p, q]) = (pos.as_slice(), patch.as_slice()) else {
        return Err(bad(
            ws,
            format!("pos_embed {pos:?} / patch_embed {patch:?}: not a DINOv2 ViT's shapes"),
        ));
    };
    let m = ((n.saturating_sub(1)) as f64).sqrt().round() as usize;
    if m * m + 1 != n || p != q || p == 0 {
        return Err(bad(
            ws,
            format!("pos_embed holds {n} positions and the patch is {p}x{q}: not 1 + M^2 positions of square patches"),
        ));
    }
    let layer = format!("{prefix}encoder.layer.");
    let layers = ws
        .keys()
        .filter_map(|k| k.strip_prefix(&layer))
        .filter_map(|r| r.split('.').next()?.parse::<usize>().ok())
        .max()
        .map_or(0, |l| l + 1);
    let l0 = format!("{layer}0.");
    let swiglu = ws.contains(&format!("{l0}mlp.weights_in.weight"));
    let hidden = match swiglu {
        true => shape(ws, &format!("{l0}mlp.weights_in.weight"))?[0] / 2,
        false => shape(ws, &format!("{l0}mlp.fc1.weight"))?[0],
    };
    let qkv_bias = ws.contains(&format!("{l0}attention.attention.qkv.bias"))
        || ws.contains(&format!("{l0}attention.attention.query.bias"));
    let registers = ws
        .shape(&format!("{prefix}embeddings.register_tokens"))
        .map_or(0, |s| s.get(1).copied().unwrap_or(0));
    let mut cfg = Dinov2Config::vits14();
    cfg.hidden_size = d;
    cfg.num_hidden_layers = layers;
    cfg.num_attention_heads = (d / 64).max(1);
    cfg.mlp_ratio = match swiglu {
        true => 4.0,
        false => hidden as f64 / d as f64,
    };
    cfg.use_swiglu_ffn = swiglu;
    cfg.image_size = m * p;
    cfg.patch_size = p;
    cfg.num_channels = c;
    cfg.qkv_bias = qkv_bias;
    cfg.num_register_tokens = registers;
    cfg.pos_interp = match registers {
        0 => PosInterp::ScaleOffset(0.1),
        _ => PosInterp::SizeAntialias,
    };
    cfg.out_indices = (layers.saturating_sub(3)..=layers).collect();
    if d % cfg.num_attention_heads != 0 || layers == 0 {
        return Err(bad(
            ws,
            format!("an encoder {d} wide with {layers} blocks: not a DINOv2 ViT"),
        ));
    }
    Ok(cfg)
}

/// The DPT decoder's widths from its tensors' shapes (keys `neck.*`, `head.*`).
fn dpt_from_shapes(ws: &WeightStore, hidden: usize) -> Result<DptConfig> {
    let neck = (0..4)
        .map(|i| {
            shape(
                ws,
                &format!("neck.reassemble_stage.layers.{i}.projection.weight"),
            )
            .map(|s| s[0])
        })
        .collect::<Result<Vec<_>>>()?;
    let features = shape(ws, "neck.convs.0.weight")?[0];
    let head_hidden = shape(ws, "head.conv2.weight")?[0];
    Ok(DptConfig {
        reassemble_hidden_size: hidden,
        reassemble_factors: vec![4.0, 2.0, 1.0, 0.5],
        neck_hidden_sizes: neck,
        fusion_hidden_size: features,
        head_hidden_size: head_hidden,
        head_in_index: -1,
        metric: false,
        max_depth: 1.0,
        patch_size: 14,
        use_bn: ws.contains("neck.fusion_stage.layers.0.residual_layer2.batch_norm1.weight"),
    })
}

/// The authors' network as a DINO-SD configuration: their code's choices (the `reference`
/// recipe: SimpleAdj on levels 2 and 3 with 8 heads, raw [0, 1] input, depth 0.1 to 80 m) and
/// the sizes of these tensors.
pub fn runner_config(ws: &WeightStore) -> Result<DinoSdConfig> {
    if !ws.keys().any(|k| k.starts_with("backbone.")) {
        return Err(bad(
            ws,
            "the authors' decoder (depth.pth) without its encoder: give the folder weights_N/ or \
             both files (--weights encoder.pth --weights depth.pth)",
        ));
    }
    if !ws.keys().any(|k| k.starts_with("neck.")) {
        return Err(bad(
            ws,
            "the authors' encoder (encoder.pth) without its decoder: give the folder weights_N/ \
             or both files (--weights encoder.pth --weights depth.pth)",
        ));
    }
    let ec = encoder_from_shapes(ws, "backbone.")?;
    let dpt = dpt_from_shapes(ws, ec.hidden_size)?;
    if ec.mlp_ratio != 4.0 || ec.patch_size != 14 || ec.num_register_tokens != 0 {
        return Err(bad(
            ws,
            "the authors' encoder is a DINOv2 hub ViT (MLP ratio 4, patch 14, no registers); \
             these shapes are not",
        ));
    }
    let levels: Vec<usize> = (0..4)
        .filter(|l| ws.contains(&format!("mdpt.{l}.self_block.norm1.weight")))
        .collect();
    let base = Recipe::Reference.defaults().model;
    let preset = [("vits14", 384), ("vitb14", 768), ("vitl14", 1024)]
        .iter()
        .find(|(_, d)| {
            *d == ec.hidden_size && ec.num_hidden_layers == if *d == 1024 { 24 } else { 12 }
        })
        .filter(|_| ec.image_size == 518)
        .map(|(n, _)| n.to_string());
    Ok(DinoSdConfig {
        encoder: preset.unwrap_or_else(|| "custom".into()),
        hidden_size: ec.hidden_size,
        layers: ec.num_hidden_layers,
        heads: ec.num_attention_heads,
        image_size: ec.image_size,
        neck: dpt.neck_hidden_sizes,
        features: dpt.fusion_hidden_size,
        head_hidden: dpt.head_hidden_size,
        attention: match levels.is_empty() {
            true => AttentionMode::None,
            false => AttentionMode::Reference,
        },
        attention_levels: levels,
        attention_heads: 8,
        batch_norm: dpt.use_bn,
        normalize: false,
        ..base
    })
}

/// A Depth Anything configuration: from config.json for a transformers folder, else from the
/// shapes and the version the file name states.
fn depth_anything_configs(
    ws: &WeightStore,
    kind: &DepthAnythingKind,
) -> Result<(Dinov2Config, DptConfig)> {
    if *kind == DepthAnythingKind::Transformers {
        let dir = ws
            .files()
            .first()
            .and_then(|f| f.parent())
            .unwrap_or(Path::new("."));
        let cfg = dir.join("config.json");
        let text = std::fs::read_to_string(&cfg).map_err(|e| Error::BadFile {
            path: cfg.display().to_string(),
            message: format!(
                "cannot read ({e}): a transformers Depth Anything folder needs its config.json"
            ),
        })?;
        let json: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::BadFile {
            path: cfg.display().to_string(),
            message: format!("not JSON: {e}"),
        })?;
        return DepthAnything::configs(&json).map_err(|e| Error::BadFile {
            path: cfg.display().to_string(),
            message: e.to_string(),
        });
    }
    let mut ec = encoder_from_shapes(ws, "backbone.")?;
    let mut dpt = dpt_from_shapes(ws, ec.hidden_size)?;
    let l = ec.num_hidden_layers;
    ec.out_indices = match kind {
        DepthAnythingKind::V1 => (l.saturating_sub(3)..=l).collect(),
        // depth_anything_v2/dpt.py intermediate_layer_idx, as hidden-state indices (block + 1).
        _ => match l {
            12 => vec![3, 6, 9, 12],
            24 => vec![5, 12, 18, 24],
            40 => vec![10, 20, 30, 40],
            _ => {
                return Err(bad(
                    ws,
                    format!("Depth Anything V2 takes fixed blocks of 12-, 24- or 40-block encoders; this one has {l}"),
                ))
            }
        },
    };
    if let DepthAnythingKind::V2Metric { max_depth } = kind {
        dpt.metric = true;
        dpt.max_depth = *max_depth;
    }
    Ok((ec, dpt))
}

/// Checks that the load read every tensor (`opts`), and adds the notes on what it left.
fn account(
    ws: &WeightStore,
    opts: LoadOptions,
    read_plain: &[&str],
    notes: &mut Vec<String>,
) -> Result<()> {
    let unused = ws.check_all_used(opts.allow_unused)?;
    if !unused.is_empty() {
        notes.push(format!(
            "warning: {} tensor(s) no module uses, ignored (--allow-unused-keys): {}",
            unused.len(),
            unused.join(", ")
        ));
    }
    let ignored = ws.ignored(read_plain);
    if !ignored.is_empty() {
        notes.push(format!("ignored: {}", ignored.join("; ")));
    }
    Ok(())
}

/// The authors' recorded input size (`height`, `width` in encoder.pth), where it is a valid one.
fn runner_input(ws: &WeightStore) -> Option<(usize, usize)> {
    let (h, w) = (ws.plain_int("height")?, ws.plain_int("width")?);
    (h > 0 && w > 0 && h % 14 == 0 && w % 14 == 0).then_some((h as usize, w as usize))
}

/// Loads a model to predict with from `args` (one checkpoint: files, folders or hub repo ids).
pub fn load(dev: &Device, args: &[PathBuf], opts: LoadOptions) -> Result<Loaded> {
    let ws = open_store(args)?;
    let lay = layout::recognise(&ws)?;
    let mut notes = Vec::new();
    match &lay {
        Layout::DinoSd => {
            let meta = checkpoint::meta_of(&ws)?;
            let model = DinoSd::load(&ws, dev, &meta.model)?;
            notes.push(format!(
                "weights: {}: {} (recipe {:?}, trained {} steps)",
                ws.path(),
                lay.describe(),
                meta.train.recipe,
                meta.step
            ));
            account(&ws, opts, &[], &mut notes)?;
            Ok(Loaded {
                network: Network::Surround(model),
                layout: lay,
                input_size: meta.input_size.map(|[h, w]| (h, w)),
                recipe: Some(meta.train.recipe),
                meta: Some(meta),
                notes,
            })
        }
        Layout::Runner => {
            let cfg = runner_config(&ws)?;
            let model = DinoSd::load(&ws, dev, &cfg)?;
            let input = runner_input(&ws);
            notes.push(format!(
                "weights: {}: {}; no metadata, so the reference recipe's model (the authors' \
                 code) with sizes from the tensors: encoder {} wide x {} blocks, neck {:?}, {} \
                 features, SimpleAdj on levels {:?}{}",
                ws.path(),
                lay.describe(),
                cfg.hidden_size,
                cfg.layers,
                cfg.neck,
                cfg.features,
                cfg.attention_levels,
                input.map_or(String::new(), |(h, w)| format!(
                    ", input {w}x{h} from encoder.pth"
                ))
            ));
            let read: &[&str] = match input {
                Some(_) => &["height", "width"],
                None => &[],
            };
            account(&ws, opts, read, &mut notes)?;
            if args.len() == 1 && args[0].join("adam.pth").is_file() {
                notes.push("adam.pth (the authors' optimizer state) is not read".into());
            }
            Ok(Loaded {
                network: Network::Surround(model),
                layout: lay,
                input_size: input,
                recipe: Some(Recipe::Reference),
                meta: None,
                notes,
            })
        }
        Layout::DepthAnything(kind) => {
            let (ec, dc) = depth_anything_configs(&ws, kind)?;
            let model = DepthAnything::load(&ws, dev, &ec, &dc)?;
            notes.push(format!(
                "weights: {}: {}, run on each view alone (no cross-view attention): encoder {} \
                 wide x {} blocks, blocks {:?}, {}",
                ws.path(),
                lay.describe(),
                ec.hidden_size,
                ec.num_hidden_layers,
                ec.out_indices,
                match dc.metric {
                    true => format!("metric depth to {} m", dc.max_depth),
                    false => "relative disparity".into(),
                }
            ));
            account(&ws, opts, &[], &mut notes)?;
            Ok(Loaded {
                network: Network::PerView(PerView {
                    metric: dc.metric,
                    model,
                }),
                layout: lay,
                input_size: None,
                recipe: None,
                meta: None,
                notes,
            })
        }
        Layout::Dinov2 => Err(bad(
            &ws,
            "a DINOv2 encoder alone predicts no depth: use it as a training `init` (or give a \
             DINO-SD, the authors' runner or a Depth Anything checkpoint)",
        )),
    }
}

/// The model a training run starts from (`init`): a DINOv2 encoder, a Depth Anything encoder and
/// DPT, the authors' runner network or a dino-sd checkpoint, with the parts the checkpoint lacks
/// freshly initialised; every stored tensor must be read.
pub fn load_init(
    dev: &Device,
    init: &Path,
    cfg: &DinoSdConfig,
    seed: u64,
) -> Result<(DinoSd, Vec<String>)> {
    let ws = open_store(&[init.to_path_buf()])?;
    let lay = layout::recognise(&ws)?;
    let ws = match lay {
        Layout::Dinov2 if !ws.keys().any(|k| k.starts_with("backbone.")) => ws
            .with_prefix("backbone.")
            .with_fresh(&["neck.", "head.", "mdpt."], seed),
        Layout::Dinov2 => ws.with_fresh(&["neck.", "head.", "mdpt."], seed),
        _ => ws.with_fresh(&["mdpt.", "neck.fusion_stage."], seed),
    };
    let model = DinoSd::load(&ws, dev, cfg)?;
    let mut notes = vec![format!("init: {}: {}", ws.path(), lay.describe())];
    account(
        &ws,
        LoadOptions::default(),
        &["height", "width"],
        &mut notes,
    )?;
    Ok((model, notes))
}
