//! The error of an input file a user wrote or named (a scene, site, ensemble or calibration
//! file, or a raster or layer such a file names), and reading TOML files into serde types.
//!
//! The modules that read such files (`config`, `site`, `hazard`, `calibrate`) embed
//! [`FileError`] in their own error types instead of repeating its cases, so that every
//! "this file is wrong here" message has the same shape: `<path>: <what is wrong, how to fix>`.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

use super::IoError;

/// A file that cannot be read or is not what it should be; the message names the file.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file was read but a value in it is wrong; `msg` names the key and the fix.
    #[error("{path}: {msg}")]
    Invalid { path: PathBuf, msg: String },
    /// The file is not valid TOML or has unknown or missing keys (with line and column).
    #[error("{path}: {source}")]
    Toml {
        path: PathBuf,
        source: Box<toml::de::Error>,
    },
    /// A file (raster, layer, text) that cannot be read or written.
    #[error(transparent)]
    Io(#[from] IoError),
}

impl FileError {
    /// [`FileError::Invalid`] for `path`.
    pub fn invalid(path: &Path, msg: impl Into<String>) -> Self {
        FileError::Invalid {
            path: path.to_path_buf(),
            msg: msg.into(),
        }
    }

    /// [`FileError::Toml`] for `path`.
    pub fn toml(path: &Path, source: toml::de::Error) -> Self {
        FileError::Toml {
            path: path.to_path_buf(),
            source: Box::new(source),
        }
    }
}

/// Reads the text of the TOML file at `path`; `what` names it in the message when it cannot be
/// read ("scene file": "cannot read the scene file: …; check the path").
pub fn read_toml_text(path: &Path, what: &str) -> Result<String, FileError> {
    // A pipe gives its text once: the second read (a command reads its inputs to check
    // them, then to resolve and to record their digest) would see an empty file.
    if let Ok(m) = std::fs::metadata(path)
        && !m.is_file()
        && !m.is_dir()
    {
        return Err(FileError::invalid(
            path,
            format!(
                "the {what} is a pipe or a device, not a file: granava reads its input files more than once (to check them, to resolve them, to record their digests); save it to a file and give that"
            ),
        ));
    }
    std::fs::read_to_string(path).map_err(|e| {
        FileError::invalid(path, format!("cannot read the {what}: {e}; check the path"))
    })
}

/// Parses `text`, the contents of the file at `path`, into `T` (whose serde attributes reject
/// unknown keys).
pub fn parse_toml<T: DeserializeOwned>(path: &Path, text: &str) -> Result<T, FileError> {
    toml::from_str(text).map_err(|e| match misplaced_type(text, &e) {
        Some(msg) => FileError::invalid(path, msg),
        None => FileError::toml(path, e),
    })
}

/// The key of a wrong value type where the parser can only point at the table (a table read as
/// a tagged enum, such as `[friction]` with its `law`, is buffered and loses the key): the key
/// of that table whose value is the one the error found, when exactly one is. E.g. `mu = "abc"`
/// in `[friction]` gives "`friction.mu` = "abc": …, expected f64; give a number".
fn misplaced_type(text: &str, e: &toml::de::Error) -> Option<String> {
    let rest = e.message().strip_prefix("invalid type: ")?;
    let (found, expected) = rest.split_once(", expected ")?;
    let span = e.span()?;
    let header = text.get(span)?.trim();
    let name = header.strip_prefix('[')?.strip_suffix(']')?.trim();
    if name.starts_with('[') {
        return None;
    }
    let root: toml::Table = text.parse().ok()?;
    let mut t = &root;
    for part in name.split('.') {
        t = t.get(part.trim().trim_matches('"'))?.as_table()?;
    }
    let unexpected = |v: &toml::Value| match v {
        toml::Value::String(s) => Some(format!("string {s:?}")),
        toml::Value::Integer(i) => Some(format!("integer `{i}`")),
        toml::Value::Float(f) => Some(format!("floating point `{f}`")),
        toml::Value::Boolean(b) => Some(format!("boolean `{b}`")),
        _ => None,
    };
    let keys: Vec<(&String, &toml::Value)> = t
        .iter()
        .filter(|(_, v)| unexpected(v).as_deref() == Some(found))
        .collect();
    let [(k, v)] = keys.as_slice() else {
        return None;
    };
    let want = match expected.trim() {
        "f64" | "f32" => "a number (e.g. 0.2)".to_string(),
        "usize" | "u64" | "u32" | "i64" | "i32" => "a whole number".to_string(),
        "a boolean" | "bool" => "true or false".to_string(),
        "a string" => "a quoted string".to_string(),
        other => other.to_string(),
    };
    Some(format!(
        "`{name}.{k}` = {v}: {found}, expected {expected}; give `{name}.{k}` as {want}"
    ))
}

/// Reads the TOML file at `path` into `T`: [`read_toml_text`], then [`parse_toml`].
pub fn read_toml<T: DeserializeOwned>(path: &Path, what: &str) -> Result<T, FileError> {
    parse_toml(path, &read_toml_text(path, what)?)
}

/// The first setting that differs between two texts of `key = value` lines (a resolved
/// TOML file, an ensemble's canonical text), named by its dotted key under its `[section]`
/// (or a `label:` line) with both values: for a refusal that says what changed. An input's
/// digest line (`# input terrain.dem blake3 …`) is named by its key. None when no line differs.
pub fn changed_key(then: &str, now: &str) -> Option<String> {
    fn keyed(text: &str) -> Vec<(String, usize, String)> {
        let mut section = String::new();
        let mut out = Vec::new();
        for line in text.lines().map(str::trim) {
            if line.is_empty() {
                continue;
            }
            if line.starts_with('[') {
                section = line.trim_matches(|c| c == '[' || c == ']').to_string();
                continue;
            }
            if let Some(label) = line.strip_suffix(':').filter(|l| !l.contains(' ')) {
                section = label.to_string();
                continue;
            }
            let (name, value) = if let Some(rest) = line.strip_prefix("# input ") {
                let mut w = rest.split_whitespace();
                let k = w.next().unwrap_or_default();
                let _ = w.next();
                let digest: String = w.next().unwrap_or_default().chars().take(12).collect();
                (format!("input file {k}"), format!("BLAKE3 {digest}…"))
            } else if line.starts_with('#') {
                continue;
            } else if let Some((n, v)) = line.split_once(" = ") {
                (n.to_string(), v.to_string())
            } else if let Some((n, v)) = line.rsplit_once(' ') {
                (n.to_string(), v.to_string())
            } else {
                (line.to_string(), String::new())
            };
            let key = if section.is_empty() {
                name
            } else {
                format!("{section}.{name}")
            };
            // The n-th of a key repeated by an array of tables (`[[parameter]]`) pairs with
            // the n-th on the other side.
            let nth = out.iter().filter(|(k, _, _)| *k == key).count();
            out.push((key, nth, value));
        }
        out
    }
    let (a, b) = (keyed(then), keyed(now));
    let find = |side: &[(String, usize, String)], k: &str, n: usize| {
        side.iter()
            .find(|(ka, na, _)| ka == k && *na == n)
            .map(|(_, _, v)| v.clone())
    };
    for (k, n, v) in &b {
        match find(&a, k, *n) {
            Some(va) if &va != v => return Some(format!("`{k}` is {va} there, {v} now")),
            Some(_) => {}
            None => return Some(format!("`{k}` = {v} now, not set there")),
        }
    }
    a.iter()
        .find(|(k, n, _)| find(&b, k, *n).is_none())
        .map(|(k, _, v)| format!("`{k}` = {v} there, not set now"))
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_changed_key_is_named_with_its_section() {
        let then = "members = 8\nseed = 3\nscene:\n[friction]\nmu = 0.3\n";
        assert_eq!(
            super::changed_key(
                then,
                "members = 4\nseed = 3\nscene:\n[friction]\nmu = 0.3\n"
            )
            .unwrap(),
            "`members` is 8 there, 4 now"
        );
        assert_eq!(
            super::changed_key(
                then,
                "members = 8\nseed = 3\nscene:\n[friction]\nmu = 0.2\n"
            )
            .unwrap(),
            "`friction.mu` is 0.3 there, 0.2 now"
        );
        assert!(super::changed_key(then, then).is_none());
    }

    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Small {
        #[allow(dead_code)]
        x: f64,
    }

    #[test]
    fn read_toml_names_the_file_and_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.toml");
        let e = read_toml::<Small>(&p, "scene file")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with(&format!("{}: cannot read the scene file: ", p.display())));
        assert!(e.ends_with("; check the path"), "{e}");
        std::fs::write(&p, "x = 1.0\ny = 2\n").unwrap();
        let e = read_toml::<Small>(&p, "scene file").unwrap_err();
        assert!(matches!(e, FileError::Toml { .. }));
        assert!(e.to_string().contains("unknown field `y`"), "{e}");
        std::fs::write(&p, "x = 1.0\n").unwrap();
        assert_eq!(read_toml::<Small>(&p, "scene file").unwrap().x, 1.0);
    }
}
