//! Tensors: the storages a pickle references and the `_rebuild_tensor*` calls over them.

use super::*;

impl<'z> Unpickler<'_, 'z> {
    // --- Tensors ---

    /// BINPERSID: `('storage', storage class, key, location, numel)` (torch.serialization `_save`).
    pub(super) fn persistent_load(&mut self, pid: Id) -> Result<Storage<'z>> {
        let shape = "a persistent id other than ('storage', <storage class>, key, location, numel)";
        let Node::Tuple(t) = self.node(pid) else {
            return Err(self.fail(format!("{shape}; {CORRUPT}")));
        };
        let parts: Vec<&Node> = t.iter().map(|&i| self.node(i)).collect();
        let tag_ok = |n: &Node| match n {
            Node::Str(s) => s == "storage",
            Node::Bytes(b) => b == b"storage",
            _ => false,
        };
        let (dtype, key, numel) = match parts.as_slice() {
            [tag, Node::Global(Global::StorageClass(d)), Node::Str(key), _, Node::Int(numel)]
                if tag_ok(tag) && *numel >= 0 =>
            {
                (d.unwrap_or(TorchDtype::U8), key.clone(), *numel as u64)
            }
            _ => return Err(self.fail(format!("{shape}; {CORRUPT}"))),
        };
        let record = self.archive.storage(&key)?.map_err(|m| self.fail(m))?;
        let nbytes = numel
            .checked_mul(dtype.size() as u64)
            .filter(|&n| n <= record.len() as u64);
        let Some(bytes) = nbytes.and_then(|n| record.get(..n as usize)) else {
            return Err(self.fail(format!(
                "storage {key:?} declares {numel} {} elements, but its entry {}/data/{key} \
                 holds {} bytes, room for {}; {CORRUPT}",
                dtype.name(),
                self.archive.prefix,
                record.len(),
                record.len() / dtype.size()
            )));
        };
        Ok(Storage { key, dtype, bytes })
    }

    fn arg(&self, a: &[Id], i: usize, g: Global) -> Result<Id> {
        a.get(i).copied().ok_or_else(|| {
            self.fail(format!(
                "{} is called with {} arguments, fewer than it takes; {CORRUPT}",
                g.name(),
                a.len()
            ))
        })
    }

    /// The rebuild functions: a tensor from (storage, offset, size, stride, ...), or the data of
    /// a parameter; requires_grad, hooks, metadata and parameter state are dropped.
    pub(super) fn rebuild(&mut self, g: Global, a: &[Id]) -> Result<TorchTensor> {
        let limits = match g {
            Global::RebuildTensor => 4..=4,
            Global::RebuildTensorV2 => 6..=7,
            Global::RebuildTensorV3 => 7..=8,
            Global::RebuildParameter => 3..=3,
            // And _rebuild_from_type_v2(func, new_type, args, state).
            _ => 4..=4,
        };
        if !limits.contains(&a.len()) {
            return Err(self.fail(format!(
                "{} is called with {} arguments, it takes {} to {}; {CORRUPT}",
                g.name(),
                a.len(),
                limits.start(),
                limits.end()
            )));
        }
        match g {
            Global::RebuildParameter | Global::RebuildParameterWithState => {
                match self.node(self.arg(a, 0, g)?) {
                    Node::Tensor(t) => Ok(t.clone()),
                    other => Err(self.fail(format!(
                        "{} wraps {}, not a tensor; {CORRUPT}",
                        g.name(),
                        other.kind()
                    ))),
                }
            }
            Global::RebuildFromTypeV2 => self.rebuild_from_type(a),
            _ => {
                let dtype = match g {
                    Global::RebuildTensorV3 => match self.node(self.arg(a, 6, g)?) {
                        Node::Global(Global::Dtype(d)) => Some(*d),
                        _ => {
                            return Err(self.fail(format!(
                                "the dtype argument of {} is not a dtype; {CORRUPT}",
                                g.name()
                            )))
                        }
                    },
                    _ => None,
                };
                self.tensor(a, dtype)
            }
        }
    }

    /// `_rebuild_from_type_v2(func, new_type, args, state)`: a tensor with Python attributes.
    fn rebuild_from_type(&mut self, a: &[Id]) -> Result<TorchTensor> {
        let g = Global::RebuildFromTypeV2;
        let (f, ty, args) = (self.arg(a, 0, g)?, self.arg(a, 1, g)?, self.arg(a, 2, g)?);
        let func = match (self.node(f), self.node(ty)) {
            (
                Node::Global(
                    func @ (Global::RebuildTensor
                    | Global::RebuildTensorV2
                    | Global::RebuildTensorV3
                    | Global::RebuildParameter
                    | Global::RebuildParameterWithState),
                ),
                Node::Global(Global::TensorClass | Global::ParameterClass),
            ) => *func,
            (func, ty) => {
                let (func, ty) = (func.kind(), ty.kind());
                return Err(self.fail(format!(
                    "{} rebuilds {ty} through {func}; only tensors and parameters are read; \
                     {RESAVE}",
                    g.name()
                )));
            }
        };
        let inner = self.args(args, func)?;
        self.rebuild(func, &inner)
    }

    fn ints(&self, id: Id, what: &str) -> Result<Vec<usize>> {
        let items = match self.node(id) {
            Node::Tuple(v) | Node::List(v) => v.as_slice(),
            other => {
                return Err(self.fail(format!(
                    "the tensor's {what} is {}, not a tuple; {CORRUPT}",
                    other.kind()
                )))
            }
        };
        if items.len() > MAX_DIMS {
            return Err(self.fail(format!(
                "a tensor of {} dimensions, more than {MAX_DIMS}; {CORRUPT}",
                items.len()
            )));
        }
        items
            .iter()
            .map(|&i| match self.node(i) {
                Node::Int(v) => usize::try_from(*v).ok(),
                _ => None,
            })
            .collect::<Option<Vec<usize>>>()
            .ok_or_else(|| {
                self.fail(format!(
                    "the tensor's {what} holds a negative or non-integer value; {CORRUPT}"
                ))
            })
    }

    /// (storage, storage_offset, size, stride, ...) -> the tensor's elements gathered row-major.
    fn tensor(&mut self, a: &[Id], dtype: Option<TorchDtype>) -> Result<TorchTensor> {
        let g = Global::RebuildTensorV2;
        let (key, sdtype, bytes) = match self.node(self.arg(a, 0, g)?) {
            Node::Storage(s) => (s.key.clone(), s.dtype, s.bytes),
            other => {
                return Err(self.fail(format!("a tensor's storage is {}; {CORRUPT}", other.kind())))
            }
        };
        let dtype = dtype.unwrap_or(sdtype);
        let offset = match self.node(self.arg(a, 1, g)?) {
            Node::Int(v) => usize::try_from(*v).ok(),
            _ => None,
        };
        let Some(offset) = offset else {
            return Err(self.fail(format!(
                "a tensor's storage offset is not a non-negative integer; {CORRUPT}"
            )));
        };
        let shape = self.ints(self.arg(a, 2, g)?, "size")?;
        let mut stride = self.ints(self.arg(a, 3, g)?, "stride")?;
        if shape.len() != stride.len() {
            return Err(self.fail(format!(
                "a tensor of size {shape:?} has stride {stride:?}, of another length; {CORRUPT}"
            )));
        }
        let what = format!(
            "tensor of shape {shape:?} (stride {stride:?}, offset {offset}) on storage {key:?}"
        );
        let numel = shape.iter().try_fold(1u64, |n, &d| n.checked_mul(d as u64));
        let Some(numel) = numel.filter(|&n| n <= (isize::MAX as u64) / 8) else {
            return Err(self.fail(format!(
                "the {}: its element count overflows; {CORRUPT}",
                what
            )));
        };
        let held = (bytes.len() / dtype.size()) as u64;
        if numel > 0 {
            // The last element read: offset + sum (size - 1) * stride.
            let last = shape
                .iter()
                .zip(&stride)
                .try_fold(offset as u64, |acc, (&n, &s)| {
                    acc.checked_add((n as u64 - 1).checked_mul(s as u64)?)
                });
            let need = last.and_then(|l| l.checked_add(1));
            if need.is_none_or(|n| n > held) {
                let need = need.map_or("more than 2^64".to_string(), |n| n.to_string());
                return Err(self.fail(format!(
                    "the {} needs {need} {} elements, but the storage holds {held}; {CORRUPT}",
                    what,
                    dtype.name()
                )));
            }
        }
        let cost = numel * dtype.size() as u64;
        let limit = GATHER_FACTOR * self.archive.storage_bytes + GATHER_SLACK;
        if self.gathered + cost > limit {
            return Err(self.fail(format!(
                "the {} brings the elements gathered into tensors to {} bytes, more than \
                 {GATHER_FACTOR} times the {} storage bytes referenced: the pickle repeats views \
                 of the same data; save contiguous copies (`t.contiguous().clone()`), or the file \
                 is hostile",
                what,
                self.gathered + cost,
                self.archive.storage_bytes
            )));
        }
        self.gathered += cost;
        // A dimension of size 1 is never stepped along; its stride (possibly huge) is irrelevant.
        for (s, &n) in stride.iter_mut().zip(&shape) {
            if n == 1 {
                *s = 0;
            }
        }
        let data = decode(
            bytes,
            dtype,
            self.archive.big_endian,
            offset,
            &shape,
            &stride,
        )
        .ok_or_else(|| self.fail(format!("the {} reads outside its storage", what)))?;
        Ok(TorchTensor { dtype, shape, data })
    }
}
