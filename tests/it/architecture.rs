//! The dependency rule of ARCHITECTURE.md, read from the `crate::` paths of
//! every source file (rust-analyzer's `tidy.rs` does this kind of check):
//! a module uses only its own layer and the layers below it, the crate's
//! internals never go through the public facades of `lib.rs`, and the
//! modules form no import cycle.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use crate::support::root;

/// The layers, lowest first.
const LAYERS: [&str; 8] = [
    "base", "io", "stages", "dump", "pipeline", "eval", "synth", "cli",
];

/// Names re-exported at the crate root from `base`.
const ROOT_ITEMS: [&str; 10] = [
    "Error",
    "Result",
    "Real",
    "Tensor",
    "Config",
    "DatasetKind",
    "Profile",
    "BBox",
    "Intrinsics",
    "Pose",
];

fn layer_of(first: &str) -> Option<usize> {
    if first == "fuzzing" {
        return Some(LAYERS.len() - 1);
    }
    LAYERS.iter().position(|l| *l == first)
}

/// `src/stages/render/mod.rs` -> `stages::render`; `src/fuzzing.rs` -> `fuzzing`.
fn module_of(rel: &str) -> Option<String> {
    let rel = rel.strip_prefix("src/")?.strip_suffix(".rs")?;
    let parts: Vec<&str> = rel.split('/').filter(|p| *p != "mod").collect();
    match parts.as_slice() {
        [] | ["lib"] | ["main"] => None,
        [one] => Some(one.to_string()),
        [a, b, ..] => Some(format!("{a}::{b}")),
    }
}

/// Every `crate::a::b` path outside comments, as (line, "a", Some("b")).
fn crate_paths(text: &str) -> Vec<(usize, String, Option<String>)> {
    let mut out = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let code = line.trim_start();
        if code.starts_with("//") {
            continue;
        }
        let code = match code.find("//") {
            Some(i) => &code[..i],
            None => code,
        };
        let mut rest = code;
        while let Some(i) = rest.find("crate::") {
            let before = rest[..i].chars().last();
            rest = &rest[i + 7..];
            if matches!(before, Some(c) if c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let ident = |s: &str| -> String {
                s.chars()
                    .take_while(|c| c.is_alphanumeric() || *c == '_')
                    .collect()
            };
            let a = ident(rest);
            let after = &rest[a.len()..];
            let b = after
                .strip_prefix("::")
                .map(ident)
                .filter(|b| !b.is_empty());
            if a.is_empty() {
                // `use crate::{A, B}`: root items.
                if let Some(r) = rest.strip_prefix('{') {
                    for item in r.split('}').next().unwrap_or("").split(',') {
                        let it = ident(item.trim());
                        if !it.is_empty() {
                            out.push((ln + 1, it, None));
                        }
                    }
                }
                continue;
            }
            out.push((ln + 1, a, b));
        }
    }
    out
}

/// The violations of the rule in `files` (relative path -> text).
fn violations(files: &BTreeMap<String, String>) -> Vec<String> {
    let mut bad = Vec::new();
    let mut edges: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for (rel, text) in files {
        let Some(me) = module_of(rel) else { continue };
        let my_layer = layer_of(me.split("::").next().unwrap_or("")).unwrap_or_else(|| {
            bad.push(format!("{rel}: not in a layer folder"));
            0
        });
        for (ln, a, b) in crate_paths(text) {
            if ROOT_ITEMS.contains(&a.as_str()) {
                continue;
            }
            let Some(l) = layer_of(&a) else {
                bad.push(format!(
                    "{rel}:{ln}: crate::{a} is not a layer (internal code uses crate::<layer>::..., not the public facades)"
                ));
                continue;
            };
            if l > my_layer {
                bad.push(format!(
                    "{rel}:{ln}: {me} ({}) uses crate::{a} ({}), a higher layer",
                    LAYERS[my_layer.min(LAYERS.len() - 1)],
                    LAYERS[l]
                ));
            }
            let target = match (&b, a.as_str()) {
                (_, "fuzzing") => a.clone(),
                (Some(b), _) => format!("{a}::{b}"),
                (None, _) => a.clone(),
            };
            if target != me && target.contains("::") {
                edges.entry(me.clone()).or_default().insert(target);
            }
        }
    }
    // Cycles among modules (depth-first search, colours 1 = open, 2 = done).
    fn visit(
        n: &str,
        edges: &BTreeMap<String, BTreeSet<String>>,
        colour: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
        bad: &mut Vec<String>,
    ) {
        colour.insert(n.to_string(), 1);
        stack.push(n.to_string());
        for m in edges.get(n).into_iter().flatten() {
            match colour.get(m.as_str()).copied() {
                Some(1) => {
                    let i = stack.iter().position(|s| s == m).unwrap_or(0);
                    bad.push(format!("import cycle: {} -> {m}", stack[i..].join(" -> ")));
                }
                Some(_) => {}
                None => visit(m, edges, colour, stack, bad),
            }
        }
        stack.pop();
        colour.insert(n.to_string(), 2);
    }
    let mut colour = BTreeMap::new();
    for n in edges.keys() {
        if !colour.contains_key(n.as_str()) {
            visit(n, &edges, &mut colour, &mut Vec::new(), &mut bad);
        }
    }
    bad
}

fn sources() -> BTreeMap<String, String> {
    fn walk(dir: &Path, base: &Path, out: &mut BTreeMap<String, String>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, base, out);
            } else if p.extension().is_some_and(|x| x == "rs") {
                let rel = p
                    .strip_prefix(base)
                    .unwrap()
                    .to_string_lossy()
                    .replace('\\', "/");
                out.insert(rel, std::fs::read_to_string(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(&root().join("src"), &root(), &mut out);
    out
}

#[test]
fn dependency_rule_holds() {
    let files = sources();
    // Not vacuous: every layer has files and the check sees their paths.
    for l in LAYERS {
        assert!(
            files.keys().any(|k| k.starts_with(&format!("src/{l}/"))),
            "no files in src/{l}"
        );
    }
    let n_paths: usize = files.values().map(|t| crate_paths(t).len()).sum();
    assert!(n_paths > 300, "only {n_paths} crate:: paths found");
    let bad = violations(&files);
    assert!(
        bad.is_empty(),
        "dependency rule broken:\n{}",
        bad.join("\n")
    );
}

#[test]
fn a_planted_back_edge_fails() {
    let mut files = sources();
    let g = files.get_mut("src/base/geometry.rs").unwrap();
    g.push_str("\nuse crate::eval::metrics::median;\n");
    let bad = violations(&files);
    assert!(
        bad.iter()
            .any(|b| b.starts_with("src/base/geometry.rs:") && b.contains("higher layer")),
        "{bad:?}"
    );

    let mut files = sources();
    files
        .get_mut("src/stages/crop.rs")
        .unwrap()
        .push_str("\nfn f() { crate::render::x(); }\n");
    let bad = violations(&files);
    assert!(bad.iter().any(|b| b.contains("facades")), "{bad:?}");

    // A cycle inside one layer: update -> losses while losses -> update.
    let mut files = sources();
    files
        .get_mut("src/stages/update.rs")
        .unwrap()
        .push_str("\nuse crate::stages::losses::huber;\n");
    let bad = violations(&files);
    assert!(bad.iter().any(|b| b.contains("import cycle")), "{bad:?}");
}
