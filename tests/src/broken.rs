//! Broken configuration files for the bad-config tests: the shipped files (`config/`) with
//! one key damaged, and which key it was.

use std::path::PathBuf;

/// The repository's root.
pub fn repo() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

/// The text of a shipped file, `config/NAME` (e.g. `nmpc.toml`, `scenarios/straight.toml`).
pub fn shipped(name: &str) -> String {
    let path = repo().join("config").join(name);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// `text` with `key` (dotted: `section.key`, or a top-level key) set to `value`. Panics when
/// the file has no such key, so a test cannot silently damage nothing.
pub fn with_value(text: &str, key: &str, value: &str) -> String {
    let (section, name) = key.rsplit_once('.').unwrap_or(("", key));
    let mut current = String::new();
    let mut done = false;
    let lines: Vec<String> = text
        .lines()
        .map(|line| {
            let t = line.trim();
            if t.starts_with('[') {
                current = t.trim_matches(|c| c == '[' || c == ']').to_owned();
            } else if !done && current == section && t.split_once('=').is_some_and(|(k, _)| k.trim() == name) {
                done = true;
                return format!("{name} = {value}");
            }
            line.to_owned()
        })
        .collect();
    assert!(done, "no key `{key}` in the text:\n{text}");
    lines.join("\n") + "\n"
}

/// The first key of `text` whose value is a number, dotted (`section.key`), skipping arrays
/// of tables: the key a wrong-type test breaks.
pub fn first_number_key(text: &str) -> String {
    let mut section = String::new();
    for line in text.lines() {
        let t = line.trim();
        if t.starts_with("[[") {
            section = "<array>".into();
        } else if t.starts_with('[') {
            section = t.trim_matches(|c| c == '[' || c == ']').to_owned();
        } else if let Some((k, v)) = t.split_once('=')
            && section != "<array>"
            && !t.starts_with('#')
            && v.trim().split('#').next().is_some_and(|v| v.trim().parse::<f64>().is_ok())
        {
            let k = k.trim();
            return if section.is_empty() { k.to_owned() } else { format!("{section}.{k}") };
        }
    }
    panic!("no numeric key in:\n{text}")
}

/// A numeric leaf of a TOML document: its dotted path (`a.b`, `start[1]`,
/// `obstacles[0].radius_m`) and whether it is an integer.
#[derive(Debug, Clone)]
pub struct Leaf {
    path: Vec<Step>,
    pub integer: bool,
}

#[derive(Debug, Clone)]
enum Step {
    Key(String),
    Index(usize),
}

impl Leaf {
    /// As errors name it: `a.b`, `start[1]`, `obstacles[0].radius_m`.
    pub fn name(&self) -> String {
        let mut s = String::new();
        for step in &self.path {
            match step {
                Step::Key(k) if s.is_empty() => s.push_str(k),
                Step::Key(k) => {
                    s.push('.');
                    s.push_str(k);
                }
                Step::Index(i) => s.push_str(&format!("[{i}]")),
            }
        }
        s
    }
}

fn leaves(v: &toml::Value, path: &mut Vec<Step>, out: &mut Vec<Leaf>) {
    match v {
        toml::Value::Integer(_) => out.push(Leaf { path: path.clone(), integer: true }),
        toml::Value::Float(_) => out.push(Leaf { path: path.clone(), integer: false }),
        toml::Value::Array(a) => {
            for (i, e) in a.iter().enumerate() {
                path.push(Step::Index(i));
                leaves(e, path, out);
                path.pop();
            }
        }
        toml::Value::Table(t) => {
            for (k, e) in t {
                path.push(Step::Key(k.clone()));
                leaves(e, path, out);
                path.pop();
            }
        }
        _ => {}
    }
}

/// Every integer and float of `root`, in tables and arrays.
pub fn numeric_leaves(root: &toml::Value) -> Vec<Leaf> {
    let mut out = Vec::new();
    leaves(root, &mut Vec::new(), &mut out);
    out
}

/// `root` as TOML text with `leaf` set to `value` (comments are not kept).
pub fn set_leaf(root: &toml::Value, leaf: &Leaf, value: toml::Value) -> String {
    let mut doc = root.clone();
    let mut v = &mut doc;
    for step in &leaf.path {
        v = match step {
            Step::Key(k) => v.get_mut(k.as_str()).expect("a leaf's key"),
            Step::Index(i) => v.get_mut(*i).expect("a leaf's index"),
        };
    }
    *v = value;
    toml::to_string(&doc).expect("a TOML document serializes")
}

/// Keys where a value of the "never" list has a meaning, each with the words of the shipped
/// file (or the scenario format's documentation, `services/sim/src/scenario.rs`) that say
/// so: a key that lost its documentation fails here.
pub const DOCUMENTED: &[(&str, &[&str], &str)] = &[
    ("constraints.x_min_m", &["-inf", "-1e300"], "use inf / -inf for no bound"),
    ("constraints.x_max_m", &["inf", "1e300"], "use inf / -inf for no bound"),
    ("constraints.y_min_m", &["-inf", "-1e300"], "use inf / -inf for no bound"),
    ("constraints.y_max_m", &["inf", "1e300"], "use inf / -inf for no bound"),
    ("seed", &["i64::MAX"], "any u64"),
    ("leave_s", &["inf", "1e300"], "inf: never leaves"),
];

/// Whether `shown` for `leaf` of `file` is a documented meaning, and the documentation says it.
pub fn documented(file: &str, leaf: &str, shown: &str) -> bool {
    let last = leaf.rsplit('.').next().unwrap_or(leaf);
    let doc = if file.starts_with("scenarios/") {
        std::fs::read_to_string(repo().join("services/sim/src/scenario.rs")).expect("scenario.rs")
    } else {
        shipped(file)
    };
    DOCUMENTED.iter().any(|(key, values, words)| {
        let applies = if file.starts_with("scenarios/") { *key == last } else { *key == leaf };
        if applies && values.contains(&shown) {
            assert!(doc.contains(words), "{file}: {leaf} = {shown} is said to mean something, but no \"{words}\"");
            true
        } else {
            false
        }
    })
}

/// The values no numeric key may hold unless [`DOCUMENTED`] gives it a meaning: NaN,
/// ±inf, ±1e300 for floats, the largest i64 for integers. Each with the name tests show.
pub fn never_values(integer: bool) -> Vec<(&'static str, toml::Value)> {
    use toml::Value::{Float, Integer};
    if integer {
        vec![("i64::MAX", Integer(i64::MAX))]
    } else {
        vec![
            ("nan", Float(f64::NAN)),
            ("inf", Float(f64::INFINITY)),
            ("-inf", Float(f64::NEG_INFINITY)),
            ("1e300", Float(1e300)),
            ("-1e300", Float(-1e300)),
        ]
    }
}

/// The values a key may refuse or accept by its meaning: 0, -1, and for floats 1e-300.
pub fn borderline_values(integer: bool) -> Vec<(&'static str, toml::Value)> {
    use toml::Value::{Float, Integer};
    if integer {
        vec![("0", Integer(0)), ("-1", Integer(-1))]
    } else {
        vec![("0", Float(0.0)), ("-1", Float(-1.0)), ("1e-300", Float(1e-300))]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_found_and_replaced() {
        let text = "# c\nname = \"x\"\n[a]\nk = 1\n[b]\nk = 2 # two\n";
        assert_eq!(first_number_key(text), "a.k");
        assert_eq!(with_value(text, "b.k", "\"oops\""), "# c\nname = \"x\"\n[a]\nk = 1\n[b]\nk = \"oops\"\n");
        assert_eq!(first_number_key("[[o]]\nr = 1\n[p]\nq = 2.5\n"), "p.q");
    }
}
