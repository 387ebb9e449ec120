//! The `dino-sd` command line; everything it runs is in the library (`dino_sd::cli`).
//!
//! An error is printed as one line, `error: <message>: <cause>: ...` (the error and its chain,
//! long lines cut), and the process exits with status 1 (128 + the signal for an interrupted `train`), whatever `RUST_BACKTRACE` says: user
//! errors carry no backtrace. `DINO_SD_DEBUG=1` prints anyhow's full report with its backtrace
//! instead. Panics keep Rust's own report.

/// The longest error line printed; the rest of a longer one (a 200 KB echo of a bad file) is cut.
const MAX_ERROR_CHARS: usize = 2000;

fn main() -> std::process::ExitCode {
    match dino_sd::cli::main() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // An interrupted run exits 128 + the signal (130 SIGINT, 143 SIGTERM).
            let code = match e.downcast_ref::<dino_sd::Error>() {
                Some(dino_sd::Error::Interrupted { signal, .. }) => (128 + signal) as u8,
                _ => 1,
            };
            if std::env::var_os("DINO_SD_DEBUG").is_some_and(|v| v == "1") {
                eprintln!("error: {e:?}");
                return std::process::ExitCode::from(code);
            }
            let line = e
                .chain()
                .map(|c| c.to_string())
                .collect::<Vec<_>>()
                .join(": ")
                .replace('\n', " ");
            let cut: String = line.chars().take(MAX_ERROR_CHARS).collect();
            let more = line.chars().count().saturating_sub(MAX_ERROR_CHARS);
            match more {
                0 => eprintln!("error: {cut}"),
                n => eprintln!("error: {cut} ... ({n} more characters cut)"),
            }
            std::process::ExitCode::from(code)
        }
    }
}
