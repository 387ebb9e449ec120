//! `dino-sd ablate --config FILE [--out DIR] [--corruptions all|LIST] [--severity 3]
//! [--robodrive ROOT] [--split val]`: the paper's Table 1 on the config's data and budget
//! (`crate::ablate`), with a progress bar per trained model and per scored row.

use crate::ablate::{markdown, run, AblateOptions};
use crate::eval::protocol::conditions;
use crate::train::TrainConfig;
use crate::Device;
use anyhow::{Context, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct AblateArgs {
    /// The training configuration shared by the three models (TOML or JSON, with a [data] dir).
    #[arg(long)]
    pub config: PathBuf,
    /// Where the three models, ablation.md and ablation.json go.
    #[arg(long, default_value = "out/ablation")]
    pub out: PathBuf,
    /// Corruptions applied on the fly to the scored split: all, none, or a comma list.
    #[arg(long, default_value = "all")]
    pub corruptions: String,
    /// Severities (1..=5), comma separated.
    #[arg(long, value_delimiter = ',', default_value = "3")]
    pub severity: Vec<u8>,
    /// Score RoboDrive corruption folders (`<root>/<corruption>/samples/CAM_*`) instead.
    #[arg(long)]
    pub robodrive: Option<PathBuf>,
    /// The split scored.
    #[arg(long, default_value = "val")]
    pub split: String,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run_ablate(a: AblateArgs) -> Result<()> {
    let train = TrainConfig::from_file(&a.config)?;
    let conditions = conditions(a.robodrive.as_deref(), &a.corruptions, &a.severity)?;
    let dev = Device::new()?;
    let opts = AblateOptions {
        train,
        out: a.out.clone(),
        eval_split: a.split.clone(),
        conditions,
        seed: a.seed,
    };
    let rows = run(&dev, &opts, &super::progress::Bars::default())
        .with_context(|| format!("ablation into {}", a.out.display()))?;
    print!("{}", markdown(&rows));
    println!(
        "wrote {} and {}",
        a.out.join("ablation.md").display(),
        a.out.join("ablation.json").display()
    );
    Ok(())
}
