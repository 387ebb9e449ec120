//! The command line's progress display: indicatif bars for counted phases and spinners for the
//! others, drawing the reports of library calls ([`crate::progress::Progress`]).

use crate::progress::Progress;
use std::sync::Mutex;

/// A labelled bar of `len` steps with an ETA (hidden when not `visible`).
pub fn bar(len: u64, label: &str, visible: bool) -> indicatif::ProgressBar {
    let bar = match visible {
        true => indicatif::ProgressBar::new(len),
        false => indicatif::ProgressBar::hidden(),
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg} ETA {eta}")
            .expect("a valid progress template")
            .progress_chars("=> "),
    );
    bar.set_prefix(label.to_string());
    bar
}

/// Draws a library call's phases: one bar (or spinner) at a time.
#[derive(Default)]
pub struct Bars(Mutex<Option<indicatif::ProgressBar>>);

impl Bars {
    fn current(&self) -> std::sync::MutexGuard<'_, Option<indicatif::ProgressBar>> {
        self.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

impl Progress for Bars {
    fn start(&self, label: &str, total: u64, done: u64) {
        let b = match total {
            0 => {
                let s = indicatif::ProgressBar::new_spinner().with_message(label.to_string());
                s.enable_steady_tick(std::time::Duration::from_millis(200));
                s
            }
            n => bar(n, label, true),
        };
        b.set_position(done);
        if let Some(old) = self.current().replace(b) {
            old.finish_and_clear();
        }
    }
    fn step(&self, status: &str) {
        if let Some(b) = self.current().as_ref() {
            b.set_message(status.to_string());
            b.inc(1);
        }
    }
    fn finish(&self) {
        if let Some(b) = self.current().take() {
            b.finish_and_clear();
        }
    }
}
