//! User- and environment-caused errors. Programmer errors (shape misuse while building a graph) panic
//! with the op and shapes instead; everything here says what to do next.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum Error {
    #[error(
        "no GPU adapter found{detail}. Install a Vulkan driver: from the source tree `bash tools/setup.sh` \
         installs Mesa lavapipe (the CPU driver) and the Vulkan loader where none is present; by hand, \
         `apt-get install -y mesa-vulkan-drivers libvulkan1` (Debian/Ubuntu), then check with `vulkaninfo --summary`"
    )]
    NoAdapter { detail: String },

    #[error("no adapter matches DINO_SD_ADAPTER={wanted:?}; available adapters: {available}")]
    AdapterNotFound { wanted: String, available: String },

    #[error("requesting a device from adapter {adapter:?} failed: {source}")]
    RequestDevice {
        adapter: String,
        #[source]
        source: wgpu::RequestDeviceError,
    },

    #[error(
        "tensor {name} needs {bytes} bytes, more than this adapter's storage binding limit of {limit} bytes; \
         use a smaller batch or resolution, or split the tensor along its leading axis"
    )]
    TooLarge {
        name: String,
        bytes: u64,
        limit: u64,
    },

    #[error(
        "out of device memory: {name} needs {bytes} bytes ({:.1} MiB), and the pool's budget of \
         {budget} bytes ({:.1} MiB) has {in_use} bytes in use. Use smaller images or fewer samples \
         per step, turn on activation checkpointing or half-size saved activations, or raise the \
         budget (DINO_SD_POOL_BUDGET_MIB)",
        *bytes as f64 / 1048576.0,
        *budget as f64 / 1048576.0
    )]
    OutOfMemory {
        name: String,
        bytes: u64,
        budget: u64,
        in_use: u64,
    },

    #[error("the GPU device was lost ({reason}); recreate the engine. A driver reset or a too-long dispatch causes this")]
    DeviceLost { reason: String },

    #[error("GPU validation error in {context}: {message}")]
    Gpu { context: String, message: String },

    #[error("shader {name}: {message}")]
    Shader { name: String, message: String },

    #[error("{path}: no tensor named {key:?} (closest present key: {closest:?}); is this checkpoint for this model and size?")]
    MissingKey {
        path: String,
        key: String,
        closest: String,
    },

    #[error("{path}: tensor {key:?} has shape {found:?}, the model expects {expected:?}; check that the config matches the checkpoint")]
    ShapeMismatch {
        path: String,
        key: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },

    #[error("{path}: {message}")]
    BadFile { path: String, message: String },

    #[error(
        "interrupted by {} after step {step}: {saved}",
        if *signal == 15 { "SIGTERM" } else { "SIGINT" }
    )]
    Interrupted {
        /// The signal's number (2 SIGINT, 15 SIGTERM): the process exits with 128 + it.
        signal: i32,
        step: u64,
        /// What was saved and the command that resumes.
        saved: String,
    },

    #[error(
        "sample {token}: a surround sample needs the 6 views CAM_FRONT, CAM_FRONT_LEFT, CAM_BACK_LEFT, CAM_BACK, \
         CAM_BACK_RIGHT, CAM_FRONT_RIGHT in this order; got {count}: [{listing}]"
    )]
    ViewCount {
        token: String,
        count: usize,
        listing: String,
    },

    #[error("sample {token}: the 6 views must share one image size (resize them first); got [{listing}]")]
    MixedSizes { token: String, listing: String },

    #[error("{path}: table {table} has no record {token:?}; the metadata tables do not match each other (re-export them)")]
    MissingRecord {
        path: String,
        table: String,
        token: String,
    },
    #[error("unknown {what} {name:?}; valid names: {valid}")]
    UnknownName {
        what: String,
        name: String,
        valid: String,
    },

    #[error("evaluation: {0}")]
    Eval(String),

    #[error("config: {0}")]
    Config(String),

    #[error("training stopped: {0}")]
    Training(String),

    #[error(
        "input of {h}x{w} pixels: both sides must be multiples of the patch size {patch}; nearest valid sizes are \
         {lo_h}x{lo_w} (crop) or {hi_h}x{hi_w} (pad or resize)"
    )]
    InputSize {
        h: usize,
        w: usize,
        patch: usize,
        lo_h: usize,
        lo_w: usize,
        hi_h: usize,
        hi_w: usize,
    },

    #[error("unknown corruption {name:?}; use one of the 18 RoboDepth names: {known}")]
    UnknownCorruption { name: String, known: String },

    #[error(
        "severity {severity} is out of range; use 1 (mildest) to 5 (strongest), as RoboDepth does"
    )]
    BadSeverity { severity: u8 },

    #[error("image of {w}x{h} pixels is too small to corrupt; both sides must be at least {min} (the imagecorruptions limit), so resize it first")]
    ImageTooSmall { w: u32, h: u32, min: u32 },

    #[error("{0}")]
    Io(#[from] std::io::Error),
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
