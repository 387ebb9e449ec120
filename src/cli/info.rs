//! `dino-sd info` and the adapter report shared with `demo`.

use crate::Device;
use anyhow::{bail, Result};

#[derive(clap::Args)]
pub struct InfoArgs {
    /// Also run the kernel self-check.
    #[arg(long)]
    pub check: bool,
}

pub fn print_info(dev: &Device) {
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
        c.shader_f16,
        c.subgroups,
        c.subgroup_min_size,
        c.subgroup_max_size,
        c.timestamps,
        c.pipeline_cache
    );
    match dev.pool_budget() {
        Some(b) => println!(
            "memory:   pool budget: {} MiB (DINO_SD_POOL_BUDGET_MIB)",
            b >> 20
        ),
        None => println!("memory:   no pool budget (DINO_SD_POOL_BUDGET_MIB sets one)"),
    }
}

/// `dino-sd selfcheck`: the kernels (every variant with `--all`) and the backward rules against CPU
/// references on the chosen adapter (`DINO_SD_ADAPTER` picks one).
#[derive(clap::Args)]
pub struct SelfcheckArgs {
    /// Every kernel variant and every backward rule, with and without subgroups.
    #[arg(long)]
    pub all: bool,
    /// Under `mpirun -np N` (a build with the `mpi` feature): the exchanges between the ranks,
    /// the all-reduce and BatchNorm over the group (SyncBN, values and gradients), against one
    /// device's arithmetic.
    #[arg(long)]
    pub ranks: bool,
    /// With --ranks: stop the job when a rank waits longer than this for the others.
    #[arg(long, default_value_t = 120.0, value_name = "SECONDS")]
    pub collective_timeout: f64,
}

pub fn run_selfcheck(args: SelfcheckArgs) -> Result<()> {
    if args.ranks {
        let dev = super::ranks::device(args.collective_timeout)?;
        return super::ranks::or_abort(&dev, || {
            let comm = dev.collective();
            if comm.size() == 1 {
                bail!("--ranks checks an mpirun job: run `mpirun -np 2 dino-sd selfcheck --ranks`");
            }
            let solo = Device::with_adapter(Some(&dev.info().name))?;
            let lines = crate::selfcheck::ranks::run(&dev, &solo)?;
            if comm.rank() == 0 {
                println!("rank 0 of {}: {}", comm.size(), dev.info().name);
            }
            report(&dev, lines)
        });
    }
    let dev = Device::new()?;
    print_info(&dev);
    if args.all {
        report(&dev, crate::selfcheck::full::run_all(&dev)?)
    } else {
        self_check(&dev)
    }
}

pub fn self_check(dev: &Device) -> Result<()> {
    report(dev, crate::selfcheck::run(dev)?)
}

fn report(dev: &Device, lines: Vec<crate::selfcheck::CheckLine>) -> Result<()> {
    let mut ok = true;
    for l in &lines {
        println!(
            "check {:<44} max_err {:.2e} (tol {:.0e}) {}",
            l.name,
            l.max_err,
            l.tol,
            if l.ok() { "ok" } else { "FAIL" }
        );
        ok &= l.ok();
    }
    if !ok {
        bail!("kernel self-check failed on {}", dev.info().name);
    }
    println!("all {} checks match the CPU reference", lines.len());
    Ok(())
}

pub fn run(args: InfoArgs) -> Result<()> {
    let dev = Device::new()?;
    print_info(&dev);
    if args.check {
        self_check(&dev)?;
    }
    Ok(())
}
