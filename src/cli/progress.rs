//! The command line's progress display, drawing the reports of library calls
//! ([`crate::progress::Progress`]) and the commands' own counted loops ([`bar`]): indicatif bars
//! and spinners on a terminal; off a terminal (a log file, a scheduler's job output) plain lines
//! instead: one at the start, one each time both a tenth of the phase and 30 s have passed since
//! the last (the rarer of the two), and one at the end, each with the count, the rate, the ETA
//! and the latest status, and no control characters.

use crate::progress::Progress;
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The least time between two progress lines off a terminal.
const LINE_EVERY: Duration = Duration::from_secs(30);

/// `d` as `1h02m03s`, `2m03s` or `3s`.
fn hms(d: Duration) -> String {
    let s = d.as_secs();
    match (s / 3600, s / 60 % 60, s % 60) {
        (0, 0, s) => format!("{s}s"),
        (0, m, s) => format!("{m}m{s:02}s"),
        (h, m, s) => format!("{h}h{m:02}m{s:02}s"),
    }
}

/// Progress as plain lines on stderr.
pub struct Lines {
    label: String,
    total: u64,
    done: u64,
    /// Steps already done when the phase started (a resumed run): not part of the rate.
    resumed: u64,
    status: String,
    t0: Instant,
    last: Instant,
    last_done: u64,
}

impl Lines {
    fn start(label: &str, total: u64, done: u64) -> Lines {
        let count = match total {
            0 => String::new(),
            n => format!(" ({done}/{n} done)"),
        };
        eprintln!("{label}: started{count}");
        let now = Instant::now();
        Lines {
            label: label.to_string(),
            total,
            done,
            resumed: done,
            status: String::new(),
            t0: now,
            last: now,
            last_done: done,
        }
    }

    /// The count, rate, ETA and status.
    fn summary(&self) -> String {
        let secs = self.t0.elapsed().as_secs_f64().max(1e-9);
        let rate = (self.done - self.resumed) as f64 / secs;
        let mut s = match self.total {
            0 => format!("{}", self.done),
            n => format!(
                "{}/{n} ({:.0}%)",
                self.done,
                100.0 * self.done as f64 / n as f64
            ),
        };
        s += &format!(", {rate:.2}/s");
        if self.total > self.done && rate > 0.0 {
            let left = (self.total - self.done) as f64 / rate;
            s += &format!(", ETA {}", hms(Duration::from_secs_f64(left)));
        }
        if !self.status.is_empty() {
            s += &format!(", {}", self.status.replace(['\r', '\n', '\x1b'], " "));
        }
        s
    }

    fn inc(&mut self, n: u64) {
        self.done += n;
        let tenth = (self.total / 10).max(1);
        if self.done - self.last_done >= tenth && self.last.elapsed() >= LINE_EVERY {
            eprintln!("{}: {}", self.label, self.summary());
            self.last = Instant::now();
            self.last_done = self.done;
        }
    }

    fn finish(&self) {
        eprintln!(
            "{}: finished in {}, {}",
            self.label,
            hms(self.t0.elapsed()),
            self.summary()
        );
    }
}

/// A counted phase's display: a bar on a terminal, lines off one, or nothing.
pub enum Bar {
    Term(indicatif::ProgressBar),
    Lines(Mutex<Lines>),
    Hidden,
}

impl Bar {
    fn lines(&self) -> Option<std::sync::MutexGuard<'_, Lines>> {
        match self {
            Bar::Lines(l) => Some(l.lock().unwrap_or_else(std::sync::PoisonError::into_inner)),
            _ => None,
        }
    }

    pub fn set_message(&self, m: impl Into<String>) {
        match self {
            Bar::Term(b) => b.set_message(m.into()),
            Bar::Lines(_) => self.lines().expect("lines").status = m.into(),
            Bar::Hidden => {}
        }
    }

    pub fn inc(&self, n: u64) {
        match self {
            Bar::Term(b) => b.inc(n),
            Bar::Lines(_) => self.lines().expect("lines").inc(n),
            Bar::Hidden => {}
        }
    }

    pub fn finish_and_clear(&self) {
        match self {
            Bar::Term(b) => b.finish_and_clear(),
            Bar::Lines(_) => self.lines().expect("lines").finish(),
            Bar::Hidden => {}
        }
    }
}

/// A labelled phase of `len` steps with an ETA (nothing when not `visible`): a bar on a
/// terminal, plain lines otherwise.
pub fn bar(len: u64, label: &str, visible: bool) -> Bar {
    start(len, label, 0, visible)
}

fn start(len: u64, label: &str, done: u64, visible: bool) -> Bar {
    if !visible {
        return Bar::Hidden;
    }
    if !std::io::stderr().is_terminal() {
        return Bar::Lines(Mutex::new(Lines::start(label, len, done)));
    }
    let b = match len {
        0 => {
            let s = indicatif::ProgressBar::new_spinner().with_message(label.to_string());
            s.enable_steady_tick(Duration::from_millis(200));
            s
        }
        n => {
            let b = indicatif::ProgressBar::new(n);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{prefix} [{bar:30}] {pos}/{len} {msg} ETA {eta}",
                )
                .expect("a valid progress template")
                .progress_chars("=> "),
            );
            b.set_prefix(label.to_string());
            b
        }
    };
    b.set_position(done);
    Bar::Term(b)
}

/// Draws a library call's phases: one bar (or spinner, or line printer) at a time.
#[derive(Default)]
pub struct Bars(Mutex<Option<Bar>>);

impl Bars {
    fn current(&self) -> std::sync::MutexGuard<'_, Option<Bar>> {
        self.0
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

impl Progress for Bars {
    fn start(&self, label: &str, total: u64, done: u64) {
        let b = start(total, label, done, true);
        if let Some(old) = self.current().replace(b) {
            old.finish_and_clear();
        }
    }
    fn step(&self, status: &str) {
        if let Some(b) = self.current().as_ref() {
            b.set_message(status);
            b.inc(1);
        }
    }
    fn finish(&self) {
        if let Some(b) = self.current().take() {
            b.finish_and_clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_as_hours_minutes_seconds() {
        assert_eq!(hms(Duration::from_secs(3)), "3s");
        assert_eq!(hms(Duration::from_secs(123)), "2m03s");
        assert_eq!(hms(Duration::from_secs(3723)), "1h02m03s");
    }

    #[test]
    fn a_summary_has_the_count_rate_eta_and_status_on_one_clean_line() {
        let mut l = Lines::start("train", 100, 0);
        l.t0 -= Duration::from_secs(10);
        l.done = 20;
        l.status = "loss 0.5\r\x1b[2K".into();
        let s = l.summary();
        assert!(
            s.starts_with("20/100 (20%), 2.00/s, ETA 40s, loss 0.5"),
            "{s}"
        );
        assert!(!s.contains(['\r', '\n', '\x1b']), "{s:?}");
    }
}
