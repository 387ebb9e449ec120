//! [`Collective`] over MPI (rsmpi 0.8 on the system's MPI library, Open MPI or MPICH), for jobs
//! started by `mpirun -np N dino-sd ...`.
//!
//! Every exchange is a non-blocking MPI collective polled against a deadline: a rank that has died
//! or hangs leaves the others waiting, and after `timeout` the first of them to notice prints which
//! exchange of which step it waited on and stops the whole job with `MPI_Abort` (mpirun then kills
//! every rank). A rank that dies outright is also noticed by mpirun itself, which stops the job.

use super::Collective;
use crate::error::{Error, Result};
use mpi::collective::SystemOperation;
use mpi::topology::{Communicator, SimpleCommunicator};
use mpi::traits::*;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The world of an MPI job, and this process's place in it.
pub struct Mpi {
    // Kept alive so that MPI is finalised when the last handle goes.
    _universe: mpi::environment::Universe,
    world: Mutex<SimpleCommunicator>,
    rank: usize,
    size: usize,
    local_rank: usize,
    local_size: usize,
    timeout: Duration,
}

// MPI is initialised with MPI_THREAD_SERIALIZED, and every call goes through the `world` mutex:
// one thread at a time uses the communicator, which is what that level allows.
unsafe impl Send for Mpi {}
unsafe impl Sync for Mpi {}

impl Mpi {
    /// Initialises MPI (once per process). `timeout` bounds every exchange.
    pub fn init(timeout: Duration) -> Result<Mpi> {
        let (universe, level) = mpi::initialize_with_threading(mpi::Threading::Serialized)
            .ok_or_else(|| Error::Config("MPI was already initialised in this process".into()))?;
        if level < mpi::Threading::Serialized {
            return Err(Error::Config(format!(
                "the MPI library offers thread level {level:?}; dino-sd needs at least Serialized"
            )));
        }
        let world = universe.world();
        let (rank, size) = (world.rank() as usize, world.size() as usize);
        // The ranks that share this node (MPI_COMM_TYPE_SHARED), in world-rank order.
        let local = world.split_shared(world.rank());
        let (local_rank, local_size) = (local.rank() as usize, local.size() as usize);
        Ok(Mpi {
            _universe: universe,
            world: Mutex::new(world),
            rank,
            size,
            local_rank,
            local_size,
            timeout,
        })
    }

    /// This rank's index among the ranks on its node (it picks the node's adapter of that index).
    pub fn local_rank(&self) -> usize {
        self.local_rank
    }
    /// The number of ranks on this node.
    pub fn local_size(&self) -> usize {
        self.local_size
    }

    fn world(&self) -> std::sync::MutexGuard<'_, SimpleCommunicator> {
        self.world
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Polls a started exchange until it completes, or stops the job after the timeout.
    fn wait<'a, R: ?Sized, S: mpi::request::Scope<'a>>(
        &self,
        what: &str,
        world: &SimpleCommunicator,
        mut req: mpi::request::Request<'a, R, S>,
    ) {
        let start = Instant::now();
        let mut pause = Duration::from_micros(20);
        loop {
            match req.test() {
                Ok(_) => return,
                Err(r) => req = r,
            }
            if start.elapsed() > self.timeout {
                eprintln!(
                    "error: rank {} of {}: {what} waited {:.0} s for the other ranks; one of them \
                     has died or hangs. Stopping the job (raise --collective-timeout if steps are \
                     this uneven).",
                    self.rank,
                    self.size,
                    self.timeout.as_secs_f64()
                );
                world.abort(3);
            }
            std::thread::sleep(pause);
            pause = (pause * 2).min(Duration::from_millis(20));
        }
    }
}

impl Mpi {
    /// `data` replaced by its element-wise sum over the ranks (`MPI_Iallreduce`, timed).
    fn sum<T: mpi::datatype::Equivalence + Copy>(&self, what: &str, data: &mut [T]) -> Result<()> {
        let send = data.to_vec();
        let world = self.world();
        mpi::request::scope(|scope| {
            let req =
                world.immediate_all_reduce_into(scope, &send[..], data, SystemOperation::sum());
            self.wait(what, &world, req);
        });
        Ok(())
    }
}

impl Collective for Mpi {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }

    fn all_reduce_sum(&self, what: &str, data: &mut [f32]) -> Result<()> {
        self.sum(what, data)
    }

    fn all_reduce_sum_f64(&self, what: &str, data: &mut [f64]) -> Result<()> {
        self.sum(what, data)
    }

    fn all_gather_u64(&self, what: &str, value: u64) -> Result<Vec<u64>> {
        let mut all = vec![0u64; self.size];
        let world = self.world();
        mpi::request::scope(|scope| {
            let req = world.immediate_all_gather_into(scope, &value, &mut all[..]);
            self.wait(what, &world, req);
        });
        Ok(all)
    }

    fn abort(&self, code: i32) -> ! {
        self.world().abort(code)
    }
}
