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

/// Reads any image the `image` crate decodes (PNG, JPEG) as 8-bit RGB.
pub fn read_rgb(path: &Path) -> Result<image::RgbImage> {
    let img = image::ImageReader::open(path)
        .map_err(|e| bad(path, format!("cannot open: {e}")))?
        .with_guessed_format()
        .map_err(|e| bad(path, format!("cannot read: {e}")))?
        .decode()
        .map_err(|e| {
            bad(
                path,
                format!("not a readable image (truncated or unsupported?): {e}"),
            )
        })?;
    Ok(img.to_rgb8())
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
    std::fs::write(&tmp, bytes).map_err(|e| bad(&tmp, format!("cannot write: {e}")))?;
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        bad(
            path,
            format!("cannot move the finished file into place: {e}"),
        )
    })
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

/// A little-endian float32 `.npy` (NumPy format 1.0) of `shape`.
pub fn npy_bytes(data: &[f32], shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_s = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape_s}, }}");
    // Pad so that magic (6) + version (2) + length (2) + header ends on a multiple of 64, with '\n'.
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(bytemuck::cast_slice(data));
    out
}

pub fn write_npy(path: &Path, data: &[f32], shape: &[usize]) -> Result<()> {
    write_atomic(path, &npy_bytes(data, shape))
}

/// Reads a float32 or float64 little-endian C-order `.npy` as f32 values and its shape.
pub fn read_npy(path: &Path) -> Result<(Vec<f32>, Vec<usize>)> {
    let b = std::fs::read(path).map_err(|e| bad(path, format!("cannot read: {e}")))?;
    if b.len() < 10 || &b[..6] != b"\x93NUMPY" {
        return Err(bad(path, "not a .npy file"));
    }
    let (hlen, start) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        2 | 3 => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
        v => return Err(bad(path, format!("unsupported .npy version {v}"))),
    };
    let header = std::str::from_utf8(
        b.get(start..start + hlen)
            .ok_or_else(|| bad(path, "truncated header"))?,
    )
    .map_err(|_| bad(path, "bad header"))?;
    if header.contains("'fortran_order': True") {
        return Err(bad(path, "Fortran-order arrays are not supported"));
    }
    let shape_s = header
        .split("'shape':")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad(path, "no shape in header"))?;
    let shape: Vec<usize> = shape_s
        .trim()
        .trim_start_matches('(')
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(|s| s.trim().parse::<usize>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| bad(path, "bad shape"))?;
    let n: usize = shape.iter().product();
    let body = &b[start + hlen..];
    let data: Vec<f32> = if header.contains("'<f4'") {
        if body.len() < n * 4 {
            return Err(bad(
                path,
                format!("truncated: {} bytes for {n} float32 values", body.len()),
            ));
        }
        body[..n * 4]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect()
    } else if header.contains("'<f8'") {
        if body.len() < n * 8 {
            return Err(bad(
                path,
                format!("truncated: {} bytes for {n} float64 values", body.len()),
            ));
        }
        body[..n * 8]
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()) as f32)
            .collect()
    } else {
        return Err(bad(
            path,
            format!("dtype in {header:?} is not float32 or float64"),
        ));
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
