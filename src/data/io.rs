//! Image and array files: reading that names the file on failure, and atomic writing (a temporary
//! name in the same directory, then rename), so an interrupted write never leaves a half file.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

fn bad(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::BadFile {
        path: path.display().to_string(),
        message: message.to_string(),
    }
}

/// The most pixels an image may declare: 8192 x 8192. Decoding allocates in proportion to the
/// declared size, so a larger header is refused before any pixel is read.
pub const MAX_IMAGE_PIXELS: u64 = 1 << 26;

fn unreadable(path: &Path, e: impl std::fmt::Display) -> Error {
    bad(
        path,
        format!("not a readable image (truncated or unsupported?): {e}"),
    )
}

/// Checks the size an image declares: from 1 to [`MAX_IMAGE_PIXELS`] pixels.
fn check_size(path: &Path, (w, h): (u32, u32)) -> Result<(u32, u32)> {
    let pixels = w as u64 * h as u64;
    if pixels == 0 || pixels > MAX_IMAGE_PIXELS {
        return Err(bad(
            path,
            format!(
                "the header declares {w}x{h} pixels; images from 1 to {MAX_IMAGE_PIXELS} pixels \
                 (8192x8192) are read, so resize it"
            ),
        ));
    }
    Ok((w, h))
}

/// The (width, height) an image's header declares (only the header is read), refused when empty
/// or above [`MAX_IMAGE_PIXELS`].
pub fn image_size(path: &Path) -> Result<(u32, u32)> {
    let size = image::ImageReader::open(path)
        .map_err(|e| bad(path, format!("cannot open: {e}")))?
        .with_guessed_format()
        .map_err(|e| bad(path, format!("cannot read: {e}")))?
        .into_dimensions()
        .map_err(|e| unreadable(path, e))?;
    check_size(path, size)
}

/// Whether a JPEG stream has an EOI marker (FF D9) after the start of its first scan. Decoders
/// fill a scan cut short with grey and report success; inside scan data an FF byte is followed
/// only by 00 or a restart marker, so a file cut before its end has no EOI there. The marker
/// segments before the scan are walked by their lengths, so that an EXIF thumbnail's own scan and
/// EOI are skipped. Returns true where the layout is not understood (the decoder judges those).
fn jpeg_complete(b: &[u8]) -> bool {
    let mut i = 2; // after SOI
    loop {
        let Some(&[ff, marker, hi, lo]) = b.get(i..i + 4) else {
            return false; // cut before the first scan
        };
        if ff != 0xFF {
            return true;
        }
        if marker == 0xFF {
            i += 1; // fill byte
            continue;
        }
        let end = i + 2 + u16::from_be_bytes([hi, lo]) as usize;
        if marker == 0xDA {
            return b
                .get(end..)
                .is_some_and(|scan| scan.windows(2).any(|w| w == [0xFF, 0xD9]));
        }
        i = end;
    }
}

/// Reads any image the `image` crate decodes (PNG, JPEG) as 8-bit RGB, after checking the size its
/// header declares (see [`image_size`]) and, for a JPEG, that it is not cut short.
pub fn read_rgb(path: &Path) -> Result<image::RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| bad(path, format!("cannot open: {e}")))?;
    let reader = || {
        image::ImageReader::new(std::io::Cursor::new(&bytes[..]))
            .with_guessed_format()
            .map_err(|e| bad(path, format!("cannot read: {e}")))
    };
    check_size(
        path,
        reader()?
            .into_dimensions()
            .map_err(|e| unreadable(path, e))?,
    )?;
    let reader = reader()?;
    if reader.format() == Some(image::ImageFormat::Jpeg) && !jpeg_complete(&bytes) {
        return Err(bad(
            path,
            "the JPEG ends before its end-of-image marker (truncated); re-copy or re-export it",
        ));
    }
    let img = reader.decode().map_err(|e| unreadable(path, e))?;
    Ok(img.to_rgb8())
}

/// Whether `name` is a relative path that stays below the directory it is joined to: no root, no
/// drive prefix, no `..`, not empty.
pub fn stays_inside(name: &str) -> bool {
    use std::path::Component;
    !name.is_empty()
        && Path::new(name)
            .components()
            .all(|c| matches!(c, Component::Normal(_) | Component::CurDir))
}

/// The temporary sibling used while `path` is being written.
pub fn temp_path(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    path.with_file_name(format!(".{name}.partial-{}", std::process::id()))
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temp_path(path);
    // A stale partial file of this process id goes first (a link is removed, not followed); the
    // new one is created exclusively, so a link planted under its name is never written through,
    // and a failed write (a full disk) leaves nothing behind.
    let _ = std::fs::remove_file(&tmp);
    let written = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .and_then(|mut f| std::io::Write::write_all(&mut f, bytes));
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(bad(&tmp, format!("cannot write: {e}")));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        bad(
            path,
            format!("cannot move the finished file into place: {e}"),
        )
    })
}

/// Reads a text file of at most `max` bytes (`what` names it in errors): a path that is not a
/// regular file (a device such as /dev/zero, a FIFO, a folder) is refused before reading, and so
/// is a larger file, so no read takes memory out of proportion to what the file may hold.
pub fn read_text_bounded(path: &Path, max: u64, what: &str) -> Result<String> {
    let meta =
        std::fs::metadata(path).map_err(|e| bad(path, format!("cannot read {what}: {e}")))?;
    if !meta.is_file() {
        return Err(bad(
            path,
            format!("{what} must be a regular file (this is a folder, device or pipe)"),
        ));
    }
    if meta.len() > max {
        return Err(bad(
            path,
            format!("{what} holds {} bytes; at most {max} are read", meta.len()),
        ));
    }
    let mut text = String::new();
    let f = std::fs::File::open(path).map_err(|e| bad(path, format!("cannot read {what}: {e}")))?;
    std::io::Read::read_to_string(&mut std::io::Read::take(f, max + 1), &mut text)
        .map_err(|e| bad(path, format!("cannot read {what}: {e}")))?;
    if text.len() as u64 > max {
        return Err(bad(
            path,
            format!("{what} grew past {max} bytes while read"),
        ));
    }
    Ok(text)
}

/// The largest config or calibration file read (their real size is a few KB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;
/// The largest nuScenes table read (v1.0-trainval's sample_data.json is about 0.4 GB).
pub const MAX_TABLE_BYTES: u64 = 4 << 30;

/// Opens `path` for appending or read-write without following a symbolic link at its name (a
/// link planted in an output folder must not redirect the writes): `opts` with `O_NOFOLLOW`.
pub fn open_no_follow(
    opts: &mut std::fs::OpenOptions,
    path: &Path,
) -> std::io::Result<std::fs::File> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        opts.custom_flags(libc::O_NOFOLLOW);
    }
    opts.open(path)
}

/// Saves an image (format from the extension) atomically.
pub fn save_image(path: &Path, img: &image::DynamicImage) -> Result<()> {
    let fmt = image::ImageFormat::from_path(path)
        .map_err(|e| bad(path, format!("unknown image format: {e}")))?;
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, fmt)
        .map_err(|e| bad(path, format!("cannot encode: {e}")))?;
    write_atomic(path, buf.get_ref())
}

/// The NumPy format 1.0 header of a C-order array of dtype `descr` (`'<f4'`, `'<f2'`, `'|O'`) and
/// `shape`: magic, version, length, and the dict padded with spaces so that the data starts on a
/// multiple of 64 bytes.
pub fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_s = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_s}, }}");
    // magic (6) + version (2) + length (2) + header ends on a multiple of 64, with '\n'.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out
}

/// A little-endian float32 `.npy` (NumPy format 1.0) of `shape`.
pub fn npy_bytes(data: &[f32], shape: &[usize]) -> Vec<u8> {
    let mut out = npy_header("<f4", shape);
    out.extend_from_slice(bytemuck::cast_slice(data));
    out
}

pub fn write_npy(path: &Path, data: &[f32], shape: &[usize]) -> Result<()> {
    write_atomic(path, &npy_bytes(data, shape))
}

/// The header of a `.npy` file: its text and where the data starts.
fn parse_npy_header<'a>(path: &Path, b: &'a [u8]) -> Result<(&'a str, usize)> {
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err(bad(
            path,
            "not a .npy file (no \\x93NUMPY magic, or shorter than its 10-byte preamble)",
        ));
    }
    let (hlen, start) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        2 | 3 if b.len() >= 12 => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
        2 | 3 => return Err(bad(path, "truncated inside the .npy preamble")),
        v => {
            return Err(bad(
                path,
                format!("unsupported .npy version {v} (1, 2 and 3 are read)"),
            ))
        }
    };
    let text = b.get(start..start + hlen).ok_or_else(|| {
        bad(
            path,
            format!(
                "truncated header: it declares {hlen} bytes, the file has {} after the preamble",
                b.len() - start
            ),
        )
    })?;
    let text =
        std::str::from_utf8(text).map_err(|e| bad(path, format!("the header is not text: {e}")))?;
    Ok((text, start + hlen))
}

/// The `'shape': (...)` tuple of a `.npy` header.
fn npy_shape(path: &Path, header: &str) -> Result<Vec<usize>> {
    let shape_s = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad(path, format!("no 'shape' in the header {header:?}")))?;
    shape_s
        .trim()
        .trim_start_matches('(')
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| {
            bad(
                path,
                format!(
                    "the shape {}) is not a tuple of non-negative integers",
                    shape_s.trim()
                ),
            )
        })
}

/// Reads a float32 or float64 little-endian C-order `.npy` as f32 values and its shape. The
/// declared shape is checked against the bytes present before anything is allocated for it.
pub fn read_npy(path: &Path) -> Result<(Vec<f32>, Vec<usize>)> {
    let b = std::fs::read(path).map_err(|e| bad(path, format!("cannot read: {e}")))?;
    let (header, start) = parse_npy_header(path, &b)?;
    if header.contains("'fortran_order': True") {
        return Err(bad(
            path,
            "Fortran-order arrays are not supported; save it with np.ascontiguousarray",
        ));
    }
    let shape = npy_shape(path, header)?;
    let width = if header.contains("'<f4'") {
        4
    } else if header.contains("'<f8'") {
        8
    } else {
        return Err(bad(
            path,
            format!("dtype in {header:?} is not little-endian float32 or float64"),
        ));
    };
    let body = &b[start..];
    let bytes = shape
        .iter()
        .try_fold(width, |a: usize, &d| a.checked_mul(d))
        .filter(|&n| n <= body.len())
        .ok_or_else(|| {
            bad(
                path,
                format!(
                    "truncated: shape {shape:?} of {width}-byte floats needs more than the {} data bytes present",
                    body.len()
                ),
            )
        })?;
    let data: Vec<f32> = if width == 4 {
        body[..bytes]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    } else {
        body[..bytes]
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()) as f32)
            .collect()
    };
    Ok((data, shape))
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn npy_round_trip() {
        let dir = std::env::temp_dir().join(format!("dino-sd-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.npy");
        write_npy(&p, &[1.0, 2.5, -3.0, 4.0, 5.0, 6.0], &[2, 3]).unwrap();
        let (v, s) = read_npy(&p).unwrap();
        assert_eq!(s, [2, 3]);
        assert_eq!(v, [1.0, 2.5, -3.0, 4.0, 5.0, 6.0]);
        assert_eq!(std::fs::read(&p).unwrap().len() % 64, 24 % 64);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
