//! Every file parser under hostile input: safetensors checkpoints (`WeightStore::open`), `.npy`
//! arrays (`read_npy`, `read_depth`, the `metrics` command), images (`read_rgb`, `image_size`),
//! LIDAR_TOP `.pcd.bin` clouds, the nuScenes tables with split lists (`NuScenes::open`,
//! `SurroundDataset::open`, `load_sample`, `export_gt`), calibration files (`RigCalib::from_file`),
//! training configs (`TrainConfig::from_file`) and PyTorch checkpoints (`weights::torch::read`).
//!
//! Each parser gets hand-written cases (truncations, sizes declared far beyond the file, broken
//! links between tables, paths that leave the data root) and proptest cases that mutate a valid
//! file: truncation, byte flips, random header or field values. Every case must return without a
//! panic, and every refusal must be an `Error` whose message names the file. Declared sizes are
//! refused quickly and without the peak resident set growing towards them. No GPU is used.
//!
//! The proptest seed is fixed so that runs repeat; `PROPTEST_RNG_SEED=N` explores other inputs and
//! `PROPTEST_CASES=N` runs N cases per property instead of 256.

use dino_sd::config::TrainConfig;
use dino_sd::data::dataset::SurroundDataset;
use dino_sd::data::io::{image_size, npy_bytes, read_npy, read_rgb, MAX_IMAGE_PIXELS};
use dino_sd::data::nuscenes::{pcd_bin_bytes, read_depth, read_pcd_bin, NuScenes};
use dino_sd::data::nuscenes_gt::{export_gt, ProjectRule};
use dino_sd::data::sample::Camera;
use dino_sd::data::synth::{write_dataset, SynthConfig, WriteOptions, VERSION};
use dino_sd::infer::calib::RigCalib;
use dino_sd::weights::WeightStore;
use dino_sd::Error;
use proptest::prelude::*;
use proptest::test_runner::RngSeed;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

// ---------------------------------------------------------------------------------------------
// Shared helpers
// ---------------------------------------------------------------------------------------------

/// `n` cases (PROPTEST_CASES overrides), no regression files written into the source tree, a
/// fixed seed unless PROPTEST_RNG_SEED is set.
fn cases(n: u32) -> ProptestConfig {
    let n = std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(n);
    let mut c = ProptestConfig::with_cases(n);
    c.failure_persistence = None;
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        c.rng_seed = RngSeed::Fixed(0x5EED_0013);
    }
    c
}

/// This process's scratch root. The first call removes the roots that earlier runs (processes no
/// longer alive, where /proc tells) left behind.
fn scratch_root() -> PathBuf {
    static SWEPT: OnceLock<()> = OnceLock::new();
    SWEPT.get_or_init(|| {
        let Ok(entries) = std::fs::read_dir(std::env::temp_dir()) else {
            return;
        };
        if !Path::new("/proc/self").exists() {
            return;
        }
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            let pid = name
                .strip_prefix("dino-sd-parsers-")
                .and_then(|p| p.parse::<u32>().ok());
            if pid.is_some_and(|p| !Path::new(&format!("/proc/{p}")).exists()) {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    });
    std::env::temp_dir().join(format!("dino-sd-parsers-{}", std::process::id()))
}

/// An empty scratch directory for one test.
fn scratch(name: &str) -> PathBuf {
    let d = scratch_root().join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Asserts that `r` is an error whose message names `path` and contains each of `words`; returns
/// the message.
#[track_caller]
fn refused<T>(r: Result<T, Error>, path: &Path, words: &[&str]) -> String {
    let e = match r {
        Ok(_) => panic!("{} was accepted", path.display()),
        Err(e) => e.to_string(),
    };
    assert!(
        e.contains(&path.display().to_string()),
        "the message does not name {}: {e}",
        path.display()
    );
    for w in words {
        assert!(e.contains(w), "the message lacks {w:?}: {e}");
    }
    e
}

/// Asserts that an error (if any) names a file under `root`.
#[track_caller]
fn names_file_under<T>(r: &Result<T, Error>, root: &Path) {
    if let Err(e) = r {
        let e = e.to_string();
        assert!(
            e.contains(&root.display().to_string()),
            "the message does not name a file under {}: {e}",
            root.display()
        );
    }
}

/// The process's peak resident set in MiB (VmHWM).
fn peak_rss_mib() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map_or(0, |kb| kb / 1024)
}

/// Runs a parser on a file that declares far more than it holds: it must refuse within a second
/// and the process's peak resident set must stay far below the declared size.
#[track_caller]
fn refused_cheaply<T>(
    parse: impl FnOnce() -> Result<T, Error>,
    path: &Path,
    words: &[&str],
) -> String {
    let t = Instant::now();
    let r = parse();
    let took = t.elapsed();
    let msg = refused(r, path, words);
    assert!(
        took < Duration::from_secs(1),
        "{}: took {took:?}",
        path.display()
    );
    let peak = peak_rss_mib();
    assert!(
        peak < 2048,
        "{}: peak resident set {peak} MiB",
        path.display()
    );
    msg
}

/// `bytes` with each (position, value) pair written (positions taken modulo the length).
fn flipped(bytes: &[u8], flips: &[(usize, u8)]) -> Vec<u8> {
    let mut b = bytes.to_vec();
    for &(i, v) in flips {
        if !b.is_empty() {
            let n = b.len();
            b[i % n] ^= v.max(1);
        }
    }
    b
}

fn flips() -> impl Strategy<Value = Vec<(usize, u8)>> {
    prop::collection::vec((any::<usize>(), any::<u8>()), 1..6)
}

/// A JSON value of any kind, biased towards what breaks parsers: wrong types, negative and huge
/// numbers, hostile strings, nested arrays.
fn json_value(strings: Vec<String>) -> impl Strategy<Value = Value> {
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        prop_oneof![
            Just(0i64),
            Just(-1),
            Just(1),
            Just(14),
            Just(u32::MAX as i64 + 1)
        ]
        .prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        (-1e12f64..1e12).prop_map(Value::from),
        prop::sample::select(strings).prop_map(Value::from),
        any::<String>().prop_map(Value::from),
    ];
    leaf.prop_recursive(2, 16, 4, |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..5).prop_map(Value::Array),
            prop::collection::vec(("[a-z_]{1,8}", inner), 0..3)
                .prop_map(|kv| Value::Object(kv.into_iter().collect())),
        ]
    })
}

/// Strings that hostile files put where a name or path belongs.
fn hostile_strings() -> Vec<String> {
    [
        "",
        "../../etc/passwd",
        "/etc/passwd",
        "samples/../../../etc/passwd",
        "samples/CAM_FRONT/missing.jpg",
        "C:\\Windows\\system.ini",
        "\u{0}",
        "CAM_FRONT",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

// ---------------------------------------------------------------------------------------------
// safetensors (WeightStore::open)
// ---------------------------------------------------------------------------------------------

/// A safetensors file from its header text and data section.
fn st_raw(header: &str, data: &[u8]) -> Vec<u8> {
    let mut b = (header.len() as u64).to_le_bytes().to_vec();
    b.extend_from_slice(header.as_bytes());
    b.extend_from_slice(data);
    b
}

/// A small valid checkpoint: f32, f16, bf16 and f64 tensors, a fused qkv in the original DINOv2
/// names (split on reading) and metadata.
fn st_valid() -> Vec<u8> {
    let header = json!({
        "__metadata__": {"format": "pt"},
        "cls_token": {"dtype": "F32", "shape": [1, 1, 2], "data_offsets": [0, 8]},
        "blocks.0.attn.qkv.weight": {"dtype": "F16", "shape": [6, 2], "data_offsets": [8, 32]},
        "blocks.0.attn.qkv.bias": {"dtype": "BF16", "shape": [6], "data_offsets": [32, 44]},
        "neck.w": {"dtype": "F64", "shape": [2], "data_offsets": [44, 60]},
    });
    let mut data = Vec::new();
    data.extend(bytemuck::cast_slice::<f32, u8>(&[1.0, -2.0]));
    data.extend((0..12u16).flat_map(|i| (0x3c00u16 + i).to_le_bytes()));
    data.extend((0..6u16).flat_map(|i| (0x3f80u16 + i).to_le_bytes()));
    data.extend(bytemuck::cast_slice::<f64, u8>(&[0.5, 4.0]));
    st_raw(&header.to_string(), &data)
}

/// Every tensor of a store holds as many values as its shape says.
fn consistent(ws: &WeightStore) {
    for k in ws.keys() {
        let shape = ws.shape(k).unwrap();
        let n: usize = shape.iter().product();
        assert_eq!(ws.host(k, &shape).unwrap().len(), n, "{k} {shape:?}");
    }
}

#[test]
fn safetensors_valid_file_reads() {
    let dir = scratch("st-valid");
    let p = dir.join("model.safetensors");
    std::fs::write(&p, st_valid()).unwrap();
    let ws = WeightStore::open(&p).unwrap();
    assert_eq!(ws.shape("embeddings.cls_token"), Some(vec![1, 1, 2]));
    // The fused projection keeps its stored layout and its name in the file.
    let q = "encoder.layer.0.attention.attention.qkv.weight";
    assert_eq!(ws.shape(q), Some(vec![6, 2]));
    assert_eq!(ws.file_name(q), "blocks.0.attn.qkv.weight");
    assert_eq!(ws.host("neck.w", &[2]).unwrap().as_ref(), [0.5, 4.0]);
    assert_eq!(ws.metadata().get("format").map(String::as_str), Some("pt"));
    consistent(&ws);
    // The directory form finds model.safetensors.
    assert!(WeightStore::open(&dir).is_ok());
}

/// A header with one tensor "a".
fn one(dtype: &str, shape: &str, offsets: [u64; 2]) -> String {
    let [s, e] = offsets;
    format!(r#"{{"a": {{"dtype": "{dtype}", "shape": {shape}, "data_offsets": [{s}, {e}]}}}}"#)
}

/// A header with two float32 tensors "a" and "b" at the given offsets.
fn two(a: [u64; 2], b: [u64; 2]) -> String {
    let entry = |[s, e]: [u64; 2]| {
        let n = e.saturating_sub(s) / 4;
        format!(r#"{{"dtype": "F32", "shape": [{n}], "data_offsets": [{s}, {e}]}}"#)
    };
    format!(r#"{{"a": {}, "b": {}}}"#, entry(a), entry(b))
}

/// `b` with its first `Z` replaced by the byte 0xFF (not UTF-8 anywhere).
fn not_utf8(mut b: Vec<u8>) -> Vec<u8> {
    let i = b.iter().position(|&c| c == b'Z').expect("a Z to replace");
    b[i] = 0xFF;
    b
}

#[test]
fn safetensors_hostile_headers_are_refused() {
    let dir = scratch("st-hostile");
    let check = |name: &str, bytes: Vec<u8>, words: &[&str]| {
        let p = dir.join(format!("{name}.safetensors"));
        std::fs::write(&p, bytes).unwrap();
        refused(WeightStore::open(&p), &p, words);
    };
    let with_length = |n: u64| {
        let mut b = st_raw("{}", &[]);
        b[..8].copy_from_slice(&n.to_le_bytes());
        b
    };
    let dup = r#"{"a": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]},
                  "a": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}}"#;
    let huge_shape = format!("[{0}, {0}, {0}]", u64::MAX);
    check("empty", vec![], &["0 bytes", "truncated"]);
    check("seven-bytes", vec![1; 7], &["7 bytes"]);
    check("length-past-end", with_length(1 << 40), &["1099511627776"]);
    check(
        "length-u64-max",
        with_length(u64::MAX),
        &["18446744073709551615"],
    );
    check(
        "not-utf8",
        not_utf8(st_raw(r#"{"aZ": 1}"#, &[])),
        &["UTF-8"],
    );
    check("not-json", st_raw(r#"{"a": [1, 2"#, &[]), &["JSON"]);
    check("json-array", st_raw("[1, 2, 3]", &[]), &["JSON object"]);
    check("duplicate-key", st_raw(dup, &[0; 4]), &["\"a\"", "twice"]);
    check(
        "overlap",
        st_raw(&two([0, 8], [4, 12]), &[0; 12]),
        &["overlaps"],
    );
    check("gap", st_raw(&two([0, 4], [8, 12]), &[0; 12]), &["gap"]);
    let far = one("F32", "[1]", [0, 1 << 40]);
    check(
        "offsets-out-of-range",
        st_raw(&far, &[0; 4]),
        &["1099511627776", "4 data bytes"],
    );
    check(
        "offsets-reversed",
        st_raw(&one("F32", "[1]", [4, 0]), &[0; 4]),
        &["[4, 0]"],
    );
    let short = one("F32", "[3]", [0, 8]);
    check(
        "dtype-shape-mismatch",
        st_raw(&short, &[0; 8]),
        &["12 bytes", "hold 8"],
    );
    check(
        "unknown-dtype",
        st_raw(&one("Q4", "[1]", [0, 1]), &[0]),
        &["\"a\"", "Q4"],
    );
    check(
        "unread-dtype",
        st_raw(&one("U64", "[1]", [0, 8]), &[0; 8]),
        &["\"a\"", "U64"],
    );
    check(
        "shape-overflow",
        st_raw(&one("F32", &huge_shape, [0, 4]), &[0; 4]),
        &["overflows"],
    );
    check(
        "negative-dim",
        st_raw(&one("F32", "[-1]", [0, 4]), &[0; 4]),
        &["\"a\""],
    );
    let trailing = st_raw(&one("F32", "[1]", [0, 4]), &[0; 9]);
    check("trailing-bytes", trailing, &["cover 4 of the 9"]);
    let qkv = |shape: &str, n: u64| {
        one("F32", shape, [0, 4 * n]).replace("\"a\"", "\"blocks.0.attn.qkv.weight\"")
    };
    check("scalar-qkv", st_raw(&qkv("[]", 1), &[0; 4]), &["scalar"]);
    check(
        "qkv-rows",
        st_raw(&qkv("[4]", 4), &[0; 16]),
        &["multiple of 3"],
    );
    let meta = st_raw(r#"{"__metadata__": {"a": 1}}"#, &[]);
    check("metadata-not-strings", meta, &["not a safetensors file"]);
}

#[test]
fn safetensors_declared_200_gb_tensor_is_refused_before_allocating() {
    let dir = scratch("st-200gb");
    // 50000 x 1000000 float32 = 200 GB, in a file of a few hundred bytes.
    for (name, end) in [("past-end", 200_000_000_000u64), ("short-span", 4)] {
        let header =
            json!({"w": {"dtype": "F32", "shape": [50000, 1000000], "data_offsets": [0, end]}});
        let p = dir.join(format!("{name}.safetensors"));
        std::fs::write(&p, st_raw(&header.to_string(), &[0; 4])).unwrap();
        refused_cheaply(
            || WeightStore::open(&p),
            &p,
            &["\"w\"", "200000000000 bytes"],
        );
    }
}

#[test]
fn safetensors_every_truncation_is_refused() {
    let dir = scratch("st-trunc");
    let full = st_valid();
    let p = dir.join("t.safetensors");
    for len in 0..full.len() {
        std::fs::write(&p, &full[..len]).unwrap();
        refused(WeightStore::open(&p), &p, &[]);
    }
    println!("safetensors: all {} truncations refused", full.len());
}

#[test]
fn safetensors_index_shards_stay_beside_the_index() {
    let dir = scratch("st-index");
    std::fs::write(dir.join("a.safetensors"), st_valid()).unwrap();
    let outside = scratch("st-index-outside").join("b.safetensors");
    std::fs::write(&outside, st_valid()).unwrap();
    let p = dir.join("model.safetensors.index.json");
    let cases: Vec<(Value, &[&str])> = vec![
        (
            json!({"weight_map": {"x": "../../etc/passwd"}}),
            &["../../etc/passwd", "beside the index"],
        ),
        (
            json!({"weight_map": {"x": outside.display().to_string()}}),
            &["beside the index"],
        ),
        (
            json!({"weight_map": {"x": "a.safetensors", "y": "../st-index-outside/b.safetensors"}}),
            &["beside the index"],
        ),
        (json!({"weight_map": {"x": 7}}), &["not a file name"]),
        (json!({"weight_map": {}}), &["empty"]),
        (json!({"weights": {}}), &["weight_map"]),
        (json!([1]), &["weight_map"]),
        (
            json!({"weight_map": {"x": "missing.safetensors"}}),
            &["missing.safetensors"],
        ),
    ];
    for (index, words) in cases {
        std::fs::write(&p, index.to_string()).unwrap();
        let e = WeightStore::open(&p).err().expect("accepted").to_string();
        assert!(
            e.contains("model.safetensors.index.json") || e.contains("missing.safetensors"),
            "{e}"
        );
        for w in words {
            assert!(e.contains(w), "{index}: lacks {w:?}: {e}");
        }
    }
    std::fs::write(&p, "not json").unwrap();
    refused(WeightStore::open(&p), &p, &["not JSON"]);
    std::fs::write(
        &p,
        json!({"weight_map": {"x": "a.safetensors"}}).to_string(),
    )
    .unwrap();
    consistent(&WeightStore::open(&p).unwrap());
    let empty = scratch("st-empty-dir");
    refused(WeightStore::open(&empty), &empty, &["neither"]);
}

/// Tensor names: keys the loader renames or splits, and arbitrary ones.
fn st_name() -> impl Strategy<Value = String> {
    prop_oneof![
        prop::sample::select(vec![
            "blocks.0.attn.qkv.weight",
            "blocks.1.attn.qkv.bias",
            "pos_embed",
            "pretrained.blocks.0.ls1.gamma",
            "backbone.encoder.layer.0.attention.q_proj.weight",
            "__metadata__",
        ])
        .prop_map(String::from),
        "[a-z.]{1,12}",
        any::<String>(),
    ]
}

/// One header entry with arbitrary dtype, shape and offsets.
fn st_entry() -> impl Strategy<Value = (String, Value)> {
    let name = st_name();
    let dtype = prop::sample::select(vec![
        "F32", "F16", "BF16", "F64", "I32", "U8", "BOOL", "F8_E4M3", "F4", "Q4", "f32", "",
    ]);
    let dim = prop_oneof![0u64..5, Just(1u64 << 32), Just(u64::MAX), any::<u64>()];
    let offset = prop_oneof![0u64..80, Just(u64::MAX), any::<u64>()];
    (
        name,
        dtype,
        prop::collection::vec(dim, 0..4),
        [offset.clone(), offset],
    )
        .prop_map(|(n, d, s, o)| (n, json!({"dtype": d, "shape": s, "data_offsets": o})))
}

/// A file whose tensors (random names, dtypes and small shapes) are laid out back to back with
/// the sizes they need, so that reading gets past the header checks to decoding and renaming.
fn st_coherent() -> impl Strategy<Value = Vec<u8>> {
    let dtype = prop::sample::select(vec![
        ("F32", 4u64),
        ("F16", 2),
        ("BF16", 2),
        ("F64", 8),
        ("I32", 4),
        ("U8", 1),
    ]);
    let entry = (st_name(), dtype, prop::collection::vec(0u64..5, 0..4));
    (prop::collection::vec(entry, 0..5), any::<u8>()).prop_map(|(entries, fill)| {
        let mut header = serde_json::Map::new();
        let mut end = 0;
        for (name, (dtype, size), shape) in entries {
            if name == "__metadata__" || header.contains_key(&name) {
                continue;
            }
            let n = size * shape.iter().product::<u64>();
            header.insert(
                name,
                json!({"dtype": dtype, "shape": shape, "data_offsets": [end, end + n]}),
            );
            end += n;
        }
        let data: Vec<u8> = (0..end).map(|i| (i as u8).wrapping_mul(fill)).collect();
        st_raw(&Value::Object(header).to_string(), &data)
    })
}

proptest! {
    #![proptest_config(cases(256))]

    #[test]
    fn safetensors_random_coherent_layouts(file in st_coherent()) {
        let dir = scratch_root().join("st-prop-coherent");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.safetensors");
        std::fs::write(&p, file).unwrap();
        match WeightStore::open(&p) {
            Ok(ws) => consistent(&ws),
            Err(e) => prop_assert!(e.to_string().contains(&p.display().to_string()), "{e}"),
        }
    }

    #[test]
    fn safetensors_random_headers(
        entries in prop::collection::vec(st_entry(), 0..4),
        data in prop::collection::vec(any::<u8>(), 0..80),
    ) {
        let dir = scratch_root().join("st-prop-header");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("h.safetensors");
        let header = Value::Object(entries.into_iter().collect());
        std::fs::write(&p, st_raw(&header.to_string(), &data)).unwrap();
        match WeightStore::open(&p) {
            Ok(ws) => consistent(&ws),
            Err(e) => prop_assert!(e.to_string().contains(&p.display().to_string()), "{e}"),
        }
    }

    #[test]
    fn safetensors_byte_flips(flips in flips()) {
        let dir = scratch_root().join("st-prop-flip");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.safetensors");
        std::fs::write(&p, flipped(&st_valid(), &flips)).unwrap();
        let r = WeightStore::open(&p);
        names_file_under(&r, &dir);
        if let Ok(ws) = r {
            consistent(&ws);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// .npy (read_npy, read_depth, the metrics command)
// ---------------------------------------------------------------------------------------------

/// A .npy file with the given version byte, header text and body (header length as declared).
fn npy_raw(version: u8, header: &str, body: &[u8]) -> Vec<u8> {
    let mut b = b"\x93NUMPY".to_vec();
    b.extend([version, 0]);
    if version == 1 {
        b.extend((header.len() as u16).to_le_bytes());
    } else {
        b.extend((header.len() as u32).to_le_bytes());
    }
    b.extend_from_slice(header.as_bytes());
    b.extend_from_slice(body);
    b
}

fn npy_header(descr: &str, shape: &str) -> String {
    format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}\n")
}

#[test]
fn npy_valid_files_read() {
    let dir = scratch("npy-valid");
    let p = dir.join("a.npy");
    std::fs::write(&p, npy_bytes(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &[2, 3])).unwrap();
    assert_eq!(
        read_npy(&p).unwrap(),
        (vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0], vec![2, 3])
    );
    let d = read_depth(&p).unwrap();
    assert_eq!((d.width, d.height), (3, 2));
    let body: Vec<u8> = [0.5f64, -1.0]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    for v in [1, 2, 3] {
        std::fs::write(&p, npy_raw(v, &npy_header("<f8", "(2,)"), &body)).unwrap();
        assert_eq!(read_npy(&p).unwrap(), (vec![0.5, -1.0], vec![2]));
    }
    std::fs::write(
        &p,
        npy_raw(1, &npy_header("<f4", "()"), &7f32.to_le_bytes()),
    )
    .unwrap();
    assert_eq!(read_npy(&p).unwrap(), (vec![7.0], vec![]));
}

#[test]
fn npy_hostile_files_are_refused() {
    let dir = scratch("npy-hostile");
    let check = |name: &str, bytes: Vec<u8>, words: &[&str]| {
        let p = dir.join(format!("{name}.npy"));
        std::fs::write(&p, bytes).unwrap();
        refused(read_npy(&p), &p, words);
    };
    let f4 = |shape: &str, n: usize| npy_raw(1, &npy_header("<f4", shape), &vec![0; n]);
    let with = |mut b: Vec<u8>, at: usize, field: &[u8]| {
        b[at..at + field.len()].copy_from_slice(field);
        b
    };
    check("empty", vec![], &["not a .npy file"]);
    check("magic-only", b"\x93NUMPY".to_vec(), &["not a .npy file"]);
    check(
        "v2-10-bytes",
        b"\x93NUMPY\x02\x00\x10\x00".to_vec(),
        &["preamble"],
    );
    check(
        "v3-11-bytes",
        b"\x93NUMPY\x03\x00\x10\x00\x00".to_vec(),
        &["preamble"],
    );
    check(
        "version-9",
        b"\x93NUMPY\x09\x00\x00\x00".to_vec(),
        &["version 9"],
    );
    let long16 = with(f4("(1,)", 4), 8, &u16::MAX.to_le_bytes());
    check("header-past-end", long16, &["truncated header", "65535"]);
    let v2 = npy_raw(2, &npy_header("<f4", "(1,)"), &[0; 4]);
    check(
        "header-u32-past-end",
        with(v2, 8, &u32::MAX.to_le_bytes()),
        &["4294967295"],
    );
    let text = npy_raw(1, "{'descr': '<f4', Z}", &[]);
    check("header-not-utf8", not_utf8(text), &["not text"]);
    let fortran = "{'descr': '<f4', 'fortran_order': True, 'shape': (1,), }";
    check("fortran", npy_raw(1, fortran, &[0; 4]), &["Fortran"]);
    let no_shape = "{'descr': '<f4', 'fortran_order': False, }";
    check("no-shape", npy_raw(1, no_shape, &[0; 4]), &["no 'shape'"]);
    check("negative-shape", f4("(-1, 3)", 12), &["(-1, 3)"]);
    check("garbage-shape", f4("(a, b)", 12), &["(a, b)"]);
    check(
        "overflow-shape",
        f4(&format!("({0}, {0})", usize::MAX), 16),
        &["truncated"],
    );
    check(
        "wrapping-shape",
        f4(&format!("({}, 4)", 1usize << 62), 16),
        &["truncated"],
    );
    let be = npy_raw(1, &npy_header(">f4", "(1,)"), &[0; 4]);
    check("big-endian", be, &["little-endian"]);
    let int = npy_raw(1, &npy_header("<i4", "(1,)"), &[0; 4]);
    check("int32", int, &["float32 or float64"]);
    check(
        "short-body",
        f4("(2, 3)", 20),
        &["truncated", "[2, 3]", "20 data bytes"],
    );
    let p = dir.join("one-d.npy");
    std::fs::write(&p, npy_bytes(&[1.0; 4], &[4])).unwrap();
    refused(read_depth(&p), &p, &["2-D"]);
}

#[test]
fn npy_declared_huge_shape_is_refused_before_allocating() {
    let dir = scratch("npy-huge");
    let p = dir.join("huge.npy");
    // 100000 x 100000 float32 = 40 GB declared, 64 bytes present.
    std::fs::write(
        &p,
        npy_raw(1, &npy_header("<f4", "(100000, 100000)"), &[0; 64]),
    )
    .unwrap();
    refused_cheaply(|| read_npy(&p), &p, &["[100000, 100000]", "64 data bytes"]);
    refused_cheaply(|| read_depth(&p), &p, &["[100000, 100000]"]);
}

#[test]
fn npy_every_truncation_is_refused() {
    let dir = scratch("npy-trunc");
    let p = dir.join("t.npy");
    let full = npy_bytes(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &[2, 3]);
    for len in 0..full.len() {
        std::fs::write(&p, &full[..len]).unwrap();
        refused(read_npy(&p), &p, &[]);
    }
    println!(".npy: all {} truncations refused", full.len());
}

#[test]
fn metrics_command_names_the_bad_npy() {
    let dir = scratch("npy-metrics");
    let good = dir.join("good.npy");
    std::fs::write(&good, npy_bytes(&[1.0, 2.0, 3.0, 4.0], &[2, 2])).unwrap();
    let bad: Vec<(&str, Vec<u8>)> = vec![
        (
            "truncated.npy",
            npy_bytes(&[1.0; 4], &[2, 2])[..70].to_vec(),
        ),
        (
            "huge.npy",
            npy_raw(1, &npy_header("<f4", "(100000, 100000)"), &[0; 16]),
        ),
        ("scalar.npy", npy_raw(1, &npy_header("<f4", "()"), &[0; 4])),
        ("three-d.npy", npy_bytes(&[1.0; 8], &[2, 2, 2])),
        ("text.npy", b"hello".to_vec()),
    ];
    for (name, bytes) in bad {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        for (pred, gt) in [(&p, &good), (&good, &p)] {
            let o = std::process::Command::new(env!("CARGO_BIN_EXE_dino-sd"))
                .args([
                    "metrics",
                    "--pred",
                    pred.to_str().unwrap(),
                    "--gt",
                    gt.to_str().unwrap(),
                ])
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(
                !o.status.success() && o.status.code() != Some(101),
                "{name}: {err}"
            );
            assert!(err.contains(name), "{name}: {err}");
        }
    }
}

proptest! {
    #![proptest_config(cases(256))]

    #[test]
    fn npy_random_headers(
        version in prop_oneof![Just(1u8), Just(2), Just(3), any::<u8>()],
        descr in prop::sample::select(vec!["<f4", "<f8", ">f4", "<i4", "|u1", "f4", ""]),
        fortran in any::<bool>(),
        dims in prop::collection::vec(prop_oneof![0usize..5, Just(usize::MAX), any::<usize>()], 0..4),
        shape_text in prop_oneof![Just(None), "[-(), 0-9a-z]{0,12}".prop_map(Some)],
        body in prop::collection::vec(any::<u8>(), 0..96),
    ) {
        let dir = scratch_root().join("npy-prop-header");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("h.npy");
        let dims: Vec<String> = dims.iter().map(|d| d.to_string()).collect();
        let shape = shape_text.unwrap_or_else(|| format!("({},)", dims.join(", ")));
        let header = format!(
            "{{'descr': '{descr}', 'fortran_order': {}, 'shape': {shape}, }}\n",
            if fortran { "True" } else { "False" }
        );
        std::fs::write(&p, npy_raw(version, &header, &body)).unwrap();
        match read_npy(&p) {
            Ok((data, shape)) => prop_assert_eq!(data.len(), shape.iter().product::<usize>()),
            Err(e) => prop_assert!(e.to_string().contains(&p.display().to_string()), "{e}"),
        }
        names_file_under(&read_depth(&p), &dir);
    }

    #[test]
    fn npy_byte_flips(flips in flips()) {
        let dir = scratch_root().join("npy-prop-flip");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.npy");
        let full = npy_bytes(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], &[2, 3]);
        std::fs::write(&p, flipped(&full, &flips)).unwrap();
        let r = read_npy(&p);
        names_file_under(&r, &dir);
        if let Ok((data, shape)) = r {
            prop_assert_eq!(data.len(), shape.iter().product::<usize>());
        }
        names_file_under(&read_depth(&p), &dir);
    }
}

// ---------------------------------------------------------------------------------------------
// Images (read_rgb, image_size)
// ---------------------------------------------------------------------------------------------

fn encode(img: &image::DynamicImage, fmt: image::ImageFormat) -> Vec<u8> {
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, fmt).unwrap();
    buf.into_inner()
}

fn pattern(w: u32, h: u32) -> image::RgbImage {
    image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([(x * 37) as u8, (y * 53) as u8, ((x + y) * 11) as u8])
    })
}

fn png_rgb() -> Vec<u8> {
    encode(
        &image::DynamicImage::ImageRgb8(pattern(9, 5)),
        image::ImageFormat::Png,
    )
}

fn jpeg_rgb() -> Vec<u8> {
    encode(
        &image::DynamicImage::ImageRgb8(pattern(16, 8)),
        image::ImageFormat::Jpeg,
    )
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= b as u32;
        for _ in 0..8 {
            c = if c & 1 == 1 {
                (c >> 1) ^ 0xEDB8_8320
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG whose IHDR (with a correct CRC) declares `w` x `h` 8-bit RGB pixels, followed by the
/// IDAT and IEND of a small image.
fn png_declaring(w: u32, h: u32) -> Vec<u8> {
    let mut b = png_rgb();
    // Signature (8), IHDR length (4), "IHDR" (4), width (4), height (4), ... CRC at 29..33.
    b[16..20].copy_from_slice(&w.to_be_bytes());
    b[20..24].copy_from_slice(&h.to_be_bytes());
    let crc = crc32(&b[12..29]);
    b[29..33].copy_from_slice(&crc.to_be_bytes());
    b
}

/// A JPEG whose SOF0 frame header declares `w` x `h` pixels.
fn jpeg_declaring(w: u16, h: u16) -> Vec<u8> {
    let mut b = jpeg_rgb();
    let sof = b
        .windows(2)
        .position(|m| m == [0xFF, 0xC0])
        .expect("baseline JPEG");
    // Marker (2), length (2), precision (1), height (2), width (2).
    b[sof + 5..sof + 7].copy_from_slice(&h.to_be_bytes());
    b[sof + 7..sof + 9].copy_from_slice(&w.to_be_bytes());
    b
}

#[test]
fn images_of_every_kind_read_as_rgb() {
    use image::{DynamicImage as D, ImageFormat::*};
    let dir = scratch("img-valid");
    let rgb = pattern(9, 5);
    let kinds: Vec<(&str, D, image::ImageFormat)> = vec![
        ("rgb.png", D::ImageRgb8(rgb.clone()), Png),
        (
            "rgba.png",
            D::ImageRgba8(D::ImageRgb8(rgb.clone()).to_rgba8()),
            Png,
        ),
        (
            "grey.png",
            D::ImageLuma8(D::ImageRgb8(rgb.clone()).to_luma8()),
            Png,
        ),
        (
            "grey-alpha.png",
            D::ImageLumaA8(D::ImageRgb8(rgb.clone()).to_luma_alpha8()),
            Png,
        ),
        (
            "rgb16.png",
            D::ImageRgb16(D::ImageRgb8(rgb.clone()).to_rgb16()),
            Png,
        ),
        (
            "grey16.png",
            D::ImageLuma16(D::ImageRgb8(rgb.clone()).to_luma16()),
            Png,
        ),
        ("one.png", D::ImageRgb8(pattern(1, 1)), Png),
        ("one.jpg", D::ImageRgb8(pattern(1, 1)), Jpeg),
        (
            "grey.jpg",
            D::ImageLuma8(D::ImageRgb8(rgb.clone()).to_luma8()),
            Jpeg,
        ),
    ];
    for (name, img, fmt) in kinds {
        let p = dir.join(name);
        std::fs::write(&p, encode(&img, fmt)).unwrap();
        let got = read_rgb(&p).unwrap();
        assert_eq!(got.dimensions(), (img.width(), img.height()), "{name}");
        assert_eq!(image_size(&p).unwrap(), got.dimensions(), "{name}");
        if fmt == Png {
            assert_eq!(got, img.to_rgb8(), "{name}");
        }
    }
}

#[test]
fn hostile_images_are_refused() {
    let dir = scratch("img-hostile");
    let cases: Vec<(&str, Vec<u8>, &[&str])> = vec![
        ("empty.png", Vec::new(), &["not a readable image"]),
        (
            "text.jpg",
            b"this is not an image".to_vec(),
            &["not a readable image"],
        ),
        ("zero.png", png_declaring(0, 0), &[]),
        ("zero-width.jpg", jpeg_declaring(0, 8), &[]),
    ];
    for (name, bytes, words) in cases {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        refused(read_rgb(&p), &p, words);
    }
    let missing = dir.join("missing.png");
    refused(read_rgb(&missing), &missing, &["cannot open"]);
}

#[test]
fn images_declaring_huge_sizes_are_refused_before_allocating() {
    let dir = scratch("img-huge");
    let p = dir.join("huge.png");
    std::fs::write(&p, png_declaring(100_000, 100_000)).unwrap();
    refused_cheaply(|| read_rgb(&p), &p, &["100000x100000"]);
    refused_cheaply(|| image_size(&p), &p, &["100000x100000"]);
    let p = dir.join("huge.jpg");
    std::fs::write(&p, jpeg_declaring(65535, 65535)).unwrap();
    refused_cheaply(|| read_rgb(&p), &p, &["65535x65535"]);
    // A long thin image within the pixel bound is read.
    let p = dir.join("thin.png");
    let thin = image::DynamicImage::ImageRgb8(pattern(100_000, 1));
    std::fs::write(&p, encode(&thin, image::ImageFormat::Png)).unwrap();
    assert_eq!(read_rgb(&p).unwrap().dimensions(), (100_000, 1));
}

/// Truncating a PNG or JPEG anywhere gives an error naming the file, or (for a PNG cut inside
/// its final IEND chunk, after the last pixel) exactly the full image.
#[test]
fn images_every_truncation_is_refused_or_lossless() {
    let dir = scratch("img-trunc");
    for (name, full) in [("t.png", png_rgb()), ("t.jpg", jpeg_rgb())] {
        let p = dir.join(name);
        std::fs::write(&p, &full).unwrap();
        let whole = read_rgb(&p).unwrap();
        let mut accepted = Vec::new();
        for len in 0..full.len() {
            std::fs::write(&p, &full[..len]).unwrap();
            match read_rgb(&p) {
                Ok(img) => {
                    let n = full.len();
                    assert!(
                        img == whole,
                        "{name} cut at {len} of {n} decoded differently"
                    );
                    accepted.push(len);
                }
                Err(e) => assert!(e.to_string().contains(&p.display().to_string()), "{e}"),
            }
        }
        if name.ends_with(".jpg") {
            assert!(
                accepted.is_empty(),
                "{name}: truncations accepted at {accepted:?}"
            );
        }
        assert!(
            accepted.iter().all(|&l| l + 12 >= full.len()),
            "{name}: {accepted:?}"
        );
        let (n, ok) = (full.len(), accepted.len());
        println!("{name}: {n} truncations refused, or ({ok} of them) decoded to the full image");
    }
}

proptest! {
    #![proptest_config(cases(256))]

    #[test]
    fn image_byte_flips(flips in flips(), jpeg in any::<bool>()) {
        let dir = scratch_root().join("img-prop-flip");
        std::fs::create_dir_all(&dir).unwrap();
        let (p, full) = if jpeg { (dir.join("f.jpg"), jpeg_rgb()) } else { (dir.join("f.png"), png_rgb()) };
        std::fs::write(&p, flipped(&full, &flips)).unwrap();
        let r = read_rgb(&p);
        names_file_under(&r, &dir);
        if let Ok(img) = r {
            prop_assert!((img.width() as u64 * img.height() as u64) <= MAX_IMAGE_PIXELS);
        }
    }

    #[test]
    fn image_random_declared_sizes(
        w in prop_oneof![any::<u32>(), 0u32..20, Just(100_000)],
        h in prop_oneof![any::<u32>(), 0u32..20, Just(100_000)],
    ) {
        let dir = scratch_root().join("img-prop-size");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("s.png");
        std::fs::write(&p, png_declaring(w, h)).unwrap();
        let t = Instant::now();
        let r = read_rgb(&p);
        names_file_under(&r, &dir);
        prop_assert!(t.elapsed() < Duration::from_secs(2), "{w}x{h}: {:?}", t.elapsed());
        let pixels = w as u64 * h as u64;
        if pixels == 0 || pixels > MAX_IMAGE_PIXELS {
            prop_assert!(r.is_err(), "{w}x{h} was decoded");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// LIDAR_TOP .pcd.bin (read_pcd_bin)
// ---------------------------------------------------------------------------------------------

fn cloud() -> Vec<[f32; 5]> {
    (0..8)
        .map(|i| [i as f32, -1.5 * i as f32, 0.25, 10.0, (i % 32) as f32])
        .collect()
}

#[test]
fn pcd_hostile_clouds_are_refused() {
    let dir = scratch("pcd-hostile");
    let check = |name: &str, bytes: Vec<u8>, words: &[&str]| {
        let p = dir.join(format!("{name}.pcd.bin"));
        std::fs::write(&p, bytes).unwrap();
        refused(read_pcd_bin(&p), &p, words);
    };
    let p = dir.join("ok.pcd.bin");
    std::fs::write(&p, pcd_bin_bytes(&cloud())).unwrap();
    assert_eq!(read_pcd_bin(&p).unwrap(), cloud());
    let bad = |i: usize, k: usize, v: f32| {
        let mut c = cloud();
        c[i][k] = v;
        pcd_bin_bytes(&c)
    };
    check("empty", vec![], &["0 bytes"]);
    check("19", vec![0; 19], &["19 bytes", "truncated"]);
    check("21", vec![0; 21], &["21 bytes", "truncated"]);
    check(
        "cut",
        pcd_bin_bytes(&cloud())[..157].to_vec(),
        &["157 bytes"],
    );
    check("nan-x", bad(3, 0, f32::NAN), &["point 3", "not finite"]);
    check(
        "inf-z",
        bad(7, 2, f32::INFINITY),
        &["point 7", "not finite"],
    );
    check(
        "neg-inf-intensity",
        bad(0, 3, f32::NEG_INFINITY),
        &["point 0"],
    );
    let missing = dir.join("missing.pcd.bin");
    refused(read_pcd_bin(&missing), &missing, &["cannot read"]);
}

proptest! {
    #![proptest_config(cases(256))]

    #[test]
    fn pcd_truncation(len in 0usize..160) {
        let dir = scratch_root().join("pcd-prop-trunc");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.pcd.bin");
        std::fs::write(&p, &pcd_bin_bytes(&cloud())[..len]).unwrap();
        match read_pcd_bin(&p) {
            Ok(points) => {
                prop_assert!(len > 0 && len % 20 == 0);
                prop_assert_eq!(&points[..], &cloud()[..len / 20]);
            }
            Err(e) => {
                prop_assert!(len == 0 || len % 20 != 0, "{e}");
                prop_assert!(e.to_string().contains(&p.display().to_string()), "{e}");
            }
        }
    }

    #[test]
    fn pcd_random_bits(bits in prop::collection::vec(any::<u32>(), 0..60)) {
        let dir = scratch_root().join("pcd-prop-bits");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("b.pcd.bin");
        let bytes: Vec<u8> = bits.iter().flat_map(|b| b.to_le_bytes()).collect();
        std::fs::write(&p, &bytes).unwrap();
        let whole = !bits.is_empty() && bits.len() % 5 == 0;
        let finite = bits.iter().all(|&b| f32::from_bits(b).is_finite());
        let r = read_pcd_bin(&p);
        names_file_under(&r, &dir);
        prop_assert_eq!(r.is_ok(), whole && finite);
    }
}

// ---------------------------------------------------------------------------------------------
// nuScenes tables, split lists and the data they point to
// ---------------------------------------------------------------------------------------------

const TABLES: [&str; 5] = [
    "sample",
    "sample_data",
    "calibrated_sensor",
    "ego_pose",
    "sensor",
];

/// A small synthetic data set (3 samples of six 56x28 views), written once per test binary.
fn base_dataset() -> &'static Path {
    static BASE: OnceLock<PathBuf> = OnceLock::new();
    BASE.get_or_init(|| {
        let root = scratch("nusc-base");
        let cfg = SynthConfig {
            width: 56,
            height: 28,
            azimuth_step_deg: 4.0,
            threads: 1,
            ..SynthConfig::new(5)
        };
        write_dataset(&cfg, &root, 3, WriteOptions::default()).unwrap();
        root
    })
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let dst = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).unwrap();
        }
    }
}

/// A private copy of the base data set.
fn dataset_copy(name: &str) -> PathBuf {
    let root = scratch(name);
    copy_tree(base_dataset(), &root);
    root
}

fn table_path(root: &Path, table: &str) -> PathBuf {
    root.join(VERSION).join(format!("{table}.json"))
}

fn read_table(root: &Path, table: &str) -> Vec<Value> {
    serde_json::from_str(&std::fs::read_to_string(table_path(root, table)).unwrap()).unwrap()
}

fn write_table(root: &Path, table: &str, rows: &[Value]) {
    std::fs::write(
        table_path(root, table),
        serde_json::to_string(rows).unwrap(),
    )
    .unwrap();
}

/// Edits table `table` of `root` in place; a table that an earlier edit left unreadable, or
/// without records, is left as it is.
fn edit(root: &Path, table: &str, f: impl FnOnce(&mut Vec<Value>)) {
    let text = std::fs::read_to_string(table_path(root, table)).unwrap_or_default();
    let Ok(mut rows) = serde_json::from_str::<Vec<Value>>(&text) else {
        return;
    };
    if rows.is_empty()
        || !rows
            .iter()
            .all(|r| r.as_object().is_some_and(|o| !o.is_empty()))
    {
        return;
    }
    f(&mut rows);
    write_table(root, table, &rows);
}

/// Everything a data root is read for: the tables, both splits, every sample's images and depth,
/// and the LiDAR ground-truth export.
fn read_everything(root: &Path) -> Result<usize, Error> {
    let ns = NuScenes::open(root, None)?;
    let mut views = 0;
    for split in ["train", "val"] {
        let ds = SurroundDataset::open(root, split, None)?;
        for i in 0..ds.tokens.len() {
            views += ds.sample(i)?.views.len();
        }
    }
    for token in ns.sample_tokens() {
        views += ns.load_sample(&token, root, None, None)?.views.len();
    }
    export_gt(&ns, &root.join("gt-out"), ProjectRule::SURROUNDDEPTH, None)?;
    Ok(views)
}

/// The key-frame sample_data record of `channel` in the first sample.
fn first_keyframe(rows: &[Value], first_sample: &str, channel: &str) -> usize {
    rows.iter()
        .position(|r| {
            r["sample_token"] == first_sample
                && r["filename"]
                    .as_str()
                    .unwrap()
                    .contains(&format!("/{channel}/"))
        })
        .unwrap()
}

#[test]
fn nuscenes_base_dataset_reads() {
    let root = dataset_copy("nusc-ok");
    assert_eq!(read_everything(&root).unwrap(), 36);
}

#[test]
fn nuscenes_filenames_outside_the_root_are_refused() {
    // A readable image outside the root: a reader that followed the path would succeed.
    let outside = scratch("nusc-outside").join("canary.jpg");
    std::fs::write(&outside, jpeg_rgb()).unwrap();
    let canary = outside.display().to_string();
    let escapes = [
        "../../etc/passwd".to_string(),
        "/etc/passwd".to_string(),
        canary.clone(),
        "samples/../../nusc-outside/canary.jpg".to_string(),
        "samples/CAM_FRONT/../../../nusc-outside/canary.jpg".to_string(),
        String::new(),
    ];
    let root = dataset_copy("nusc-escape");
    let first = read_table(&root, "sample")[0]["token"]
        .as_str()
        .unwrap()
        .to_string();
    let original = read_table(&root, "sample_data");
    for name in &escapes {
        for channel in ["CAM_FRONT", "LIDAR_TOP"] {
            let mut rows = original.clone();
            let k = first_keyframe(&rows, &first, channel);
            rows[k]["filename"] = Value::from(name.as_str());
            write_table(&root, "sample_data", &rows);
            let sd = table_path(&root, "sample_data");
            refused(
                NuScenes::open(&root, None),
                &sd,
                &["leaves the data root", &format!("{name:?}")],
            );
            refused(read_everything(&root), &sd, &["leaves the data root"]);
        }
    }
}

/// Sets `field` of the key-frame sample_data record of `channel` in the first sample.
fn set_first_keyframe(root: &Path, channel: &str, field: &str, v: Value) {
    let first = read_table(root, "sample")[0]["token"]
        .as_str()
        .unwrap()
        .to_string();
    edit(root, "sample_data", |rows| {
        let k = first_keyframe(rows, &first, channel);
        rows[k][field] = v;
    });
}

#[test]
fn nuscenes_broken_tables_are_refused() {
    // Applies `f` to a fresh copy of the data set; reading it must fail naming table `table`.
    let check = |name: &str, table: &str, words: &[&str], f: &dyn Fn(&Path)| {
        let root = dataset_copy(&format!("nusc-broken-{name}"));
        f(&root);
        refused(read_everything(&root), &table_path(&root, table), words);
        std::fs::remove_dir_all(&root).unwrap();
    };
    let write = |table: &'static str, text: &'static [u8]| {
        move |r: &Path| std::fs::write(table_path(r, table), text).unwrap()
    };
    let remove = |r: &Path| std::fs::remove_file(table_path(r, "ego_pose")).unwrap();
    check(
        "missing-table",
        "ego_pose",
        &["cannot read table ego_pose"],
        &remove,
    );
    let cut = write("sample", b"[{\"token\": ");
    check("not-json", "sample", &["not a nuScenes sample table"], &cut);
    check(
        "not-utf8",
        "sensor",
        &["cannot read table sensor"],
        &write("sensor", b"[\xff\xfe]"),
    );
    check(
        "object-not-array",
        "ego_pose",
        &["ego_pose"],
        &write("ego_pose", b"{}"),
    );
    let set = |channel: &'static str, field: &'static str, v: Value| {
        move |r: &Path| set_first_keyframe(r, channel, field, v.clone())
    };
    let words = &["not a nuScenes sample_data table"];
    check(
        "height-string",
        "sample_data",
        words,
        &set("CAM_FRONT", "height", json!("tall")),
    );
    check(
        "height-negative",
        "sample_data",
        words,
        &set("CAM_FRONT", "height", json!(-1)),
    );
    let keyframe = set("CAM_BACK", "is_key_frame", json!("yes"));
    check("keyframe-string", "sample_data", words, &keyframe);
    let no_calib = set("CAM_FRONT", "calibrated_sensor_token", json!("nope"));
    check(
        "missing-calibration",
        "calibrated_sensor",
        &["no record \"nope\""],
        &no_calib,
    );
    let no_pose = set("CAM_FRONT_LEFT", "ego_pose_token", json!("nope"));
    check(
        "missing-pose",
        "ego_pose",
        &["no record \"nope\""],
        &no_pose,
    );
    let rows = |table: &'static str, f: fn(&mut Vec<Value>)| move |r: &Path| edit(r, table, f);
    let no_translation = rows("calibrated_sensor", |rows| {
        rows[0].as_object_mut().unwrap().remove("translation");
    });
    check(
        "missing-field",
        "calibrated_sensor",
        &["translation"],
        &no_translation,
    );
    let no_sensor = rows("calibrated_sensor", |rows| {
        rows[0]["sensor_token"] = json!("nope")
    });
    check(
        "missing-sensor",
        "sensor",
        &["no record \"nope\""],
        &no_sensor,
    );
    let words = &["two records have the token"];
    let dup_sd = rows("sample_data", |rows| {
        let dup = rows[0].clone();
        rows.push(dup)
    });
    check("duplicate-token", "sample_data", words, &dup_sd);
    check(
        "duplicate-sample",
        "sample",
        words,
        &rows("sample", |rows| {
            let dup = rows[1].clone();
            rows.push(dup)
        }),
    );
    let k23 = rows("calibrated_sensor", |rows| {
        for r in rows
            .iter_mut()
            .filter(|c| c["camera_intrinsic"] != json!([]))
        {
            r["camera_intrinsic"] = json!([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
        }
    });
    check(
        "intrinsic-2x3",
        "calibrated_sensor",
        &["neither empty", "3x3"],
        &k23,
    );
    let zero_q = rows("ego_pose", |rows| {
        rows.iter_mut()
            .for_each(|r| r["rotation"] = json!([0.0, 0.0, 0.0, 0.0]))
    });
    check("zero-quaternion", "ego_pose", &["unit quaternion"], &zero_q);
}

/// The width and height a sample_data record declares size nothing: a placeholder depth map takes
/// the decoded image's size.
#[test]
fn nuscenes_declared_image_sizes_allocate_nothing() {
    let root = dataset_copy("nusc-declared-size");
    edit(&root, "sample_data", |rows| {
        for r in rows.iter_mut() {
            r["width"] = json!(u32::MAX);
            r["height"] = json!(u32::MAX);
        }
    });
    let t = Instant::now();
    let ns = NuScenes::open(&root, None).unwrap();
    let token = &ns.sample_tokens()[0];
    let s = ns.load_sample(token, &root, None, None).unwrap();
    for v in &s.views {
        assert_eq!((v.depth.width, v.depth.height), (56, 28));
    }
    assert_eq!(read_everything(&root).unwrap(), 36);
    assert!(t.elapsed() < Duration::from_secs(5) && peak_rss_mib() < 2048);
}

#[test]
fn nuscenes_sample_chains_that_loop_or_dangle_are_refused() {
    let root = dataset_copy("nusc-chain");
    let original = read_table(&root, "sample");
    let toks: Vec<String> = original
        .iter()
        .map(|r| r["token"].as_str().unwrap().to_string())
        .collect();
    let (a, b, c) = (toks[0].as_str(), toks[1].as_str(), toks[2].as_str());
    // Writes the sample table with (index, prev, next) links set on the given samples.
    let link = |links: &[(usize, &str, &str)]| {
        let mut rows = original.clone();
        for &(i, prev, next) in links {
            rows[i]["prev"] = json!(prev);
            rows[i]["next"] = json!(next);
        }
        write_table(&root, "sample", &rows);
    };
    let sample = table_path(&root, "sample");
    let check = |links: &[(usize, &str, &str)], words: &[&str]| {
        link(links);
        let t = Instant::now();
        refused(NuScenes::open(&root, None), &sample, words);
        assert!(t.elapsed() < Duration::from_secs(2), "{links:?}");
    };
    check(&[(0, b, b), (1, a, a)], &["loop"]);
    check(&[(0, a, a)], &["loop"]);
    check(&[(0, "", b), (1, a, c), (2, b, b)], &["twice"]);
    check(&[(0, "", c), (1, "", c), (2, a, "")], &["twice"]);
    check(&[(0, "", "nope")], &["no record \"nope\""]);
    check(&[(2, "nope", "")], &["no record \"nope\""]);
    // A consistent chain a -> b -> c is accepted.
    link(&[(0, "", b), (1, a, c), (2, b, "")]);
    assert_eq!(read_everything(&root).unwrap(), 36);
}

#[test]
fn nuscenes_broken_data_files_are_refused() {
    let base = read_table(base_dataset(), "sample_data");
    let cam_file = base
        .iter()
        .find(|r| r["filename"].as_str().unwrap().contains("/CAM_BACK/"))
        .unwrap()["filename"]
        .as_str()
        .unwrap()
        .to_string();
    let lidar_file = base
        .iter()
        .find(|r| r["filename"].as_str().unwrap().contains("LIDAR_TOP"))
        .unwrap()["filename"]
        .as_str()
        .unwrap()
        .to_string();
    let depth_file = format!("depth/{}.npy", cam_file.trim_end_matches(".jpg"));
    let cases: Vec<(&str, &str, Vec<u8>, &[&str])> = vec![
        (
            "image-truncated",
            cam_file.as_str(),
            jpeg_rgb()[..200].to_vec(),
            &["not a readable image"],
        ),
        (
            "image-huge",
            cam_file.as_str(),
            jpeg_declaring(65535, 65535),
            &["65535x65535"],
        ),
        ("image-text", cam_file.as_str(), b"GIF89a".to_vec(), &[]),
        (
            "depth-1d",
            depth_file.as_str(),
            npy_bytes(&[1.0; 4], &[4]),
            &["2-D"],
        ),
        (
            "depth-huge",
            depth_file.as_str(),
            npy_raw(1, &npy_header("<f4", "(100000, 100000)"), &[0; 8]),
            &["[100000, 100000]"],
        ),
        (
            "cloud-truncated",
            lidar_file.as_str(),
            vec![0; 33],
            &["33 bytes"],
        ),
        (
            "cloud-nan",
            lidar_file.as_str(),
            pcd_bin_bytes(&[[f32::NAN, 0.0, 0.0, 0.0, 0.0]]),
            &["not finite"],
        ),
    ];
    for (name, rel, bytes, words) in cases {
        let root = dataset_copy(&format!("nusc-data-{name}"));
        let p = root.join(rel);
        std::fs::write(&p, bytes).unwrap();
        refused(read_everything(&root), &p, words);
        std::fs::remove_file(&p).unwrap();
        refused(read_everything(&root), &p, &[]);
        std::fs::remove_dir_all(&root).unwrap();
    }
}

#[test]
fn split_lists_and_input_sizes_are_checked() {
    let root = dataset_copy("nusc-split");
    let list = root.join("datasets/nusc/train.txt");
    std::fs::write(&list, "no-such-token\n").unwrap();
    refused(
        SurroundDataset::open(&root, "train", None),
        &list,
        &["no-such-token", "no key frames"],
    );
    std::fs::write(&list, "\n  \n").unwrap();
    refused(
        SurroundDataset::open(&root, "train", None),
        &list,
        &["empty"],
    );
    std::fs::write(&list, b"\xff\xfe\n").unwrap();
    refused(
        SurroundDataset::open(&root, "train", None),
        &list,
        &["split list"],
    );
    let missing = root.join("datasets/nusc/test.txt");
    refused(
        SurroundDataset::open(&root, "test", None),
        &missing,
        &["cannot read"],
    );
    for (w, h) in [(0, 0), (15, 14), (14, 14 * 1000), (u32::MAX, 14)] {
        let e = SurroundDataset::open(&root, "val", Some((w, h)))
            .err()
            .expect("accepted")
            .to_string();
        assert!(
            e.contains(&format!("{w}x{h}")) && e.contains("multiples of 14"),
            "{e}"
        );
    }
    assert!(SurroundDataset::open(&root, "val", Some((56, 28))).is_ok());
    let file = root.join("v1.0-synth/sample.json");
    refused(
        SurroundDataset::open(&file, "val", None),
        &file,
        &["not a directory"],
    );
}

/// A mutation of one field of one table record.
#[derive(Clone, Debug)]
enum TableEdit {
    Set {
        table: usize,
        record: usize,
        field: usize,
        value: Value,
    },
    /// A value of the field's own JSON type: a string from the list, an integer, a float, the
    /// other boolean, or an array with one element replaced so.
    Similar {
        table: usize,
        record: usize,
        field: usize,
        text: String,
        int: i64,
        float: f64,
        at: usize,
    },
    Remove {
        table: usize,
        record: usize,
        field: usize,
    },
    Duplicate {
        table: usize,
        record: usize,
    },
    Truncate {
        table: usize,
        len: usize,
    },
}

fn table_edit() -> impl Strategy<Value = TableEdit> {
    let mut strings = hostile_strings();
    for t in TABLES {
        for r in read_table(base_dataset(), t) {
            strings.push(r["token"].as_str().unwrap().to_string());
        }
    }
    let outside = scratch_root().join("nusc-outside").join("canary.jpg");
    strings.push(outside.display().to_string());
    let int = prop_oneof![
        Just(0i64),
        Just(-1),
        Just(1),
        Just(u32::MAX as i64),
        Just(u32::MAX as i64 + 1),
        0..2_000_000_000_000_000i64,
        any::<i64>(),
    ];
    let float = prop_oneof![
        Just(0.0f64),
        Just(-1.0),
        Just(1e300),
        Just(-1e300),
        Just(1e-300),
        -1e4..1e4f64,
    ];
    let similar = (
        (0..5usize, any::<usize>(), any::<usize>()),
        prop::sample::select(strings.clone()),
        int,
        float,
        any::<usize>(),
    );
    prop_oneof![
        2 => (0..5usize, any::<usize>(), any::<usize>(), json_value(strings))
            .prop_map(|(table, record, field, value)| TableEdit::Set { table, record, field, value }),
        6 => similar.prop_map(|((table, record, field), text, int, float, at)| {
            TableEdit::Similar { table, record, field, text, int, float, at }
        }),
        1 => (0..5usize, any::<usize>(), any::<usize>())
            .prop_map(|(table, record, field)| TableEdit::Remove { table, record, field }),
        1 => (0..5usize, any::<usize>()).prop_map(|(table, record)| TableEdit::Duplicate { table, record }),
        1 => (0..5usize, any::<usize>()).prop_map(|(table, len)| TableEdit::Truncate { table, len }),
    ]
}

/// The value of an [`TableEdit::Similar`] edit for a field that holds `old`.
fn similar(old: &Value, text: &str, int: i64, float: f64, at: usize) -> Value {
    match old {
        Value::String(_) => json!(text),
        Value::Bool(b) => json!(!b),
        Value::Number(n) if n.is_f64() => json!(float),
        Value::Number(_) => json!(int),
        Value::Array(a) if !a.is_empty() => {
            let mut a = a.clone();
            let i = at % a.len();
            a[i] = similar(&a[i], text, int, float, at / a.len());
            Value::Array(a)
        }
        other => other.clone(),
    }
}

/// Sets one field of one record of `table` to `value(old)`.
fn set_field(
    root: &Path,
    table: usize,
    record: usize,
    field: usize,
    value: impl Fn(&Value) -> Value,
) {
    edit(root, TABLES[table], |rows| {
        let n = rows.len();
        let row = &mut rows[record % n];
        let keys: Vec<String> = row.as_object().unwrap().keys().cloned().collect();
        let key = &keys[field % keys.len()];
        row[key] = value(&row[key]);
    });
}

/// Applies `e` to the tables of `root`.
fn apply(root: &Path, e: &TableEdit) {
    match e {
        TableEdit::Set {
            table,
            record,
            field,
            value,
        } => set_field(root, *table, *record, *field, |_| value.clone()),
        TableEdit::Similar {
            table,
            record,
            field,
            text,
            int,
            float,
            at,
        } => set_field(root, *table, *record, *field, |old| {
            similar(old, text, *int, *float, *at)
        }),
        TableEdit::Remove {
            table,
            record,
            field,
        } => edit(root, TABLES[*table], |rows| {
            let n = rows.len();
            let row = rows[record % n].as_object_mut().unwrap();
            let key = row.keys().nth(field % row.len()).unwrap().clone();
            row.remove(&key);
        }),
        TableEdit::Duplicate { table, record } => edit(root, TABLES[*table], |rows| {
            let dup = rows[record % rows.len()].clone();
            rows.push(dup);
        }),
        TableEdit::Truncate { table, len } => {
            let p = table_path(root, TABLES[*table]);
            let text = std::fs::read(&p).unwrap();
            std::fs::write(&p, &text[..len % text.len().max(1)]).unwrap();
        }
    }
}

/// A sample_data `filename` of `root` that is absolute, empty or climbs out with `..`.
fn escaping_filename(root: &Path) -> Option<String> {
    let text = std::fs::read_to_string(table_path(root, "sample_data")).ok()?;
    let rows: Vec<Value> = serde_json::from_str(&text).ok()?;
    rows.iter()
        .filter_map(|r| r.get("filename")?.as_str())
        .find(|f| Path::new(f).is_absolute() || f.is_empty() || f.split('/').any(|c| c == ".."))
        .map(String::from)
}

proptest! {
    #![proptest_config(cases(256))]

    #[test]
    fn nuscenes_random_table_edits(edits in prop::collection::vec(table_edit(), 1..3)) {
        static ROOT: OnceLock<PathBuf> = OnceLock::new();
        let root = ROOT.get_or_init(|| dataset_copy("nusc-prop"));
        for t in TABLES {
            std::fs::copy(table_path(base_dataset(), t), table_path(root, t)).unwrap();
        }
        for e in &edits {
            apply(root, e);
        }
        let r = read_everything(root);
        names_file_under(&r, root);
        if let Some(f) = escaping_filename(root) {
            prop_assert!(r.is_err(), "the filename {f:?} leaving the root was followed");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Calibration files (RigCalib::from_file)
// ---------------------------------------------------------------------------------------------

/// The nominal rig for 200x122 images as a calibration file: CAM_FRONT..CAM_BACK in the simple
/// form, the others as nuScenes calibrated_sensor records.
fn calib_value() -> Value {
    let rig = RigCalib::nominal(200, 122);
    let mut obj = serde_json::Map::new();
    for (i, (c, cal)) in Camera::RING.iter().zip(&rig.cameras).enumerate() {
        let k = cal.intrinsics.transpose().to_cols_array_2d();
        let entry = if i < 4 {
            json!({"intrinsics": k, "cam_to_ego": cal.cam_to_ego.transpose().to_cols_array_2d(), "image_size": [200, 122]})
        } else {
            let (q, t) = dino_sd::data::nuscenes::quat_wxyz(cal.cam_to_ego);
            json!({"token": "t", "camera_intrinsic": k, "rotation": q, "translation": t, "image_size": [200, 122]})
        };
        obj.insert(c.name().to_string(), entry);
    }
    Value::Object(obj)
}

/// Every matrix of an accepted rig is finite, at its own size and scaled to others.
fn calib_usable(rig: &RigCalib) {
    assert_eq!(rig.cameras.len(), 6);
    for c in &rig.cameras {
        assert!(c.cam_to_ego.is_finite(), "{c:?}");
        for (w, h) in [(1, 1), (100, 61), (200, 122), (4000, 3000)] {
            assert!(c.intrinsics_for(w, h).is_finite(), "{c:?} at {w}x{h}");
        }
    }
}

#[test]
fn calibration_hostile_files_are_refused() {
    let dir = scratch("calib-hostile");
    let p = dir.join("calib.json");
    std::fs::write(&p, calib_value().to_string()).unwrap();
    let rig = RigCalib::from_file(&p).unwrap();
    calib_usable(&rig);
    let check = |name: &str, text: &[u8], words: &[&str]| {
        let p = dir.join(format!("{name}.json"));
        std::fs::write(&p, text).unwrap();
        refused(RigCalib::from_file(&p), &p, words);
    };
    // The valid file with camera `cam`'s `field` set to `v`.
    let with = |cam: &str, field: &str, v: Value| {
        let mut c = calib_value();
        c[cam][field] = v;
        c.to_string()
    };
    let check_with = |name: &str, cam: &str, field: &str, v: Value, words: &[&str]| {
        check(name, with(cam, field, v).as_bytes(), words)
    };
    let deep = format!("{}1{}", "[".repeat(10_000), "]".repeat(10_000));
    let mut no_back_left = calib_value();
    no_back_left
        .as_object_mut()
        .unwrap()
        .remove("CAM_BACK_LEFT");
    check("empty", b"", &["not JSON"]);
    check("array", b"[1, 2]", &["JSON object"]);
    check("deep", deep.as_bytes(), &["not JSON"]);
    let huge = calib_value()
        .to_string()
        .replace("[200,122]", "[1e999,122]");
    check("huge-number", huge.as_bytes(), &["not JSON"]);
    let missing = no_back_left.to_string();
    check(
        "missing-camera",
        missing.as_bytes(),
        &["no entry for CAM_BACK_LEFT"],
    );
    check("not-utf8", b"{\"CAM_FRONT\": \"\xff\"}", &["cannot read"]);
    check_with(
        "wrong-type",
        "CAM_FRONT",
        "intrinsics",
        json!("K"),
        &["CAM_FRONT"],
    );
    let k23 = json!([[1, 0, 0], [0, 1, 0]]);
    check_with(
        "2x3-intrinsics",
        "CAM_BACK",
        "intrinsics",
        k23,
        &["CAM_BACK"],
    );
    let kt = json!([[100, 0, 0], [0, 100, 0], [50, 30, 1]]);
    check_with(
        "transposed-intrinsics",
        "CAM_FRONT",
        "intrinsics",
        kt,
        &["pinhole"],
    );
    let f0 = json!([[0, 0, 50], [0, 100, 30], [0, 0, 1]]);
    check_with("zero-focal", "CAM_FRONT", "intrinsics", f0, &["fx, fy > 0"]);
    let f_huge = json!([[1e300, 0, 50], [0, 100, 30], [0, 0, 1]]);
    check_with(
        "huge-focal",
        "CAM_FRONT",
        "intrinsics",
        f_huge,
        &["1e7 pixels"],
    );
    check_with(
        "zero-size",
        "CAM_FRONT",
        "image_size",
        json!([0, 122]),
        &["empty side"],
    );
    check_with(
        "negative-size",
        "CAM_FRONT",
        "image_size",
        json!([-200, 122]),
        &["CAM_FRONT"],
    );
    let scaled = json!([[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]);
    check_with(
        "non-rigid",
        "CAM_FRONT",
        "cam_to_ego",
        scaled,
        &["not a rotation"],
    );
    let q0 = json!([0, 0, 0, 0]);
    check_with(
        "zero-quaternion",
        "CAM_BACK_RIGHT",
        "rotation",
        q0,
        &["unit quaternion"],
    );
    check_with("unknown-field", "CAM_FRONT", "skew", json!(0), &["skew"]);
    let mut no_form = calib_value();
    no_form["CAM_FRONT"] = json!({"K": 1});
    let words = &["CAM_FRONT", "camera_intrinsic"];
    check("no-form", no_form.to_string().as_bytes(), words);
}

#[test]
fn calibration_every_truncation_is_refused() {
    let dir = scratch("calib-trunc");
    let p = dir.join("t.json");
    let text = calib_value().to_string();
    for len in (0..text.len()).filter(|&l| text.is_char_boundary(l)) {
        std::fs::write(&p, &text[..len]).unwrap();
        refused(RigCalib::from_file(&p), &p, &[]);
    }
    println!("calibration: all {} truncations refused", text.len());
}

proptest! {
    #![proptest_config(cases(256))]

    #[test]
    fn calibration_random_fields(
        cam in 0..6usize,
        field in any::<usize>(),
        element in any::<usize>(),
        value in json_value(hostile_strings()),
        number in prop_oneof![any::<f64>().prop_filter("finite", |v| v.is_finite()), Just(0.0), Just(-1.0), Just(1e300)],
    ) {
        let dir = scratch_root().join("calib-prop");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.json");
        let mut c = calib_value();
        let entry = c[Camera::RING[cam].name()].as_object_mut().unwrap();
        let keys: Vec<String> = entry.keys().cloned().collect();
        let key = &keys[field % keys.len()];
        // Either the whole field gets a random value, or one number inside it a random number.
        let numbers: Vec<&mut Value> = match &mut entry[key] {
            Value::Array(a) => a.iter_mut().flat_map(|v| match v {
                Value::Array(row) => row.iter_mut().collect::<Vec<_>>(),
                other => vec![other],
            }).collect(),
            _ => Vec::new(),
        };
        if element % 2 == 0 && !numbers.is_empty() {
            let n = numbers.len();
            let slot = numbers.into_iter().nth(element / 2 % n).unwrap();
            *slot = json!(number);
        } else {
            entry.insert(key.clone(), value);
        }
        std::fs::write(&p, c.to_string()).unwrap();
        match RigCalib::from_file(&p) {
            Ok(rig) => calib_usable(&rig),
            Err(e) => prop_assert!(e.to_string().contains(&p.display().to_string()), "{e}"),
        }
    }

    #[test]
    fn calibration_byte_flips(flips in flips()) {
        let dir = scratch_root().join("calib-prop-flip");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.json");
        std::fs::write(&p, flipped(calib_value().to_string().as_bytes(), &flips)).unwrap();
        match RigCalib::from_file(&p) {
            Ok(rig) => calib_usable(&rig),
            Err(e) => prop_assert!(e.to_string().contains(&p.display().to_string()), "{e}"),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Training configs (TrainConfig::from_file)
// ---------------------------------------------------------------------------------------------

const CONFIG: &str = r#"
recipe = "paper"
steps = 10
samples_per_step = 1
checkpoint_every = 5
out = "out/parsers"

[data]
kind = "dir"
path = "data"
size = [56, 28]

[model]
encoder = "custom"
hidden_size = 32
layers = 4
heads = 2
image_size = 56
neck = [8, 16, 32, 32]
features = 16
head_hidden = 8
attention_heads = 2
"#;

/// The config text with `key` (a top-level key or `section.key`) set to the TOML `value`.
fn config_with(key: &str, value: toml::Value) -> String {
    let mut t: toml::Table = toml::from_str(CONFIG).unwrap();
    match key.split_once('.') {
        Some((section, k)) => {
            t[section].as_table_mut().unwrap().insert(k.into(), value);
        }
        None => {
            t.insert(key.into(), value);
        }
    }
    toml::to_string(&t).unwrap()
}

/// What an accepted config guarantees, checked from the values themselves.
fn config_usable(cfg: &TrainConfig) {
    assert!(
        cfg.steps >= 1 || cfg.epochs.is_some_and(|e| e >= 1),
        "{cfg:?}"
    );
    assert!(cfg.samples_per_step >= 1 && cfg.grad_accum >= 1);
    for v in [
        cfg.lr_encoder,
        cfg.lr_decoder(),
        cfg.weight_decay,
        cfg.eta_min,
    ] {
        assert!(v.is_finite() && v >= 0.0, "{cfg:?}");
    }
    if let Some(dino_sd::config::DataSource::Dir {
        size: Some((w, h)), ..
    }) = &cfg.data
    {
        let (w, h) = (*w, *h);
        assert!(
            w % 14 == 0 && h % 14 == 0 && w > 0 && h > 0 && w <= 4096 && h <= 4096,
            "{w}x{h}"
        );
    }
    let m = &cfg.model;
    assert!(
        m.min_depth.is_finite()
            && m.max_depth.is_finite()
            && 0.0 < m.min_depth
            && m.min_depth < m.max_depth
    );
    for w in m.neck.iter().chain([&m.features, &m.head_hidden]) {
        assert!((1..=8192).contains(w), "{m:?}");
    }
    if m.encoder == "custom" {
        assert!(
            m.heads >= 1
                && m.hidden_size.is_multiple_of(m.heads)
                && m.hidden_size <= 8192
                && m.layers <= 128
        );
        assert!((14..=4096).contains(&m.image_size));
    }
}

#[test]
fn config_valid_files_read() {
    let dir = scratch("cfg-valid");
    let p = dir.join("train.toml");
    std::fs::write(&p, CONFIG).unwrap();
    let cfg = TrainConfig::from_file(&p).unwrap();
    config_usable(&cfg);
    let j = dir.join("train.json");
    std::fs::write(&j, serde_json::to_string(&cfg).unwrap()).unwrap();
    assert_eq!(TrainConfig::from_file(&j).unwrap(), cfg);
}

#[test]
fn config_hostile_values_are_refused() {
    use toml::Value as T;
    let dir = scratch("cfg-hostile");
    let check = |name: &str, text: &[u8], words: &[&str]| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        refused(TrainConfig::from_file(&p), &p, words);
    };
    // The valid config with `key` set to `v`.
    let set = |name: &str, key: &str, v: T, words: &[&str]| {
        check(
            &format!("{name}.toml"),
            config_with(key, v).as_bytes(),
            words,
        )
    };
    let int = T::Integer;
    let ints = |v: &[i64]| T::Array(v.iter().map(|&i| T::Integer(i)).collect());
    let big = 1i64 << 40;
    set("unknown-top", "stpes", int(10), &["stpes"]);
    set("unknown-model", "model.featurs", int(16), &["featurs"]);
    set("unknown-data", "data.sise", ints(&[]), &["sise"]);
    set("zero-steps", "steps", int(0), &["steps"]);
    set("negative-steps", "steps", int(-5), &["steps"]);
    set("float-steps", "steps", T::Float(1.5), &["steps"]);
    let zero_epochs = config_with("steps", int(0)).replace("steps = 0", "steps = 0\nepochs = 0");
    check("zero-epochs.toml", zero_epochs.as_bytes(), &["epochs"]);
    set("huge-epochs", "epochs", int(i64::MAX), &["epochs"]);
    set(
        "zero-batch",
        "samples_per_step",
        int(0),
        &["samples_per_step"],
    );
    set(
        "huge-batch",
        "samples_per_step",
        int(big),
        &["samples_per_step"],
    );
    set("huge-accum", "grad_accum", int(big), &["grad_accum"]);
    set(
        "size-not-14",
        "data.size",
        ints(&[533, 294]),
        &["533x294", "multiples of 14"],
    );
    set("size-zero", "data.size", ints(&[0, 0]), &["0x0"]);
    set(
        "size-absurd",
        "data.size",
        ints(&[14 * 100_000, 14]),
        &["1400000x14"],
    );
    set("size-negative", "data.size", ints(&[-14, 14]), &["size"]);
    set("size-three", "data.size", ints(&[14, 14, 14]), &["size"]);
    set("features-absurd", "model.features", int(big), &["features"]);
    set("features-zero", "model.features", int(0), &["features"]);
    set(
        "neck-absurd",
        "model.neck",
        ints(&[8, 16, 1 << 30, 32]),
        &["neck"],
    );
    set("neck-three", "model.neck", ints(&[8, 16, 32]), &["neck"]);
    set(
        "hidden-absurd",
        "model.hidden_size",
        int(1 << 34),
        &["hidden_size"],
    );
    set("heads-zero", "model.heads", int(0), &["heads"]);
    set("heads-indivisible", "model.heads", int(3), &["heads"]);
    set("layers-absurd", "model.layers", int(big), &["layers"]);
    set("layers-three", "model.layers", int(3), &["4"]);
    set(
        "image-size-absurd",
        "model.image_size",
        int(big),
        &["image_size"],
    );
    set(
        "attention-heads-zero",
        "model.attention_heads",
        int(0),
        &["attention_heads"],
    );
    set(
        "unknown-preset",
        "model.encoder",
        T::String("vitz14".into()),
        &["vitz14"],
    );
    set("lr-nan", "lr_encoder", T::Float(f64::NAN), &["lr_encoder"]);
    set(
        "lr-inf",
        "lr_encoder",
        T::Float(f64::INFINITY),
        &["lr_encoder"],
    );
    set(
        "lr-negative",
        "lr_decoder",
        T::Float(-1e-4),
        &["lr_decoder"],
    );
    set(
        "decay-negative-inf",
        "weight_decay",
        T::Float(f64::NEG_INFINITY),
        &["weight_decay"],
    );
    set("eta-nan", "eta_min", T::Float(f64::NAN), &["eta_min"]);
    set(
        "depth-range",
        "model.max_depth",
        T::Float(0.01),
        &["min_depth"],
    );
    set(
        "depth-inf",
        "model.max_depth",
        T::Float(f64::INFINITY),
        &["max_depth"],
    );
    set("recipe", "recipe", T::String("mine".into()), &["mine"]);
    set(
        "bad-steps-zero",
        "max_bad_steps",
        int(0),
        &["max_bad_steps"],
    );
    set("data-kind", "data.kind", T::String("s3".into()), &["s3"]);
    check(
        "not-toml.toml",
        b"steps = = 3",
        &["not a valid training config"],
    );
    check("not-utf8.toml", b"steps = 1\n# \xff\n", &["cannot read"]);
    check(
        "steps-string.json",
        br#"{"steps": "ten"}"#,
        &["invalid type"],
    );
    check("unknown.json", br#"{"step": 1}"#, &["step"]);
    check("zero.json", br#"{"steps": 0}"#, &["steps"]);
    check("array.json", b"[1]", &["not a valid training config"]);
    let missing = dir.join("missing.toml");
    refused(TrainConfig::from_file(&missing), &missing, &["cannot read"]);
}

proptest! {
    #![proptest_config(cases(256))]

    #[test]
    fn config_random_values(
        key in prop::sample::select(vec![
            "steps", "epochs", "samples_per_step", "grad_accum", "checkpoint_every", "lr_encoder",
            "lr_decoder", "weight_decay", "restart_steps", "eta_min", "augmix", "max_bad_steps",
            "seed", "recipe", "out", "init", "data.size", "data.split", "data.kind", "model.encoder",
            "model.hidden_size", "model.layers", "model.heads", "model.image_size", "model.neck",
            "model.features", "model.head_hidden", "model.attention_levels", "model.attention",
            "model.attention_heads", "model.min_depth", "model.max_depth", "model.views_per_pass",
        ]),
        value in prop_oneof![
            any::<i64>().prop_map(toml::Value::Integer),
            prop_oneof![Just(0i64), Just(-1), Just(1), Just(13), Just(14), Just(28), Just(4096)].prop_map(toml::Value::Integer),
            any::<f64>().prop_map(toml::Value::Float),
            any::<bool>().prop_map(toml::Value::Boolean),
            "[a-z0-9_]{0,8}".prop_map(toml::Value::String),
            prop::collection::vec(prop_oneof![any::<i64>(), 0i64..100], 0..5)
                .prop_map(|v| toml::Value::Array(v.into_iter().map(toml::Value::Integer).collect())),
        ],
    ) {
        let dir = scratch_root().join("cfg-prop");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.toml");
        std::fs::write(&p, config_with(key, value)).unwrap();
        match TrainConfig::from_file(&p) {
            Ok(cfg) => config_usable(&cfg),
            Err(e) => prop_assert!(e.to_string().contains(&p.display().to_string()), "{e}"),
        }
    }

    #[test]
    fn config_truncation_and_flips(len in any::<usize>(), flips in flips(), flip in any::<bool>()) {
        let dir = scratch_root().join("cfg-prop-cut");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.toml");
        let bytes = if flip { flipped(CONFIG.as_bytes(), &flips) } else { CONFIG.as_bytes()[..len % CONFIG.len()].to_vec() };
        std::fs::write(&p, bytes).unwrap();
        match TrainConfig::from_file(&p) {
            Ok(cfg) => config_usable(&cfg),
            Err(e) => prop_assert!(e.to_string().contains(&p.display().to_string()), "{e}"),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// PyTorch checkpoints (weights::torch::read): torch.save's zip format through the restricted
// unpickler
// ---------------------------------------------------------------------------------------------

use dino_sd::weights::torch;

/// The pickle opcodes these cases write (Python's Lib/pickle.py).
mod pk {
    pub const MARK: u8 = b'(';
    pub const STOP: u8 = b'.';
    pub const DUP: u8 = b'2';
    pub const BININT: u8 = b'J';
    pub const BININT1: u8 = b'K';
    pub const BININT2: u8 = b'M';
    pub const NONE: u8 = b'N';
    pub const BINPERSID: u8 = b'Q';
    pub const REDUCE: u8 = b'R';
    pub const BINUNICODE: u8 = b'X';
    pub const APPEND: u8 = b'a';
    pub const BUILD: u8 = b'b';
    pub const GLOBAL: u8 = b'c';
    pub const EMPTY_DICT: u8 = b'}';
    pub const APPENDS: u8 = b'e';
    pub const BINGET: u8 = b'h';
    pub const LONG_BINGET: u8 = b'j';
    pub const EMPTY_LIST: u8 = b']';
    pub const BINPUT: u8 = b'q';
    pub const SETITEM: u8 = b's';
    pub const TUPLE: u8 = b't';
    pub const EMPTY_TUPLE: u8 = b')';
    pub const SETITEMS: u8 = b'u';
    pub const BINFLOAT: u8 = b'G';
    pub const PROTO: u8 = 0x80;
    pub const TUPLE2: u8 = 0x86;
    pub const NEWTRUE: u8 = 0x88;
    pub const NEWFALSE: u8 = 0x89;
    pub const LONG1: u8 = 0x8a;
    pub const LONG4: u8 = 0x8b;
    pub const BINBYTES8: u8 = 0x8e;
}

/// A pickle under construction (protocol 2, as torch.save writes), one method per opcode family.
struct Pickle(Vec<u8>);

impl Pickle {
    fn new() -> Pickle {
        Pickle(vec![pk::PROTO, 2])
    }
    fn op(mut self, code: u8) -> Pickle {
        self.0.push(code);
        self
    }
    fn raw(mut self, b: &[u8]) -> Pickle {
        self.0.extend_from_slice(b);
        self
    }
    fn int(self, v: i64) -> Pickle {
        match v {
            0..=255 => self.op(pk::BININT1).raw(&[v as u8]),
            256..=65535 => self.op(pk::BININT2).raw(&(v as u16).to_le_bytes()),
            _ if v as i32 as i64 == v => self.op(pk::BININT).raw(&(v as i32).to_le_bytes()),
            _ => self.op(pk::LONG1).raw(&[8]).raw(&v.to_le_bytes()),
        }
    }
    fn str(self, s: &str) -> Pickle {
        let n = (s.len() as u32).to_le_bytes();
        self.op(pk::BINUNICODE).raw(&n).raw(s.as_bytes())
    }
    fn global(self, module: &str, name: &str) -> Pickle {
        self.op(pk::GLOBAL)
            .raw(format!("{module}\n{name}\n").as_bytes())
    }
    fn ints(self, v: &[i64]) -> Pickle {
        v.iter()
            .fold(self.op(pk::MARK), |p, &x| p.int(x))
            .op(pk::TUPLE)
    }
    fn ordered_dict(self) -> Pickle {
        self.global("collections", "OrderedDict")
            .op(pk::EMPTY_TUPLE)
            .op(pk::REDUCE)
    }
    /// `_rebuild_tensor_v2(('storage', torch.<class>, key, 'cpu', numel), offset, shape, stride,
    /// False, OrderedDict())`, as torch.save writes a tensor.
    fn tensor(
        self,
        class: &str,
        key: &str,
        numel: i64,
        offset: i64,
        shape: &[i64],
        stride: &[i64],
    ) -> Pickle {
        self.global("torch._utils", "_rebuild_tensor_v2")
            .op(pk::MARK)
            .op(pk::MARK)
            .str("storage")
            .global("torch", class)
            .str(key)
            .str("cpu")
            .int(numel)
            .op(pk::TUPLE)
            .op(pk::BINPERSID)
            .int(offset)
            .ints(shape)
            .ints(stride)
            .op(pk::NEWFALSE)
            .ordered_dict()
            .op(pk::TUPLE)
            .op(pk::REDUCE)
    }
    fn stop(self) -> Vec<u8> {
        self.op(pk::STOP).0
    }
}

/// A torch.save-style zip under the archive folder `model/`: data.pkl, byteorder, data/<key>.
fn torch_zip(pickle: &[u8], storages: &[(&str, &[u8])]) -> Vec<u8> {
    use std::io::Write;
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let mut put = |name: &str, bytes: &[u8]| {
        z.start_file(name, stored).unwrap();
        z.write_all(bytes).unwrap();
    };
    put("model/data.pkl", pickle);
    put("model/byteorder", b"little");
    for (key, bytes) in storages {
        put(&format!("model/data/{key}"), bytes);
    }
    z.finish().unwrap().into_inner()
}

/// Storage "0": 12 f32 (0, 1, ..., 11); storage "1": 4 f16 (1, 2, 3, 4); storage "2": 3 i64.
fn pth_storages() -> Vec<(&'static str, Vec<u8>)> {
    let f32s: Vec<u8> = (0..12).flat_map(|i| (i as f32).to_le_bytes()).collect();
    let f16s: Vec<u8> = [0x3c00u16, 0x4000, 0x4200, 0x4400]
        .iter()
        .flat_map(|h| h.to_le_bytes())
        .collect();
    let i64s: Vec<u8> = [-5i64, 0, 1 << 40]
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    vec![("0", f32s), ("1", f16s), ("2", i64s)]
}

/// The pickle of a small state dict: a transposed view and an offset view of storage "0", an f16
/// and an i64 tensor, an optimizer-like dict keyed by ints, and the `_metadata` BUILD.
fn pth_pickle() -> Vec<u8> {
    Pickle::new()
        .ordered_dict()
        .op(pk::BINPUT)
        .raw(&[0])
        .op(pk::MARK)
        .str("w.t")
        .tensor("FloatStorage", "0", 12, 0, &[4, 3], &[1, 4])
        .str("w.mid")
        .tensor("FloatStorage", "0", 12, 5, &[2, 3], &[3, 1])
        .str("h")
        .tensor("HalfStorage", "1", 4, 0, &[2, 2], &[2, 1])
        .str("n")
        .tensor("LongStorage", "2", 3, 0, &[3], &[1])
        .str("state")
        .op(pk::EMPTY_DICT)
        .int(0)
        .op(pk::EMPTY_DICT)
        .str("lr")
        .op(pk::BINFLOAT)
        .raw(&0.5f64.to_be_bytes())
        .op(pk::SETITEM)
        .op(pk::SETITEM)
        .op(pk::SETITEMS)
        .op(pk::EMPTY_DICT)
        .str("_metadata")
        .ordered_dict()
        .op(pk::SETITEM)
        .op(pk::BUILD)
        .stop()
}

fn pth_valid() -> Vec<u8> {
    let s = pth_storages();
    let refs: Vec<(&str, &[u8])> = s.iter().map(|(k, b)| (*k, b.as_slice())).collect();
    torch_zip(&pth_pickle(), &refs)
}

/// Every tensor of a tree holds as many values as its shape says, and nothing nests past 1000.
fn torch_consistent(v: &torch::Value, depth: usize) {
    assert!(depth <= 1001, "nesting {depth}");
    match v {
        torch::Value::Tensor(t) => {
            let n: usize = t.shape.iter().product();
            assert_eq!(t.numel(), n, "{:?}", t.shape);
            assert_eq!(
                t.to_f32().map(|d| d.len()).or(t.to_i64().map(|d| d.len())),
                Some(n)
            );
        }
        torch::Value::List(items) | torch::Value::Tuple(items) => {
            items.iter().for_each(|x| torch_consistent(x, depth + 1))
        }
        torch::Value::Dict(items) => items.iter().for_each(|(k, x)| {
            torch_consistent(k, depth + 1);
            torch_consistent(x, depth + 1)
        }),
        _ => {}
    }
}

fn tensor_of<'a>(v: &'a torch::Value, key: &str) -> &'a torch::TorchTensor {
    match v.get(key) {
        Some(torch::Value::Tensor(t)) => t,
        other => panic!("{key}: {other:?}"),
    }
}

#[test]
fn torch_valid_file_reads() {
    let dir = scratch("torch-valid");
    let p = dir.join("model.pth");
    std::fs::write(&p, pth_valid()).unwrap();
    let v = torch::read(&p).unwrap();
    torch_consistent(&v, 0);
    let t = tensor_of(&v, "w.t");
    assert_eq!(t.shape, [4, 3]);
    let want: Vec<f32> = (0..4)
        .flat_map(|i| (0..3).map(move |j| (4 * j + i) as f32))
        .collect();
    assert_eq!(t.to_f32().unwrap(), want);
    assert_eq!(
        tensor_of(&v, "w.mid").to_f32().unwrap(),
        [5.0, 6.0, 7.0, 8.0, 9.0, 10.0]
    );
    assert_eq!(tensor_of(&v, "h").to_f32().unwrap(), [1.0, 2.0, 3.0, 4.0]);
    assert_eq!(tensor_of(&v, "n").to_i64().unwrap(), [-5, 0, 1 << 40]);
    let state = torch::Value::Dict(vec![(
        torch::Value::Int(0),
        torch::Value::Dict(vec![(
            torch::Value::Str("lr".into()),
            torch::Value::Float(0.5),
        )]),
    )]);
    assert_eq!(v.get("state"), Some(&state));
}

/// Whether a value read from a checkpoint equals its tagged JSON form (tools/gen_torch_fixture.py).
#[track_caller]
fn torch_matches(v: &torch::Value, j: &Value, at: &str) {
    use torch::Value as V;
    let obj = |tag: &str| j.as_object().and_then(|o| o.get(tag));
    match (v, j) {
        (V::None, Value::Null) => {}
        (V::Bool(b), Value::Bool(c)) => assert_eq!(b, c, "{at}"),
        (V::Int(i), Value::Number(n)) if n.is_i64() => assert_eq!(Some(*i), n.as_i64(), "{at}"),
        (V::Float(f), Value::Number(n)) if !n.is_i64() => assert_eq!(Some(*f), n.as_f64(), "{at}"),
        (V::Str(s), Value::String(t)) => assert_eq!(s, t, "{at}"),
        (V::List(items), Value::Array(want)) => {
            assert_eq!(items.len(), want.len(), "{at}");
            for (i, (x, w)) in items.iter().zip(want).enumerate() {
                torch_matches(x, w, &format!("{at}[{i}]"));
            }
        }
        (V::Tuple(items), _) if obj("tuple").is_some() => {
            torch_matches(&V::List(items.clone()), &obj("tuple").unwrap().clone(), at)
        }
        (V::Bytes(b), _) if obj("bytes").is_some() => {
            let want: Vec<u8> = serde_json::from_value(obj("bytes").unwrap().clone()).unwrap();
            assert_eq!(b, &want, "{at}");
        }
        (V::Dict(items), _) if obj("dict").is_some() => {
            let want = obj("dict").unwrap().as_array().unwrap();
            assert_eq!(
                items.len(),
                want.len(),
                "{at}: {} keys, want {}",
                items.len(),
                want.len()
            );
            for ((k, x), w) in items.iter().zip(want) {
                torch_matches(k, &w[0], &format!("{at} key"));
                torch_matches(x, &w[1], &format!("{at}[{}]", w[0]));
            }
        }
        (V::Tensor(t), _) if obj("tensor").is_some() => {
            assert_eq!(
                Some(t.dtype.name()),
                obj("tensor").unwrap().as_str(),
                "{at}"
            );
            let shape: Vec<usize> = serde_json::from_value(obj("shape").unwrap().clone()).unwrap();
            assert_eq!(t.shape, shape, "{at}");
            let data = obj("data").unwrap().as_array().unwrap();
            match (t.to_f32(), t.to_i64()) {
                (Some(got), None) => {
                    // f16 / bf16 / f32 values are f32 exactly; f64 ones round as the reader does.
                    let want: Vec<f32> = data.iter().map(|x| x.as_f64().unwrap() as f32).collect();
                    let same = got
                        .iter()
                        .zip(&want)
                        .all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(same && got.len() == want.len(), "{at}: {got:?} != {want:?}");
                }
                (None, Some(got)) => {
                    let want: Vec<i64> = data
                        .iter()
                        .map(|x| {
                            x.as_bool()
                                .map_or_else(|| x.as_i64().unwrap(), |b| b as i64)
                        })
                        .collect();
                    assert_eq!(got, want, "{at}");
                }
                other => panic!("{at}: {other:?}"),
            }
        }
        _ => panic!("{at}: read {v:?}, the JSON has {j}"),
    }
}

#[test]
fn torch_real_checkpoint_matches_its_json() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/torch");
    let v = torch::read(&dir.join("small.pth")).unwrap();
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("small.json")).unwrap()).unwrap();
    torch_matches(&v, &json["value"], "small.pth");
    torch_consistent(&v, 0);
    // The views share one storage: the same 24 values, seen at offsets 5 and 2 (stride 3).
    let shared: Vec<f32> = (0..24).map(|i| i as f32 * 0.25 - 3.0).collect();
    assert_eq!(tensor_of(&v, "middle").to_f32().unwrap(), shared[5..17]);
    let strided: Vec<f32> = shared[2..20].iter().step_by(3).copied().collect();
    assert_eq!(tensor_of(&v, "middle_strided").to_f32().unwrap(), strided);
    println!(
        "small.pth (torch {}) matches small.json",
        json["torch_version"]
    );
}

#[test]
fn torch_legacy_checkpoint_is_refused_with_the_fix() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/torch/legacy.pth");
    refused(
        torch::read(&p),
        &p,
        &["legacy", "torch.save(torch.load(f), f2)", "safetensors"],
    );
}

#[test]
fn torch_hostile_pickles_are_refused() {
    let dir = scratch("torch-hostile");
    let p = dir.join("h.pth");
    let s = pth_storages();
    let storages: Vec<(&str, &[u8])> = s.iter().map(|(k, b)| (*k, b.as_slice())).collect();
    let read = |pickle: &[u8]| {
        std::fs::write(&p, torch_zip(pickle, &storages)).unwrap();
        torch::read(&p)
    };
    let deep_marks = (0..100_000).fold(Pickle::new(), |q, _| q.op(pk::MARK).op(pk::EMPTY_LIST));
    let deep_lists = (0..100_000).fold(Pickle::new(), |q, _| q.op(pk::EMPTY_LIST));
    let deep_lists = (0..99_999).fold(deep_lists, |q, _| q.op(pk::APPEND));
    // L(k+1) = [Lk, Lk] through the memo: 2^60 leaves.
    let doubling = (0..60u8).fold(
        Pickle::new().op(pk::EMPTY_LIST).op(pk::BINPUT).raw(&[0]),
        |q, k| {
            let get = |q: Pickle| q.op(pk::BINGET).raw(&[k]).op(pk::APPEND);
            get(get(q.op(pk::EMPTY_LIST))).op(pk::BINPUT).raw(&[k + 1])
        },
    );
    let cases: Vec<(Vec<u8>, &[&str])> = vec![
        (
            Pickle::new()
                .global("os", "system")
                .str("id")
                .op(pk::REDUCE)
                .stop(),
            &["global \"os.system\" is not allowed", "weights_only=True"],
        ),
        (
            Pickle::new().global("builtins", "eval").stop(),
            &["global \"builtins.eval\" is not allowed"],
        ),
        (
            Pickle::new().global("__builtin__", "exec").stop(),
            &["global \"builtins.exec\" is not allowed"],
        ),
        (
            Pickle::new()
                .global("torch.nn.modules.linear", "Linear")
                .stop(),
            &["torch.nn.modules.linear.Linear", "state_dict"],
        ),
        (
            Pickle::new()
                .global("numpy.core.multiarray", "_reconstruct")
                .stop(),
            &["is not allowed"],
        ),
        (
            Pickle::new().global("__torch__.Net", "Net").stop(),
            &["TorchScript"],
        ),
        (
            Pickle::new()
                .op(pk::LONG_BINGET)
                .raw(&u32::MAX.to_le_bytes())
                .stop(),
            &["memo entry 4294967295 was never set"],
        ),
        (
            Pickle::new()
                .op(pk::NONE)
                .op(pk::BINPUT)
                .raw(&[1])
                .op(pk::BINGET)
                .raw(&[2])
                .stop(),
            &["memo entry 2"],
        ),
        (deep_marks.stop(), &["more than 1000 nested MARKs"]),
        (deep_lists.stop(), &["deeper than 1000"]),
        (doubling.stop(), &["larger than"]),
        (
            Pickle::new()
                .op(pk::EMPTY_LIST)
                .op(pk::BINPUT)
                .raw(&[0])
                .op(pk::DUP)
                .op(pk::APPEND)
                .stop(),
            &["holds itself"],
        ),
        (
            Pickle::new()
                .op(pk::LONG4)
                .raw(&0x7fff_ffffu32.to_le_bytes())
                .stop(),
            &["needs 2147483647 more bytes"],
        ),
        (
            Pickle::new()
                .op(pk::BINBYTES8)
                .raw(&(1u64 << 40).to_le_bytes())
                .stop(),
            &["needs 1099511627776 more bytes"],
        ),
        (
            Pickle::new()
                .op(pk::LONG1)
                .raw(&[9, 0, 0, 0, 0, 0, 0, 0, 0x80, 0])
                .stop(),
            &["does not fit in 64 bits"],
        ),
        (Pickle::new().op(pk::APPENDS).stop(), &["no MARK"]),
        (Pickle::new().op(pk::SETITEMS).stop(), &["no MARK"]),
        (
            Pickle::new()
                .op(pk::EMPTY_DICT)
                .op(pk::EMPTY_LIST)
                .op(pk::NONE)
                .op(pk::SETITEM)
                .stop(),
            &["unhashable"],
        ),
        (
            Pickle::new()
                .op(pk::NEWTRUE)
                .op(pk::EMPTY_DICT)
                .op(pk::BUILD)
                .stop(),
            &["sets the state of a bool"],
        ),
        (Pickle::new().op(pk::NEWTRUE).0, &["without a STOP"]),
        (
            Pickle::new()
                .tensor("FloatStorage", "0", 12, 2, &[3, 4], &[4, 1])
                .stop(),
            &[
                "shape [3, 4]",
                "storage \"0\"",
                "needs 14 float32 elements",
                "holds 12",
            ],
        ),
        (
            Pickle::new()
                .tensor("FloatStorage", "0", 13, 0, &[13], &[1])
                .stop(),
            &["declares 13 float32 elements", "holds 48 bytes"],
        ),
        (
            Pickle::new()
                .tensor("FloatStorage", "7", 1, 0, &[1], &[1])
                .stop(),
            &["no entry model/data/7"],
        ),
        (
            Pickle::new()
                .tensor("ComplexFloatStorage", "0", 6, 0, &[6], &[1])
                .stop(),
            &["torch.ComplexFloatStorage"],
        ),
        (
            Pickle::new()
                .tensor("FloatStorage", "0", 12, 0, &[-3], &[1])
                .stop(),
            &["negative"],
        ),
        (
            Pickle::new()
                .tensor("FloatStorage", "0", 12, 0, &[3, 4], &[1])
                .stop(),
            &["of another length"],
        ),
    ];
    for (pickle, words) in &cases {
        let msg = refused(read(pickle), &p, words);
        assert!(msg.contains("model/data.pkl"), "{msg}");
    }
    // A zip that is no checkpoint, and a pickle that is no zip.
    std::fs::write(&p, {
        use std::io::Write;
        let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        let stored = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        z.start_file("notes/readme.txt", stored).unwrap();
        z.write_all(b"hello").unwrap();
        z.finish().unwrap().into_inner()
    })
    .unwrap();
    refused(
        torch::read(&p),
        &p,
        &["no <archive>/data.pkl", "torch.save(model.state_dict(), f)"],
    );
    std::fs::write(&p, pth_pickle()).unwrap();
    refused(
        torch::read(&p),
        &p,
        &["legacy", "torch.save(torch.load(f), f2)"],
    );
    println!("torch: {} hostile pickles refused", cases.len() + 2);
}

#[test]
fn torch_declared_huge_tensors_are_refused_before_allocating() {
    let dir = scratch("torch-huge");
    let p = dir.join("huge.pth");
    let storage: Vec<u8> = vec![0; 48];
    for (pickle, words) in [
        // 2^32 elements gathered by stride-0 views of 12: 16 GiB as f32.
        (
            Pickle::new()
                .tensor("FloatStorage", "0", 12, 0, &[1 << 16, 1 << 16], &[0, 0])
                .stop(),
            &["more than 4 times", "contiguous"][..],
        ),
        (
            Pickle::new()
                .tensor("FloatStorage", "0", 1 << 40, 0, &[1 << 40], &[1])
                .stop(),
            &["declares 1099511627776 float32 elements"][..],
        ),
        (
            Pickle::new()
                .tensor("FloatStorage", "0", 12, 0, &[1 << 40, 1 << 40], &[1, 1])
                .stop(),
            &["overflows"][..],
        ),
        (
            Pickle::new()
                .tensor("FloatStorage", "0", 12, 0, &[4, 3], &[i64::MAX, 1])
                .stop(),
            &["needs more than 2^64"][..],
        ),
        (
            Pickle::new()
                .op(pk::BINBYTES8)
                .raw(&(200u64 << 30).to_le_bytes())
                .stop(),
            &["more bytes"][..],
        ),
    ] {
        std::fs::write(&p, torch_zip(&pickle, &[("0", &storage)])).unwrap();
        refused_cheaply(|| torch::read(&p), &p, words);
    }
}

#[test]
fn torch_every_truncation_is_refused() {
    let dir = scratch("torch-trunc");
    let p = dir.join("t.pth");
    let full = pth_valid();
    for len in 0..full.len() {
        std::fs::write(&p, &full[..len]).unwrap();
        refused(torch::read(&p), &p, &[]);
    }
    // The pickle cut at every byte inside an intact zip.
    let s = pth_storages();
    let storages: Vec<(&str, &[u8])> = s.iter().map(|(k, b)| (*k, b.as_slice())).collect();
    let pickle = pth_pickle();
    for len in 0..pickle.len() {
        std::fs::write(&p, torch_zip(&pickle[..len], &storages)).unwrap();
        refused(torch::read(&p), &p, &["model/data.pkl"]);
    }
    println!(
        "torch: all {} zip and {} pickle truncations refused",
        full.len(),
        pickle.len()
    );
}

/// Pieces of pickles, valid and not, that the opcode soup below strings together.
fn pickle_piece() -> impl Strategy<Value = Vec<u8>> {
    let pieces: Vec<Vec<u8>> = vec![
        vec![pk::MARK],
        vec![pk::STOP],
        vec![pk::DUP],
        vec![pk::NONE],
        vec![pk::NEWTRUE],
        vec![pk::EMPTY_LIST],
        vec![pk::EMPTY_DICT],
        vec![pk::EMPTY_TUPLE],
        vec![pk::APPEND],
        vec![pk::APPENDS],
        vec![pk::SETITEM],
        vec![pk::SETITEMS],
        vec![pk::TUPLE],
        vec![pk::TUPLE2],
        vec![pk::REDUCE],
        vec![pk::BUILD],
        vec![pk::BINPERSID],
        vec![pk::BINPUT, 0],
        vec![pk::BINGET, 0],
        vec![pk::BINPUT, 1],
        vec![pk::BINGET, 1],
        Pickle(vec![]).int(3).0,
        Pickle(vec![]).int(-1).0,
        Pickle(vec![]).str("storage").0,
        Pickle(vec![]).str("0").0,
        Pickle(vec![]).ordered_dict().0,
        Pickle(vec![]).global("torch", "FloatStorage").0,
        Pickle(vec![])
            .global("torch._utils", "_rebuild_tensor_v2")
            .0,
        Pickle(vec![])
            .global("torch._utils", "_rebuild_parameter")
            .0,
        Pickle(vec![]).global("_codecs", "encode").0,
        Pickle(vec![]).ints(&[2, 3]).0,
        Pickle(vec![])
            .tensor("FloatStorage", "0", 12, 1, &[3, 2], &[1, 3])
            .0,
        Pickle(vec![])
            .tensor("HalfStorage", "1", 4, 0, &[4], &[1])
            .0,
    ];
    prop_oneof![
        4 => prop::sample::select(pieces),
        1 => prop::collection::vec(any::<u8>(), 1..4),
    ]
}

proptest! {
    #![proptest_config(cases(128))]

    #[test]
    fn torch_byte_flips(flips in flips()) {
        let dir = scratch_root().join("torch-prop-flip");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.pth");
        std::fs::write(&p, flipped(&pth_valid(), &flips)).unwrap();
        let r = torch::read(&p);
        names_file_under(&r, &dir);
        if let Ok(v) = r {
            torch_consistent(&v, 0);
        }
    }

    /// Flips inside data.pkl, re-zipped so that the CRC holds: the unpickler sees every one.
    #[test]
    fn torch_pickle_byte_flips(flips in flips(), len in any::<usize>()) {
        let dir = scratch_root().join("torch-prop-pickle");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("f.pth");
        let mut pickle = flipped(&pth_pickle(), &flips);
        if len % 4 == 0 {
            pickle.truncate(len % (pickle.len() + 1));
        }
        let s = pth_storages();
        let storages: Vec<(&str, &[u8])> = s.iter().map(|(k, b)| (*k, b.as_slice())).collect();
        std::fs::write(&p, torch_zip(&pickle, &storages)).unwrap();
        match torch::read(&p) {
            Ok(v) => torch_consistent(&v, 0),
            Err(e) => prop_assert!(e.to_string().contains(&p.display().to_string()), "{e}"),
        }
    }

    #[test]
    fn torch_opcode_soup(pieces in prop::collection::vec(pickle_piece(), 0..40)) {
        let dir = scratch_root().join("torch-prop-soup");
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("s.pth");
        let pickle: Vec<u8> = [vec![pk::PROTO, 2]].into_iter().chain(pieces).flatten().collect();
        let s = pth_storages();
        let storages: Vec<(&str, &[u8])> = s.iter().map(|(k, b)| (*k, b.as_slice())).collect();
        std::fs::write(&p, torch_zip(&pickle, &storages)).unwrap();
        match torch::read(&p) {
            Ok(v) => torch_consistent(&v, 0),
            Err(e) => prop_assert!(e.to_string().contains(&p.display().to_string()), "{e}"),
        }
    }
}
