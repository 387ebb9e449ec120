//! Data parallelism: the ranks of a job, the exchanges between them, and which training samples
//! each rank reads.
//!
//! A [`Collective`] is one rank of a group of processes that run the same program on their own
//! devices (MPI's `MPI_COMM_WORLD`). Training splits each step's micro-batches over the ranks, sums
//! their gradients with [`Collective::all_reduce_sum`] before the optimizer step and so keeps the
//! weights identical on every rank; BatchNorm sums its batch statistics over the ranks (SyncBN,
//! [`crate::nn::BatchNorm2d`]) through the device's collective ([`crate::Device::set_collective`]).
//!
//! [`Solo`] is the one-process group (every exchange is the identity). With the cargo feature
//! `mpi`, `mpi::Mpi` is an MPI job started by `mpirun` (rsmpi over the system's MPI library).

#[cfg(feature = "mpi")]
pub mod mpi;

use crate::error::Result;
use crate::rng::Rng;

/// One rank of a group of processes. Every rank must make the same calls in the same order (the
/// exchanges are collective); `what` names an exchange in the error a rank prints when the others
/// do not arrive in time.
pub trait Collective: Send + Sync {
    /// This process's index in the group, 0-based.
    fn rank(&self) -> usize;
    /// The number of processes in the group.
    fn size(&self) -> usize;
    /// Replaces `data` with its element-wise sum over the ranks.
    fn all_reduce_sum(&self, what: &str, data: &mut [f32]) -> Result<()>;
    /// As `all_reduce_sum`, in f64 (metric sums and counts).
    fn all_reduce_sum_f64(&self, what: &str, data: &mut [f64]) -> Result<()>;
    /// Every rank's `value`, by rank.
    fn all_gather_u64(&self, what: &str, value: u64) -> Result<Vec<u64>>;
    /// Stops every rank of the job at once with `code` (MPI_Abort), after this rank's error has
    /// been printed; for failures that leave the other ranks waiting in an exchange.
    fn abort(&self, code: i32) -> !;
}

/// How long a rank waits in an exchange before it stops the job (`--collective-timeout`): long
/// enough for the unevenness of real steps.
pub const DEFAULT_TIMEOUT_S: f64 = 600.0;

/// The group of one process: every exchange returns its input.
#[derive(Clone, Copy, Debug, Default)]
pub struct Solo;

impl Collective for Solo {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn all_reduce_sum(&self, _what: &str, _data: &mut [f32]) -> Result<()> {
        Ok(())
    }
    fn all_reduce_sum_f64(&self, _what: &str, _data: &mut [f64]) -> Result<()> {
        Ok(())
    }
    fn all_gather_u64(&self, _what: &str, value: u64) -> Result<Vec<u64>> {
        Ok(vec![value])
    }
    fn abort(&self, code: i32) -> ! {
        std::process::exit(code)
    }
}

/// Ranks and sizes from the environment a launcher gives its processes (Open MPI, MPICH / Intel
/// MPI's PMI, PMIx, Slurm's srun): `(world rank, world size)`, or None outside such a launch.
pub fn launched_rank() -> Option<(usize, usize)> {
    let pairs = [
        ("OMPI_COMM_WORLD_RANK", "OMPI_COMM_WORLD_SIZE"),
        ("PMI_RANK", "PMI_SIZE"),
        ("PMIX_RANK", "PMIX_SIZE"),
        ("SLURM_PROCID", "SLURM_NTASKS"),
    ];
    pairs.iter().find_map(|(r, s)| {
        let rank = std::env::var(r).ok()?.parse().ok()?;
        let size = std::env::var(s).ok()?.parse().ok()?;
        Some((rank, size))
    })
}

/// The order in which epoch `epoch` visits the `len` samples: a permutation drawn from `seed` and
/// the epoch alone, so that it does not depend on how many ranks read it.
pub fn epoch_order(seed: u64, epoch: u64, len: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..len).collect();
    Rng::new(seed ^ epoch.wrapping_add(1).wrapping_mul(0xD1B5_4A32_D192_ED03)).shuffle(&mut order);
    order
}

/// The sample at global position `g` of a run (positions count samples over all steps, ranks and
/// micro-batches): the `g mod len`-th entry of its epoch's order. Every epoch visits every sample
/// exactly once, whichever rank reads each position.
pub fn sample_at(seed: u64, g: u64, len: usize) -> usize {
    assert!(len > 0, "sample_at: no samples");
    let epoch = g / len as u64;
    epoch_order(seed, epoch, len)[(g % len as u64) as usize]
}

/// The samples of micro-batch `micro` of step `t` when a step takes `accum` micro-batches of
/// `per` samples from `len`: `(global position, sample index)` for positions `(t * accum + micro)
/// * per + j`, `j < per`.
pub fn micro_batch(
    seed: u64,
    per: usize,
    accum: usize,
    len: usize,
    t: u64,
    micro: usize,
) -> Vec<(u64, usize)> {
    (0..per as u64)
        .map(|j| {
            let g = (t * accum as u64 + micro as u64) * per as u64 + j;
            (g, sample_at(seed, g, len))
        })
        .collect()
}

/// The share of `count` items (a step's micro-batches, an evaluation's samples) that rank `rank`
/// of `size` takes: `rank`, `rank + size`, ... Their union over the ranks is `0..count`, each
/// exactly once.
pub fn rank_share(count: usize, rank: usize, size: usize) -> Vec<usize> {
    (rank..count).step_by(size.max(1)).collect()
}

/// FNV-1a over the bytes of `values` (the weight check between ranks compares these).
pub fn fnv1a(values: &[f32], mut h: u64) -> u64 {
    for v in values {
        for b in v.to_bits().to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0000_0100_0000_01B3);
        }
    }
    h
}

/// FNV-1a's offset basis.
pub const FNV_OFFSET: u64 = 0xCBF2_9CE4_8422_2325;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_epoch_visits_every_sample_once_whatever_the_ranks() {
        // 3 epochs of 37 samples, steps of 4 micro-batches of 2 samples, split over 1 to 4 ranks.
        let (len, per, accum) = (37, 2, 4);
        for size in [1, 2, 4] {
            let mut seen = vec![vec![0u32; len]; 3];
            let steps = (3 * len).div_ceil(per * accum) as u64;
            for t in 0..steps {
                for rank in 0..size {
                    for m in rank_share(accum, rank, size) {
                        for (g, i) in micro_batch(9, per, accum, len, t, m) {
                            if g < 3 * len as u64 {
                                seen[(g / len as u64) as usize][i] += 1;
                            }
                        }
                    }
                }
            }
            assert!(
                seen.iter().all(|e| e.iter().all(|&c| c == 1)),
                "{size} ranks: {seen:?}"
            );
        }
    }

    #[test]
    fn epochs_differ_and_micro_batches_partition() {
        assert_ne!(epoch_order(1, 0, 50), epoch_order(1, 1, 50));
        assert_eq!(epoch_order(1, 2, 50), epoch_order(1, 2, 50));
        let mut all: Vec<usize> = (0..3).flat_map(|r| rank_share(7, r, 3)).collect();
        all.sort();
        assert_eq!(all, (0..7).collect::<Vec<_>>());
        assert_eq!(rank_share(4, 1, 2), vec![1, 3]);
    }

    #[test]
    fn fnv1a_known_value() {
        // FNV-1a 64 of the bytes 00 00 80 3f (1.0f32), from a Python loop over them.
        assert_eq!(fnv1a(&[1.0], FNV_OFFSET), 0x4b72_477f_9c5c_2f98);
        assert_ne!(fnv1a(&[1.0], FNV_OFFSET), fnv1a(&[-1.0], FNV_OFFSET));
    }
}
