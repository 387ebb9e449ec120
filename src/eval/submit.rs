//! The RoboDrive track-4 submission file `pred.npz`, in the layout the authors' `convert_submit.py`
//! makes of DINO-SD's `corruption_runner_dinosd.py` pickles (facts and sources:
//! tools/NOTES-submit.md):
//!
//! ```text
//! pred.npz                 zip of STORED members (np.savez's layout)
//!   <corruption>.npy       NumPy format 1.0, descr '|O', shape (N,): a pickled object array of
//!     [{sample_token: [D_FRONT, D_FRONT_LEFT, D_BACK_LEFT, D_BACK, D_BACK_RIGHT, D_FRONT_RIGHT]},
//!      ... one one-key dict per sample]
//!     D_*: ndarray '<f2' (H, W): depth in metres at the model input size, times fx / 500
//! ```
//!
//! NumPy reads it with `np.load("pred.npz", allow_pickle=True)["fog"]` (tools/check_submission.py).
//! The pickle is protocol 3 and names `numpy.core.multiarray._reconstruct`, `numpy.ndarray` and
//! `numpy.dtype`, as NumPy 1.x pickles arrays; NumPy 2 resolves the same names. The writer streams:
//! each member's local header is patched with its CRC-32 and size when it ends, and the whole file
//! is written beside its final name and renamed into place, so no sample is held longer than its
//! own six maps and an interrupted run leaves no `pred.npz`.
//!
//! Glossary: N samples of one corruption, V views (6, [`Camera::RING`] order), H x W model input
//! pixels.

use super::protocol::focal_factor;
use crate::data::io::{npy_header, temp_path};
use crate::data::nuscenes::{read_split, robodrive_corruptions, NuScenes};
use crate::data::preprocess::{Denoise, Equalize, Pipeline};
use crate::data::sample::{Camera, DepthMap, SurroundSample};
use crate::error::{Error, Result};
use crate::infer::{fit, Predictor};
use image::RgbImage;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// IEEE 754 binary16 bits of `x`, rounded to nearest with ties to even (NumPy's
/// `astype(np.float16)`): too large a value becomes infinity, too small a signed zero, and a NaN
/// stays a quiet NaN.
pub fn f16_bits(x: f32) -> u16 {
    let b = x.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let exp = ((b >> 23) & 0xff) as i32;
    let man = b & 0x007f_ffff;
    if exp == 0xff {
        let nan = if man != 0 {
            0x0200 | (man >> 13) as u16
        } else {
            0
        };
        return sign | 0x7c00 | nan;
    }
    // The exponent rebiased from 127 to 15.
    let e = exp - 127 + 15;
    if e >= 0x1f {
        return sign | 0x7c00;
    }
    if e >= 1 {
        // Exponent and the top 10 mantissa bits in one integer: a carry out of the mantissa steps
        // the exponent, and from the largest finite value it gives infinity (0x7c00).
        let kept = ((e as u32) << 10) | (man >> 13);
        return sign | round_dropped(kept, man & 0x1fff, 13) as u16;
    }
    if e < -10 {
        // Below half the smallest subnormal (2^-25).
        return sign;
    }
    // Subnormal: value = m 2^(e - 38) = k 2^-24 with k = m >> (14 - e), implicit bit included.
    let m = man | 0x0080_0000;
    let shift = (14 - e) as u32;
    sign | round_dropped(m >> shift, m & ((1 << shift) - 1), shift) as u16
}

/// `kept` after dropping `shift` low bits `rest`: up when `rest` is over half, or exactly half and
/// `kept` is odd.
fn round_dropped(kept: u32, rest: u32, shift: u32) -> u32 {
    let half = 1 << (shift - 1);
    match rest > half || (rest == half && kept & 1 == 1) {
        true => kept + 1,
        false => kept,
    }
}

/// The CRC-32 of zip (reflected polynomial 0xEDB88320), one table entry per byte value.
const CRC_TABLE: [u32; 256] = crc_table();

const fn crc_table() -> [u32; 256] {
    let mut t = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 == 1 {
                0xedb8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

/// The CRC-32 of what `crc` covered followed by `bytes` (`crc32_update(0, b)` = `crc32(b)`).
pub fn crc32_update(crc: u32, bytes: &[u8]) -> u32 {
    let mut c = !crc;
    for &b in bytes {
        c = CRC_TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

pub fn crc32(bytes: &[u8]) -> u32 {
    crc32_update(0, bytes)
}

/// MS-DOS date of 1980-01-01 (time 00:00), what `np.savez` stamps on its members.
const DOS_DATE: u16 = (1 << 5) | 1;
/// Version 2.0 (no ZIP64); made by Unix (3), so the external attributes carry the file mode.
const ZIP_VERSION: u16 = 20;
const MADE_BY_UNIX: u16 = (3 << 8) | ZIP_VERSION;
/// General-purpose flag bit 11: names are UTF-8.
const UTF8_NAMES: u16 = 1 << 11;

/// One member written: where its local header is, its CRC-32 and size.
struct Member {
    name: String,
    offset: u64,
    crc: u32,
    size: u64,
}

/// A zip of STORED members written to a temporary sibling of its path and renamed into place by
/// [`NpzWriter::finish`]; dropped unfinished, it removes the temporary file. No ZIP64: a file past
/// 4 GiB is refused.
pub struct NpzWriter {
    path: PathBuf,
    tmp: PathBuf,
    file: Option<BufWriter<File>>,
    pos: u64,
    members: Vec<Member>,
    open: Option<Member>,
}

impl NpzWriter {
    pub fn create(path: &Path) -> Result<NpzWriter> {
        let tmp = temp_path(path);
        let file = File::create(&tmp).map_err(|e| bad(&tmp, format!("cannot create: {e}")))?;
        Ok(NpzWriter {
            path: path.to_path_buf(),
            tmp,
            file: Some(BufWriter::new(file)),
            pos: 0,
            members: Vec::new(),
            open: None,
        })
    }

    fn io(&self, what: &str, e: std::io::Error) -> Error {
        bad(&self.tmp, format!("cannot {what}: {e}"))
    }

    fn raw(&mut self, bytes: &[u8]) -> Result<()> {
        let file = self.file.as_mut().expect("NpzWriter used after finish");
        file.write_all(bytes)
            .map_err(|e| bad(&self.tmp, format!("cannot write: {e}")))?;
        self.pos += bytes.len() as u64;
        if self.pos > u32::MAX as u64 {
            return Err(bad(&self.path, "the file would pass 4 GiB, which needs ZIP64; write fewer samples or keys into one file"));
        }
        Ok(())
    }

    /// Starts member `name` (its local header, CRC-32 and sizes patched in by `end_member`).
    pub fn begin_member(&mut self, name: &str) -> Result<()> {
        assert!(
            self.open.is_none(),
            "NpzWriter: member {name:?} begun inside another"
        );
        if self.members.len() == u16::MAX as usize {
            return Err(bad(&self.path, "more than 65535 members need ZIP64"));
        }
        let offset = self.pos;
        let mut h = Vec::with_capacity(30 + name.len());
        h.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        for v in [ZIP_VERSION, UTF8_NAMES, 0, 0, DOS_DATE] {
            h.extend_from_slice(&v.to_le_bytes());
        }
        h.extend_from_slice(&[0; 12]); // CRC-32, compressed and uncompressed size
        h.extend_from_slice(&(name.len() as u16).to_le_bytes());
        h.extend_from_slice(&0u16.to_le_bytes());
        h.extend_from_slice(name.as_bytes());
        self.raw(&h)?;
        self.open = Some(Member {
            name: name.to_string(),
            offset,
            crc: 0,
            size: 0,
        });
        Ok(())
    }

    /// Appends to the open member.
    pub fn write(&mut self, bytes: &[u8]) -> Result<()> {
        let m = self
            .open
            .as_mut()
            .expect("NpzWriter::write with no member begun");
        m.crc = crc32_update(m.crc, bytes);
        m.size += bytes.len() as u64;
        self.raw(bytes)
    }

    /// Ends the open member: its CRC-32 and sizes go into its local header.
    pub fn end_member(&mut self) -> Result<()> {
        let m = self
            .open
            .take()
            .expect("NpzWriter::end_member with no member begun");
        let mut patch = m.crc.to_le_bytes().to_vec();
        patch.extend_from_slice(&(m.size as u32).to_le_bytes());
        patch.extend_from_slice(&(m.size as u32).to_le_bytes());
        let end = self.pos;
        let file = self.file.as_mut().expect("NpzWriter used after finish");
        let r = file
            .seek(SeekFrom::Start(m.offset + 14))
            .and_then(|_| file.write_all(&patch))
            .and_then(|_| file.seek(SeekFrom::Start(end)));
        r.map_err(|e| self.io("patch a member header", e))?;
        self.members.push(m);
        Ok(())
    }

    /// Writes the central directory and renames the file into place.
    pub fn finish(mut self) -> Result<PathBuf> {
        assert!(self.open.is_none(), "NpzWriter::finish inside a member");
        let (cd_offset, mut cd) = (self.pos, Vec::new());
        for m in &self.members {
            cd.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
            for v in [MADE_BY_UNIX, ZIP_VERSION, UTF8_NAMES, 0, 0, DOS_DATE] {
                cd.extend_from_slice(&v.to_le_bytes());
            }
            for v in [m.crc, m.size as u32, m.size as u32] {
                cd.extend_from_slice(&v.to_le_bytes());
            }
            for v in [m.name.len() as u16, 0, 0, 0, 0] {
                cd.extend_from_slice(&v.to_le_bytes());
            }
            cd.extend_from_slice(&(0o100644u32 << 16).to_le_bytes());
            cd.extend_from_slice(&(m.offset as u32).to_le_bytes());
            cd.extend_from_slice(m.name.as_bytes());
        }
        let n = self.members.len() as u16;
        let mut eocd = 0x0605_4b50u32.to_le_bytes().to_vec();
        for v in [0, 0, n, n] {
            eocd.extend_from_slice(&v.to_le_bytes());
        }
        eocd.extend_from_slice(&(cd.len() as u32).to_le_bytes());
        eocd.extend_from_slice(&(cd_offset as u32).to_le_bytes());
        eocd.extend_from_slice(&0u16.to_le_bytes());
        cd.extend_from_slice(&eocd);
        self.raw(&cd)?;
        // Closed before the rename; from here on a failure removes the temporary file itself.
        let file = self.file.take().expect("NpzWriter finished twice");
        let synced = file
            .into_inner()
            .map_err(|e| e.into_error())
            .and_then(|f| f.sync_all());
        let moved = synced.map_err(|e| self.io("flush", e)).and_then(|_| {
            std::fs::rename(&self.tmp, &self.path).map_err(|e| {
                bad(
                    &self.path,
                    format!("cannot move the finished file into place: {e}"),
                )
            })
        });
        if moved.is_err() {
            let _ = std::fs::remove_file(&self.tmp);
        }
        moved.map(|_| self.path.clone())
    }
}

impl Drop for NpzWriter {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

fn bad(path: &Path, message: impl std::fmt::Display) -> Error {
    Error::BadFile {
        path: path.display().to_string(),
        message: message.to_string(),
    }
}

/// Pickle protocol 3 opcodes (CPython `Lib/pickletools.py`).
mod op {
    pub const PROTO: u8 = 0x80;
    pub const STOP: u8 = b'.';
    pub const GLOBAL: u8 = b'c';
    pub const REDUCE: u8 = b'R';
    pub const BUILD: u8 = b'b';
    pub const MARK: u8 = b'(';
    pub const TUPLE: u8 = b't';
    pub const TUPLE1: u8 = 0x85;
    pub const TUPLE2: u8 = 0x86;
    pub const TUPLE3: u8 = 0x87;
    pub const NONE: u8 = b'N';
    pub const NEWTRUE: u8 = 0x88;
    pub const NEWFALSE: u8 = 0x89;
    pub const BININT: u8 = b'J';
    pub const BININT1: u8 = b'K';
    pub const BINUNICODE: u8 = b'X';
    pub const SHORT_BINBYTES: u8 = b'C';
    pub const BINBYTES: u8 = b'B';
    pub const EMPTY_LIST: u8 = b']';
    pub const APPEND: u8 = b'a';
    pub const APPENDS: u8 = b'e';
    pub const EMPTY_DICT: u8 = b'}';
    pub const SETITEM: u8 = b's';
}

/// A pickle being written: the objects NumPy's array pickling uses.
struct Pickle(Vec<u8>);

impl Pickle {
    fn ops(&mut self, codes: &[u8]) -> &mut Self {
        self.0.extend_from_slice(codes);
        self
    }

    fn global(&mut self, module: &str, name: &str) -> &mut Self {
        self.ops(&[op::GLOBAL])
            .ops(format!("{module}\n{name}\n").as_bytes())
    }

    fn int(&mut self, v: i32) -> &mut Self {
        match u8::try_from(v) {
            Ok(b) => self.ops(&[op::BININT1, b]),
            Err(_) => self.ops(&[op::BININT]).ops(&v.to_le_bytes()),
        }
    }

    fn str(&mut self, s: &str) -> &mut Self {
        self.ops(&[op::BINUNICODE])
            .ops(&(s.len() as u32).to_le_bytes())
            .ops(s.as_bytes())
    }

    fn bytes(&mut self, b: &[u8]) -> &mut Self {
        match u8::try_from(b.len()) {
            Ok(n) => self.ops(&[op::SHORT_BINBYTES, n]),
            Err(_) => self
                .ops(&[op::BINBYTES])
                .ops(&(b.len() as u32).to_le_bytes()),
        };
        self.ops(b)
    }

    /// `_reconstruct(ndarray, (0,), b'b')`: the empty array that BUILD fills (`ndarray.__reduce__`).
    fn empty_ndarray(&mut self) -> &mut Self {
        self.global("numpy.core.multiarray", "_reconstruct");
        self.global("numpy", "ndarray").int(0).ops(&[op::TUPLE1]);
        self.bytes(b"b").ops(&[op::TUPLE3, op::REDUCE])
    }

    /// `dtype(name, False, True)` with the state `(3, order, None, None, None, -1, -1, flags)` of
    /// `dtype.__reduce__` (flags 0 for '<f2', 63 for object).
    fn dtype(&mut self, name: &str, order: &str, flags: i32) -> &mut Self {
        self.global("numpy", "dtype").str(name);
        self.ops(&[op::NEWFALSE, op::NEWTRUE, op::TUPLE3, op::REDUCE, op::MARK]);
        self.int(3).str(order).ops(&[op::NONE; 3]);
        self.int(-1).int(-1).int(flags).ops(&[op::TUPLE, op::BUILD])
    }

    /// A C-order '<f2' array of shape (h, w): state `(1, (h, w), dtype, False, raw bytes)`.
    fn f16_array(&mut self, h: usize, w: usize, data: &[u8]) -> &mut Self {
        self.empty_ndarray().ops(&[op::MARK]).int(1);
        self.int(h as i32).int(w as i32).ops(&[op::TUPLE2]);
        self.dtype("f2", "<", 0).ops(&[op::NEWFALSE]).bytes(data);
        self.ops(&[op::TUPLE, op::BUILD])
    }
}

/// The opening of an object array of `n` items, up to its (still empty) item list.
fn object_array_head(n: usize) -> Vec<u8> {
    let mut p = Pickle(Vec::new());
    p.ops(&[op::PROTO, 3]).empty_ndarray();
    p.ops(&[op::MARK]).int(1).int(n as i32).ops(&[op::TUPLE1]);
    p.dtype("O8", "|", 63).ops(&[op::NEWFALSE, op::EMPTY_LIST]);
    p.0
}

/// One item `{token: [six '<f2' maps]}` appended to the list.
fn sample_item(token: &str, maps: &[DepthMap]) -> Vec<u8> {
    let bytes = maps.iter().map(|m| 2 * m.data.len()).sum::<usize>();
    let mut p = Pickle(Vec::with_capacity(bytes + 1024));
    p.ops(&[op::EMPTY_DICT]).str(token);
    p.ops(&[op::EMPTY_LIST, op::MARK]);
    let mut raw = Vec::new();
    for m in maps {
        raw.clear();
        raw.extend(m.data.iter().flat_map(|&x| f16_bits(x).to_le_bytes()));
        p.f16_array(m.height, m.width, &raw);
    }
    p.ops(&[op::APPENDS, op::SETITEM, op::APPEND]);
    p.0
}

/// The close of the item list, the array's state tuple and the pickle.
const OBJECT_ARRAY_TAIL: [u8; 3] = [op::TUPLE, op::BUILD, op::STOP];

/// The member being written: its key, samples declared and samples written.
struct OpenKey {
    key: String,
    samples: usize,
    written: usize,
}

/// `pred.npz` being written, one key (corruption) at a time.
pub struct SubmissionWriter {
    npz: NpzWriter,
    keys: Vec<String>,
    open: Option<OpenKey>,
}

impl SubmissionWriter {
    pub fn create(path: &Path) -> Result<SubmissionWriter> {
        Ok(SubmissionWriter {
            npz: NpzWriter::create(path)?,
            keys: Vec::new(),
            open: None,
        })
    }

    /// Starts member `<key>.npy`, which will hold `samples` samples.
    pub fn begin(&mut self, key: &str, samples: usize) -> Result<()> {
        assert!(
            !key.is_empty() && !key.contains(['/', '\\']) && !self.keys.iter().any(|k| k == key),
            "SubmissionWriter: key {key:?} is empty, a path or already written"
        );
        assert!(
            self.open.is_none(),
            "SubmissionWriter: {key:?} begun inside another key"
        );
        assert!(
            i32::try_from(samples).is_ok(),
            "SubmissionWriter: fewer than 2^31 samples a key"
        );
        self.npz.begin_member(&format!("{key}.npy"))?;
        self.npz.write(&npy_header("|O", &[samples]))?;
        self.npz.write(&object_array_head(samples))?;
        self.keys.push(key.to_string());
        self.open = Some(OpenKey {
            key: key.to_string(),
            samples,
            written: 0,
        });
        Ok(())
    }

    /// Appends one sample's six depth maps ([`Camera::RING`] order, in the values to submit) as
    /// float16.
    pub fn push(&mut self, token: &str, maps: &[DepthMap]) -> Result<()> {
        assert_eq!(maps.len(), Camera::RING.len(), "sample {token}: six maps");
        let open = self
            .open
            .as_mut()
            .expect("SubmissionWriter::push before begin");
        assert!(
            open.written < open.samples,
            "key {:?}: more than the {} samples declared",
            open.key,
            open.samples
        );
        open.written += 1;
        self.npz.write(&sample_item(token, maps))
    }

    /// Ends the current key; every declared sample must have been pushed.
    pub fn end(&mut self) -> Result<()> {
        let open = self
            .open
            .take()
            .expect("SubmissionWriter::end before begin");
        assert_eq!(
            open.written, open.samples,
            "key {:?}: samples pushed against declared",
            open.key
        );
        self.npz.write(&OBJECT_ARRAY_TAIL)?;
        self.npz.end_member()
    }

    /// Finishes the file under its final name.
    pub fn finish(self) -> Result<PathBuf> {
        assert!(self.open.is_none(), "SubmissionWriter::finish inside a key");
        self.npz.finish()
    }
}

/// The challenge entry's test-time settings unless changed: NL-means + cv2 equalisation
/// ([`Pipeline::dino_sd`]) and focal scaling by fx / 500. (Flip TTA is the [`Predictor`]'s.)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SubmitOptions {
    pub pipeline: Pipeline,
    /// Multiply depth by fx / F, fx at the model input (`focal=True, focal_scale=500`).
    pub focal_scale: Option<f32>,
}

impl Default for SubmitOptions {
    fn default() -> Self {
        SubmitOptions {
            pipeline: Pipeline::dino_sd(),
            focal_scale: Some(500.0),
        }
    }
}

/// One sample's six maps as the challenge takes them: the test-time pipeline on the stored images
/// (the authors' loader runs it before the resize), Lanczos to the model input, `pred` (flip TTA as
/// it is set), depth at the model input size (not resized back), times fx / F. `pred` must have its
/// own pipeline off: the pipeline is `opts`'s.
pub fn predict_sample(
    pred: &Predictor,
    sample: &SurroundSample,
    opts: &SubmitOptions,
) -> Result<Vec<DepthMap>> {
    assert!(
        pred.pipeline
            == Pipeline {
                denoise: Denoise::None,
                equalize: Equalize::None,
            },
        "predict_sample: the predictor's own pipeline must be off; pass it in SubmitOptions"
    );
    let first = &sample.views[0].image;
    let ((mh, mw), region) = pred.plan(first.width(), first.height())?;
    let inputs: Vec<RgbImage> = sample
        .views
        .iter()
        .map(|v| fit::to_model_input(&opts.pipeline.apply(&v.image), region, (mh, mw)))
        .collect();
    let mut maps = pred.predict(&inputs)?;
    if let Some(fs) = opts.focal_scale {
        for (m, v) in maps.iter_mut().zip(&sample.views) {
            let k = focal_factor(v.intrinsics.x_axis.x, region.width, mw, fs);
            m.data.iter_mut().for_each(|z| *z *= k);
        }
    }
    Ok(maps)
}

/// One member of the file: its key, the root its images are read from, and its samples.
#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    pub key: String,
    pub image_root: PathBuf,
    pub tokens: Vec<String>,
}

/// The parts of a RoboDrive root, one per corruption folder (`<root>/<name>/samples/`), in name
/// order. `lists`: a folder of `<name>.txt` token lists (the authors'
/// `datasets/robodrive-phase2/`), or one list file for every folder; without it, every sample of
/// `nusc` whose six key-frame images the folder holds.
pub fn robodrive_parts(root: &Path, nusc: &NuScenes, lists: Option<&Path>) -> Result<Vec<Part>> {
    let names = robodrive_corruptions(root)?;
    if names.is_empty() {
        return Err(bad(
            root,
            "no corruption folders (<name>/samples/CAM_*/) here; pass --data a RoboDrive root",
        ));
    }
    let mut parts = Vec::with_capacity(names.len());
    for key in names {
        let image_root = root.join(&key);
        let tokens = match lists {
            Some(l) if l.is_dir() => listed(nusc, &l.join(format!("{key}.txt")))?,
            Some(l) => listed(nusc, l)?,
            None => present(nusc, &image_root)?,
        };
        parts.push(Part {
            key,
            image_root,
            tokens,
        });
    }
    Ok(parts)
}

/// The tokens of a list file, each checked against the tables.
fn listed(nusc: &NuScenes, list: &Path) -> Result<Vec<String>> {
    if !list.is_file() {
        return Err(bad(list, "no such token list; the folder of lists needs one <corruption>.txt per corruption folder"));
    }
    let tokens = read_split(list)?;
    if tokens.is_empty() {
        return Err(bad(list, "the token list is empty"));
    }
    match tokens.iter().find(|t| !nusc.has_sample(t)) {
        Some(t) => Err(bad(
            list,
            format!(
                "sample {t:?} is not in the tables {}; pass --tables the metadata of these images",
                nusc.root.join(&nusc.version).display()
            ),
        )),
        None => Ok(tokens),
    }
}

/// The samples of `nusc` (timestamp order) whose six key-frame images are under `image_root`; a
/// sample with only some of them is an error naming the first missing file.
fn present(nusc: &NuScenes, image_root: &Path) -> Result<Vec<String>> {
    let mut tokens = Vec::new();
    for token in nusc.sample_tokens() {
        let files: Vec<PathBuf> = Camera::RING
            .iter()
            .filter_map(|c| nusc.keyframe(&token, c.name()).ok())
            .map(|sd| image_root.join(&sd.filename))
            .collect();
        let found = files.iter().filter(|f| f.is_file()).count();
        match (found, files.len()) {
            (0, _) => continue,
            (6, 6) => tokens.push(token),
            _ => {
                let missing = files.iter().find(|f| !f.is_file());
                let what = missing.map_or("a camera record".into(), |f| f.display().to_string());
                return Err(bad(
                    image_root,
                    format!("sample {token} has {found} of its 6 images here; {what} is missing"),
                ));
            }
        }
    }
    if tokens.is_empty() {
        return Err(bad(
            image_root,
            format!(
                "holds none of the images of the samples in {}; pass --tables the metadata of these \
                 images (robodrive-v1.0-test for the challenge data)",
                nusc.root.join(&nusc.version).display()
            ),
        ));
    }
    Ok(tokens)
}
