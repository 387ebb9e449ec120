//! The PyTorch reader against hand-built pickles and zips: every dtype and view, plain values,
//! hostile structure, truncations.

use super::*;
use std::io::Write;

/// A pickle under construction: one method per opcode family, chained.
struct P(Vec<u8>);

impl P {
    fn new() -> P {
        P(vec![op::PROTO, 2])
    }
    fn op(mut self, code: u8) -> P {
        self.0.push(code);
        self
    }
    fn raw(mut self, b: &[u8]) -> P {
        self.0.extend_from_slice(b);
        self
    }
    fn int(self, v: i64) -> P {
        match v {
            0..=255 => self.op(op::BININT1).raw(&[v as u8]),
            256..=65535 => self.op(op::BININT2).raw(&(v as u16).to_le_bytes()),
            _ if v as i32 as i64 == v => self.op(op::BININT).raw(&(v as i32).to_le_bytes()),
            _ => self.op(op::LONG1).raw(&[8]).raw(&v.to_le_bytes()),
        }
    }
    fn float(self, v: f64) -> P {
        self.op(op::BINFLOAT).raw(&v.to_be_bytes())
    }
    fn str(self, s: &str) -> P {
        self.op(op::BINUNICODE)
            .raw(&(s.len() as u32).to_le_bytes())
            .raw(s.as_bytes())
    }
    fn global(self, module: &str, name: &str) -> P {
        self.op(op::GLOBAL)
            .raw(format!("{module}\n{name}\n").as_bytes())
    }
    fn ints(self, v: &[i64]) -> P {
        v.iter()
            .fold(self.op(op::MARK), |p, &x| p.int(x))
            .op(op::TUPLE)
    }
    /// `_rebuild_tensor_v2(('storage', torch.<class>, key, 'cpu', numel), offset, shape,
    /// stride, False, OrderedDict())`, as torch.save writes it.
    fn tensor(
        self,
        class: &str,
        key: &str,
        numel: i64,
        offset: i64,
        shape: &[i64],
        stride: &[i64],
    ) -> P {
        self.global("torch._utils", "_rebuild_tensor_v2")
            .op(op::MARK)
            .op(op::MARK)
            .str("storage")
            .global("torch", class)
            .str(key)
            .str("cpu")
            .int(numel)
            .op(op::TUPLE)
            .op(op::BINPERSID)
            .int(offset)
            .ints(shape)
            .ints(stride)
            .op(op::NEWFALSE)
            .global("collections", "OrderedDict")
            .op(op::EMPTY_TUPLE)
            .op(op::REDUCE)
            .op(op::TUPLE)
            .op(op::REDUCE)
    }
    fn stop(self) -> Vec<u8> {
        self.op(op::STOP).0
    }
}

/// A torch-style zip: `archive/data.pkl`, `archive/byteorder`, `archive/data/<key>`.
fn pth(pickle: &[u8], storages: &[(&str, Vec<u8>)]) -> Vec<u8> {
    let mut z = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let o =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let mut put = |name: &str, b: &[u8]| {
        z.start_file(name, o).unwrap();
        z.write_all(b).unwrap();
    };
    put("archive/data.pkl", pickle);
    put("archive/byteorder", b"little");
    for (k, b) in storages {
        put(&format!("archive/data/{k}"), b);
    }
    z.finish().unwrap().into_inner()
}

fn path() -> &'static Path {
    Path::new("test.pth")
}

fn read_pickle(pickle: &[u8], storages: &[(&str, Vec<u8>)]) -> Result<Value> {
    read_bytes(path(), &pth(pickle, storages))
}

#[track_caller]
fn refused(r: Result<Value>, words: &[&str]) -> String {
    let e = match r {
        Ok(v) => panic!("accepted: {v:?}"),
        Err(e) => e.to_string(),
    };
    assert!(e.starts_with("test.pth: "), "{e}");
    for w in words {
        assert!(e.contains(w), "the message lacks {w:?}: {e}");
    }
    e
}

fn f32s(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn tensor(v: &Value) -> &TorchTensor {
    match v {
        Value::Tensor(t) => t,
        other => panic!("not a tensor: {other:?}"),
    }
}

/// An OrderedDict of a transposed view and a view at an offset of one shared storage, with
/// the `_metadata` BUILD of a state dict.
fn two_views() -> Vec<u8> {
    P::new()
        .global("collections", "OrderedDict")
        .op(op::EMPTY_TUPLE)
        .op(op::REDUCE)
        .op(op::BINPUT)
        .raw(&[0])
        .op(op::MARK)
        .str("t")
        .tensor("FloatStorage", "0", 12, 0, &[4, 3], &[1, 4])
        .str("v")
        .tensor("FloatStorage", "0", 12, 5, &[2, 3], &[3, 1])
        .op(op::SETITEMS)
        .op(op::EMPTY_DICT)
        .str("_metadata")
        .global("collections", "OrderedDict")
        .op(op::EMPTY_TUPLE)
        .op(op::REDUCE)
        .op(op::SETITEM)
        .op(op::BUILD)
        .stop()
}

fn storage12() -> Vec<(&'static str, Vec<u8>)> {
    vec![("0", f32s(&(0..12).map(|i| i as f32).collect::<Vec<_>>()))]
}

#[test]
fn strided_views_of_a_shared_storage_gather_row_major() {
    let v = read_pickle(&two_views(), &storage12()).unwrap();
    let Value::Dict(items) = &v else {
        panic!("{v:?}")
    };
    assert_eq!(items.len(), 2);
    let t = tensor(v.get("t").unwrap());
    assert_eq!((t.dtype, t.shape.clone()), (TorchDtype::F32, vec![4, 3]));
    // The transpose of the (3, 4) matrix 0..12: t[i][j] = 4 j + i.
    let want: Vec<f32> = (0..4)
        .flat_map(|i| (0..3).map(move |j| (4 * j + i) as f32))
        .collect();
    assert_eq!(t.to_f32().unwrap(), want);
    assert_eq!(t.as_f32(), Some(&want[..]));
    assert_eq!((t.to_i64(), t.as_i64()), (None, None));
    let u = tensor(v.get("v").unwrap());
    assert_eq!(u.to_f32().unwrap(), vec![5.0, 6.0, 7.0, 8.0, 9.0, 10.0]);
}

#[test]
fn every_dtype_reads() {
    let cases: Vec<(&str, Vec<u8>, TorchDtype)> = vec![
        (
            "HalfStorage",
            [0x3c00u16, 0xc000, 0x0001]
                .iter()
                .flat_map(|h| h.to_le_bytes())
                .collect(),
            TorchDtype::F16,
        ),
        (
            "BFloat16Storage",
            [0x3f80u16, 0xc040, 0x0000]
                .iter()
                .flat_map(|h| h.to_le_bytes())
                .collect(),
            TorchDtype::BF16,
        ),
        (
            "DoubleStorage",
            [1.0f64, -3.0, 0.1]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect(),
            TorchDtype::F64,
        ),
        (
            "LongStorage",
            [i64::MIN, -1, 1 << 62]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect(),
            TorchDtype::I64,
        ),
        (
            "IntStorage",
            [i32::MIN, -1, 7]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect(),
            TorchDtype::I32,
        ),
        (
            "ShortStorage",
            [i16::MIN, -1, 7]
                .iter()
                .flat_map(|x| x.to_le_bytes())
                .collect(),
            TorchDtype::I16,
        ),
        ("CharStorage", vec![0x80, 0xff, 7], TorchDtype::I8),
        ("ByteStorage", vec![0x80, 0xff, 7], TorchDtype::U8),
        ("BoolStorage", vec![1, 0, 1], TorchDtype::Bool),
    ];
    for (class, bytes, dtype) in cases {
        let p = P::new().tensor(class, "k", 3, 0, &[3], &[1]).stop();
        let v = read_pickle(&p, &[("k", bytes)]).unwrap();
        let t = tensor(&v);
        assert_eq!((t.dtype, t.shape.as_slice()), (dtype, &[3][..]));
        assert_eq!(t.to_f32().is_some(), dtype.is_float());
        match dtype {
            TorchDtype::F16 => assert_eq!(t.to_f32().unwrap(), [1.0, -2.0, 5.960_464_5e-8]),
            TorchDtype::BF16 => assert_eq!(t.to_f32().unwrap(), [1.0, -3.0, 0.0]),
            TorchDtype::F64 => assert_eq!(t.to_f32().unwrap(), [1.0, -3.0, 0.1f64 as f32]),
            TorchDtype::I64 => assert_eq!(t.to_i64().unwrap(), [i64::MIN, -1, 1 << 62]),
            TorchDtype::I32 => assert_eq!(t.to_i64().unwrap(), [i32::MIN as i64, -1, 7]),
            TorchDtype::I16 => assert_eq!(t.to_i64().unwrap(), [i16::MIN as i64, -1, 7]),
            TorchDtype::I8 => assert_eq!(t.to_i64().unwrap(), [-128, -1, 7]),
            TorchDtype::U8 => assert_eq!(t.to_i64().unwrap(), [128, 255, 7]),
            TorchDtype::Bool => assert_eq!(t.to_i64().unwrap(), [1, 0, 1]),
            TorchDtype::F32 => unreachable!(),
        }
    }
}

#[test]
fn big_endian_archives_are_byte_swapped() {
    let mut z = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let o =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    z.start_file("be/data.pkl", o).unwrap();
    z.write_all(
        &P::new()
            .tensor("FloatStorage", "0", 2, 0, &[2], &[1])
            .stop(),
    )
    .unwrap();
    z.start_file("be/byteorder", o).unwrap();
    z.write_all(b"big").unwrap();
    z.start_file("be/data/0", o).unwrap();
    z.write_all(
        &[1.5f32, -2.0]
            .iter()
            .flat_map(|x| x.to_be_bytes())
            .collect::<Vec<_>>(),
    )
    .unwrap();
    let bytes = z.finish().unwrap().into_inner();
    let v = read_bytes(path(), &bytes).unwrap();
    assert_eq!(tensor(&v).to_f32().unwrap(), [1.5, -2.0]);
}

#[test]
fn plain_values_and_int_keyed_dicts_read() {
    // {"state": {0: {"step": 3, "lr": 0.5}, 1: {}}, "groups": [(0.9, 0.999), True, None, "s",
    //  b"\x00\xff", 2**40, -7]}: what an optimizer state dict holds.
    let p = P::new()
        .op(op::EMPTY_DICT)
        .str("state")
        .op(op::EMPTY_DICT)
        .int(0)
        .op(op::EMPTY_DICT)
        .op(op::MARK)
        .str("step")
        .int(3)
        .str("lr")
        .float(0.5)
        .op(op::SETITEMS)
        .op(op::SETITEM)
        .int(1)
        .op(op::EMPTY_DICT)
        .op(op::SETITEM)
        .op(op::SETITEM)
        .str("groups")
        .op(op::EMPTY_LIST)
        .op(op::BINPUT)
        .raw(&[3])
        .op(op::MARK)
        .float(0.9)
        .float(0.999)
        .op(op::TUPLE2)
        .op(op::NEWTRUE)
        .op(op::NONE)
        .op(op::SHORT_BINUNICODE)
        .raw(&[1, b's'])
        .global("_codecs", "encode")
        .str("\u{0}\u{ff}")
        .str("latin1")
        .op(op::TUPLE2)
        .op(op::REDUCE)
        .int(1 << 40)
        .int(-7)
        .op(op::APPENDS)
        .op(op::SETITEM)
        .stop();
    let v = read_pickle(&p, &[]).unwrap();
    let step = Value::Dict(vec![
        (Value::Str("step".into()), Value::Int(3)),
        (Value::Str("lr".into()), Value::Float(0.5)),
    ]);
    let want = Value::Dict(vec![
        (
            Value::Str("state".into()),
            Value::Dict(vec![
                (Value::Int(0), step),
                (Value::Int(1), Value::Dict(vec![])),
            ]),
        ),
        (
            Value::Str("groups".into()),
            Value::List(vec![
                Value::Tuple(vec![Value::Float(0.9), Value::Float(0.999)]),
                Value::Bool(true),
                Value::None,
                Value::Str("s".into()),
                Value::Bytes(vec![0, 0xff]),
                Value::Int(1 << 40),
                Value::Int(-7),
            ]),
        ),
    ]);
    assert_eq!(v, want);
    for (p, want) in [
        (P::new().int(5).stop(), Value::Int(5)),
        (P::new().float(-2.5).stop(), Value::Float(-2.5)),
        (P::new().op(op::NEWFALSE).stop(), Value::Bool(false)),
        (P::new().str("héllo").stop(), Value::Str("héllo".into())),
        (
            P::new()
                .op(op::LONG1)
                .raw(&[9, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f, 0])
                .stop(),
            Value::Int(i64::MAX),
        ),
        (
            P::new().global("torch", "float16").stop(),
            Value::Str("torch.float16".into()),
        ),
    ] {
        assert_eq!(read_pickle(&p, &[]).unwrap(), want);
    }
}

#[test]
fn a_key_given_twice_keeps_its_place_and_takes_the_last_value() {
    let p = P::new()
        .op(op::EMPTY_DICT)
        .op(op::MARK)
        .int(1)
        .str("a")
        .int(2)
        .str("b")
        .op(op::NEWTRUE)
        .str("c")
        .op(op::SETITEMS)
        .stop();
    let want = Value::Dict(vec![
        (Value::Int(1), Value::Str("c".into())),
        (Value::Int(2), Value::Str("b".into())),
    ]);
    assert_eq!(read_pickle(&p, &[]).unwrap(), want);
}

#[test]
fn disallowed_globals_are_named() {
    for (module, name) in [
        ("os", "system"),
        ("builtins", "eval"),
        ("__builtin__", "eval"),
        ("torch.nn.modules.linear", "Linear"),
        ("posix", "system"),
    ] {
        let p = P::new()
            .global(module, name)
            .str("echo hi")
            .op(op::TUPLE1)
            .op(op::REDUCE)
            .stop();
        let shown = if module == "__builtin__" {
            "builtins"
        } else {
            module
        };
        refused(
            read_pickle(&p, &[]),
            &[
                &format!("global \"{shown}.{name}\" is not allowed"),
                "weights_only=True",
            ],
        );
        // The same through STACK_GLOBAL (protocol 4).
        let p = P::new().str(module).str(name).op(op::STACK_GLOBAL).stop();
        refused(read_pickle(&p, &[]), &["is not allowed"]);
    }
    let p = P::new().global("torch", "ComplexFloatStorage").stop();
    refused(
        read_pickle(&p, &[]),
        &["torch.ComplexFloatStorage", "t.float()"],
    );
    // A tensor must be called into existence; an allowed class set up by BUILD is refused.
    let p = P::new()
        .global("torch", "Size")
        .op(op::EMPTY_TUPLE)
        .op(op::REDUCE)
        .op(op::EMPTY_DICT)
        .op(op::BUILD)
        .stop();
    refused(read_pickle(&p, &[]), &["sets the state of a tuple"]);
    let p = P::new().global("torch._utils", "_rebuild_tensor_v2").stop();
    refused(read_pickle(&p, &[]), &["uncalled"]);
}

#[test]
fn hostile_structure_is_refused() {
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (
            P::new()
                .op(op::LONG_BINGET)
                .raw(&u32::MAX.to_le_bytes())
                .stop(),
            "memo entry 4294967295 was never set",
        ),
        (
            P::new().op(op::BINGET).raw(&[3]).stop(),
            "memo entry 3 was never set",
        ),
        (
            P::new()
                .op(op::LONG4)
                .raw(&0x7fff_ffffu32.to_le_bytes())
                .stop(),
            "needs 2147483647 more bytes",
        ),
        (
            P::new().op(op::LONG4).raw(&u32::MAX.to_le_bytes()).stop(),
            "negative byte count",
        ),
        (
            P::new()
                .op(op::LONG1)
                .raw(&[9, 0, 0, 0, 0, 0, 0, 0, 0x80, 0])
                .stop(),
            "does not fit in 64 bits",
        ),
        (
            P::new()
                .op(op::BINBYTES8)
                .raw(&(1u64 << 40).to_le_bytes())
                .stop(),
            "needs 1099511627776 more bytes",
        ),
        (
            P::new()
                .op(op::BINUNICODE8)
                .raw(&u64::MAX.to_le_bytes())
                .stop(),
            "more bytes",
        ),
        (P::new().op(op::APPEND).stop(), "empty stack"),
        (P::new().op(op::MARK).op(op::SETITEM).stop(), "empty stack"),
        (
            P::new()
                .op(op::EMPTY_LIST)
                .op(op::EMPTY_LIST)
                .op(op::SETITEM)
                .stop(),
            "empty stack",
        ),
        (
            P::new()
                .op(op::EMPTY_DICT)
                .op(op::EMPTY_LIST)
                .int(1)
                .op(op::SETITEM)
                .stop(),
            "unhashable",
        ),
        (
            P::new().int(0).int(1).int(2).op(op::SETITEM).stop(),
            "sets an item on an int",
        ),
        (P::new().op(op::TUPLE).stop(), "no MARK"),
        (P::new().op(0x97).stop(), "0x97"),
        (P::new().op(op::PROTO).raw(&[6]).stop(), "protocol 6"),
        (
            P::new()
                .global("collections", "OrderedDict")
                .int(3)
                .op(op::REDUCE)
                .stop(),
            "not a tuple",
        ),
        (
            P::new()
                .op(op::EMPTY_LIST)
                .op(op::BINPUT)
                .raw(&[0])
                .op(op::BINGET)
                .raw(&[0])
                .op(op::APPEND)
                .stop(),
            "holds itself",
        ),
        (
            P::new().int(1).op(op::EMPTY_DICT).op(op::BUILD).stop(),
            "sets the state of an int",
        ),
    ];
    for (p, words) in cases {
        refused(read_pickle(&p, &[]), &[words]);
    }
    // NEWOBJ makes allowed classes only: an empty set reads, a module is refused.
    let set = P::new()
        .global("builtins", "set")
        .op(op::EMPTY_TUPLE)
        .op(op::NEWOBJ);
    assert_eq!(read_pickle(&set.stop(), &[]).unwrap(), Value::List(vec![]));
    let p = P::new()
        .global("torch.nn.modules.linear", "Linear")
        .op(op::EMPTY_TUPLE)
        .op(op::NEWOBJ)
        .stop();
    refused(
        read_pickle(&p, &[]),
        &["torch.nn.modules.linear.Linear", "state_dict"],
    );
}

#[test]
fn deep_nesting_is_refused_without_overflowing_the_stack() {
    let mut marks = P::new();
    let mut lists = P::new();
    for _ in 0..100_000 {
        marks = marks.op(op::MARK).op(op::EMPTY_LIST);
        lists = lists.op(op::EMPTY_LIST);
    }
    refused(
        read_pickle(&marks.stop(), &[]),
        &["more than 1000 nested MARKs"],
    );
    for _ in 0..99_999 {
        lists = lists.op(op::APPEND);
    }
    refused(read_pickle(&lists.stop(), &[]), &["deeper than 1000"]);
}

#[test]
fn memo_sharing_cannot_blow_up_the_tree_or_the_key_comparisons() {
    // L0 = [], L(k+1) = [Lk, Lk]: 2^60 leaves from 60 levels.
    let mut p = P::new().op(op::EMPTY_LIST).op(op::BINPUT).raw(&[0]);
    for k in 0..60u8 {
        let get = |p: P| p.op(op::BINGET).raw(&[k]).op(op::APPEND);
        p = get(get(p.op(op::EMPTY_LIST))).op(op::BINPUT).raw(&[k + 1]);
    }
    refused(read_pickle(&p.stop(), &[]), &["larger than"]);
    // Two equal but distinct towers of shared tuples as keys of one dict.
    let tower = |p: P| (0..60).fold(p.op(op::EMPTY_TUPLE), |p, _| p.op(op::DUP).op(op::TUPLE2));
    let p = tower(P::new().op(op::EMPTY_DICT)).int(1).op(op::SETITEM);
    let p = tower(p).int(2).op(op::SETITEM).stop();
    let t = std::time::Instant::now();
    refused(read_pickle(&p, &[]), &["too costly"]);
    assert!(t.elapsed().as_secs() < 5);
}

#[test]
fn storages_shorter_than_their_tensors_are_refused() {
    let p = P::new()
        .tensor("FloatStorage", "0", 12, 2, &[3, 4], &[4, 1])
        .stop();
    refused(
        read_pickle(&p, &storage12()),
        &[
            "shape [3, 4]",
            "storage \"0\"",
            "needs 14 float32 elements",
            "holds 12",
        ],
    );
    let p = P::new()
        .tensor("FloatStorage", "0", 13, 0, &[13], &[1])
        .stop();
    refused(
        read_pickle(&p, &storage12()),
        &["declares 13 float32 elements", "holds 48 bytes"],
    );
    let p = P::new()
        .tensor("FloatStorage", "9", 1, 0, &[1], &[1])
        .stop();
    refused(read_pickle(&p, &storage12()), &["no entry archive/data/9"]);
    let p = P::new()
        .tensor("FloatStorage", "0", 12, 0, &[1 << 40, 1 << 40], &[0, 0])
        .stop();
    refused(read_pickle(&p, &storage12()), &["overflows"]);
    let p = P::new()
        .tensor("FloatStorage", "0", 12, 0, &[1 << 20, 1 << 10], &[0, 0])
        .stop();
    refused(read_pickle(&p, &storage12()), &["more than 4 times"]);
    let p = P::new()
        .tensor("FloatStorage", "0", 12, 0, &[4], &[i64::MAX])
        .stop();
    refused(read_pickle(&p, &storage12()), &["needs more than 2^64"]);
    let p = P::new()
        .tensor("FloatStorage", "0", 12, 0, &[-1], &[1])
        .stop();
    refused(read_pickle(&p, &storage12()), &["negative"]);
    let p = P::new()
        .tensor("FloatStorage", "0", 12, -1, &[1], &[1])
        .stop();
    refused(read_pickle(&p, &storage12()), &["offset"]);
    // Size 1 with any stride, and an empty tensor, need nothing beyond the storage.
    let p = P::new()
        .tensor("FloatStorage", "0", 12, 11, &[1, 1], &[1 << 50, 7])
        .stop();
    assert_eq!(
        tensor(&read_pickle(&p, &storage12()).unwrap())
            .to_f32()
            .unwrap(),
        [11.0]
    );
    let p = P::new()
        .tensor("FloatStorage", "0", 12, 99, &[0, 3], &[3, 1])
        .stop();
    assert_eq!(tensor(&read_pickle(&p, &storage12()).unwrap()).numel(), 0);
    // A scalar.
    let p = P::new().tensor("FloatStorage", "0", 12, 3, &[], &[]).stop();
    let v = read_pickle(&p, &storage12()).unwrap();
    assert_eq!(
        (tensor(&v).shape.len(), tensor(&v).to_f32().unwrap()),
        (0, vec![3.0])
    );
}

#[test]
fn every_truncation_is_refused() {
    let full = two_views();
    for len in 0..full.len() {
        refused(
            read_pickle(&full[..len], &storage12()),
            &["archive/data.pkl"],
        );
    }
    let zip = pth(&full, &storage12());
    for len in 0..zip.len() {
        refused(read_bytes(path(), &zip[..len]), &[]);
    }
}

#[test]
fn containers_other_than_torch_zips_are_refused() {
    let mut z = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let o =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    z.start_file("archive/other.txt", o).unwrap();
    z.write_all(b"hi").unwrap();
    let no_pkl = z.finish().unwrap().into_inner();
    refused(
        read_bytes(path(), &no_pkl),
        &["no <archive>/data.pkl", "state_dict"],
    );
    // The legacy format: the magic number, protocol 2.
    let legacy = P::new()
        .op(op::LONG1)
        .raw(&[
            10, 0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19,
        ])
        .stop();
    refused(
        read_bytes(path(), &legacy),
        &["legacy", "torch.save(torch.load(f), f2)", "safetensors"],
    );
    refused(
        read_bytes(path(), b"\x89PNG\r\n"),
        &["not a PyTorch checkpoint", "[89, 50, 4e, 47]"],
    );
    refused(read_bytes(path(), b""), &["not a PyTorch checkpoint"]);
    assert!(is_torch_zip(b"PK\x03\x04rest") && !is_torch_zip(b"PK\x05\x06"));
    // A corrupted storage fails its CRC.
    let mut bad_crc = pth(&two_views(), &storage12());
    let at = bad_crc
        .windows(4)
        .position(|w| w == 7.0f32.to_le_bytes())
        .unwrap();
    bad_crc[at] ^= 1;
    refused(read_bytes(path(), &bad_crc), &["archive/data/0"]);
}
