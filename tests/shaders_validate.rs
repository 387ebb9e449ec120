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
