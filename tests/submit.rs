//! `dino-sd submit` and the `pred.npz` it writes (tools/NOTES-submit.md): the float16 rounding and
//! the CRC-32 against known values, the file read back with the `zip` crate, a NumPy header parse
//! and a pickle reader (keys, tokens, six `<f2` maps of the model input size per sample, values),
//! the command on a SurroundDepth split with the challenge settings and on a RoboDrive root with
//! them switched, each map equal within float16 rounding to `Predictor::predict`, and the errors
//! for bad arguments.

mod common;
use common::*;
use dino_sd::data::corrupt::{corrupt, Kind};
use dino_sd::data::io::npy_header;
use dino_sd::data::io::read_rgb;
use dino_sd::data::nuscenes::NuScenes;
use dino_sd::data::preprocess::Pipeline;
use dino_sd::data::sample::{Camera, DepthMap};
use dino_sd::data::synth::{write_dataset, SynthConfig, WriteOptions};
use dino_sd::eval::submit::{crc32, crc32_update, f16_bits, SubmissionWriter};
use dino_sd::infer::{fit, Fit, Region};
use dino_sd::Predictor;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

/// Training size of the shared checkpoint (multiples of 14), the model input of every run here.
const TRAIN_W: u32 = 42;
const TRAIN_H: u32 = 28;

fn synth(width: u32, height: u32) -> SynthConfig {
    SynthConfig {
        width,
        height,
        azimuth_step_deg: 2.0,
        threads: 1,
        ..SynthConfig::new(5)
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dino-sd-submit-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A checkpoint of a tiny model trained two steps at 42x28, shared by the tests of this binary.
fn checkpoint() -> Option<&'static Path> {
    static CKPT: OnceLock<Option<PathBuf>> = OnceLock::new();
    CKPT.get_or_init(|| {
        let dev = dev()?;
        let path = tmp("ckpt").join("model.safetensors");
        train_tiny_checkpoint(dev, &synth(TRAIN_W, TRAIN_H), &path);
        Some(path)
    })
    .as_deref()
}

fn submit(args: &[&str]) -> Output {
    dino_sd_output(&[&["submit"][..], args].concat())
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

// ---- Reading pred.npz back -------------------------------------------------------------------

/// The Python objects of NumPy's array pickles.
#[derive(Clone, Debug, PartialEq)]
enum Py {
    Mark,
    None,
    Bool(bool),
    Int(i64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Py>),
    List(Vec<Py>),
    Dict(Vec<(Py, Py)>),
    Global(String, String),
    /// `f(*args)`, then `__setstate__(state)` when BUILD gave one.
    Reduced(Box<Py>, Box<Py>, Option<Box<Py>>),
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take(&mut self, n: usize) -> &[u8] {
        let s = &self.b[self.at..self.at + n];
        self.at += n;
        s
    }
    fn u32(&mut self) -> usize {
        u32::from_le_bytes(self.take(4).try_into().unwrap()) as usize
    }
    fn line(&mut self) -> String {
        let n = self.b[self.at..].iter().position(|&c| c == b'\n').unwrap();
        let l = String::from_utf8(self.take(n).to_vec()).unwrap();
        self.at += 1;
        l
    }
}

fn pop_mark(st: &mut Vec<Py>) -> Vec<Py> {
    let m = st.iter().rposition(|v| *v == Py::Mark).expect("no MARK");
    let items = st.split_off(m + 1);
    st.pop();
    items
}

/// A pickle (protocols 2-3, the opcodes NumPy's array pickling and lists of dicts use; no memo) ->
/// its object; the pickle must end at STOP with the input.
fn unpickle(b: &[u8]) -> Py {
    let mut r = Reader { b, at: 0 };
    let mut st: Vec<Py> = Vec::new();
    loop {
        let code = r.take(1)[0];
        match code {
            0x80 => assert!(r.take(1)[0] <= 3, "protocol above 3"),
            b'.' => break,
            b'c' => {
                let (m, n) = (r.line(), r.line());
                st.push(Py::Global(m, n))
            }
            b'(' => st.push(Py::Mark),
            b't' => {
                let items = pop_mark(&mut st);
                st.push(Py::Tuple(items))
            }
            0x85..=0x87 => {
                let items = st.split_off(st.len() - (code - 0x84) as usize);
                st.push(Py::Tuple(items))
            }
            b'N' => st.push(Py::None),
            0x88 => st.push(Py::Bool(true)),
            0x89 => st.push(Py::Bool(false)),
            b'K' => st.push(Py::Int(r.take(1)[0] as i64)),
            b'J' => st.push(Py::Int(
                i32::from_le_bytes(r.take(4).try_into().unwrap()) as i64
            )),
            b'X' => {
                let n = r.u32();
                st.push(Py::Str(String::from_utf8(r.take(n).to_vec()).unwrap()))
            }
            b'C' => {
                let n = r.take(1)[0] as usize;
                st.push(Py::Bytes(r.take(n).to_vec()))
            }
            b'B' => {
                let n = r.u32();
                st.push(Py::Bytes(r.take(n).to_vec()))
            }
            b']' => st.push(Py::List(vec![])),
            b'}' => st.push(Py::Dict(vec![])),
            b'a' => {
                let x = st.pop().unwrap();
                let Some(Py::List(l)) = st.last_mut() else {
                    panic!("APPEND to a non-list")
                };
                l.push(x)
            }
            b'e' => {
                let items = pop_mark(&mut st);
                let Some(Py::List(l)) = st.last_mut() else {
                    panic!("APPENDS to a non-list")
                };
                l.extend(items)
            }
            b's' => {
                let (v, k) = (st.pop().unwrap(), st.pop().unwrap());
                let Some(Py::Dict(d)) = st.last_mut() else {
                    panic!("SETITEM on a non-dict")
                };
                d.push((k, v))
            }
            b'R' => {
                let (args, f) = (st.pop().unwrap(), st.pop().unwrap());
                st.push(Py::Reduced(Box::new(f), Box::new(args), None))
            }
            b'b' => {
                let state = st.pop().unwrap();
                let Some(Py::Reduced(_, _, slot @ None)) = st.last_mut() else {
                    panic!("BUILD on an object that is not fresh from REDUCE")
                };
                *slot = Some(Box::new(state))
            }
            _ => panic!("opcode {code:#04x} at byte {}", r.at - 1),
        }
    }
    assert_eq!(r.at, b.len(), "bytes after STOP");
    assert_eq!(st.len(), 1, "stack left {st:?}");
    st.pop().unwrap()
}

fn global(m: &str, n: &str) -> Py {
    Py::Global(m.into(), n.into())
}

/// A dtype pickled by `dtype.__reduce__` -> its descr ('<f2', '|O8').
fn dtype(v: &Py) -> String {
    let Py::Reduced(f, args, Some(state)) = v else {
        panic!("not a dtype: {v:?}")
    };
    assert_eq!(**f, global("numpy", "dtype"));
    let Py::Tuple(a) = &**args else { panic!() };
    let Py::Tuple(st) = &**state else { panic!() };
    let (Py::Str(name), Py::Str(order)) = (&a[0], &st[1]) else {
        panic!("{a:?} {st:?}")
    };
    assert_eq!(a[1..], [Py::Bool(false), Py::Bool(true)]);
    assert_eq!(st[0], Py::Int(3));
    format!("{order}{name}")
}

/// An ndarray pickled by `ndarray.__reduce__` -> (descr, shape, data object).
fn ndarray(v: &Py) -> (String, Vec<usize>, &Py) {
    let Py::Reduced(f, args, Some(state)) = v else {
        panic!("not an ndarray: {v:?}")
    };
    assert_eq!(**f, global("numpy.core.multiarray", "_reconstruct"));
    let want = Py::Tuple(vec![
        global("numpy", "ndarray"),
        Py::Tuple(vec![Py::Int(0)]),
        Py::Bytes(b"b".to_vec()),
    ]);
    assert_eq!(**args, want);
    let Py::Tuple(st) = &**state else { panic!() };
    assert_eq!(
        (st.len(), &st[0], &st[3]),
        (5, &Py::Int(1), &Py::Bool(false))
    );
    let Py::Tuple(dims) = &st[1] else { panic!() };
    let shape = dims
        .iter()
        .map(|d| match d {
            Py::Int(n) => *n as usize,
            _ => panic!("dimension {d:?}"),
        })
        .collect();
    (dtype(&st[2]), shape, &st[4])
}

/// A float16 map as read back: (H, W) and the raw bits.
#[derive(Debug)]
struct Map16 {
    h: usize,
    w: usize,
    bits: Vec<u16>,
}

/// A sample as read back: its token and its six maps.
type Sample = (String, Vec<Map16>);

/// The members of a `.npz`, each checked to be STORED: name -> bytes.
fn members(path: &Path) -> Vec<(String, Vec<u8>)> {
    let mut z = zip::ZipArchive::new(std::fs::File::open(path).unwrap()).unwrap();
    (0..z.len())
        .map(|i| {
            let mut f = z.by_index(i).unwrap();
            assert_eq!(f.compression(), zip::CompressionMethod::Stored);
            let mut b = Vec::new();
            f.read_to_end(&mut b).unwrap(); // the zip crate checks the CRC-32 here
            (f.name().to_string(), b)
        })
        .collect()
}

/// A NumPy format 1.0 header -> (descr, shape) and where the data starts.
fn npy_parse(b: &[u8]) -> (String, Vec<usize>, usize) {
    assert_eq!(&b[..8], b"\x93NUMPY\x01\x00", "magic and version 1.0");
    let n = u16::from_le_bytes([b[8], b[9]]) as usize;
    assert_eq!((10 + n) % 64, 0, "data aligned to 64 bytes");
    let h = std::str::from_utf8(&b[10..10 + n]).unwrap();
    assert!(
        h.ends_with('\n') && h.contains("'fortran_order': False"),
        "{h}"
    );
    let field = |key: &str, end: char| {
        let start = h.find(key).unwrap_or_else(|| panic!("{key} in {h}")) + key.len();
        h[start..start + h[start..].find(end).unwrap()].to_string()
    };
    let descr = field("'descr': '", '\'');
    let shape = field("'shape': (", ')')
        .split(',')
        .map(str::trim)
        .filter(|d| !d.is_empty())
        .map(|d| d.parse().unwrap())
        .collect();
    (descr, shape, 10 + n)
}

/// pred.npz -> per key (member name without .npy), the samples in order: token and six maps.
fn read_submission(path: &Path) -> Vec<(String, Vec<Sample>)> {
    members(path)
        .into_iter()
        .map(|(name, b)| {
            let key = name
                .strip_suffix(".npy")
                .expect("members are .npy")
                .to_string();
            let (descr, shape, start) = npy_parse(&b);
            assert_eq!(descr, "|O", "{name}: an object array");
            let top = unpickle(&b[start..]);
            let (descr, pshape, items) = ndarray(&top);
            assert_eq!((descr.as_str(), &pshape), ("|O8", &shape), "{name}");
            let Py::List(items) = items else { panic!() };
            assert_eq!(vec![items.len()], shape, "{name}: items against the shape");
            (key, items.iter().map(sample_of).collect())
        })
        .collect()
}

/// One `{token: [six maps]}` item.
fn sample_of(item: &Py) -> Sample {
    let Py::Dict(d) = item else {
        panic!("item {item:?}")
    };
    let [(Py::Str(token), Py::List(maps))] = &d[..] else {
        panic!("not a one-key dict of a list: {d:?}")
    };
    let maps = maps
        .iter()
        .map(|m| {
            let (descr, shape, data) = ndarray(m);
            assert_eq!(descr, "<f2", "{token}");
            let (&[h, w], Py::Bytes(raw)) = (&shape[..], data) else {
                panic!("{token}: shape {shape:?}")
            };
            assert_eq!(raw.len(), 2 * h * w, "{token}: bytes for {h}x{w}");
            let bits = raw
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect();
            Map16 { h, w, bits }
        })
        .collect();
    (token.clone(), maps)
}

/// IEEE binary16 bits -> value, as plain cases.
fn f16_value(h: u16) -> f32 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let (e, m) = (((h >> 10) & 0x1f) as i32, (h & 0x3ff) as f64);
    let v = match e {
        0 => m * 2f64.powi(-24),
        31 if m == 0.0 => f64::INFINITY,
        31 => f64::NAN,
        _ => (1024.0 + m) * 2f64.powi(e - 25),
    };
    (sign * v) as f32
}

/// Every value of `got` is `want` rounded to float16: within half a float16 step, plus 1e-5
/// relative for two runs of the model.
fn assert_f16_close(what: &str, got: &Map16, want: &DepthMap) {
    assert_eq!((got.h, got.w), (want.height, want.width), "{what}: shape");
    for (i, (&g, &x)) in got.bits.iter().zip(&want.data).enumerate() {
        let v = f16_value(g);
        let tol = x.abs() * (2f32.powi(-11) + 1e-5);
        assert!(
            (v - x).abs() <= tol,
            "{what}: pixel {i}: file {v}, predicted {x}, |d| {} > {tol}",
            (v - x).abs()
        );
    }
}

// ---- The conversion and the container, no device ---------------------------------------------

#[test]
fn f16_rounds_to_nearest_even_like_numpy() {
    let known: [(f32, u16); 16] = [
        (1.0, 0x3c00),
        (-2.0, 0xc000),
        (0.1, 0x2e66),
        (1.0 / 3.0, 0x3555),
        (65504.0, 0x7bff),
        (65519.99, 0x7bff),
        (65520.0, 0x7c00),
        (f32::INFINITY, 0x7c00),
        (-0.0, 0x8000),
        (6.103_515_6e-5, 0x0400),
        (2f32.powi(-24), 0x0001),
        (2f32.powi(-25), 0x0000),
        (3.0 * 2f32.powi(-25), 0x0002),
        (1.0 + 2f32.powi(-11), 0x3c00),
        (1.0 + 3.0 * 2f32.powi(-11), 0x3c02),
        (1e-9, 0x0000),
    ];
    for (x, h) in known {
        assert_eq!(
            f16_bits(x),
            h,
            "{x:e}: got {:#06x}, want {h:#06x}",
            f16_bits(x)
        );
    }
    assert_eq!(f16_bits(f32::NAN) & 0x7e00, 0x7e00, "NaN stays a quiet NaN");
    // Every float16 value survives the round trip; every midpoint goes to the even neighbour and
    // the f32 values just beside it to the nearer one.
    for h in 0u16..=0xffff {
        let v = f16_value(h);
        if !v.is_nan() {
            assert_eq!(f16_bits(v), h, "{v:e}");
        }
    }
    for h in 0u16..0x7bff {
        let (a, b) = (f16_value(h) as f64, f16_value(h + 1) as f64);
        let mid = ((a + b) / 2.0) as f32;
        assert_eq!(mid as f64, (a + b) / 2.0, "midpoint exact in f32");
        let even = if h % 2 == 0 { h } else { h + 1 };
        assert_eq!(f16_bits(mid), even, "midpoint of {h:#06x}");
        assert_eq!(f16_bits(-mid), even | 0x8000);
        assert_eq!(f16_bits(f32::from_bits(mid.to_bits() - 1)), h);
        assert_eq!(f16_bits(f32::from_bits(mid.to_bits() + 1)), h + 1);
    }
}

#[test]
fn crc32_and_npy_header_match_their_formats() {
    assert_eq!(crc32(b"123456789"), 0xcbf4_3926, "the CRC-32 check value");
    assert_eq!(crc32(b""), 0);
    assert_eq!(crc32_update(crc32(b"12345"), b"6789"), crc32(b"123456789"));
    let h = npy_header("<f2", &[294, 532]);
    assert_eq!(h.len() % 64, 0);
    assert_eq!(npy_parse(&h), ("<f2".into(), vec![294, 532], h.len()));
    let h = npy_header("|O", &[10]);
    assert!(std::str::from_utf8(&h[10..])
        .unwrap()
        .contains("'shape': (10,)"));
}

/// A map of `w` x `h` with values spanning the float16 normal range and one tie.
fn test_map(w: usize, h: usize, seed: u64) -> DepthMap {
    let mut m = DepthMap::from_vec(w, h, rand_range(seed, w * h, 0.05, 90.0));
    m.data[0] = 1.0 + 2f32.powi(-11);
    m
}

#[test]
fn submission_writer_round_trips_through_the_zip_crate() {
    let dir = tmp("writer");
    let path = dir.join("pred.npz");
    let mut w = SubmissionWriter::create(&path).unwrap();
    let fog: Vec<Vec<DepthMap>> = (0..3)
        .map(|i| (0..6).map(|v| test_map(7, 5, i * 6 + v)).collect())
        .collect();
    w.begin("fog", 3).unwrap();
    for (i, maps) in fog.iter().enumerate() {
        w.push(&format!("token{i}"), maps).unwrap();
    }
    w.end().unwrap();
    let snow: Vec<DepthMap> = (0..6).map(|v| test_map(300, 200, 100 + v)).collect();
    w.begin("snow", 1).unwrap();
    w.push("big", &snow).unwrap();
    w.end().unwrap();
    assert!(!path.exists(), "nothing under the final name before finish");
    assert_eq!(w.finish().unwrap(), path);
    let sub = read_submission(&path);
    let keys: Vec<&str> = sub.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(keys, ["fog", "snow"]);
    for ((key, samples), want) in sub.iter().zip([&fog[..], std::slice::from_ref(&snow)]) {
        assert_eq!(samples.len(), want.len(), "{key}");
        for ((token, maps), want) in samples.iter().zip(want) {
            assert_eq!(maps.len(), 6, "{key}/{token}");
            for (m, x) in maps.iter().zip(want) {
                let bits: Vec<u16> = x.data.iter().map(|&v| f16_bits(v)).collect();
                assert_eq!((m.h, m.w), (x.height, x.width));
                assert!(m.bits == bits, "{key}/{token}: the float16 bits");
            }
        }
    }
    assert_eq!(sub[0].1[2].0, "token2");
    assert_eq!(sub[0].1[0].1[0].bits[0], 0x3c00, "the tie went to even");
    // Dropped unfinished: no file, no temporary left.
    let unfinished = dir.join("unfinished.npz");
    let mut w = SubmissionWriter::create(&unfinished).unwrap();
    w.begin("fog", 1).unwrap();
    drop(w);
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(left, ["pred.npz"], "only the finished file is left");
}

// ---- The command ------------------------------------------------------------------------------

/// The six views of each token as the binary reads them (from `image_root`).
fn views_of(nusc: &NuScenes, token: &str, image_root: &Path) -> Vec<image::RgbImage> {
    Camera::RING
        .iter()
        .map(|c| {
            read_rgb(&image_root.join(&nusc.keyframe(token, c.name()).unwrap().filename)).unwrap()
        })
        .collect()
}

fn fx_of(nusc: &NuScenes, token: &str, cam: Camera) -> f64 {
    let sd = nusc.keyframe(token, cam.name()).unwrap();
    nusc.calib(sd).unwrap().intrinsics.x_axis.x
}

#[test]
fn submit_split_matches_the_predictor_with_the_challenge_settings() {
    let (Some(dev), Some(ckpt)) = (dev(), checkpoint()) else {
        return;
    };
    let dir = tmp("split");
    let root = dir.join("data");
    // No ground truth: a submission needs only images and tables.
    let opts = WriteOptions {
        depth: false,
        ..WriteOptions::default()
    };
    let tokens = write_dataset(&synth(TRAIN_W, TRAIN_H), &root, 3, opts).unwrap();
    let list = dir.join("all.txt");
    std::fs::write(&list, tokens.join("\n")).unwrap();
    let out = dir.join("sub").join("pred.npz");
    let o = submit(&[
        "--weights",
        s(ckpt),
        "--data",
        s(&root),
        "--split",
        s(&list),
        "--out",
        s(&out),
    ]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(o.status.success(), "{stderr}");
    assert!(
        stdout.contains("samples/s") && stdout.contains("18 float16 depth maps of 28x42"),
        "{stdout}"
    );
    let sub = read_submission(&out);
    assert_eq!(sub.len(), 1);
    let (key, samples) = &sub[0];
    assert_eq!(key, "clean");
    let got: Vec<&str> = samples.iter().map(|(t, _)| t.as_str()).collect();
    assert_eq!(got, tokens, "every token, in split order");
    // The challenge entry's settings: NL-means + cv2, flip TTA, depth x fx / 500.
    let pred = Predictor::from_checkpoint(dev, ckpt)
        .unwrap()
        .with_pipeline(Pipeline::dino_sd())
        .with_flip_tta(true);
    let nusc = NuScenes::open(&root, None).unwrap();
    for (token, maps) in samples {
        let want = pred.predict(&views_of(&nusc, token, &root)).unwrap();
        assert_eq!(maps.len(), 6);
        for (v, (m, w)) in maps.iter().zip(want).enumerate() {
            let k = (fx_of(&nusc, token, Camera::RING[v]) / 500.0) as f32;
            let scaled =
                DepthMap::from_vec(w.width, w.height, w.data.iter().map(|z| z * k).collect());
            assert_f16_close(&format!("{token} view {v}"), m, &scaled);
        }
    }
}

/// A RoboDrive root from the synthetic samples: `<rd>/<kind>/samples/CAM_*/...`, each view
/// upsampled to `scale` times its size and corrupted, for the first `n` samples of each kind.
fn write_robodrive(rd: &Path, data: &Path, kinds: &[(Kind, usize)], scale: u32) {
    let nusc = NuScenes::open(data, None).unwrap();
    for &(kind, n) in kinds {
        for (i, token) in nusc.sample_tokens().iter().take(n).enumerate() {
            for (v, c) in Camera::RING.iter().enumerate() {
                let file = &nusc.keyframe(token, c.name()).unwrap().filename;
                let img = read_rgb(&data.join(file)).unwrap();
                let (w, h) = (img.width() * scale, img.height() * scale);
                let img =
                    image::imageops::resize(&img, w, h, image::imageops::FilterType::Lanczos3);
                let img = corrupt(&img, kind, 3, (i * 6 + v) as u64).unwrap();
                let path = rd.join(kind.name()).join(file);
                std::fs::create_dir_all(path.parent().unwrap()).unwrap();
                img.save_with_format(&path, image::ImageFormat::Png)
                    .unwrap();
            }
        }
    }
}

#[test]
fn submit_robodrive_root_writes_one_key_per_corruption_folder() {
    let (Some(dev), Some(ckpt)) = (dev(), checkpoint()) else {
        return;
    };
    let dir = tmp("robodrive");
    let data = dir.join("tables");
    let opts = WriteOptions {
        depth: false,
        ..WriteOptions::default()
    };
    let tokens = write_dataset(&synth(TRAIN_W, TRAIN_H), &data, 2, opts).unwrap();
    let rd = dir.join("robodrive");
    // Views at twice the model input: the maps must come out at the model input size.
    write_robodrive(&rd, &data, &[(Kind::Snow, 1), (Kind::Fog, 2)], 2);
    let out = dir.join("pred.npz");
    let o = submit(&[
        "--weights",
        s(ckpt),
        "--data",
        s(&rd),
        "--tables",
        s(&data),
        "--out",
        s(&out),
        "--no-flip-tta",
        "--denoise",
        "none",
        "--equalize",
        "none",
        "--focal-scale",
        "250",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let sub = read_submission(&out);
    let keys: Vec<&str> = sub.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(keys, ["fog", "snow"], "one key per folder, in name order");
    let nusc = NuScenes::open(&data, None).unwrap();
    let order = nusc.sample_tokens();
    assert_eq!(
        sub[0].1.iter().map(|(t, _)| t).collect::<Vec<_>>(),
        order.iter().collect::<Vec<_>>()
    );
    assert_eq!(sub[1].1.len(), 1, "snow holds only the first sample");
    assert!(tokens.contains(&sub[1].1[0].0));
    // Plain predictions of the model-size inputs (Lanczos from the 84x56 files), x fx 42/84 / 250.
    let pred = Predictor::from_checkpoint(dev, ckpt).unwrap();
    let hw = (TRAIN_H as usize, TRAIN_W as usize);
    for (key, samples) in &sub {
        let root = rd.join(key);
        for (token, maps) in samples {
            let views = views_of(&nusc, token, &root);
            assert_eq!(views[0].dimensions(), (2 * TRAIN_W, 2 * TRAIN_H));
            let region = Region::new(views[0].width(), views[0].height(), hw, Fit::Resize);
            let inputs: Vec<_> = views
                .iter()
                .map(|v| fit::to_model_input(v, region, hw))
                .collect();
            let want = pred.predict(&inputs).unwrap();
            for (v, (m, w)) in maps.iter().zip(want).enumerate() {
                let k = (fx_of(&nusc, token, Camera::RING[v]) * 0.5 / 250.0) as f32;
                let scaled =
                    DepthMap::from_vec(w.width, w.height, w.data.iter().map(|z| z * k).collect());
                assert_f16_close(&format!("{key}/{token} view {v}"), m, &scaled);
            }
        }
    }
}

/// Runs `submit` expecting failure; returns stderr after checking that no file was written.
fn fails(args: &[&str], out: &Path) -> String {
    let o = submit(args);
    let stderr = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(!o.status.success(), "succeeded: {args:?}");
    assert!(!out.exists(), "{} written", out.display());
    let dir = out.parent().unwrap();
    if dir.is_dir() {
        let partial = std::fs::read_dir(dir).unwrap().any(|e| {
            e.unwrap()
                .file_name()
                .to_string_lossy()
                .contains(".partial-")
        });
        assert!(!partial, "a temporary file was left: {stderr}");
    }
    stderr
}

#[test]
fn submit_errors_name_the_file_and_the_fix() {
    let dir = tmp("errors");
    let out = dir.join("pred.npz");
    let missing = dir.join("missing.safetensors");
    let garbage = dir.join("garbage.safetensors");
    std::fs::write(&garbage, b"not a checkpoint").unwrap();
    let e = fails(
        &[
            "--weights",
            s(&missing),
            "--data",
            s(&dir),
            "--out",
            s(&out),
        ],
        &out,
    );
    assert!(
        e.contains(s(&missing)) && e.contains("dino-sd train"),
        "{e}"
    );
    let nowhere = dir.join("no-such-root");
    let e = fails(
        &[
            "--weights",
            s(&garbage),
            "--data",
            s(&nowhere),
            "--out",
            s(&out),
        ],
        &out,
    );
    assert!(
        e.contains(s(&nowhere))
            && e.contains("SurroundDepth-layout root")
            && e.contains("RoboDrive root"),
        "{e}"
    );
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let e = fails(
        &[
            "--weights",
            s(&garbage),
            "--data",
            s(&empty),
            "--out",
            s(&out),
        ],
        &out,
    );
    assert!(
        e.contains(s(&empty)) && e.contains("neither samples/"),
        "{e}"
    );
    // A RoboDrive root whose tables are not there.
    let rd = dir.join("rd");
    std::fs::create_dir_all(rd.join("fog").join("samples").join("CAM_FRONT")).unwrap();
    let e = fails(
        &["--weights", s(&garbage), "--data", s(&rd), "--out", s(&out)],
        &out,
    );
    assert!(
        e.contains("--tables") && e.contains("robodrive-v1.0-test"),
        "{e}"
    );
    let e = fails(
        &[
            "--weights",
            s(&garbage),
            "--data",
            s(&rd),
            "--focal-scale",
            "0",
            "--out",
            s(&out),
        ],
        &out,
    );
    assert!(
        e.contains("--focal-scale 0") && e.contains("--no-focal-scale"),
        "{e}"
    );
    // A file that is not a checkpoint is refused by name once the data is in order.
    let Some(_) = dev() else { return };
    let data = dir.join("data");
    write_dataset(&synth(TRAIN_W, TRAIN_H), &data, 1, WriteOptions::default()).unwrap();
    let e = fails(
        &[
            "--weights",
            s(&garbage),
            "--data",
            s(&data),
            "--out",
            s(&out),
        ],
        &out,
    );
    assert!(e.contains(s(&garbage)), "{e}");
}
