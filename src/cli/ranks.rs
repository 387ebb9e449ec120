//! The process's place in an `mpirun` job, shared by the commands that run data-parallel
//! (`train`, `selfcheck --ranks`).

use crate::Device;
use anyhow::{bail, Result};

/// This process's device and its data-parallel group: under `mpirun -np N` (a build with the
/// `mpi` feature) rank r of a node takes that node's r-th GPU and joins the job's group, with
/// `timeout_s` bounding every exchange; otherwise a device of its own. A build without the
/// feature refuses to start as one of several ranks, which would train separate models.
pub fn device(timeout_s: f64) -> Result<Device> {
    let launched = crate::dist::launched_rank().filter(|&(_, n)| n > 1);
    #[cfg(feature = "mpi")]
    if launched.is_some() {
        let timeout = std::time::Duration::from_secs_f64(timeout_s.max(0.001));
        let comm = crate::dist::mpi::Mpi::init(timeout)?;
        let dev = Device::for_local_rank(comm.local_rank())?;
        dev.set_collective(std::sync::Arc::new(comm));
        return Ok(dev);
    }
    let _ = timeout_s;
    if let Some((_, n)) = launched {
        bail!(
            "started by an MPI launcher as one of {n} ranks, but this dino-sd was built without \
             the `mpi` feature, so the ranks would each train alone; rebuild with \
             `cargo build --release --features mpi` (README, \"Training on several GPUs\")"
        );
    }
    Ok(Device::new()?)
}

/// Runs `f`; in a group of several ranks an error stops the whole job (the other ranks would wait
/// for this one in their next exchange), after printing which rank failed and why.
pub fn or_abort(dev: &Device, f: impl FnOnce() -> Result<()>) -> Result<()> {
    let comm = dev.collective();
    match f() {
        Err(e) if comm.size() > 1 => {
            eprintln!("error: rank {} of {}: {e:#}", comm.rank(), comm.size());
            comm.abort(1)
        }
        r => r,
    }
}
