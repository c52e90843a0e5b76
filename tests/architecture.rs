//! What Cargo cannot check about the layering (ARCHITECTURE.md, "The crates"). Between crates,
//! each crate's `Cargo.toml` against ARCHITECTURE.md's crate table (the compiler then holds
//! it). Inside a crate: which module may import which (`MODULES`), which file of `physics` and
//! `solver` may import which of its siblings (`INSIDE`), no import cycle between modules or
//! between the files of one module, and no file I/O anywhere in granava-core.
//!
//! The scan is textual on purpose (no parser dependency): comments and string literals are
//! removed, then `crate::a` and `super::b` paths, including grouped `use crate::{a, b::c}`, are
//! read. A file's `super::x` names a sibling file when `x.rs` or `x/` exists beside it;
//! references between a `mod.rs` and its own children (re-exports, shared constants) are how
//! Rust modules are built and are not counted as cycles.

use crate::common;

use common::root;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The workspace's crates: package name and folder (its modules are in `src/` there).
const CRATES: [(&str, &str); 4] = [
    ("granava-core", "crates/granava-core"),
    ("granava-files", "crates/granava-files"),
    ("granava-studies", "crates/granava-studies"),
    ("granava", "."),
];

/// How code names a module of the workspace: of its own crate, or of a library crate.
const PREFIXES: [&str; 4] = [
    "crate::",
    "granava_core::",
    "granava_files::",
    "granava_studies::",
];

/// The `src/` folder of every crate of the workspace.
fn src_dirs() -> Vec<PathBuf> {
    CRATES
        .iter()
        .map(|(_, dir)| root().join(dir).join("src"))
        .collect()
}

/// Every `.rs` file under `dir`, sorted.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display())) {
            let p = e.expect("directory entry").path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// Source text without comments, string and char literals (their contents become blanks), so
/// that paths in doc comments or messages are not read as imports.
fn code_only(src: &str) -> String {
    let b = src.as_bytes();
    let mut out = String::with_capacity(src.len());
    let mut i = 0;
    while i < b.len() {
        let rest = &src[i..];
        if rest.starts_with("//") {
            let end = rest.find('\n').unwrap_or(rest.len());
            i += end;
        } else if rest.starts_with("/*") {
            let end = rest.find("*/").map_or(rest.len(), |e| e + 2);
            i += end;
        } else if rest.starts_with("r#\"") || rest.starts_with("r\"") {
            let hashes = rest[1..].chars().take_while(|&c| c == '#').count();
            let close = format!("\"{}", "#".repeat(hashes));
            let start = 2 + hashes;
            let end = rest[start..]
                .find(&close)
                .map_or(rest.len(), |e| start + e + close.len());
            out.push_str("\"\"");
            i += end;
        } else if b[i] == b'"' {
            let mut j = i + 1;
            while j < b.len() && b[j] != b'"' {
                j += if b[j] == b'\\' { 2 } else { 1 };
            }
            out.push_str("\"\"");
            i = j + 1;
        } else if b[i] == b'\'' && is_char_literal(rest) {
            // A char literal ('x' or an escape); lifetimes ('a) are left alone.
            let end = rest[1..].find('\'').map_or(rest.len(), |e| e + 2);
            out.push_str("' '");
            i += end;
        } else {
            let c = rest.chars().next().expect("non-empty");
            out.push(c);
            i += c.len_utf8();
        }
    }
    out
}

/// `'x'` or `'\…'` (a char literal) rather than a lifetime `'a`.
fn is_char_literal(rest: &str) -> bool {
    let mut it = rest.chars().skip(1);
    match it.next() {
        Some('\\') => true,
        Some(_) => it.next() == Some('\''),
        None => false,
    }
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// `code` without its `#[cfg(test)] mod … { … }` blocks: unit tests may use any layer (as
/// dev-dependencies may), the layering is about the code that ships.
fn without_test_modules(code: &str) -> String {
    let mut out = String::with_capacity(code.len());
    let mut rest = code;
    while let Some(k) = rest.find("#[cfg(test)]") {
        out.push_str(&rest[..k]);
        let after = &rest[k + "#[cfg(test)]".len()..];
        let t = after.trim_start();
        let is_mod = t.starts_with("mod ") || t.starts_with("pub mod ");
        match (is_mod, t.find('{')) {
            (true, Some(open)) => {
                let mut depth = 0usize;
                let mut end = t.len();
                for (i, c) in t[open..].char_indices() {
                    match c {
                        '{' => depth += 1,
                        '}' => {
                            depth -= 1;
                            if depth == 0 {
                                end = open + i + 1;
                                break;
                            }
                        }
                        _ => {}
                    }
                }
                rest = &t[end..];
            }
            _ => rest = after,
        }
    }
    out.push_str(rest);
    out
}

/// The first path segment after each occurrence of `prefix` (`crate::` or `super::`), with
/// grouped imports `prefix{a, b::c}` expanded to `a`, `b`.
fn first_segments(code: &str, prefix: &str) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut from = 0;
    while let Some(k) = code[from..].find(prefix) {
        let at = from + k;
        from = at + prefix.len();
        if code[..at].chars().next_back().is_some_and(is_ident) {
            continue; // e.g. `mycrate::`
        }
        let rest = code[from..].trim_start();
        if let Some(group) = rest.strip_prefix('{') {
            // Top-level items of the group, split on commas outside nested braces.
            let mut depth = 0;
            let mut item = String::new();
            for c in group.chars() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => {
                        push_first(&mut out, &item);
                        item.clear();
                        continue;
                    }
                    _ => {}
                }
                item.push(c);
            }
            push_first(&mut out, &item);
        } else {
            push_first(&mut out, rest);
        }
    }
    out
}

fn push_first(out: &mut BTreeSet<String>, path: &str) {
    let seg: String = path
        .trim_start()
        .chars()
        .take_while(|&c| is_ident(c))
        .collect();
    if !seg.is_empty() && seg != "self" {
        out.insert(seg);
    }
}

/// The top-level module of a file under `src/` (`src/a.rs` and `src/a/**` are `a`).
fn top_module(src: &Path, file: &Path) -> String {
    let rel = file.strip_prefix(src).expect("under src");
    let first = rel.components().next().expect("non-empty path");
    let s = first.as_os_str().to_string_lossy();
    s.strip_suffix(".rs").unwrap_or(&s).to_string()
}

/// Which module may import which (`None`: any). A module is named by its name alone: `verify`,
/// whose cases are in granava-core and whose suite is in granava-studies, is one row. Imports
/// between crates are held by Cargo as well; these rows also order the modules of one crate.
const MODULES: &[(&str, Option<&[&str]>)] = &[
    // granava-core
    ("terrain", Some(&[])),
    ("physics", Some(&[])),
    ("cpu", Some(&[])),
    ("numfmt", Some(&[])),
    ("sampling", Some(&[])),
    ("diagnostics", Some(&["sampling"])),
    ("scene", Some(&["terrain", "physics"])),
    ("solver", Some(&["scene", "physics", "terrain"])),
    ("measure", Some(&["scene", "solver", "terrain"])),
    ("metrics", Some(&["terrain", "sampling"])),
    // granava-files
    ("io", Some(&["terrain"])),
    (
        "config",
        Some(&["io", "terrain", "physics", "scene", "metrics", "sampling"]),
    ),
    ("plot", Some(&["terrain", "numfmt", "io"])),
    // granava-studies (and core's `verify` cases)
    (
        "verify",
        Some(&[
            "scene", "physics", "terrain", "solver", "io", "plot", "numfmt",
        ]),
    ),
    ("resolution", Some(&["config", "solver", "measure"])),
    ("import", Some(&["config", "io"])),
    (
        "site",
        Some(&["config", "io", "measure", "scene", "solver", "terrain"]),
    ),
    (
        "calibrate",
        Some(&[
            "config",
            "scene",
            "site",
            "measure",
            "metrics",
            "sampling",
            "diagnostics",
            "solver",
            "terrain",
            "io",
            "plot",
            "numfmt",
        ]),
    ),
    (
        "coverage",
        Some(&[
            "calibrate",
            "site",
            "sampling",
            "diagnostics",
            "config",
            "io",
            "plot",
            "numfmt",
        ]),
    ),
    (
        "hazard",
        Some(&[
            "config",
            "sampling",
            "diagnostics",
            "scene",
            "site",
            "measure",
            "metrics",
            "solver",
            "terrain",
            "io",
            "plot",
            "numfmt",
        ]),
    ),
    // the command line
    ("cli", None),
];

/// Which sibling files a file of `physics` or `solver` (granava-core) may import: the pure
/// pieces import nothing, the laws only the trait and its helpers, nothing imports back up. A
/// `mod.rs` and its children build one module and are not rows. `sim` drives the step.
const INSIDE: &[(&str, &[&str])] = &[
    ("physics/basal", &[]),
    ("physics/select", &[]),
    ("physics/param", &[]),
    ("physics/resistance", &[]),
    ("physics/coulomb", &["basal", "select", "param"]),
    ("physics/voellmy", &["basal", "select", "param"]),
    ("physics/granular", &["basal", "select", "param"]),
    ("physics/samosat", &["basal", "select", "param"]),
    ("physics/samosat_params", &["samosat", "param"]),
    ("physics/processes", &["granular", "param"]),
    (
        "physics/friction",
        &[
            "basal",
            "param",
            "coulomb",
            "voellmy",
            "granular",
            "samosat",
            "samosat_params",
        ],
    ),
    ("solver/rows", &[]),
    ("solver/batch", &[]),
    ("solver/lanes", &[]),
    ("solver/metric", &[]),
    ("solver/curvature", &[]),
    ("solver/secondary", &[]),
    ("solver/kernel", &["metric", "lanes"]),
    ("solver/live", &["metric"]),
    ("solver/region", &["kernel"]),
    ("solver/snow", &["kernel", "metric", "rows"]),
    ("solver/context", &["curvature", "metric", "rows"]),
    ("solver/friction", &["context", "kernel", "lanes", "snow"]),
    ("solver/finish", &["context", "friction", "lanes", "rows"]),
    (
        "solver/step",
        &[
            "context", "finish", "friction", "kernel", "lanes", "metric", "rows",
        ],
    ),
    (
        "solver/sim",
        &[
            "curvature",
            "finish",
            "kernel",
            "live",
            "metric",
            "region",
            "rows",
            "snow",
            "secondary",
            "step",
        ],
    ),
];

/// The modules `src/lib.rs` declares (`pub mod x;`).
fn declared_modules(src: &Path) -> BTreeSet<String> {
    let lib = code_only(&std::fs::read_to_string(src.join("lib.rs")).expect("src/lib.rs"));
    lib.lines()
        .filter_map(|l| {
            let l = l.trim();
            let l = l.strip_prefix("pub ").unwrap_or(l);
            l.strip_prefix("mod ")?
                .strip_suffix(';')
                .map(|m| m.trim().to_string())
        })
        .collect()
}

/// Imports between top-level modules of all crates, as found in the code. A module is named
/// by its name alone: `verify`, whose cases are in granava-core and whose suite is in
/// granava-studies, is one row.
fn module_imports() -> BTreeMap<String, BTreeMap<String, Vec<PathBuf>>> {
    let modules: BTreeSet<String> = src_dirs()
        .iter()
        .flat_map(|s| declared_modules(s))
        .collect();
    let mut g: BTreeMap<String, BTreeMap<String, Vec<PathBuf>>> = BTreeMap::new();
    for src in src_dirs() {
        for f in rust_files(&src) {
            let name = f.file_name().expect("file name").to_string_lossy();
            if f.parent() == Some(src.as_path()) && (name == "lib.rs" || name == "main.rs") {
                continue;
            }
            let m = top_module(&src, &f);
            let code = without_test_modules(&code_only(
                &std::fs::read_to_string(&f).expect("read source"),
            ));
            let entry = g.entry(m.clone()).or_default();
            for prefix in PREFIXES {
                for dep in first_segments(&code, prefix) {
                    // Items of a crate root (`granava_core::VERSION_LINE`) belong to no layer.
                    if dep != m && modules.contains(&dep) {
                        entry.entry(dep).or_default().push(f.clone());
                    }
                }
            }
        }
    }
    g
}

/// A cycle in a directed graph, if any (nodes in order, the first repeated at the end).
fn find_cycle(g: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        n: &str,
        g: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        path: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(n.to_string(), 1);
        path.push(n.to_string());
        for d in g.get(n).into_iter().flatten() {
            match state.get(d.as_str()).copied().unwrap_or(0) {
                1 => {
                    let k = path.iter().position(|p| p == d).expect("on the path");
                    let mut c = path[k..].to_vec();
                    c.push(d.clone());
                    return Some(c);
                }
                0 => {
                    if let Some(c) = visit(d, g, state, path) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        path.pop();
        state.insert(n.to_string(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for n in g.keys() {
        if state.get(n.as_str()).copied().unwrap_or(0) == 0 {
            let mut path = Vec::new();
            if let Some(c) = visit(n, g, &mut state, &mut path) {
                return Some(c);
            }
        }
    }
    None
}

#[test]
fn every_module_has_a_row_and_imports_only_what_its_row_allows() {
    let table: BTreeMap<&str, Option<&[&str]>> = MODULES.iter().copied().collect();
    let mut errors = Vec::new();
    for (m, deps) in module_imports() {
        let Some(allowed) = table.get(m.as_str()) else {
            errors.push(format!(
                "module `{m}` has no row in MODULES (tests/architecture.rs): add one"
            ));
            continue;
        };
        let Some(allowed) = allowed else { continue };
        for (dep, files) in deps {
            if !allowed.contains(&dep.as_str()) {
                let files: Vec<String> = files
                    .iter()
                    .map(|f| f.strip_prefix(root()).unwrap_or(f).display().to_string())
                    .collect();
                errors.push(format!(
                    "`{m}` imports `{dep}` ({}), which its row in MODULES does not allow: \
                     move the code, or change the row if the layering should change",
                    files.join(", ")
                ));
            }
        }
    }
    // Rows for modules that no longer exist keep the table from being true.
    for m in table.keys() {
        let exists = src_dirs()
            .iter()
            .any(|src| src.join(format!("{m}.rs")).exists() || src.join(m).is_dir());
        if !exists {
            errors.push(format!(
                "MODULES has a row for `{m}`, which is not a module"
            ));
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
}

#[test]
fn top_level_modules_import_each_other_without_cycles() {
    let g: BTreeMap<String, BTreeSet<String>> = module_imports()
        .into_iter()
        .map(|(m, deps)| (m, deps.into_keys().collect()))
        .collect();
    if let Some(c) = find_cycle(&g) {
        panic!("import cycle between modules: {}", c.join(" → "));
    }
}

/// Imports between the files of one module, in every crate: node `crate-folder:dir/stem`
/// (`crates/granava-core:physics/granular`) → the sibling files it names by `super::x` or by
/// the full `crate::…` path. A module root (`mod.rs`, or a file right under `src/`) is no
/// node: it and its children build the module.
fn sibling_imports() -> BTreeMap<String, BTreeSet<String>> {
    let mut g: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for ((_, krate), src) in CRATES.iter().zip(src_dirs()) {
        for f in rust_files(&src) {
            let dir = f.parent().expect("parent").to_path_buf();
            let stem = f.file_stem().expect("stem").to_string_lossy().to_string();
            if stem == "mod" || dir == src {
                continue;
            }
            let rel_dir = dir.strip_prefix(&src).expect("under src").to_path_buf();
            let node = format!("{krate}:{}/{stem}", rel_dir.display());
            let code = without_test_modules(&code_only(
                &std::fs::read_to_string(&f).expect("read source"),
            ));
            let mut sibs = first_segments(&code, "super::");
            // `crate::a::b::x`: the sibling x when the file lives in src/a/b/.
            let crate_path = format!(
                "crate::{}::",
                rel_dir.display().to_string().replace('/', "::")
            );
            sibs.extend(first_segments(&code, &crate_path));
            let edges = g.entry(node).or_default();
            for s in sibs {
                if s != stem && (dir.join(format!("{s}.rs")).exists() || dir.join(&s).is_dir()) {
                    edges.insert(format!("{krate}:{}/{s}", rel_dir.display()));
                }
            }
        }
    }
    g
}

#[test]
fn files_inside_a_module_import_each_other_without_cycles() {
    if let Some(c) = find_cycle(&sibling_imports()) {
        panic!(
            "import cycle between files of one module: {}",
            c.join(" → ")
        );
    }
}

/// The rules inside `physics` and `solver`: every file has a row in `INSIDE` and imports only
/// the siblings its row names.
#[test]
fn the_files_of_physics_and_solver_import_only_what_inside_allows() {
    let core = "crates/granava-core:";
    let table: BTreeMap<&str, &[&str]> = INSIDE.iter().copied().collect();
    let mut errors = Vec::new();
    let mut seen = BTreeSet::new();
    for (node, sibs) in sibling_imports() {
        let Some(file) = node.strip_prefix(core) else {
            continue;
        };
        if !(file.starts_with("physics/") || file.starts_with("solver/")) {
            continue;
        }
        seen.insert(file.to_string());
        let Some(allowed) = table.get(file) else {
            errors.push(format!(
                "{file}.rs has no row in INSIDE (tests/architecture.rs): add one naming the \
                 siblings it may import"
            ));
            continue;
        };
        for s in sibs {
            let name = s.rsplit('/').next().unwrap_or(&s);
            if !allowed.contains(&name) {
                errors.push(format!(
                    "{file}.rs imports its sibling `{name}`, which its row in INSIDE does not \
                     allow: move the code, or change the row if the structure should change"
                ));
            }
        }
    }
    for f in table.keys() {
        if !seen.contains(*f) {
            errors.push(format!("INSIDE has a row for `{f}`, which is not a file"));
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
}

#[test]
fn the_scanner_reads_grouped_imports_and_ignores_comments_and_strings() {
    let code = code_only(
        "use crate::{io::{self, IoError}, terrain};\n// use crate::plot;\n\
         let s = \"crate::cli\";\nlet t = r#\"crate::hazard\"#;\nfn f() { crate::solver::run(); }\n\
         let c = '\"'; use super::{granular::X, G};",
    );
    let crate_deps = first_segments(&code, "crate::");
    let want: BTreeSet<String> = ["io", "terrain", "solver"].map(String::from).into();
    assert_eq!(crate_deps, want);
    let sup = first_segments(&code, "super::");
    assert_eq!(sup, ["granular", "G"].map(String::from).into());
    let mut g = BTreeMap::new();
    g.insert("a".to_string(), BTreeSet::from(["b".to_string()]));
    g.insert("b".to_string(), BTreeSet::from(["a".to_string()]));
    assert_eq!(
        find_cycle(&g),
        Some(vec!["a".into(), "b".into(), "a".into()])
    );
    g.insert("b".to_string(), BTreeSet::new());
    assert_eq!(find_cycle(&g), None);
    let shipped = without_test_modules(
        "use crate::a;\n#[cfg(test)]\nmod tests {\n    use crate::b;\n    fn f() { {} }\n}\nuse crate::c;",
    );
    assert_eq!(
        first_segments(&shipped, "crate::"),
        ["a", "c"].map(String::from).into()
    );
}

/// granava-core computes and never touches the disk: no `std::fs`, no `File`, no
/// `OpenOptions` in any of its files (tests aside).
#[test]
fn the_core_crate_does_no_file_io() {
    let src = root().join("crates/granava-core/src");
    let mut errors = Vec::new();
    for f in rust_files(&src) {
        let code = without_test_modules(&code_only(
            &std::fs::read_to_string(&f).expect("read source"),
        ));
        for needle in ["std::fs", "fs::", "File::", "OpenOptions"] {
            if code.contains(needle) {
                let rel = f.strip_prefix(root()).unwrap_or(&f).display().to_string();
                errors.push(format!(
                    "{rel} uses `{needle}`: file I/O belongs in granava-files (io)"
                ));
            }
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
}

/// The crate table of ARCHITECTURE.md: crate → (its modules, the granava crates it may depend on).
fn crate_table() -> BTreeMap<String, (BTreeSet<String>, BTreeSet<String>)> {
    let text = std::fs::read_to_string(root().join("ARCHITECTURE.md")).expect("ARCHITECTURE.md");
    let start = text
        .find("| crate | modules | may depend on |")
        .expect("ARCHITECTURE.md has the crate table `| crate | modules | may depend on |`");
    let ticked = |cell: &str| -> Vec<String> {
        cell.split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_string)
            .collect()
    };
    let mut table = BTreeMap::new();
    for line in text[start..].lines().skip(2) {
        if !line.starts_with('|') {
            break;
        }
        let cells: Vec<&str> = line.split('|').map(str::trim).collect();
        // ["", crate, modules, may depend on, ""]
        assert!(cells.len() == 5, "malformed row of the crate table: {line}");
        let name = ticked(cells[1])
            .into_iter()
            .next()
            .unwrap_or_else(|| panic!("no crate named in the row {line}"));
        let modules = ticked(cells[2]).into_iter().collect();
        let deps = ticked(cells[3]).into_iter().collect();
        table.insert(name, (modules, deps));
    }
    assert!(!table.is_empty(), "the crate table has no rows");
    table
}

/// A crate's `Cargo.toml`, parsed.
fn manifest(dir: &str) -> toml::Table {
    let path = root().join(dir).join("Cargo.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The packages a manifest's code depends on: `[dependencies]` and every
/// `[target.….dependencies]` (not the dev-dependencies: tests and benches may use any crate).
fn dependencies(m: &toml::Table) -> BTreeSet<String> {
    let mut out: BTreeSet<String> = BTreeSet::new();
    let mut add = |t: Option<&toml::Value>| {
        if let Some(t) = t.and_then(toml::Value::as_table) {
            out.extend(t.keys().cloned());
        }
    };
    add(m.get("dependencies"));
    if let Some(targets) = m.get("target").and_then(toml::Value::as_table) {
        for t in targets.values() {
            add(t.get("dependencies"));
        }
    }
    out
}

/// Only the command line (the root package) parses arguments, draws progress bars and turns
/// errors into `anyhow` (ARCHITECTURE.md: "only `cli` turns them into `anyhow`").
const CLI_ONLY: [&str; 3] = ["clap", "indicatif", "anyhow"];
/// Nor do the computing layers plot, read TIFFs, optimise with argmin or carry `anyhow` errors.
const NOT_IN_CORE: [&str; 6] = ["clap", "plotters", "tiff", "argmin", "anyhow", "indicatif"];

#[test]
fn every_crate_has_a_row_and_depends_only_on_the_crates_below_it() {
    let table = crate_table();
    let mut errors = Vec::new();
    let names: BTreeSet<String> = CRATES.iter().map(|(n, _)| n.to_string()).collect();
    let rows: BTreeSet<String> = table.keys().cloned().collect();
    assert_eq!(
        rows, names,
        "ARCHITECTURE.md's crate table must have one row per crate of the workspace"
    );
    // The workspace has no other members than these.
    let root_manifest = manifest(".");
    let members: BTreeSet<String> = root_manifest["workspace"]["members"]
        .as_array()
        .expect("[workspace] members")
        .iter()
        .map(|v| v.as_str().expect("a member folder").to_string())
        .collect();
    let folders: BTreeSet<String> = CRATES
        .iter()
        .filter(|(_, d)| *d != ".")
        .map(|(_, d)| d.to_string())
        .collect();
    assert_eq!(
        members, folders,
        "[workspace] members of the root Cargo.toml"
    );
    for (name, dir) in CRATES {
        let m = manifest(dir);
        let package = m["package"]["name"].as_str().expect("package name");
        assert_eq!(package, name, "{dir}/Cargo.toml");
        let deps = dependencies(&m);
        let (modules, allowed) = &table[name];
        for d in deps.iter().filter(|d| d.starts_with("granava")) {
            if !allowed.contains(d) {
                errors.push(format!(
                    "{name} depends on {d}, which its row in ARCHITECTURE.md's crate table does \
                     not allow: a crate depends only on the crates below it"
                ));
            }
        }
        let (forbidden, why): (&[&str], &str) = match name {
            "granava" => (&[], ""),
            "granava-core" => (
                &NOT_IN_CORE,
                "the computing layers read no files, draw nothing and know no command line",
            ),
            _ => (&CLI_ONLY, "only the command line (the root package) may"),
        };
        for d in forbidden {
            if deps.contains(*d) {
                errors.push(format!("{name} depends on {d}: {why}"));
            }
        }
        let declared = declared_modules(&root().join(dir).join("src"));
        if &declared != modules {
            errors.push(format!(
                "{name}'s src/lib.rs declares the modules {declared:?}, its row in \
                 ARCHITECTURE.md's crate table lists {modules:?}"
            ));
        }
    }
    assert!(errors.is_empty(), "{}", errors.join("\n"));
}

/// With `autotests = false` (Cargo.toml), a test file that `tests/main.rs` does not declare
/// would never be compiled or run: every `tests/*.rs` is a module of it, but the binaries of
/// their own (`main.rs` itself and `fuzz_readers.rs`, which Cargo.toml names as targets).
#[test]
fn every_test_file_is_compiled_into_a_test_binary() {
    let dir = root().join("tests");
    let main = code_only(&std::fs::read_to_string(dir.join("main.rs")).expect("tests/main.rs"));
    let declared: BTreeSet<String> = main
        .lines()
        .filter_map(|l| l.trim().strip_prefix("mod ")?.strip_suffix(';'))
        .map(|m| m.trim().to_string())
        .collect();
    let cargo = manifest(".");
    let targets: BTreeSet<String> = cargo["test"]
        .as_array()
        .expect("[[test]] targets in Cargo.toml")
        .iter()
        .filter_map(|t| t.get("path")?.as_str().map(str::to_string))
        .collect();
    let mut missing = Vec::new();
    for e in std::fs::read_dir(&dir).expect("tests/") {
        let p = e.expect("entry").path();
        let (Some(stem), Some("rs")) = (
            p.file_stem().and_then(|s| s.to_str()),
            p.extension().and_then(|s| s.to_str()),
        ) else {
            continue;
        };
        if !declared.contains(stem) && !targets.contains(&format!("tests/{stem}.rs")) {
            missing.push(format!("tests/{stem}.rs"));
        }
    }
    assert!(
        missing.is_empty(),
        "{} never run: add `mod <name>;` to tests/main.rs (or a [[test]] target to Cargo.toml)",
        missing.join(", ")
    );
    assert!(declared.contains("cli_run") && targets.contains("tests/fuzz_readers.rs"));
}
