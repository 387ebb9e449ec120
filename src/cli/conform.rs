//! `dino-sd conform DIR [--tol T]`.

use crate::Device;
use anyhow::{bail, Result};

#[derive(clap::Args)]
pub struct ConformArgs {
    /// Directory with config.json, model.safetensors (as save_pretrained writes them) and io.safetensors.
    pub dir: std::path::PathBuf,
    /// Max abs error allowed, times max(1, max |expected|).
    #[arg(long, default_value_t = 1e-4)]
    pub tol: f64,
}

pub fn run(args: ConformArgs) -> Result<()> {
    let dir = &args.dir;
    if !dir.is_dir() {
        bail!(
            "{}: not a directory (expected config.json, model.safetensors, io.safetensors)",
            dir.display()
        );
    }
    let dev = Device::new()?;
    let lines = crate::conform::run(&dev, dir, args.tol)?;
    for l in &lines {
        println!("{l}");
    }
    if lines.iter().any(|l| !l.ok) {
        bail!(
            "{}: outputs differ from the reference beyond tol {:e}",
            dir.display(),
            args.tol
        );
    }
    Ok(())
}
