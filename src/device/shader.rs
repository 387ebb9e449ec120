//! The WGSL sources (one `include_str!` table) and the tiny preprocessor that specialises them:
//! `#include "common/x.wgsl"`, `#define NAME value`, `#ifdef NAME` / `#ifndef NAME` / `#else` / `#endif`.
//! Defined names are substituted as whole words in the remaining lines.

use crate::error::{Error, Result};

/// Every shader file, by its path under `shaders/`.
pub const SOURCES: &[(&str, &str)] = &[
    (
        "common/index.wgsl",
        include_str!("../../shaders/common/index.wgsl"),
    ),
    (
        "common/math.wgsl",
        include_str!("../../shaders/common/math.wgsl"),
    ),
    (
        "common/epilogue.wgsl",
        include_str!("../../shaders/common/epilogue.wgsl"),
    ),
    (
        "common/cluster.wgsl",
        include_str!("../../shaders/common/cluster.wgsl"),
    ),
    (
        "common/attention_fwd_io.wgsl",
        include_str!("../../shaders/common/attention_fwd_io.wgsl"),
    ),
    (
        "common/attention_bwd_io.wgsl",
        include_str!("../../shaders/common/attention_bwd_io.wgsl"),
    ),
    (
        "common/attention_rows.wgsl",
        include_str!("../../shaders/common/attention_rows.wgsl"),
    ),
    (
        "elementwise.wgsl",
        include_str!("../../shaders/elementwise.wgsl"),
    ),
    ("reduce.wgsl", include_str!("../../shaders/reduce.wgsl")),
    ("softmax.wgsl", include_str!("../../shaders/softmax.wgsl")),
    ("norm.wgsl", include_str!("../../shaders/norm.wgsl")),
    ("matmul.wgsl", include_str!("../../shaders/matmul.wgsl")),
    ("conv.wgsl", include_str!("../../shaders/conv.wgsl")),
    (
        "conv_rows.wgsl",
        include_str!("../../shaders/conv_rows.wgsl"),
    ),
    ("conv_dw.wgsl", include_str!("../../shaders/conv_dw.wgsl")),
    ("resample.wgsl", include_str!("../../shaders/resample.wgsl")),
    (
        "attention.wgsl",
        include_str!("../../shaders/attention.wgsl"),
    ),
    (
        "attention_bwd.wgsl",
        include_str!("../../shaders/attention_bwd.wgsl"),
    ),
    (
        "attention_tiles.wgsl",
        include_str!("../../shaders/attention_tiles.wgsl"),
    ),
    ("shape.wgsl", include_str!("../../shaders/shape.wgsl")),
    ("random.wgsl", include_str!("../../shaders/random.wgsl")),
    ("optim.wgsl", include_str!("../../shaders/optim.wgsl")),
    ("store.wgsl", include_str!("../../shaders/store.wgsl")),
];

/// Every (entry shader, define set) the launchers use, for offline validation without a GPU: each
/// family lists its own next to its encoders (`ops::<family>::variants`).
pub fn variants() -> Vec<(&'static str, Vec<(&'static str, String)>)> {
    use crate::ops;
    [
        ops::elementwise::variants(),
        ops::reduce::variants(),
        ops::norm::variants(),
        ops::matmul::variants(),
        ops::conv::variants(),
        ops::resample::variants(),
        ops::attention::variants(),
        ops::shape::variants(),
    ]
    .concat()
}

/// Each name defined as a flag (no value).
pub(crate) fn flags(names: &[&'static str]) -> Vec<(&'static str, String)> {
    names.iter().map(|n| (*n, String::new())).collect()
}

/// The WGSL source of one file under `shaders/`.
pub fn source(name: &str) -> Result<&'static str> {
    SOURCES
        .iter()
        .find(|(n, _)| *n == name)
        .map(|(_, s)| *s)
        .ok_or_else(|| Error::Shader {
            name: name.into(),
            message: "no such shader file".into(),
        })
}

/// Expands includes and conditionals of `name` under `defines`.
pub fn preprocess(name: &str, defines: &[(&str, String)]) -> Result<String> {
    let mut defs: Vec<(String, String)> = defines
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    let mut out = String::new();
    expand(name, &mut defs, &mut out, 0)?;
    Ok(out)
}

fn expand(
    name: &str,
    defs: &mut Vec<(String, String)>,
    out: &mut String,
    depth: usize,
) -> Result<()> {
    let err = |m: String| Error::Shader {
        name: name.into(),
        message: m,
    };
    if depth > 8 {
        return Err(err("#include nested too deeply".into()));
    }
    let src = source(name)?;
    // Stack of (this branch active, any enclosing inactive).
    let mut stack: Vec<bool> = Vec::new();
    let active = |s: &[bool]| s.iter().all(|&a| a);
    for (lineno, line) in src.lines().enumerate() {
        let t = line.trim_start();
        let mut words = t.split_whitespace();
        match words.next() {
            Some("#ifdef") | Some("#ifndef") => {
                let key = words
                    .next()
                    .ok_or_else(|| err(format!("line {}: #ifdef needs a name", lineno + 1)))?;
                let has = defs.iter().any(|(k, _)| k == key);
                stack.push(if t.starts_with("#ifdef") { has } else { !has });
            }
            Some("#else") => {
                let top = stack
                    .last_mut()
                    .ok_or_else(|| err(format!("line {}: #else without #ifdef", lineno + 1)))?;
                *top = !*top;
            }
            Some("#endif") => {
                stack
                    .pop()
                    .ok_or_else(|| err(format!("line {}: #endif without #ifdef", lineno + 1)))?;
            }
            _ if !active(&stack) => {}
            Some("#include") => {
                let file = words.next().unwrap_or("").trim_matches('"');
                expand(file, defs, out, depth + 1)?;
            }
            Some("#define") => {
                let key = words
                    .next()
                    .ok_or_else(|| err(format!("line {}: #define needs a name", lineno + 1)))?;
                let value: Vec<&str> = words.collect();
                if !defs.iter().any(|(k, _)| k == key) {
                    defs.push((key.to_string(), value.join(" ")));
                }
            }
            _ => {
                // Repeat so that a define's value may use other defines.
                let mut text = substitute(line, defs);
                for _ in 0..4 {
                    let next = substitute(&text, defs);
                    if next == text {
                        break;
                    }
                    text = next;
                }
                out.push_str(&text);
                out.push('\n');
            }
        }
    }
    if !stack.is_empty() {
        return Err(err("unterminated #ifdef".into()));
    }
    Ok(())
}

fn is_word(c: char) -> bool {
    c.is_ascii_alphanumeric() || c == '_'
}

/// Replaces defined names that stand as whole words.
fn substitute(line: &str, defs: &[(String, String)]) -> String {
    if defs.is_empty() || line.trim_start().starts_with("//") {
        return line.to_string();
    }
    let mut out = String::with_capacity(line.len());
    let mut word = String::new();
    let flush = |word: &mut String, out: &mut String| {
        match defs.iter().find(|(k, _)| k == word) {
            Some((_, v)) => out.push_str(v),
            None => out.push_str(word),
        }
        word.clear();
    };
    for c in line.chars() {
        if is_word(c) {
            word.push(c);
        } else {
            flush(&mut word, &mut out);
            out.push(c);
        }
    }
    flush(&mut word, &mut out);
    out
}

/// Parses and validates WGSL with naga; no GPU needed.
pub fn validate(label: &str, wgsl: &str) -> Result<()> {
    let module = naga::front::wgsl::parse_str(wgsl).map_err(|e| Error::Shader {
        name: label.into(),
        message: e.emit_to_string(wgsl),
    })?;
    naga::valid::Validator::new(
        naga::valid::ValidationFlags::all(),
        naga::valid::Capabilities::all(),
    )
    .validate(&module)
    .map_err(|e| Error::Shader {
        name: label.into(),
        message: e.emit_to_string(wgsl),
    })?;
    Ok(())
}

/// What one kernel asks of a GPU, read from its WGSL (no GPU needed).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Footprint {
    /// Bytes of the module's workgroup variables (WebGPU guarantees 16 KiB).
    pub workgroup_bytes: u32,
    /// Bytes of the variables a lane declares (`var`s of the entry point and of the largest
    /// helper): its arrays, the part of its state that spills first. Values bound with `let`
    /// are not counted, so this is a floor on the registers it needs.
    pub lane_var_bytes: u32,
}

/// The `Footprint` of a preprocessed kernel.
pub fn footprint(label: &str, wgsl: &str) -> Result<Footprint> {
    let module = naga::front::wgsl::parse_str(wgsl).map_err(|e| Error::Shader {
        name: label.into(),
        message: e.emit_to_string(wgsl),
    })?;
    let mut layouter = naga::proc::Layouter::default();
    layouter
        .update(module.to_ctx())
        .map_err(|e| Error::Shader {
            name: label.into(),
            message: format!("type layout: {e}"),
        })?;
    let workgroup_bytes = module
        .global_variables
        .iter()
        .filter(|(_, g)| g.space == naga::AddressSpace::WorkGroup)
        .map(|(_, g)| layouter[g.ty].size)
        .sum();
    let vars = |f: &naga::Function| -> u32 {
        f.local_variables
            .iter()
            .map(|(_, v)| layouter[v.ty].size)
            .sum()
    };
    let helper = module
        .functions
        .iter()
        .map(|(_, f)| vars(f))
        .max()
        .unwrap_or(0);
    let entry = module
        .entry_points
        .iter()
        .map(|e| vars(&e.function))
        .max()
        .unwrap_or(0);
    Ok(Footprint {
        workgroup_bytes,
        lane_var_bytes: entry + helper,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn substitutes_whole_words_only() {
        let defs = vec![("OP".to_string(), "exp(x)".to_string())];
        assert_eq!(
            substitute("let y = OP; let OPX = 1;", &defs),
            "let y = exp(x); let OPX = 1;"
        );
    }
}
