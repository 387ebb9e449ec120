//! The restricted unpickler: the opcode stream run into an arena of [`Node`]s and the calls of
//! the globals it allows (tensors are rebuilt in `tensors.rs`, the object tree handed back in
//! `tree.rs`).

use super::*;
use std::collections::hash_map::RandomState;
use std::hash::{BuildHasher, Hash};

mod tensors;
mod tree;

/// Runs the pickle `code` of `archive` and returns its object tree.
pub(super) fn run<'z>(code: &'z [u8], archive: &mut Archive<'z>) -> Result<Value> {
    let mut u = Unpickler::new(code, archive);
    let root = u.run()?;
    u.value_tree(root)
}

struct Storage<'z> {
    key: String,
    dtype: TorchDtype,
    bytes: &'z [u8],
}

/// An object of the pickle, in an arena: the stack and memo hold indices, so that a container
/// built after it is memoized (the pickler memoizes it empty, then fills it) is one object.
enum Node<'z> {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Id>),
    Tuple(Vec<Id>),
    Set(Vec<Id>),
    Dict {
        items: Vec<(Id, Id)>,
        /// Key hash -> position of the first item with that hash.
        index: HashMap<u64, usize>,
        ordered: bool,
    },
    Tensor(TorchTensor),
    Storage(Storage<'z>),
    Global(Global),
}

type Id = usize;

impl Node<'_> {
    /// What the node is, with its article, for messages: "an int", "an OrderedDict", ...
    fn kind(&self) -> String {
        let s = match self {
            Node::None => "None",
            Node::Bool(_) => "a bool",
            Node::Int(_) => "an int",
            Node::Float(_) => "a float",
            Node::Str(_) => "a str",
            Node::Bytes(_) => "bytes",
            Node::List(_) => "a list",
            Node::Tuple(_) => "a tuple",
            Node::Set(_) => "a set",
            Node::Dict { ordered: true, .. } => "an OrderedDict",
            Node::Dict { .. } => "a dict",
            Node::Tensor(_) => "a tensor",
            Node::Storage(_) => "a storage",
            Node::Global(g) => return g.name(),
        };
        s.to_string()
    }

    fn dict(ordered: bool) -> Self {
        Node::Dict {
            items: Vec::new(),
            index: HashMap::new(),
            ordered,
        }
    }
}

/// What a node hashes as, Python's way: `1`, `1.0` and `True` are one key.
#[derive(Hash)]
enum HashKey<'a> {
    None,
    Int(i64),
    Float(u64),
    Str(&'a str),
    Bytes(&'a [u8]),
    Tuple(&'a [u64]),
    Global(Global),
    Identity(Id),
}

/// A float that equals an i64, as that i64.
fn integral(f: f64) -> Option<i64> {
    let two_63 = (1u64 << 63) as f64;
    (f.fract() == 0.0 && (-two_63..two_63).contains(&f)).then_some(f as i64)
}

/// Whether two hashable nodes are equal as dict keys. `work` counts the nodes compared across the
/// whole read: tuples that share subtuples through the memo would otherwise cost exponential time.
fn key_eq(
    nodes: &[Slot],
    a: Id,
    b: Id,
    depth: usize,
    work: &mut usize,
) -> std::result::Result<bool, String> {
    if a == b {
        return Ok(true);
    }
    *work = work.saturating_sub(1);
    if *work == 0 || depth > MAX_DEPTH {
        return Err(format!(
            "dict keys too costly to compare (deep or widely shared tuples); {CORRUPT}"
        ));
    }
    let num = |n: &Node| match n {
        Node::Bool(b) => Some((Some(*b as i64), *b as i64 as f64)),
        Node::Int(i) => Some((Some(*i), *i as f64)),
        Node::Float(f) => Some((integral(*f), *f)),
        _ => None,
    };
    let (x, y) = (&nodes[a].node, &nodes[b].node);
    Ok(match (x, y) {
        (Node::None, Node::None) => true,
        (Node::Str(s), Node::Str(t)) => s == t,
        (Node::Bytes(s), Node::Bytes(t)) => s == t,
        (Node::Global(g), Node::Global(h)) => g == h,
        (Node::Tuple(s), Node::Tuple(t)) => {
            if s.len() != t.len() {
                return Ok(false);
            }
            for (&i, &j) in s.iter().zip(t) {
                if !key_eq(nodes, i, j, depth + 1, work)? {
                    return Ok(false);
                }
            }
            true
        }
        _ => match (num(x), num(y)) {
            (Some((Some(i), _)), Some((Some(j), _))) => i == j,
            (Some((None, f)), Some((None, g))) => f == g,
            _ => false,
        },
    })
}

struct Slot<'z> {
    node: Node<'z>,
    /// None when unhashable (lists, dicts, sets and tuples holding them).
    hash: Option<u64>,
}

/// Reads a pickle opcode by opcode into an arena of [`Node`]s.
struct Unpickler<'p, 'z> {
    code: &'z [u8],
    pos: usize,
    /// Where the opcode being run starts, and what it is, for messages.
    at: usize,
    op: Option<u8>,
    nodes: Vec<Slot<'z>>,
    stack: Vec<Id>,
    /// Stack lengths at each open MARK; nothing below the innermost is reachable.
    marks: Vec<usize>,
    memo: HashMap<u32, Id>,
    archive: &'p mut Archive<'z>,
    hasher: RandomState,
    key_work: usize,
    /// Source bytes gathered into tensors so far.
    gathered: u64,
}

impl<'p, 'z> Unpickler<'p, 'z> {
    fn new(code: &'z [u8], archive: &'p mut Archive<'z>) -> Self {
        Unpickler {
            code,
            pos: 0,
            at: 0,
            op: None,
            nodes: Vec::new(),
            stack: Vec::new(),
            marks: Vec::new(),
            memo: HashMap::new(),
            archive,
            hasher: RandomState::new(),
            key_work: 4 * code.len() + 4096,
            gathered: 0,
        }
    }

    fn fail(&self, message: impl std::fmt::Display) -> Error {
        let opcode = self
            .op
            .map_or(String::new(), |c| format!(" (opcode {})", op_name(c)));
        bad(
            self.archive.path,
            format!(
                "{}/data.pkl byte {}{opcode}: {message}",
                self.archive.prefix, self.at
            ),
        )
    }

    // --- Reading the opcode stream ---

    fn take(&mut self, n: u64) -> Result<&'z [u8]> {
        let left = self.code.len() - self.pos;
        let Some(n) = usize::try_from(n).ok().filter(|&n| n <= left) else {
            return Err(self.fail(format!("needs {n} more bytes, {left} are left; {CORRUPT}")));
        };
        let s = &self.code[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.iter_mut()
            .zip(self.take(N as u64)?)
            .for_each(|(d, s)| *d = *s);
        Ok(a)
    }

    fn byte(&mut self) -> Result<u8> {
        Ok(self.fixed::<1>()?[0])
    }

    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.fixed()?))
    }

    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.fixed()?))
    }

    /// A text line without its `\n` (GLOBAL, INT, LONG), as UTF-8.
    fn line(&mut self) -> Result<&'z str> {
        let rest = &self.code[self.pos..];
        let Some(n) = rest.iter().position(|&b| b == b'\n') else {
            return Err(self.fail(format!("no end of line before the end; {CORRUPT}")));
        };
        let line = self.take(n as u64 + 1)?;
        std::str::from_utf8(&line[..n])
            .map_err(|_| self.fail(format!("a text argument is not UTF-8; {CORRUPT}")))
    }

    fn string(&mut self, n: u64) -> Result<Node<'z>> {
        let b = self.take(n)?;
        match std::str::from_utf8(b) {
            Ok(s) => Ok(Node::Str(s.to_string())),
            Err(_) => Err(self.fail(format!("a string is not valid UTF-8; {CORRUPT}"))),
        }
    }

    // --- The stack and memo ---

    fn alloc(&mut self, node: Node<'z>) -> Id {
        let id = self.nodes.len();
        let h = |k: HashKey| Some(self.hasher.hash_one(k));
        let hash = match &node {
            Node::None => h(HashKey::None),
            Node::Bool(b) => h(HashKey::Int(*b as i64)),
            Node::Int(i) => h(HashKey::Int(*i)),
            Node::Float(f) => match integral(*f) {
                Some(i) => h(HashKey::Int(i)),
                None => h(HashKey::Float(f.to_bits())),
            },
            Node::Str(s) => h(HashKey::Str(s)),
            Node::Bytes(b) => h(HashKey::Bytes(b)),
            Node::Tuple(items) => {
                let hashes: Option<Vec<u64>> = items.iter().map(|&i| self.nodes[i].hash).collect();
                hashes.and_then(|hs| h(HashKey::Tuple(&hs)))
            }
            Node::Global(g) => h(HashKey::Global(*g)),
            Node::Tensor(_) | Node::Storage(_) => h(HashKey::Identity(id)),
            Node::List(_) | Node::Set(_) | Node::Dict { .. } => None,
        };
        self.nodes.push(Slot { node, hash });
        id
    }

    fn push(&mut self, node: Node<'z>) -> Result<()> {
        let id = self.alloc(node);
        self.push_id(id)
    }

    fn push_id(&mut self, id: Id) -> Result<()> {
        if self.stack.len() >= MAX_STACK {
            return Err(self.fail(format!(
                "more than {MAX_STACK} values on the stack; {CORRUPT}"
            )));
        }
        self.stack.push(id);
        Ok(())
    }

    fn base(&self) -> usize {
        self.marks.last().copied().unwrap_or(0)
    }

    fn pop(&mut self) -> Result<Id> {
        if self.stack.len() <= self.base() {
            return Err(self.fail(format!("takes a value from an empty stack; {CORRUPT}")));
        }
        self.stack.pop().ok_or_else(|| self.fail("empty stack"))
    }

    fn top(&self) -> Result<Id> {
        match self.stack.last() {
            Some(&id) if self.stack.len() > self.base() => Ok(id),
            _ => Err(self.fail(format!("needs a value on an empty stack; {CORRUPT}"))),
        }
    }

    fn pop_mark(&mut self) -> Result<Vec<Id>> {
        let Some(m) = self.marks.pop() else {
            return Err(self.fail(format!("no MARK is open; {CORRUPT}")));
        };
        Ok(self.stack.split_off(m.min(self.stack.len())))
    }

    fn node(&self, id: Id) -> &Node<'z> {
        &self.nodes[id].node
    }

    fn memo_get(&mut self, i: u32) -> Result<()> {
        match self.memo.get(&i) {
            Some(&id) => self.push_id(id),
            None => Err(self.fail(format!("memo entry {i} was never set; {CORRUPT}"))),
        }
    }

    fn memo_put(&mut self, i: u32) -> Result<()> {
        let id = self.top()?;
        self.memo.insert(i, id);
        Ok(())
    }

    // --- Running ---

    /// Runs to STOP; returns the root object.
    fn run(&mut self) -> Result<Id> {
        loop {
            self.at = self.pos;
            self.op = None;
            let code = self.byte().map_err(|_| {
                self.fail(format!("the pickle ends without a STOP opcode; {CORRUPT}"))
            })?;
            self.op = Some(code);
            if code == op::STOP {
                return self.pop();
            }
            self.step(code)?;
        }
    }

    fn step(&mut self, code: u8) -> Result<()> {
        if let Some(node) = self.literal(code)? {
            return self.push(node);
        }
        use op::*;
        match code {
            PROTO => match self.byte()? {
                0..=5 => Ok(()),
                p => Err(self.fail(format!("pickle protocol {p} is newer than 5; {CORRUPT}"))),
            },
            FRAME => self.u64().map(drop),
            MARK if self.marks.len() >= MAX_DEPTH => {
                Err(self.fail(format!("more than {MAX_DEPTH} nested MARKs; {CORRUPT}")))
            }
            MARK => {
                self.marks.push(self.stack.len());
                Ok(())
            }
            POP if self.stack.len() > self.base() => self.pop().map(drop),
            POP | POP_MARK => self.pop_mark().map(drop),
            DUP => self.top().and_then(|t| self.push_id(t)),
            TUPLE | LIST | FROZENSET | DICT => self.collect_mark(code),
            APPEND => self.pop().and_then(|v| self.extend(&[v], false)),
            APPENDS => self.pop_mark().and_then(|v| self.extend(&v, false)),
            ADDITEMS => self.pop_mark().and_then(|v| self.extend(&v, true)),
            SETITEM => {
                let (v, k) = (self.pop()?, self.pop()?);
                self.set_items(self.top()?, &[k, v])
            }
            SETITEMS => {
                let items = self.pop_mark()?;
                self.set_items(self.top()?, &items)
            }
            BINPUT => self.byte().and_then(|i| self.memo_put(i as u32)),
            LONG_BINPUT => self.u32().and_then(|i| self.memo_put(i)),
            MEMOIZE => self.memo_put(self.memo.len() as u32),
            BINGET => self.byte().and_then(|i| self.memo_get(i as u32)),
            LONG_BINGET => self.u32().and_then(|i| self.memo_get(i)),
            GLOBAL => {
                let (module, name) = (self.line()?, self.line()?);
                self.global(module, name)
            }
            STACK_GLOBAL => self.stack_global(),
            BINPERSID => {
                let storage = self.pop().and_then(|pid| self.persistent_load(pid))?;
                self.push(Node::Storage(storage))
            }
            REDUCE => {
                let (args, f) = (self.pop()?, self.pop()?);
                let r = self.call(f, args)?;
                self.push_id(r)
            }
            BUILD => self.build(),
            NEWOBJ | NEWOBJ_EX => self.new_object(code),
            other => Err(self.fail(format!(
                "opcode 0x{other:02x} is not one that torch.save writes for tensors and plain \
                 containers; {CORRUPT}"
            ))),
        }
    }

    /// The opcodes that push a new scalar, string, bytes or empty container; None for the others.
    fn literal(&mut self, code: u8) -> Result<Option<Node<'z>>> {
        use op::*;
        Ok(Some(match code {
            NONE => Node::None,
            NEWTRUE => Node::Bool(true),
            NEWFALSE => Node::Bool(false),
            BININT => Node::Int(i32::from_le_bytes(self.fixed()?) as i64),
            BININT1 => Node::Int(self.byte()? as i64),
            BININT2 => Node::Int(u16::from_le_bytes(self.fixed()?) as i64),
            LONG1 => {
                let n = self.byte()?;
                self.long(n as i64)?
            }
            LONG4 => {
                let n = i32::from_le_bytes(self.fixed()?);
                self.long(n as i64)?
            }
            INT | LONG => self.text_int(code)?,
            BINFLOAT => Node::Float(f64::from_be_bytes(self.fixed()?)),
            SHORT_BINUNICODE | SHORT_BINSTRING => {
                let n = self.byte()?;
                self.string(n as u64)?
            }
            BINUNICODE | BINSTRING => {
                let n = self.u32()?;
                self.string(n as u64)?
            }
            BINUNICODE8 => {
                let n = self.u64()?;
                self.string(n)?
            }
            SHORT_BINBYTES => {
                let n = self.byte()?;
                Node::Bytes(self.take(n as u64)?.to_vec())
            }
            BINBYTES => {
                let n = self.u32()?;
                Node::Bytes(self.take(n as u64)?.to_vec())
            }
            BINBYTES8 | BYTEARRAY8 => {
                let n = self.u64()?;
                Node::Bytes(self.take(n)?.to_vec())
            }
            EMPTY_TUPLE => Node::Tuple(Vec::new()),
            EMPTY_LIST => Node::List(Vec::new()),
            EMPTY_DICT => Node::dict(false),
            EMPTY_SET => Node::Set(Vec::new()),
            TUPLE1 | TUPLE2 | TUPLE3 => {
                let n = (code - TUPLE1 + 1) as usize;
                let mut items = (0..n).map(|_| self.pop()).collect::<Result<Vec<_>>>()?;
                items.reverse();
                Node::Tuple(items)
            }
            _ => return Ok(None),
        }))
    }

    /// TUPLE, LIST, FROZENSET and DICT: a container of the items above the innermost MARK.
    fn collect_mark(&mut self, code: u8) -> Result<()> {
        let items = self.pop_mark()?;
        let node = match code {
            op::TUPLE => Node::Tuple(items),
            op::LIST => Node::List(items),
            op::FROZENSET => Node::Set(items),
            _ => {
                let d = self.alloc(Node::dict(false));
                self.set_items(d, &items)?;
                return self.push_id(d);
            }
        };
        self.push(node)
    }

    fn stack_global(&mut self) -> Result<()> {
        let (name, module) = (self.pop()?, self.pop()?);
        match (self.node(module), self.node(name)) {
            (Node::Str(m), Node::Str(n)) => {
                let (m, n) = (m.clone(), n.clone());
                self.global(&m, &n)
            }
            _ => Err(self.fail(format!("module and name are not strings; {CORRUPT}"))),
        }
    }

    /// LONG1 / LONG4: a little-endian two's complement integer of `n` bytes.
    fn long(&mut self, n: i64) -> Result<Node<'z>> {
        if n < 0 {
            return Err(self.fail(format!("negative byte count {n}; {CORRUPT}")));
        }
        let b = self.take(n as u64)?;
        // Strip the sign extension Python may add (e.g. 2**63 - 1 takes 8 bytes, 2**63 takes 9).
        let neg = b.last().is_some_and(|&x| x & 0x80 != 0);
        let fill = if neg { 0xff } else { 0 };
        let mut len = b.len();
        while len > 8 && b[len - 1] == fill {
            len -= 1;
        }
        let mut a = [fill; 8];
        a.iter_mut().zip(&b[..len]).for_each(|(d, s)| *d = *s);
        let v = i64::from_le_bytes(a);
        if len > 8 || (v < 0) != neg {
            return Err(self.fail(format!(
                "an integer of {n} bytes does not fit in 64 bits; such integers are not read"
            )));
        }
        Ok(Node::Int(v))
    }

    /// INT and LONG in text form (protocol 0), `I01\n` and `I00\n` being True and False.
    fn text_int(&mut self, code: u8) -> Result<Node<'z>> {
        let line = self.line()?;
        Ok(match line {
            "01" if code == op::INT => Node::Bool(true),
            "00" if code == op::INT => Node::Bool(false),
            _ => match line.trim_end_matches('L').parse::<i64>() {
                Ok(v) => Node::Int(v),
                Err(_) => {
                    return Err(self.fail(format!(
                        "{line:?} is not an integer that fits in 64 bits; {CORRUPT}"
                    )))
                }
            },
        })
    }

    fn global(&mut self, module: &str, name: &str) -> Result<()> {
        let g = Global::resolve(module, name).map_err(|m| self.fail(m))?;
        self.push(Node::Global(g))
    }

    /// APPEND, APPENDS (onto a list) and ADDITEMS (onto a set).
    fn extend(&mut self, items: &[Id], onto_set: bool) -> Result<()> {
        let target = self.top()?;
        match (&mut self.nodes[target].node, onto_set) {
            (Node::List(l), false) | (Node::Set(l), true) => {
                l.extend_from_slice(items);
                Ok(())
            }
            _ => {
                let kind = self.node(target).kind();
                Err(self.fail(format!("adds items to {kind}; {CORRUPT}")))
            }
        }
    }

    /// SETITEM, SETITEMS and DICT: `items` are key, value, key, value, ...; a key given again
    /// replaces the value, as in Python.
    fn set_items(&mut self, dict: Id, items: &[Id]) -> Result<()> {
        if !items.len().is_multiple_of(2) {
            return Err(self.fail(format!("an odd number of keys and values; {CORRUPT}")));
        }
        for kv in items.chunks_exact(2) {
            let (k, v) = (kv[0], kv[1]);
            let Some(h) = self.nodes[k].hash else {
                let kind = self.node(k).kind();
                return Err(self.fail(format!(
                    "a dict key is {kind}, which is unhashable; {CORRUPT}"
                )));
            };
            let found = self.find_key(dict, k, h).map_err(|m| self.fail(m))?;
            let Node::Dict { items, index, .. } = &mut self.nodes[dict].node else {
                let kind = self.node(dict).kind();
                return Err(self.fail(format!("sets an item on {kind}; {CORRUPT}")));
            };
            match found {
                Some(i) => items[i].1 = v,
                None => {
                    index.entry(h).or_insert(items.len());
                    items.push((k, v));
                }
            }
        }
        Ok(())
    }

    /// The position in `dict` of a key equal to `k` (whose hash is `h`).
    fn find_key(&mut self, dict: Id, k: Id, h: u64) -> std::result::Result<Option<usize>, String> {
        let Node::Dict { items, index, .. } = &self.nodes[dict].node else {
            return Ok(None);
        };
        let Some(&first) = index.get(&h) else {
            return Ok(None);
        };
        if key_eq(&self.nodes, items[first].0, k, 0, &mut self.key_work)? {
            return Ok(Some(first));
        }
        // Unequal keys of one hash: a 64-bit collision, vanishingly rare with a randomly keyed
        // hasher. Scan the items after the first.
        for (i, &(key, _)) in items.iter().enumerate().skip(first + 1) {
            if self.nodes[key].hash == Some(h)
                && key_eq(&self.nodes, key, k, 0, &mut self.key_work)?
            {
                return Ok(Some(i));
            }
        }
        Ok(None)
    }

    /// The arguments of a call, which must be a tuple.
    fn args(&self, args: Id, of: Global) -> Result<Vec<Id>> {
        match self.node(args) {
            Node::Tuple(a) => Ok(a.clone()),
            other => Err(self.fail(format!(
                "the arguments of {} are {}, not a tuple; {CORRUPT}",
                of.name(),
                other.kind()
            ))),
        }
    }

    /// REDUCE: calls one of the allowed globals.
    fn call(&mut self, f: Id, args: Id) -> Result<Id> {
        let g = match self.node(f) {
            Node::Global(g) => *g,
            other => {
                let kind = other.kind();
                return Err(self.fail(format!("calls {kind}, which is not callable; {CORRUPT}")));
            }
        };
        let a = self.args(args, g)?;
        let wrong = |u: &Self| {
            u.fail(format!(
                "{} is called with {} arguments of unexpected types; {CORRUPT}",
                g.name(),
                a.len()
            ))
        };
        let node = match g {
            Global::OrderedDict => {
                let d = self.alloc(Node::dict(true));
                match a.as_slice() {
                    [] => {}
                    [pairs] => self.insert_pairs(d, *pairs)?,
                    _ => return Err(wrong(self)),
                }
                return Ok(d);
            }
            Global::RebuildTensor
            | Global::RebuildTensorV2
            | Global::RebuildTensorV3
            | Global::RebuildParameter
            | Global::RebuildParameterWithState
            | Global::RebuildFromTypeV2 => Node::Tensor(self.rebuild(g, &a)?),
            Global::Size => match a.as_slice() {
                [] => Node::Tuple(Vec::new()),
                [t] => match self.node(*t) {
                    Node::Tuple(v) | Node::List(v) => Node::Tuple(v.clone()),
                    _ => return Err(wrong(self)),
                },
                _ => return Err(wrong(self)),
            },
            Global::Encode => self.encode(&a).ok_or_else(|| wrong(self))?,
            Global::Set | Global::FrozenSet => match a.as_slice() {
                [] => Node::Set(Vec::new()),
                [t] => match self.node(*t) {
                    Node::Tuple(v) | Node::List(v) | Node::Set(v) => Node::Set(v.clone()),
                    _ => return Err(wrong(self)),
                },
                _ => return Err(wrong(self)),
            },
            Global::ByteArray | Global::Bytes => match a.as_slice() {
                [] => Node::Bytes(Vec::new()),
                [b] => match self.node(*b) {
                    Node::Bytes(v) => Node::Bytes(v.clone()),
                    _ => return Err(wrong(self)),
                },
                _ => return Err(wrong(self)),
            },
            Global::TensorClass
            | Global::ParameterClass
            | Global::StorageClass(_)
            | Global::Dtype(_) => {
                return Err(self.fail(format!(
                    "calls {}, which torch.save never does; {CORRUPT}",
                    g.name()
                )))
            }
        };
        Ok(self.alloc(node))
    }

    /// `OrderedDict([(k, v), ...])`.
    fn insert_pairs(&mut self, d: Id, pairs: Id) -> Result<()> {
        let list = match self.node(pairs) {
            Node::List(v) | Node::Tuple(v) => v.clone(),
            _ => return Err(self.fail(format!("OrderedDict of a non-list; {CORRUPT}"))),
        };
        for p in list {
            let kv = match self.node(p) {
                Node::Tuple(kv) | Node::List(kv) if kv.len() == 2 => kv.clone(),
                _ => return Err(self.fail(format!("OrderedDict item is not a pair; {CORRUPT}"))),
            };
            self.set_items(d, &kv)?;
        }
        Ok(())
    }

    /// `_codecs.encode(text, "latin1")`: how protocol 2 writes `bytes`.
    fn encode(&self, a: &[Id]) -> Option<Node<'z>> {
        let (Node::Str(s), Node::Str(enc)) = (self.node(*a.first()?), self.node(*a.get(1)?)) else {
            return None;
        };
        match enc.to_ascii_lowercase().replace('_', "-").as_str() {
            "latin1" | "latin-1" | "iso-8859-1" => s
                .chars()
                .map(|c| u8::try_from(c as u32).ok())
                .collect::<Option<Vec<u8>>>()
                .map(Node::Bytes),
            "utf-8" | "utf8" => Some(Node::Bytes(s.as_bytes().to_vec())),
            _ => None,
        }
    }

    /// BUILD: only an OrderedDict's attributes (the `_metadata` that `state_dict()` attaches) are
    /// accepted, and dropped. (torch's unpickler also builds tensors and parameters, which only
    /// legacy formats and subclasses need.)
    fn build(&mut self) -> Result<()> {
        let state = self.pop()?;
        let inst = self.top()?;
        let plain = |n: &Node| matches!(n, Node::None | Node::Dict { .. });
        let state_ok = match self.node(state) {
            Node::Tuple(t) => t.len() == 2 && t.iter().all(|&i| plain(self.node(i))),
            n => plain(n),
        };
        match self.node(inst) {
            Node::Dict { ordered: true, .. } if state_ok => Ok(()),
            other => Err(self.fail(format!(
                "sets the state of {} from {}: only an OrderedDict's attributes are accepted \
                 (what torch.load(weights_only=True) accepts); {RESAVE}",
                other.kind(),
                self.node(state).kind()
            ))),
        }
    }

    /// NEWOBJ / NEWOBJ_EX: `cls.__new__(cls, *args)` for the allowed classes.
    fn new_object(&mut self, code: u8) -> Result<()> {
        if code == op::NEWOBJ_EX {
            let kwargs = self.pop()?;
            if !matches!(self.node(kwargs), Node::Dict { items, .. } if items.is_empty()) {
                return Err(self.fail(format!("keyword arguments are not read; {CORRUPT}")));
            }
        }
        let args = self.pop()?;
        let cls = self.pop()?;
        let node = match self.node(cls) {
            Node::Global(Global::OrderedDict) => Node::dict(true),
            Node::Global(Global::Set | Global::FrozenSet) => Node::Set(Vec::new()),
            Node::Global(g @ Global::Size) => {
                let a = self.args(args, *g)?;
                match a.first().map(|&t| self.node(t)) {
                    Some(Node::Tuple(v)) => Node::Tuple(v.clone()),
                    _ => Node::Tuple(Vec::new()),
                }
            }
            other => {
                return Err(self.fail(format!(
                    "creates an object of {}, which is not allowed: only tensors and plain \
                     containers are read (what torch.load(weights_only=True) accepts); {RESAVE}",
                    other.kind()
                )))
            }
        };
        self.push(node)
    }
}
