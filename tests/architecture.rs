//! `ARCHITECTURE.md` enforced: the modules of `src/` depend on each other only in the
//! directions it states, the crates that belong to one layer appear nowhere else, and no
//! function is longer than about 80 lines without a reason written beside it.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Each top-level module and the modules it may use. The order is the layering: a module
/// may only use modules listed before it (and `app` only the layers below the front ends).
const ALLOWED: &[(&str, &[&str])] = &[
    ("numeric", &[]),
    ("time", &[]),
    ("memory", &[]),
    ("spc", &["numeric"]),
    ("vision", &["numeric"]),
    ("geometry", &["numeric"]),
    ("calib", &["geometry"]),
    ("robot", &["numeric"]),
    ("plan", &["geometry", "spc"]),
    ("inspect", &["plan"]),
    ("measure", &["numeric", "vision", "geometry", "calib", "robot"]),
    ("wire", &["spc", "robot", "measure"]),
    ("dataset", &["robot", "measure", "wire"]),
    ("calib_dataset", &["dataset"]),
    ("synth", &["numeric", "vision", "geometry", "calib", "robot", "plan", "dataset", "calib_dataset"]),
    ("settings", &["robot", "measure"]),
    ("store", &["time", "inspect", "plan", "measure"]),
    ("replay", &["numeric", "spc", "calib", "robot", "measure", "wire", "dataset"]),
    (
        "calibrate",
        &["numeric", "vision", "geometry", "calib", "robot", "measure", "dataset", "calib_dataset", "replay"],
    ),
    (
        "app",
        &[
            "numeric", "time", "spc", "calib", "robot", "plan", "inspect", "measure", "wire", "dataset", "store",
            "vision", "geometry",
        ],
    ),
    ("api", &["numeric", "time", "spc", "plan", "inspect", "store", "settings", "app"]),
];

/// External crates and the only modules that may name them.
const CONFINED: &[(&str, &[&str])] = &[
    ("sqlx", &["store"]),
    ("axum", &["api"]),
    ("hyper", &["api"]),
    ("hyper_util", &["api"]),
    ("urdf_rs", &["robot"]),
    ("anyhow", &["main"]),
    ("clap", &["main"]),
    ("tokio", &["store", "app", "api", "main"]),
    ("image", &["vision"]),
    ("libdeflater", &["vision"]),
    ("crc32fast", &["vision"]),
    ("libc", &["memory"]),
    ("prometheus_client", &["api"]),
    ("maud", &["api"]),
    ("indicatif", &["main", "replay"]),
];

/// Modules that do no I/O and have no serde wire types.
const PURE: &[&str] = &["numeric", "vision", "geometry", "spc"];

/// Modules of the core whose types know no serde (their wire forms are in `wire`, `dataset`
/// and `app`).
const NO_SERDE: &[&str] = &["numeric", "vision", "geometry", "robot", "measure", "spc"];

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// The top-level module of a file under `src/` (`main` for main.rs, `lib` for lib.rs).
fn module_of(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).unwrap();
    let first = rel.components().next().unwrap().as_os_str().to_string_lossy().to_string();
    first.trim_end_matches(".rs").to_string()
}

/// The code of a file without its `#[cfg(test)] mod tests` (tests may use anything).
fn production_code(text: &str) -> &str {
    match text.find("#[cfg(test)]\nmod tests") {
        Some(i) => &text[..i],
        None => text,
    }
}

/// The crate modules a piece of code names (`crate::x`, `use crate::{x, y}`, `super::super::x`
/// is resolved by the caller's module and ignored here since it stays within it).
fn crate_modules(code: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(inner) = rest.strip_prefix('{') {
            let end = inner.find('}').unwrap_or(inner.len());
            for part in inner[..end].split(',') {
                let name: String = part.trim().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                if !name.is_empty() {
                    out.insert(name);
                }
            }
        } else {
            let name: String = rest.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            out.insert(name);
        }
    }
    out
}

/// Whether code names an external crate as a path root (`sqlx::…`, not `crate::x::sqlx::`).
fn names_crate(code: &str, krate: &str) -> bool {
    code.match_indices(krate).any(|(i, _)| {
        let before = code[..i].chars().next_back();
        let after = &code[i + krate.len()..];
        !before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':' || c == '.') && after.starts_with("::")
    })
}

#[test]
fn modules_depend_only_in_the_stated_directions() {
    let src = common::root().join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let allowed: BTreeMap<&str, &[&str]> = ALLOWED.iter().copied().collect();
    let mut violations = Vec::new();
    for file in &files {
        let module = module_of(&src, file);
        if file.file_name().is_some_and(|n| n == "test_support.rs") {
            continue; // helpers of unit tests, declared under #[cfg(test)]
        }
        let text = std::fs::read_to_string(file).unwrap();
        let code = production_code(&text);
        if module != "main" && module != "lib" {
            let Some(may) = allowed.get(module.as_str()) else {
                violations.push(format!("{}: module {module} is not in ARCHITECTURE's table", file.display()));
                continue;
            };
            for used in crate_modules(code) {
                if used != module && !may.contains(&used.as_str()) {
                    violations.push(format!("{}: {module} uses crate::{used}", file.display()));
                }
            }
        }
        for (krate, only) in CONFINED {
            if names_crate(code, krate) && !only.contains(&module.as_str()) {
                violations.push(format!("{}: {module} names {krate}", file.display()));
            }
        }
        if PURE.contains(&module.as_str()) && code.contains("std::fs") {
            violations.push(format!("{}: {module} is pure but names std::fs", file.display()));
        }
        if NO_SERDE.contains(&module.as_str()) {
            for wire in ["serde", "Serialize", "Deserialize"] {
                if code.contains(wire) {
                    violations.push(format!("{}: {module} is part of the core but names {wire}", file.display()));
                }
            }
        }
    }
    assert!(violations.is_empty(), "against the layering of ARCHITECTURE.md:\n{}", violations.join("\n"));
}

#[test]
fn the_layering_table_is_acyclic_and_matches_architecture_md() {
    let doc = std::fs::read_to_string(common::root().join("ARCHITECTURE.md")).unwrap();
    for (i, (module, uses)) in ALLOWED.iter().enumerate() {
        for u in *uses {
            let at = ALLOWED.iter().position(|(m, _)| m == u).unwrap();
            assert!(at < i, "{module} may use {u}, which comes after it: a cycle is possible");
        }
        assert!(doc.contains(&format!("`src/{module}")), "ARCHITECTURE.md has no section for src/{module}");
    }
}

/// Functions (outside tests) longer than this many lines need a `// Long:` comment on the
/// line before their signature saying why.
const MAX_FUNCTION_LINES: usize = 80;

#[test]
fn no_function_is_over_80_lines_without_a_reason() {
    let src = common::root().join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut long = Vec::new();
    for file in &files {
        let text = std::fs::read_to_string(file).unwrap();
        let lines: Vec<&str> = production_code(&text).lines().collect();
        for (i, line) in lines.iter().enumerate() {
            let t = line.trim_start();
            let is_fn = (t.starts_with("fn ")
                || t.starts_with("pub fn ")
                || t.starts_with("pub(crate) fn ")
                || t.starts_with("pub(super) fn ")
                || t.starts_with("async fn ")
                || t.starts_with("pub async fn "))
                && !t.ends_with(';')
                && !t.ends_with('}');
            if !is_fn {
                continue;
            }
            let indent = line.len() - t.len();
            let end = lines[i + 1..]
                .iter()
                .position(|l| l.len() > indent && l[..indent].trim().is_empty() && l[indent..].starts_with('}'))
                .map(|k| i + 1 + k);
            let Some(end) = end else { continue };
            let n = end - i + 1;
            let reason = lines[..i]
                .iter()
                .rev()
                .take_while(|l| l.trim_start().starts_with("//") || l.trim_start().starts_with("#["))
                .any(|l| l.contains("Long:"));
            if n > MAX_FUNCTION_LINES && !reason {
                long.push(format!("{}:{}: {} lines: {}", file.display(), i + 1, n, t));
            }
        }
    }
    assert!(
        long.is_empty(),
        "functions over {MAX_FUNCTION_LINES} lines without a `// Long:` reason:\n{}",
        long.join("\n")
    );
}
