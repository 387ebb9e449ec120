//! One process per output directory: `lock` takes an advisory lock on `DIR/.dino-sd.lock` for as
//! long as the returned [`OutputLock`] lives. A second `train`, `eval`, `infer` or `demo` given the
//! same directory stops at once with an error that names the holder (its process id and command)
//! instead of interleaving its files with the first one's. The operating system releases the lock
//! when the holder exits, however it exits (a killed process leaves no stale lock behind), and the
//! new holder removes the partial files (`.NAME.partial-PID`, see `io::write_atomic`) that a killed
//! writer left.

use crate::error::{Error, Result};
use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

const LOCK_NAME: &str = ".dino-sd.lock";

/// The held lock of an output directory; dropping it releases the directory.
#[derive(Debug)]
pub struct OutputLock {
    /// Kept open: closing the file would release the lock.
    _file: File,
    dir: PathBuf,
}

impl OutputLock {
    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// Creates `dir` if needed and locks it for `command` (a word for the error another process sees,
/// such as "train"). Fails, without waiting, when another process holds it.
pub fn lock(dir: &Path, command: &str) -> Result<OutputLock> {
    let bad = |message: String| Error::BadFile {
        path: dir.display().to_string(),
        message,
    };
    std::fs::create_dir_all(dir)
        .map_err(|e| bad(format!("cannot create the output directory: {e}")))?;
    let path = dir.join(LOCK_NAME);
    let mut file = crate::data::io::open_no_follow(
        OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false),
        &path,
    )
    .map_err(|e| bad(format!("cannot open its lock file {LOCK_NAME}: {e}")))?;
    match file.try_lock() {
        Ok(()) => {}
        Err(TryLockError::WouldBlock) => {
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            let holder = match holder.trim() {
                "" => "another process".to_string(),
                h => h.to_string(),
            };
            return Err(bad(format!(
                "the output directory is in use by {holder}; wait for it to finish, or give \
                 another output directory"
            )));
        }
        Err(TryLockError::Error(e)) => {
            return Err(bad(format!("cannot lock {LOCK_NAME}: {e}")));
        }
    }
    let me = format!("dino-sd {command} (process {})\n", std::process::id());
    let _ = file.set_len(0);
    let _ = file.rewind();
    let _ = file.write_all(me.as_bytes());
    remove_partials(dir, 2);
    Ok(OutputLock {
        _file: file,
        dir: dir.to_path_buf(),
    })
}

/// Removes the `.NAME.partial-PID` files of writers that are gone (under the lock, none is alive),
/// in `dir` and its subdirectories `depth` levels down (per-sample and image folders).
fn remove_partials(dir: &Path, depth: usize) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
        if is_dir && depth > 0 {
            remove_partials(&e.path(), depth - 1);
        } else if !is_dir && name.starts_with('.') && name.contains(".partial-") {
            let _ = std::fs::remove_file(e.path());
        }
    }
}
