//! The safetensors side of the reader: the header validated against the file before the
//! safetensors crate reads it (names, dtypes, shapes, offsets that tile the data), and the
//! tensors decoded.

use super::{bad, f16_to_f32};
use crate::error::Result;
use std::path::Path;

/// A safetensors tensor's values: floating-point ones as f32, integer and bool ones apart.
pub(super) enum Decoded {
    Float(Vec<f32>),
    Int(Vec<i64>),
}

pub(super) fn decode(
    path: &Path,
    name: &str,
    v: &safetensors::tensor::TensorView,
) -> Result<Decoded> {
    use safetensors::Dtype;
    let d = v.data();
    let ints =
        |w: usize, f: &dyn Fn(&[u8]) -> i64| Decoded::Int(d.chunks_exact(w).map(f).collect());
    Ok(match v.dtype() {
        Dtype::F32 => Decoded::Float(
            d.chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
        ),
        Dtype::F16 => Decoded::Float(
            d.chunks_exact(2)
                .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
                .collect(),
        ),
        Dtype::BF16 => Decoded::Float(
            d.chunks_exact(2)
                .map(|c| f32::from_bits((u16::from_le_bytes([c[0], c[1]]) as u32) << 16))
                .collect(),
        ),
        Dtype::F64 => Decoded::Float(
            d.chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap()) as f32)
                .collect(),
        ),
        Dtype::I64 => ints(8, &|c| i64::from_le_bytes(c.try_into().unwrap())),
        Dtype::I32 => ints(4, &|c| i32::from_le_bytes(c.try_into().unwrap()) as i64),
        Dtype::I16 => ints(2, &|c| i16::from_le_bytes([c[0], c[1]]) as i64),
        Dtype::I8 => ints(1, &|c| c[0] as i8 as i64),
        Dtype::U8 | Dtype::BOOL => ints(1, &|c| c[0] as i64),
        other => {
            return Err(bad(
                path,
                format!(
                    "tensor {name:?} has dtype {other:?}; f32, f16, bf16 and f64 are read as \
                     weights, integer and bool tensors as plain entries"
                ),
            ))
        }
    })
}

/// The largest safetensors header read, checked before it is parsed: 16 MiB, over a hundred
/// times a ViT-g checkpoint's (about 60 KB for some 600 tensors); the format itself allows 100 MB
/// (`MAX_HEADER_SIZE` in the safetensors crate), which would take gigabytes to parse.
const MAX_HEADER_BYTES: u64 = 16 << 20;

/// A header entry as declared, before the safetensors crate reads the file.
#[derive(serde::Deserialize)]
struct Declared {
    dtype: safetensors::Dtype,
    shape: Vec<u64>,
    data_offsets: [u64; 2],
}

/// The header's top-level entries in file order. A key given twice is an error: a JSON map would
/// keep the last one silently.
struct Entries(Vec<(String, serde_json::Value)>);

impl<'de> serde::Deserialize<'de> for Entries {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = Entries;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON object with one entry per tensor")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> std::result::Result<Entries, A::Error> {
                let mut seen = std::collections::HashSet::new();
                let mut out = Vec::new();
                while let Some((k, v)) = map.next_entry::<String, serde_json::Value>()? {
                    if !seen.insert(k.clone()) {
                        return Err(serde::de::Error::custom(format!(
                            "the key {k:?} appears twice"
                        )));
                    }
                    out.push((k, v));
                }
                Ok(Entries(out))
            }
        }
        d.deserialize_map(Visit)
    }
}

/// Bytes of a declared tensor; None when the element count overflows or ends inside a byte.
fn declared_bytes(d: &Declared) -> Option<u128> {
    let bits = d
        .shape
        .iter()
        .try_fold(d.dtype.bitsize() as u128, |a, &n| a.checked_mul(n as u128))?;
    (bits % 8 == 0).then_some(bits / 8)
}

/// One declared tensor checked against the data section: offsets in order, inside it, and as many
/// bytes as its dtype and shape need. Returns its byte range.
fn check_entry(file: &Path, name: &str, v: serde_json::Value, data: u64) -> Result<(u64, u64)> {
    let d: Declared = serde_json::from_value(v).map_err(|e| {
        bad(
            file,
            format!("header entry {name:?} is not a tensor entry: {e}"),
        )
    })?;
    let what = format!("tensor {name:?} ({} of shape {:?})", d.dtype, d.shape);
    let need = declared_bytes(&d).ok_or_else(|| {
        bad(
            file,
            format!("{what}: the size overflows or does not end on a byte; the header is corrupt"),
        )
    })?;
    let [s, e] = d.data_offsets;
    let fix = "the file is truncated or corrupt; re-download or re-export it";
    if s > e || e > data {
        return Err(bad(
            file,
            format!("{what} needs {need} bytes at data_offsets [{s}, {e}], outside the {data} data bytes the file holds; {fix}"),
        ));
    }
    if (e - s) as u128 != need {
        return Err(bad(
            file,
            format!(
                "{what} needs {need} bytes but its data_offsets [{s}, {e}] hold {}; {fix}",
                e - s
            ),
        ));
    }
    Ok((s, e))
}

/// Validates a safetensors header against the file's length with messages that name the tensor
/// and the sizes involved: the length field, UTF-8 JSON without duplicate keys, each tensor's
/// dtype, shape and offsets, and tensors that tile the data section without overlap or gap.
pub(super) fn check_header(file: &Path, bytes: &[u8]) -> Result<()> {
    let len = bytes.len() as u64;
    let fix = "the file is truncated or not a safetensors file";
    let Some(n) = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap()))
    else {
        return Err(bad(
            file,
            format!("{len} bytes, shorter than the 8-byte header length; {fix}"),
        ));
    };
    if n > len - 8 || n > MAX_HEADER_BYTES {
        return Err(bad(
            file,
            format!("the header length field declares {n} bytes; {} follow it and dino-sd reads headers of at most {MAX_HEADER_BYTES} bytes; {fix}", len - 8),
        ));
    }
    let header = std::str::from_utf8(&bytes[8..8 + n as usize]).map_err(|e| {
        bad(
            file,
            format!("the header is not UTF-8 ({e}); tensor names must be UTF-8"),
        )
    })?;
    let entries: Entries = serde_json::from_str(header).map_err(|e| {
        bad(
            file,
            format!("the header is not a JSON object of tensors: {e}"),
        )
    })?;
    let data = len - 8 - n;
    let mut spans = Vec::new();
    for (name, v) in entries.0.into_iter().filter(|(k, _)| k != "__metadata__") {
        spans.push((check_entry(file, &name, v, data)?, name));
    }
    spans.sort();
    let mut end = (0, "the start of the data".to_string());
    for ((s, e), name) in spans {
        if s != end.0 {
            let how = if s < end.0 {
                "overlaps"
            } else {
                "leaves a gap after"
            };
            return Err(bad(
                file,
                format!(
                    "tensor {name:?} at [{s}, {e}] {how} {:?} (ending at {}); {fix}",
                    end.1, end.0
                ),
            ));
        }
        end = (e, name);
    }
    if end.0 != data {
        return Err(bad(
            file,
            format!(
                "the tensors cover {} of the {data} data bytes; {fix}",
                end.0
            ),
        ));
    }
    Ok(())
}
