//! How long library calls (a training run, the demo, the ablation) report progress: phases of
//! counted steps, each step with a status line. The library draws nothing itself; the command
//! line renders these reports with indicatif (src/cli/progress.rs), and [`Silent`] drops them.

/// A receiver of progress reports; shared by reference, so its methods take `&self`.
pub trait Progress: Send + Sync {
    /// A new phase of `total` steps (0: not counted, shown as a spinner), `done` of them already
    /// behind it (a resumed run).
    fn start(&self, label: &str, total: u64, done: u64);
    /// One more step done, with the phase's current status (loss terms, the condition scored).
    fn step(&self, status: &str);
    /// The phase is over.
    fn finish(&self);
}

/// Reports nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct Silent;

impl Progress for Silent {
    fn start(&self, _label: &str, _total: u64, _done: u64) {}
    fn step(&self, _status: &str) {}
    fn finish(&self) {}
}
