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
