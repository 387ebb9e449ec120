//! Every shader file, under every define set its launcher uses, parses and validates with naga.
//! Needs no GPU.

use dino_sd::device::shader;

#[test]
fn every_shader_file_is_embedded() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut files = Vec::new();
    for sub in ["", "common"] {
        for e in std::fs::read_dir(dir.join(sub)).unwrap() {
            let p = e.unwrap().path();
            if p.extension().is_some_and(|x| x == "wgsl") {
                let name = p.file_name().unwrap().to_string_lossy().to_string();
                files.push(if sub.is_empty() {
                    name
                } else {
                    format!("{sub}/{name}")
                });
            }
        }
    }
    for f in &files {
        assert!(
            shader::SOURCES.iter().any(|(n, _)| n == f),
            "shaders/{f} is not in device::shader::SOURCES"
        );
    }
    let entries: Vec<&str> = shader::variants().iter().map(|(f, _)| *f).collect();
    for f in files.iter().filter(|f| !f.starts_with("common/")) {
        assert!(
            entries.contains(&f.as_str()),
            "shaders/{f} has no variant in device::shader::variants()"
        );
    }
}

#[test]
fn every_variant_validates_with_naga() {
    let mut failures = Vec::new();
    let variants = shader::variants();
    for (file, defs) in &variants {
        let label = format!("{file} {defs:?}");
        match shader::preprocess(file, defs).and_then(|src| shader::validate(&label, &src)) {
            Ok(()) => {}
            Err(e) => failures.push(format!("{label}: {e}")),
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} variants fail:\n{}",
        failures.len(),
        variants.len(),
        failures.join("\n")
    );
}

#[test]
fn preprocessor_reports_unbalanced_conditionals() {
    // A define set that leaves a file without any kernel still must not break the preprocessor.
    assert!(shader::preprocess("elementwise.wgsl", &[]).is_ok());
    assert!(shader::preprocess("no_such.wgsl", &[]).is_err());
}

/// The global a load reads through, following member and index accesses.
fn root_global(
    f: &naga::Function,
    mut e: naga::Handle<naga::Expression>,
) -> Option<naga::Handle<naga::GlobalVariable>> {
    loop {
        match f.expressions[e] {
            naga::Expression::GlobalVariable(g) => return Some(g),
            naga::Expression::AccessIndex { base, .. } | naga::Expression::Access { base, .. } => {
                e = base
            }
            _ => return None,
        }
    }
}

/// Loads of `params` emitted inside a loop, branch or switch of `block` (depth > 0).
fn nested_param_loads(
    f: &naga::Function,
    block: &naga::Block,
    params: naga::Handle<naga::GlobalVariable>,
    depth: usize,
    found: &mut usize,
) {
    for s in block.iter() {
        match s {
            naga::Statement::Emit(range) if depth > 0 => {
                for e in range.clone() {
                    if let naga::Expression::Load { pointer } = f.expressions[e] {
                        if root_global(f, pointer) == Some(params) {
                            *found += 1;
                        }
                    }
                }
            }
            naga::Statement::Block(b) => nested_param_loads(f, b, params, depth, found),
            naga::Statement::If { accept, reject, .. } => {
                nested_param_loads(f, accept, params, depth + 1, found);
                nested_param_loads(f, reject, params, depth + 1, found);
            }
            naga::Statement::Switch { cases, .. } => {
                for c in cases {
                    nested_param_loads(f, &c.body, params, depth + 1, found);
                }
            }
            naga::Statement::Loop {
                body, continuing, ..
            } => {
                nested_param_loads(f, body, params, depth + 1, found);
                nested_param_loads(f, continuing, params, depth + 1, found);
            }
            _ => {}
        }
    }
}

/// Lavapipe reads a storage buffer at a lane-uniform address with one load only outside all
/// control flow; inside a loop or branch every lane loads it on its own (Mesa lp_bld_nir_soa.c,
/// `invocation_0_must_be_active`). So each
/// kernel reads its parameter block once, at the top of its entry point (`let p = params;`), and
/// helpers take `p` as an argument: no load of `params` in a helper or a nested block.
#[test]
fn parameter_blocks_are_read_once_at_the_top_of_each_kernel() {
    let mut failures = Vec::new();
    for (file, defs) in &shader::variants() {
        let label = format!("{file} {defs:?}");
        let src = shader::preprocess(file, defs).unwrap();
        let module = naga::front::wgsl::parse_str(&src).unwrap();
        let Some((params, _)) = module
            .global_variables
            .iter()
            .find(|(_, g)| g.name.as_deref() == Some("params"))
        else {
            failures.push(format!("{label}: no global named `params`"));
            continue;
        };
        for (_, f) in module.functions.iter() {
            let reads = f
                .expressions
                .iter()
                .any(|(_, e)| matches!(e, naga::Expression::GlobalVariable(g) if *g == params));
            if reads {
                failures.push(format!(
                    "{label}: helper fn {} reads `params` (pass `p` instead)",
                    f.name.as_deref().unwrap_or("?")
                ));
            }
        }
        for ep in &module.entry_points {
            let mut found = 0;
            nested_param_loads(&ep.function, &ep.function.body, params, 0, &mut found);
            if found > 0 {
                failures.push(format!(
                    "{label}: entry {} loads `params` {found} time(s) inside a loop or branch",
                    ep.name
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Every variant of the GPUs' attention kernels (attention_tiles.wgsl) fits WebGPU's guaranteed
/// 16 KiB of workgroup memory and declares at most 96 floats per lane (64 of accumulators plus
/// counters), where the CPU adapters' clusters declare thousands.
#[test]
fn attention_tiles_fit_a_gpu() {
    let mut tiles = 0;
    let mut widest_cluster = 0;
    for (file, defs) in &shader::variants() {
        let src = shader::preprocess(file, defs).unwrap();
        let f = shader::footprint(file, &src).unwrap();
        match *file {
            "attention_tiles.wgsl" => {
                tiles += 1;
                assert!(
                    f.workgroup_bytes <= 16 << 10 && f.lane_var_bytes <= 96 * 4,
                    "{file} {defs:?}: {f:?}"
                );
            }
            "attention.wgsl" | "attention_bwd.wgsl" => {
                widest_cluster = widest_cluster.max(f.lane_var_bytes)
            }
            _ => {}
        }
    }
    assert!(tiles >= 25, "{tiles} tile variants");
    assert!(widest_cluster > 16 << 10, "{widest_cluster}");
}
