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
    std::fs::read_to_string(path).map_err(|e| {
        FileError::invalid(path, format!("cannot read the {what}: {e}; check the path"))
    })
}

/// Parses `text`, the contents of the file at `path`, into `T` (whose serde attributes reject
/// unknown keys).
pub fn parse_toml<T: DeserializeOwned>(path: &Path, text: &str) -> Result<T, FileError> {
    toml::from_str(text).map_err(|e| FileError::toml(path, e))
}

/// Reads the TOML file at `path` into `T`: [`read_toml_text`], then [`parse_toml`].
pub fn read_toml<T: DeserializeOwned>(path: &Path, what: &str) -> Result<T, FileError> {
    parse_toml(path, &read_toml_text(path, what)?)
}

#[cfg(test)]
mod tests {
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
