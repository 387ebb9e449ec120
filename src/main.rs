//! The `dino-sd` command line.

use anyhow::{bail, Result};
use clap::{Parser, Subcommand};
use dino_sd::Device;

#[derive(Parser)]
#[command(name = "dino-sd", version, about = "DINO-SD surround-view depth on a WGSL compute engine")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// The main job: print the adapter and run the kernel self-check.
    Demo,
    /// Print adapter, backend, driver, limits and features.
    Info {
        /// Also run the kernel self-check.
        #[arg(long)]
        check: bool,
    },
    /// Compare a transformers checkpoint directory (config.json, model.safetensors, io.safetensors)
    /// with its expected outputs; exits non-zero unless every tensor is within tolerance.
    Conform {
        dir: std::path::PathBuf,
        /// Max abs error allowed, times max(1, max |expected|).
        #[arg(long, default_value_t = 1e-4)]
        tol: f64,
    },
    /// Headless benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchCmd,
    },
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Kernel cases: one line per case with op, shape, median ms and GFLOP/s.
    Kernels {
        #[arg(long)]
        json: bool,
        /// Fewer iterations.
        #[arg(long)]
        quick: bool,
    },
}

fn print_info(dev: &Device) {
    let i = dev.info();
    let l = dev.limits();
    let c = dev.caps();
    println!("adapter:  {} ({:?})", i.name, i.device_type);
    println!("backend:  {:?}", i.backend);
    println!("driver:   {} {}", i.driver, i.driver_info);
    println!(
        "limits:   max_buffer_size {} B, max_storage_buffer_binding_size {} B, workgroup storage {} B, \
         invocations/workgroup {}, workgroups/dimension {}",
        l.max_buffer_size,
        l.max_storage_buffer_binding_size,
        l.max_compute_workgroup_storage_size,
        l.max_compute_invocations_per_workgroup,
        l.max_compute_workgroups_per_dimension
    );
    println!(
        "features: shader_f16 {}, subgroups {} (size {}..{}), timestamps {}, pipeline_cache {}",
        c.shader_f16, c.subgroups, c.subgroup_min_size, c.subgroup_max_size, c.timestamps, c.pipeline_cache
    );
}

fn self_check(dev: &Device) -> Result<()> {
    let lines = dino_sd::selfcheck::run(dev)?;
    let mut ok = true;
    for l in &lines {
        println!("check {:<22} max_abs_err {:.2e} (tol {:.0e}) {}", l.name, l.max_err, l.tol, if l.ok() { "ok" } else { "FAIL" });
        ok &= l.ok();
    }
    if !ok {
        bail!("kernel self-check failed on {}", dev.info().name);
    }
    println!("all kernels match the CPU reference");
    Ok(())
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Demo => {
            let dev = Device::new()?;
            print_info(&dev);
            self_check(&dev)?;
        }
        Cmd::Info { check } => {
            let dev = Device::new()?;
            print_info(&dev);
            if check {
                self_check(&dev)?;
            }
        }
        Cmd::Conform { dir, tol } => {
            if !dir.is_dir() {
                bail!("{}: not a directory (expected config.json, model.safetensors, io.safetensors)", dir.display());
            }
            let dev = Device::new()?;
            let lines = dino_sd::conform::run(&dev, &dir, tol)?;
            for l in &lines {
                println!("{l}");
            }
            if lines.iter().any(|l| !l.ok) {
                bail!("{}: outputs differ from the reference beyond tol {tol:e}", dir.display());
            }
        }
        Cmd::Bench { what: BenchCmd::Kernels { json, quick } } => {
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
