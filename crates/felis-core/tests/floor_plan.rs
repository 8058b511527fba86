//! The crate's floor plan, read from `src/` as text: the top-level modules in layers, each
//! importing only from the layers below it (no arrow up, so no import loop), and no source file
//! over `MAX_LINES` lines of code with its tests counted apart.
//!
//! What counts as an import: every path `crate::m::...` (in a `use` or inline) and every
//! `super::...` that climbs to the crate root, in code that is not a test. Tests (a file's
//! trailing `mod tests { ... }`, and the files `tests.rs` and `*_tests.rs` that such a module
//! is) may use anything: a learner's tests build agents through the registry above it.
use std::collections::{BTreeMap, BTreeSet};
use std::fs;
use std::path::{Path, PathBuf};

/// Top to bottom. A module imports only from layers below its own; the modules of one layer
/// import none of each other.
const LAYERS: &[&[&str]] = &[
    // the agent the bindings drive, and its checkpoint format
    &["agent"],
    // the registry of the algorithms: one row each, naming how its learner is built
    &["algorithms"],
    // the learners: the paper's (Algorithm 1; the replay engine of Algorithm 2 and its
    // estimators) and SAC with its CrossQ and DroQ options
    &["bac", "replay", "sac"],
    // the contract every learner meets, and its statistics
    &["learner"],
    // the one table of settings
    &["settings"],
    // shared parts, each above those it uses
    &["network"],
    &["database"],
    &["policy"],
    &["kernels"],
    &["rng"],
    &["codec"],
    &["aligned"],
    &["atomic"],
    &["memory"],
    &["input"],
    &["error"],
];

/// The most lines of code in one source file, its tests counted apart.
const MAX_LINES: usize = 700;

fn src() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("src")
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// The file's path below `src/`, as components.
fn parts(path: &Path) -> Vec<String> {
    path.strip_prefix(src())
        .unwrap()
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect()
}

/// Whether the file is a test module of its own.
fn is_test_file(path: &Path) -> bool {
    let name = path.file_name().unwrap().to_string_lossy();
    name == "tests.rs" || name.ends_with("_tests.rs")
}

/// The top-level module a file belongs to (`None` for `lib.rs`).
fn top_module(path: &Path) -> Option<String> {
    let p = parts(path);
    match p.as_slice() {
        [f] if f == "lib.rs" => None,
        [f] => Some(f.trim_end_matches(".rs").to_string()),
        [dir, ..] => Some(dir.clone()),
        [] => unreachable!(),
    }
}

/// How deep the file's module sits below the crate root (`src/a.rs`, `src/a/mod.rs`: 1).
fn depth(path: &Path) -> usize {
    let p = parts(path);
    let last = p.last().unwrap();
    if last == "mod.rs" {
        p.len() - 1
    } else {
        p.len()
    }
}

/// The lines of the file before its trailing `#[cfg(test)] mod tests { ... }`, if it has one.
fn code_lines(text: &str) -> Vec<&str> {
    let lines: Vec<&str> = text.lines().collect();
    for (i, l) in lines.iter().enumerate() {
        if *l == "mod tests {" {
            let mut start = i;
            while start > 0 && lines[start - 1].starts_with("#[") {
                start -= 1;
            }
            assert!(
                lines[start..i].contains(&"#[cfg(test)]"),
                "a `mod tests` not behind #[cfg(test)]"
            );
            return lines[..start].to_vec();
        }
    }
    lines
}

/// A line with its comment and the contents of its string and char literals blanked.
fn code_of(line: &str) -> String {
    let chars: Vec<char> = line.chars().collect();
    let mut out = String::new();
    let mut i = 0;
    let mut in_str = false;
    while i < chars.len() {
        let c = chars[i];
        if in_str {
            if c == '\\' {
                i += 2;
                continue;
            }
            if c == '"' {
                in_str = false;
                out.push('"');
            }
            i += 1;
            continue;
        }
        if c == '/' && chars.get(i + 1) == Some(&'/') {
            break;
        }
        if c == '"' {
            in_str = true;
            out.push('"');
        } else if c == '\'' && chars.get(i + 2) == Some(&'\'') {
            // a char literal such as '"'
            out.push_str("' '");
            i += 3;
            continue;
        } else if c == '\'' && chars.get(i + 1) == Some(&'\\') {
            // an escaped char literal such as '\''
            let close = (i + 2..chars.len()).find(|&j| chars[j] == '\'');
            out.push_str("' '");
            i = close.map_or(chars.len(), |j| j + 1);
            continue;
        } else {
            out.push(c);
        }
        i += 1;
    }
    out
}

fn ident_at(s: &str) -> String {
    s.chars()
        .take_while(|c| c.is_alphanumeric() || *c == '_')
        .collect()
}

/// The first segments of the paths after `crate::` (and after enough `super::` to climb to the
/// root from a module `depth` deep) in `code`.
fn root_paths(code: &str, depth: usize, out: &mut Vec<String>) {
    let bytes = code.as_bytes();
    let mut i = 0;
    while i < code.len() {
        let rest = &code[i..];
        let boundary = i == 0 || !(bytes[i - 1].is_ascii_alphanumeric() || bytes[i - 1] == b'_');
        let after = if boundary && rest.starts_with("crate::") {
            Some(&rest["crate::".len()..])
        } else if boundary && rest.starts_with("super::") {
            let mut r = rest;
            let mut n = 0;
            while let Some(t) = r.strip_prefix("super::") {
                r = t;
                n += 1;
            }
            i += n * "super::".len();
            (n >= depth).then_some(r)
        } else {
            None
        };
        match after {
            Some(r) if r.starts_with('{') => {
                // `crate::{a::x, b}`: the first segment of each item of the group
                let close = r.find('}').unwrap_or(r.len());
                for item in r[1..close].split(',') {
                    let id = ident_at(item.trim());
                    if !id.is_empty() {
                        out.push(id);
                    }
                }
                i += 1;
            }
            Some(r) => {
                out.push(ident_at(r));
                i += 1;
            }
            None => i += 1,
        }
    }
}

/// `pub use m::{A, B};` in lib.rs: which module each re-exported name comes from.
fn reexports(lib: &str) -> BTreeMap<String, String> {
    let mut map = BTreeMap::new();
    for line in lib.lines() {
        let Some(rest) = line.strip_prefix("pub use ") else {
            continue;
        };
        let module = ident_at(rest);
        let tail = rest.trim_end_matches(';');
        let names: Vec<&str> = match tail.find('{') {
            Some(b) => tail[b + 1..].trim_end_matches('}').split(',').collect(),
            None => vec![tail.rsplit("::").next().unwrap()],
        };
        for n in names {
            let n = n.trim().rsplit(" as ").next().unwrap().trim();
            if !n.is_empty() {
                map.insert(n.to_string(), module.clone());
            }
        }
    }
    map
}

struct Plan {
    /// module -> the modules it imports, with a file and line of each
    imports: BTreeMap<String, BTreeMap<String, String>>,
    /// (file, lines of code) of every source file that is not a test
    sizes: Vec<(String, usize)>,
    modules: BTreeSet<String>,
}

fn read_plan() -> Plan {
    let lib = fs::read_to_string(src().join("lib.rs")).unwrap();
    let names = reexports(&lib);
    // the modules of files (`mod m;`, public or not); an inline module such as `internals`
    // is lib.rs's own
    let modules: BTreeSet<String> = lib
        .lines()
        .filter_map(|l| l.strip_suffix(';'))
        .filter_map(|l| {
            ["pub mod ", "pub(crate) mod ", "mod "]
                .iter()
                .find_map(|p| l.strip_prefix(p))
        })
        .map(str::to_string)
        .collect();
    let mut files = Vec::new();
    rust_files(&src(), &mut files);
    let mut imports: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    let mut sizes = Vec::new();
    for f in files {
        let Some(from) = top_module(&f) else {
            continue;
        };
        if is_test_file(&f) {
            continue;
        }
        let text = fs::read_to_string(&f).unwrap();
        let code = code_lines(&text);
        let shown = parts(&f).join("/");
        sizes.push((shown.clone(), code.len()));
        for (n, line) in code.iter().enumerate() {
            if line.trim_start().starts_with("//") {
                continue;
            }
            let mut found = Vec::new();
            root_paths(&code_of(line), depth(&f), &mut found);
            for id in found {
                let to = if modules.contains(&id) {
                    id
                } else if let Some(m) = names.get(&id) {
                    m.clone()
                } else {
                    continue; // an item of the root itself, such as VERSION
                };
                if to != from {
                    imports
                        .entry(from.clone())
                        .or_default()
                        .entry(to)
                        .or_insert(format!("src/{shown}:{}", n + 1));
                }
            }
        }
    }
    Plan {
        imports,
        sizes,
        modules,
    }
}

fn layer_of(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

#[test]
fn every_module_has_its_place_in_the_layers() {
    let plan = read_plan();
    let listed: BTreeSet<String> = LAYERS
        .iter()
        .flat_map(|l| l.iter())
        .map(|s| s.to_string())
        .collect();
    let unplaced: Vec<&String> = plan.modules.difference(&listed).collect();
    let gone: Vec<&String> = listed.difference(&plan.modules).collect();
    assert!(
        unplaced.is_empty(),
        "modules missing from LAYERS: {unplaced:?}"
    );
    assert!(
        gone.is_empty(),
        "LAYERS names modules lib.rs does not have: {gone:?}"
    );
    // the reading works: the agent imports the registry, and the learners the contract
    assert!(plan.imports["agent"].contains_key("algorithms"));
    for learner in ["bac", "replay", "sac"] {
        assert!(plan.imports[learner].contains_key("learner"), "{learner}");
    }
}

#[test]
fn imports_go_down_the_layers() {
    let plan = read_plan();
    let mut up = Vec::new();
    for (from, tos) in &plan.imports {
        let a = layer_of(from).unwrap();
        for (to, at) in tos {
            let b = layer_of(to).unwrap();
            if b <= a {
                up.push(format!("{from} -> {to} ({at})"));
            }
        }
    }
    assert!(
        up.is_empty(),
        "imports up or across the layers:\n{}",
        up.join("\n")
    );
}

#[test]
fn no_import_loop() {
    let plan = read_plan();
    // depth-first search for a back edge, independent of the layers
    fn visit(
        m: &str,
        imports: &BTreeMap<String, BTreeMap<String, String>>,
        path: &mut Vec<String>,
        done: &mut BTreeSet<String>,
    ) -> Option<Vec<String>> {
        if let Some(i) = path.iter().position(|p| p == m) {
            let mut cycle = path[i..].to_vec();
            cycle.push(m.to_string());
            return Some(cycle);
        }
        if done.contains(m) {
            return None;
        }
        path.push(m.to_string());
        for to in imports.get(m).into_iter().flat_map(|t| t.keys()) {
            if let Some(c) = visit(to, imports, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(m.to_string());
        None
    }
    let mut done = BTreeSet::new();
    for m in &plan.modules {
        if let Some(cycle) = visit(m, &plan.imports, &mut Vec::new(), &mut done) {
            panic!("an import loop: {}", cycle.join(" -> "));
        }
    }
}

#[test]
fn no_source_file_is_over_the_limit() {
    let plan = read_plan();
    let over: Vec<String> = plan
        .sizes
        .iter()
        .filter(|(_, n)| *n > MAX_LINES)
        .map(|(f, n)| format!("{f}: {n} lines"))
        .collect();
    assert!(
        over.is_empty(),
        "over {MAX_LINES} lines of code (move its tests to their own file, or split it):\n{}",
        over.join("\n")
    );
}

#[test]
fn the_reading_finds_what_it_should() {
    let mut found = Vec::new();
    root_paths(&code_of("use crate::{a::X, b};"), 1, &mut found);
    root_paths(
        &code_of("let f = crate::network::Forward::default(); // crate::x"),
        1,
        &mut found,
    );
    root_paths(
        &code_of("let s = \"crate::y\"; super::z::w();"),
        1,
        &mut found,
    );
    root_paths(&code_of("use super::window::Window;"), 2, &mut found);
    root_paths(
        &code_of("let c = '\"'; let d = super::super::agent::Agent;"),
        2,
        &mut found,
    );
    assert_eq!(found, ["a", "b", "network", "z", "agent"]);
    let lines = code_lines("a\nb\n#[cfg(test)]\n#[allow(x)]\nmod tests {\n}\n");
    assert_eq!(lines, ["a", "b"]);
}
