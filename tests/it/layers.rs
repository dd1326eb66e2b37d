//! The layering of `src/` as a test: the graph of `crate::` references between the library's
//! top-level modules (production code only; unit tests may use anything), checked for cycles
//! and for the arrows docs/architecture.md forbids. `scripts/modgraph.sh` prints the graph.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The pure control core: depends on nothing that knows about frames, files or time sources.
const CORE: &[&str] = &[
    "model",
    "control",
    "estimate",
    "correction",
    "route",
    "safety",
    "supervisor",
    "inputs",
    "sim",
    "metrics",
];
/// The layers above the core, lowest first.
const WIRE: &str = "wire";
const NODE: &str = "node";
const RUNTIME: &str = "runtime";
/// Users of `node` and `wire` that must not reach into the tokio shell.
const BELOW_RUNTIME: &[&str] = &["config", "record", "replay", "node", "wire", "scenario"];

type Graph = BTreeMap<String, BTreeMap<String, BTreeSet<PathBuf>>>;

fn src_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

fn top_level_modules(src: &Path) -> BTreeSet<String> {
    let mut mods = BTreeSet::new();
    for e in std::fs::read_dir(src).expect("src/") {
        let e = e.expect("entry");
        let name = e.file_name().to_string_lossy().into_owned();
        if e.path().is_dir() {
            mods.insert(name);
        } else if let Some(stem) = name.strip_suffix(".rs")
            && stem != "lib"
            && stem != "main"
        {
            mods.insert(stem.to_string());
        }
    }
    // The binary's own modules (`src/cli`) are the top of everything, not a library layer.
    mods.remove("cli");
    mods
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("dir") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The production part of a source file: without comments, and cut at its `mod tests`.
fn production_text(text: &str) -> String {
    let cut = text.find("#[cfg(test)]\nmod tests {").unwrap_or(text.len());
    text[..cut]
        .lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Top-level modules named after `crate::` in `text` (paths and `use crate::{a, b::c}` groups).
fn referenced(text: &str, mods: &BTreeSet<String>) -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    let mut rest = text;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // The group up to its closing brace, nested groups dropped: `a, b::, c::d`.
            let mut depth = 0usize;
            let mut flat = String::new();
            for c in group.chars() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    c if depth == 0 => flat.push(c),
                    _ => {}
                }
            }
            for item in flat.split(',') {
                let name = item.trim().split("::").next().unwrap_or("").trim();
                if mods.contains(name) {
                    found.insert(name.to_string());
                }
            }
        } else {
            let name: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if mods.contains(&name) {
                found.insert(name);
            }
        }
    }
    found
}

fn graph() -> Graph {
    let src = src_dir();
    let mods = top_level_modules(&src);
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut g = Graph::new();
    for f in files {
        let rel = f.strip_prefix(&src).expect("under src");
        let first = rel
            .components()
            .next()
            .expect("component")
            .as_os_str()
            .to_string_lossy()
            .into_owned();
        let from = first.strip_suffix(".rs").unwrap_or(&first).to_string();
        let file_name = f.file_name().expect("name").to_string_lossy().into_owned();
        if !mods.contains(&from) || file_name.ends_with("tests.rs") || file_name == "testref.rs" {
            continue;
        }
        let text = production_text(&std::fs::read_to_string(&f).expect("read"));
        for to in referenced(&text, &mods) {
            if to != from {
                g.entry(from.clone())
                    .or_default()
                    .entry(to)
                    .or_default()
                    .insert(rel.to_path_buf());
            }
        }
    }
    g
}

/// Strongly connected components with more than one module (Tarjan).
fn cycles(g: &Graph) -> Vec<Vec<String>> {
    struct T<'a> {
        g: &'a Graph,
        index: BTreeMap<&'a str, usize>,
        low: BTreeMap<&'a str, usize>,
        stack: Vec<&'a str>,
        on: BTreeSet<&'a str>,
        out: Vec<Vec<String>>,
    }
    fn visit<'a>(t: &mut T<'a>, v: &'a str) {
        let i = t.index.len();
        t.index.insert(v, i);
        t.low.insert(v, i);
        t.stack.push(v);
        t.on.insert(v);
        let g = t.g;
        for w in g.get(v).into_iter().flat_map(|m| m.keys()) {
            let w = w.as_str();
            if !t.index.contains_key(w) {
                visit(t, w);
                let lw = t.low[w];
                let lv = t.low[v];
                t.low.insert(v, lv.min(lw));
            } else if t.on.contains(w) {
                let iw = t.index[w];
                let lv = t.low[v];
                t.low.insert(v, lv.min(iw));
            }
        }
        if t.low[v] == t.index[v] {
            let mut comp = Vec::new();
            while let Some(w) = t.stack.pop() {
                t.on.remove(w);
                comp.push(w.to_string());
                if w == v {
                    break;
                }
            }
            if comp.len() > 1 {
                comp.sort();
                t.out.push(comp);
            }
        }
    }
    let mut t = T {
        g,
        index: BTreeMap::new(),
        low: BTreeMap::new(),
        stack: Vec::new(),
        on: BTreeSet::new(),
        out: Vec::new(),
    };
    for v in g.keys() {
        if !t.index.contains_key(v.as_str()) {
            visit(&mut t, v.as_str());
        }
    }
    t.out
}

fn render(g: &Graph) -> String {
    let mut s = String::new();
    for (from, tos) in g {
        let names: Vec<&str> = tos.keys().map(String::as_str).collect();
        s += &format!("{from} -> {}\n", names.join(", "));
    }
    s
}

/// Arrows that break a layering rule, with the files that make them.
fn violations(g: &Graph) -> Vec<String> {
    let mut bad = Vec::new();
    let mut forbid = |from: &str, to: &str, why: &str| {
        if let Some(files) = g.get(from).and_then(|m| m.get(to)) {
            bad.push(format!("{from} -> {to} ({why}): {files:?}"));
        }
    };
    for c in CORE {
        for upper in [
            WIRE, NODE, RUNTIME, "config", "record", "replay", "scenario",
        ] {
            forbid(
                c,
                upper,
                "the core knows no frames, files, loops or scenarios",
            );
        }
    }
    for below in BELOW_RUNTIME {
        forbid(
            below,
            RUNTIME,
            "only the binary and runtime itself use the tokio shell",
        );
    }
    for upper in [NODE, "config", "record", "replay"] {
        forbid(
            WIRE,
            upper,
            "the CAN contract is below everything that uses it",
        );
    }
    for upper in ["config", "record", "replay"] {
        forbid(NODE, upper, "node is built on by config, record and replay");
    }
    bad
}

#[test]
fn the_top_level_modules_form_layers_without_cycles() {
    let g = graph();
    let text = render(&g);
    // Printed for `scripts/modgraph.sh` (cargo shows it with --nocapture).
    println!("{text}");
    for m in [
        "wire",
        "node",
        "runtime",
        "supervisor",
        "control",
        "record",
        "config",
    ] {
        assert!(g.contains_key(m), "module {m} not found in:\n{text}");
    }
    let c = cycles(&g);
    assert!(
        c.is_empty(),
        "cycles between top-level modules: {c:?}\n{text}"
    );
    let v = violations(&g);
    assert!(
        v.is_empty(),
        "layering violations:\n{}\n\n{text}",
        v.join("\n")
    );
}

#[test]
fn the_layer_check_sees_a_cycle_and_a_forbidden_arrow() {
    // The checker itself, on a graph with a cycle (a -> b -> a) and a core -> runtime arrow.
    let mut g = Graph::new();
    let file = || BTreeSet::from([PathBuf::from("x.rs")]);
    g.entry("a".into()).or_default().insert("b".into(), file());
    g.entry("b".into()).or_default().insert("a".into(), file());
    g.entry("safety".into())
        .or_default()
        .insert("runtime".into(), file());
    assert_eq!(cycles(&g), vec![vec!["a".to_string(), "b".to_string()]]);
    let v = violations(&g);
    assert_eq!(v.len(), 1, "{v:?}");
    assert!(v[0].starts_with("safety -> runtime"), "{v:?}");
    // `use crate::{a, b::c}` groups and plain paths are both read; comments are not.
    let mods: BTreeSet<String> = ["a", "b", "c", "d"].iter().map(|s| s.to_string()).collect();
    let text = production_text(
        "use crate::{a, b::{x, y}};\nfn f() { crate::c::g(); } // crate::d\n#[cfg(test)]\nmod tests {\n use crate::d;\n}",
    );
    let r = referenced(&text, &mods);
    assert_eq!(r, ["a", "b", "c"].iter().map(|s| s.to_string()).collect());
}
