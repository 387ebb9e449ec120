//! `dino-sd bench kernels`.

use anyhow::Result;
use dino_sd::Device;

#[derive(clap::Subcommand)]
pub enum BenchCmd {
    /// Kernel cases: one line per case with op, shape, median ms and GFLOP/s.
    Kernels {
        #[arg(long)]
        json: bool,
        /// Fewer iterations.
        #[arg(long)]
        quick: bool,
    },
}

pub fn run(cmd: BenchCmd) -> Result<()> {
    match cmd {
        BenchCmd::Kernels { json, quick } => {
            let dev = Device::new()?;
            let name = dev.info().name.clone();
            if !json {
                println!("adapter: {name}");
            }
            for r in dino_sd::bench::kernels(&dev, quick)? {
                if json {
                    println!("{}", r.json(&name));
                } else {
                    let gpu = r.gpu_ms.map_or("-".to_string(), |g| format!("{g:.3}"));
                    println!("{:<12} {:<18} {:>10.3} ms (gpu {:>9} ms) {:>8.2} GFLOP/s", r.op, r.shape, r.median_ms, gpu, r.gflops);
                }
            }
        }
    }
    Ok(())
}
