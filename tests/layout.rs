//! The crate's layout has no import circle: among the modules of any one parent (the
//! crate's stages and shell at the top; each stage's parts inside it), what one module
//! uses from its siblings never leads back to it. Also, the numeric core (magnify,
//! edges, track, modal) uses nothing of the service shell, and neither it nor the video
//! generator (`synth`, but for its `files`) reads the disk or the environment or starts
//! programs: they take values.
//!
//! Read from the sources: every `crate::` and `super::` path outside comments and unit
//! tests (a unit test may use whatever it checks against) is an edge from the module
//! whose file holds it to the module it names.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// A module's path below the crate root, e.g. `["track", "subpixel"]`.
type ModPath = Vec<String>;

fn module_path(relative: &Path) -> ModPath {
    let mut parts: Vec<String> = relative
        .with_extension("")
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if matches!(parts.last().map(String::as_str), Some("mod" | "lib")) {
        parts.pop();
    }
    parts
}

fn sources(dir: &Path, root: &Path, out: &mut Vec<(ModPath, String)>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .expect("src is readable")
        .map(|e| e.expect("a directory entry").path())
        .collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            sources(&path, root, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            let relative = path.strip_prefix(root).expect("below src");
            if relative == Path::new("main.rs") {
                continue; // the binary, not the library's layout
            }
            let text = std::fs::read_to_string(&path).expect("a readable source file");
            out.push((module_path(relative), text));
        }
    }
}

/// The source without comments, string literals' contents, and `#[cfg(test)]` items.
fn code_of(text: &str) -> String {
    let bytes = text.as_bytes();
    let mut out = String::with_capacity(text.len());
    let mut i = 0;
    while i < bytes.len() {
        if text[i..].starts_with("//") {
            while i < bytes.len() && bytes[i] != b'\n' {
                i += 1;
            }
        } else if text[i..].starts_with("/*") {
            i += text[i..].find("*/").map_or(bytes.len() - i, |e| e + 2);
        } else if bytes[i] == b'"' && !text[..i].ends_with('\'') {
            i += 1;
            while i < bytes.len() && bytes[i] != b'"' {
                i += if bytes[i] == b'\\' { 2 } else { 1 };
            }
            i += 1;
            out.push_str("\"\"");
        } else if text[i..].starts_with("#[cfg(test)]") {
            i += "#[cfg(test)]".len();
            // Skip the item: up to its `;`, or its balanced block.
            let mut depth = 0usize;
            while i < bytes.len() {
                match bytes[i] {
                    b'{' => depth += 1,
                    b'}' => {
                        depth -= 1;
                        if depth == 0 {
                            i += 1;
                            break;
                        }
                    }
                    b';' if depth == 0 => {
                        i += 1;
                        break;
                    }
                    _ => {}
                }
                i += 1;
            }
        } else {
            let c = text[i..].chars().next().expect("a char");
            out.push(c);
            i += c.len_utf8();
        }
    }
    out
}

fn is_ident(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

/// The paths of a use tree starting at `text[*i..]`, each with `prefix` in front.
fn tree(text: &[u8], i: &mut usize, prefix: &[String], out: &mut Vec<Vec<String>>) {
    let skip_space = |i: &mut usize| {
        while *i < text.len() && text[*i].is_ascii_whitespace() {
            *i += 1;
        }
    };
    let mut path = prefix.to_vec();
    loop {
        skip_space(i);
        if *i < text.len() && text[*i] == b'{' {
            *i += 1;
            loop {
                tree(text, i, &path, out);
                skip_space(i);
                match text.get(*i) {
                    Some(b',') => *i += 1,
                    Some(b'}') => {
                        *i += 1;
                        break;
                    }
                    _ => break,
                }
                skip_space(i);
                if text.get(*i) == Some(&b'}') {
                    *i += 1;
                    break;
                }
            }
            return;
        }
        let start = *i;
        while *i < text.len() && is_ident(text[*i]) {
            *i += 1;
        }
        if *i == start {
            break;
        }
        path.push(String::from_utf8_lossy(&text[start..*i]).into_owned());
        if text[*i..].starts_with(b"::") {
            *i += 2;
        } else {
            break;
        }
    }
    out.push(path);
}

/// Every absolute module path that `code` (in module `me`) names through `crate::`,
/// `super::` or `self::`.
fn references(me: &ModPath, code: &str) -> Vec<Vec<String>> {
    let text = code.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < text.len() {
        let before_ok = i == 0 || !(is_ident(text[i - 1]) || text[i - 1] == b':');
        let rest = &text[i..];
        let base: Option<(Vec<String>, usize)> = if !before_ok {
            None
        } else if rest.starts_with(b"crate::") {
            Some((Vec::new(), "crate::".len()))
        } else if rest.starts_with(b"super::") || rest.starts_with(b"self::") {
            // In `a/b.rs`, `self` is `a::b` and `super` is `a`; `mod.rs` is its folder.
            let mut base = me.clone();
            let mut n = 0;
            if rest.starts_with(b"self::") {
                n += "self::".len();
            }
            while text[i + n..].starts_with(b"super::") {
                base.pop();
                n += "super::".len();
            }
            Some((base, n))
        } else {
            None
        };
        match base {
            Some((base, n)) => {
                i += n;
                tree(text, &mut i, &base, &mut out);
            }
            None => i += 1,
        }
    }
    out
}

/// The modules declared `#[cfg(test)] mod name;` (in files of their own).
fn test_modules(files: &[(ModPath, String)]) -> Vec<ModPath> {
    let mut out = Vec::new();
    for (me, text) in files {
        let mut rest = text.as_str();
        while let Some(at) = rest.find("#[cfg(test)]") {
            rest = &rest[at + "#[cfg(test)]".len()..];
            let item = rest.trim_start();
            if let Some(name) = item.strip_prefix("mod ").and_then(|m| m.split_once(';')) {
                let name = name.0.trim();
                if name.bytes().all(is_ident) {
                    let mut path = me.clone();
                    path.push(name.to_owned());
                    out.push(path);
                }
            }
        }
    }
    out
}

/// The edges among siblings: parent → (module → modules it uses).
fn sibling_edges(
    files: &[(ModPath, String)],
) -> BTreeMap<ModPath, BTreeMap<String, BTreeSet<String>>> {
    let modules: BTreeSet<ModPath> = files.iter().map(|(m, _)| m.clone()).collect();
    let tests = test_modules(files);
    let mut edges: BTreeMap<ModPath, BTreeMap<String, BTreeSet<String>>> = BTreeMap::new();
    for (me, text) in files {
        if tests.iter().any(|t| me.starts_with(t)) {
            continue;
        }
        let code = code_of(text);
        for target in references(me, &code) {
            let common = me.iter().zip(&target).take_while(|(a, b)| a == b).count();
            let (Some(from), Some(to)) = (me.get(common), target.get(common)) else {
                continue;
            };
            let parent = me[..common].to_vec();
            let mut to_module = parent.clone();
            to_module.push(to.clone());
            if modules.contains(&to_module) {
                edges
                    .entry(parent)
                    .or_default()
                    .entry(from.clone())
                    .or_default()
                    .insert(to.clone());
            }
        }
    }
    edges
}

/// A cycle in `graph`, if there is one, as the modules along it.
fn find_cycle(graph: &BTreeMap<String, BTreeSet<String>>) -> Option<Vec<String>> {
    fn visit(
        node: &str,
        graph: &BTreeMap<String, BTreeSet<String>>,
        state: &mut BTreeMap<String, u8>,
        stack: &mut Vec<String>,
    ) -> Option<Vec<String>> {
        state.insert(node.to_owned(), 1);
        stack.push(node.to_owned());
        for next in graph.get(node).into_iter().flatten() {
            match state.get(next.as_str()).copied().unwrap_or(0) {
                1 => {
                    let at = stack.iter().position(|s| s == next).expect("on the stack");
                    let mut cycle = stack[at..].to_vec();
                    cycle.push(next.clone());
                    return Some(cycle);
                }
                0 => {
                    if let Some(c) = visit(next, graph, state, stack) {
                        return Some(c);
                    }
                }
                _ => {}
            }
        }
        stack.pop();
        state.insert(node.to_owned(), 2);
        None
    }
    let mut state = BTreeMap::new();
    for node in graph.keys() {
        if state.get(node.as_str()).copied().unwrap_or(0) == 0 {
            let mut stack = Vec::new();
            if let Some(c) = visit(node, graph, &mut state, &mut stack) {
                return Some(c);
            }
        }
    }
    None
}

fn crate_edges() -> BTreeMap<ModPath, BTreeMap<String, BTreeSet<String>>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&root, &root, &mut files);
    sibling_edges(&files)
}

#[test]
fn no_module_imports_one_that_leads_back_to_it() {
    let edges = crate_edges();
    // The checker reads this crate's paths: the pipeline uses the stages it runs.
    let pipeline = &edges[&Vec::new()]["pipeline"];
    for stage in ["job", "magnify", "edges", "track", "modal", "report"] {
        assert!(pipeline.contains(stage), "pipeline → {stage} not seen");
    }
    let cycles: Vec<String> = edges
        .iter()
        .filter_map(|(parent, graph)| {
            find_cycle(graph).map(|c| {
                let at = if parent.is_empty() {
                    "crate".to_owned()
                } else {
                    parent.join("::")
                };
                format!("in {at}: {}", c.join(" → "))
            })
        })
        .collect();
    assert!(cycles.is_empty(), "import circles:\n{}", cycles.join("\n"));
}

#[test]
fn the_numeric_core_uses_nothing_of_the_service_shell() {
    let edges = crate_edges();
    let top = edges.get(&Vec::new()).cloned().unwrap_or_default();
    let shell = [
        "api",
        "app",
        "cli",
        "config",
        "ffmpeg",
        "models",
        "onnxruntime",
        "queue",
        "store",
        "tools",
        "wheel",
    ];
    let mut found = Vec::new();
    for stage in ["magnify", "edges", "track", "modal"] {
        let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
        assert!(
            src.join(stage).is_dir() || src.join(format!("{stage}.rs")).is_file(),
            "no module {stage}"
        );
        for used in top.get(stage).into_iter().flatten() {
            if shell.contains(&used.as_str()) {
                found.push(format!("{stage} → {used}"));
            }
        }
    }
    assert!(
        found.is_empty(),
        "the core reaches into the shell: {found:?}"
    );
}

/// The places in `code` (already without comments, strings and unit tests) that reach the
/// disk, the environment or other processes.
fn io_in(code: &str) -> Vec<&'static str> {
    // Each also matches its `std::` path.
    const IO: [&str; 7] = [
        "fs::",
        "File::",
        "env::var",
        "process::",
        "Command::new",
        "read_dir",
        "OpenOptions",
    ];
    IO.into_iter().filter(|p| code.contains(p)).collect()
}

#[test]
fn the_numeric_core_reads_no_disk_and_no_environment() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    sources(&root, &root, &mut files);
    let mut found = Vec::new();
    let mut seen = 0;
    for (path, text) in &files {
        // The generator renders in memory too; only its `files` write what it rendered.
        let core = path.first().is_some_and(|top| {
            ["magnify", "edges", "track", "modal", "synth"].contains(&top.as_str())
        });
        if !core || path == &["synth", "files"] {
            continue;
        }
        seen += 1;
        for io in io_in(&code_of(text)) {
            found.push(format!("{}: {io}", path.join("::")));
        }
    }
    assert!(seen > 10, "only {seen} files of the core found");
    assert!(found.is_empty(), "the core does I/O: {found:?}");
    // The check is not blind: a write outside a unit test is seen, one inside is not.
    let seeded =
        "fn f() { std::fs::write(p, b) }\n#[cfg(test)]\nmod t { fn g() { std::env::var(\"X\"); } }";
    assert_eq!(io_in(&code_of(seeded)), vec!["fs::"]);
}

#[test]
fn the_checker_sees_a_circle_and_each_kind_of_path() {
    // Seeded sources: a → b by `crate::`, b → c by a grouped use, c → a by `super::`, a
    // test module's use ignored, a comment's ignored.
    let files: Vec<(ModPath, String)> = vec![
        (vec!["s".into()], "pub mod a; pub mod b; pub mod c; pub mod d;".into()),
        (
            vec!["s".into(), "a".into()],
            "use crate::s::b::Thing; // crate::s::d\n#[cfg(test)]\nmod tests { use super::super::d; }".into(),
        ),
        (
            vec!["s".into(), "b".into()],
            "use crate::{s::{c::{self, X}, Y}, other};".into(),
        ),
        (vec!["s".into(), "c".into()], "fn f() { super::a::g(); }".into()),
        (vec!["s".into(), "d".into()], "#[cfg(test)]\nmod tests;".into()),
        (
            vec!["s".into(), "d".into(), "tests".into()],
            "use crate::s::a;".into(),
        ),
    ];
    let edges = sibling_edges(&files);
    let graph = &edges[&vec!["s".to_owned()]];
    assert_eq!(graph["a"], BTreeSet::from(["b".to_owned()]));
    assert_eq!(graph["b"], BTreeSet::from(["c".to_owned()]));
    assert_eq!(graph["c"], BTreeSet::from(["a".to_owned()]));
    assert!(!graph.contains_key("d"));
    let cycle = find_cycle(graph).expect("a → b → c → a");
    assert_eq!(cycle.len(), 4);
    // Without c → a there is none.
    let mut acyclic = graph.clone();
    acyclic.remove("c");
    assert_eq!(find_cycle(&acyclic), None);
}
