//! The object tree handed back: containers the memo shares are copied where they appear, within
//! a budget proportional to the pickle's size.

use super::*;

impl Unpickler<'_, '_> {
    // --- The tree ---

    /// The object tree under `root`, with containers that the memo shares copied where they
    /// appear (tensor data stays shared).
    pub(super) fn value_tree(&self, root: Id) -> Result<Value> {
        let mut budget = TREE_FACTOR * self.code.len() + TREE_SLACK;
        self.value(root, 0, &mut budget).map_err(|m| {
            bad(
                self.archive.path,
                format!("{}/data.pkl: {m}", self.archive.prefix),
            )
        })
    }

    fn value(
        &self,
        id: Id,
        depth: usize,
        budget: &mut usize,
    ) -> std::result::Result<Value, String> {
        if depth > MAX_DEPTH {
            return Err(format!(
                "the object tree nests deeper than {MAX_DEPTH} levels (or a container holds \
                 itself); {CORRUPT}"
            ));
        }
        let node = self.node(id);
        let heap = match node {
            Node::Str(s) => s.len(),
            Node::Bytes(b) => b.len(),
            Node::Tensor(t) => t.shape.len() * 8,
            _ => 0,
        };
        let cost = std::mem::size_of::<Value>() + heap;
        if *budget < cost {
            return Err(format!(
                "the object tree is larger than {TREE_FACTOR} bytes per pickle byte: the pickle \
                 references shared objects from too many places; the file is hostile or corrupt"
            ));
        }
        *budget -= cost;
        let all = |ids: &[Id], budget: &mut usize| {
            ids.iter()
                .map(|&i| self.value(i, depth + 1, budget))
                .collect::<std::result::Result<Vec<_>, String>>()
        };
        Ok(match node {
            Node::None => Value::None,
            Node::Bool(b) => Value::Bool(*b),
            Node::Int(i) => Value::Int(*i),
            Node::Float(f) => Value::Float(*f),
            Node::Str(s) => Value::Str(s.clone()),
            Node::Bytes(b) => Value::Bytes(b.clone()),
            Node::List(v) | Node::Set(v) => Value::List(all(v, budget)?),
            Node::Tuple(v) => Value::Tuple(all(v, budget)?),
            Node::Dict { items, .. } => {
                let mut pairs = Vec::with_capacity(items.len());
                for &(k, v) in items {
                    let k = self.value(k, depth + 1, budget)?;
                    pairs.push((k, self.value(v, depth + 1, budget)?));
                }
                Value::Dict(pairs)
            }
            Node::Tensor(t) => Value::Tensor(t.clone()),
            // A dtype as a value (e.g. a config's {"dtype": torch.float16}) reads as its name.
            Node::Global(Global::Dtype(d)) => Value::Str(format!("torch.{}", d.name())),
            Node::Global(g) => {
                return Err(format!(
                    "{} stands where a value belongs, uncalled; the file is corrupt or not a \
                     checkpoint",
                    g.name()
                ))
            }
            Node::Storage(s) => {
                return Err(format!(
                "a bare storage ({:?}) stands where a value belongs; only tensors are read: save \
                     tensors rather than storages",
                s.key
            ))
            }
        })
    }
}
