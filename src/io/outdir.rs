//! Output folders: each command owns the files it writes there, removes them (and every file
//! its earlier result listed) before it starts, and lists what it produced in its completeness
//! marker, written last: `summary.json` for `granava run`, [`MANIFEST_FILE`] for the others.
//!
//! A folder is taken over without asking when it holds an earlier result of the same command
//! (its marker, or one of its signature files: a killed run leaves those). The command refuses,
//! unless `--force`, when the folder holds another command's results, or files with the names
//! it writes but no sign that it wrote them (they may be the user's own). Files with other
//! names are never touched.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::IoError;

/// The completeness marker of every command but `granava run`.
pub const MANIFEST_FILE: &str = "manifest.json";

/// A command's files in its output folder.
#[derive(Clone, Copy, Debug)]
pub struct Kind {
    /// The subcommand (`hazard` also for `merge`).
    pub command: &'static str,
    /// The completeness marker, written last.
    pub marker: &'static str,
    /// Files whose presence shows that the folder holds this command's results.
    pub signature: &'static [&'static str],
    /// Name patterns of the files it writes: `*` any text, `#` one digit.
    pub owns: &'static [&'static str],
}

pub const RUN: Kind = Kind {
    command: "run",
    marker: "summary.json",
    signature: &["summary.json", "scene.resolved.toml"],
    owns: &[
        "summary.json",
        "scene.resolved.toml",
        "timeseries.csv",
        "timeseries.png",
        "map.png",
        "map_c1.png",
        "peak_depth_m.*",
        "peak_speed_m_s.*",
        "peak_pressure_kpa.*",
        "deposit_depth_m.*",
        "arrival_time_s.*",
        "peak_c1.*",
        "final_c1.*",
        "eroded_depth_m.*",
        "snapshot_t*",
        "affected.geojson",
    ],
};

pub const HAZARD: Kind = Kind {
    command: "hazard",
    marker: MANIFEST_FILE,
    signature: &["ensemble.resolved.toml", "members.csv", "checkpoint.gvpart"],
    owns: &[
        MANIFEST_FILE,
        "ensemble.resolved.toml",
        "members.csv",
        "report.md",
        "runout_exceedance.*",
        "prob_*",
        "ci_low_*",
        "ci_high_*",
        "bound_low_*",
        "bound_high_*",
        "p#*_peak_*",
        "p#*_deposit_depth_m.*",
        "checkpoint.gvpart",
    ],
};

pub const CALIBRATE: Kind = Kind {
    command: "calibrate",
    marker: MANIFEST_FILE,
    signature: &["calibration.resolved.toml", "trace.csv"],
    owns: &[
        MANIFEST_FILE,
        "calibration.resolved.toml",
        "trace.csv",
        "best.toml",
        "report.md",
        "objective.png",
        "best_map.png",
        "posterior.csv",
        "ppc.csv",
        "sobol.csv",
        "emulator.csv",
        "corner.png",
    ],
};

pub const VERIFY: Kind = Kind {
    command: "verify",
    marker: MANIFEST_FILE,
    signature: &["verify.csv", "verify.md"],
    owns: &[
        MANIFEST_FILE,
        "verify.csv",
        "verify.md",
        "speed_accuracy.png",
    ],
};

pub const RESOLUTION: Kind = Kind {
    command: "resolution",
    marker: MANIFEST_FILE,
    signature: &["resolution.csv"],
    owns: &[MANIFEST_FILE, "resolution.csv", "resolution.png"],
};

pub const OBSERVE: Kind = Kind {
    command: "observe",
    marker: MANIFEST_FILE,
    signature: &["truth.toml"],
    owns: &[
        MANIFEST_FILE,
        "site.toml",
        "affected.geojson",
        "deposit.geojson",
        "truth.toml",
    ],
};

pub const COVERAGE: Kind = Kind {
    command: "coverage",
    marker: MANIFEST_FILE,
    signature: &["coverage.resolved.toml", "coverage.csv"],
    owns: &[
        MANIFEST_FILE,
        "coverage.resolved.toml",
        "coverage.csv",
        "coverage.md",
        "coverage.png",
    ],
};

/// `granava run` on a scene with several release scenarios: each runs into a folder of its
/// own (a [`RUN`] folder) under this one, which holds their index.
pub const SCENARIOS: Kind = Kind {
    command: "run (scenarios)",
    marker: MANIFEST_FILE,
    signature: &["scenarios.csv"],
    owns: &[MANIFEST_FILE, "scenarios.csv"],
};

/// Every kind, to recognise another command's results.
pub const KINDS: [Kind; 8] = [
    RUN, HAZARD, CALIBRATE, VERIFY, RESOLUTION, OBSERVE, COVERAGE, SCENARIOS,
];

/// `name` against a pattern: `*` matches any text (also none), `#` one ASCII digit.
pub fn matches(pattern: &str, name: &str) -> bool {
    fn go(p: &[u8], n: &[u8]) -> bool {
        match p.split_first() {
            None => n.is_empty(),
            Some((b'*', rest)) => (0..=n.len()).any(|k| go(rest, &n[k..])),
            Some((b'#', rest)) => n.first().is_some_and(u8::is_ascii_digit) && go(rest, &n[1..]),
            Some((c, rest)) => n.first() == Some(c) && go(rest, &n[1..]),
        }
    }
    go(pattern.as_bytes(), name.as_bytes())
}

impl Kind {
    /// Whether this command writes files named `name`.
    pub fn owns(&self, name: &str) -> bool {
        self.owns.iter().any(|p| matches(p, name))
    }
}

/// One produced file, as a marker lists it.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileEntry {
    pub name: String,
    pub bytes: u64,
    /// BLAKE3 of the file's bytes, hex.
    pub blake3: String,
}

/// `manifest.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Manifest {
    pub granava_version: String,
    pub command: String,
    /// Every file the command wrote into the folder (the manifest itself aside).
    pub files: Vec<FileEntry>,
    /// The command's verdicts on its result where it has some (a calibration's predictive
    /// check: per observation "consistent" / "outside", the joint p-value).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checks: Option<serde_json::Value>,
}

/// An output folder prepared for a command (see [`prepare`]).
#[derive(Debug)]
pub struct Prepared {
    pub dir: PathBuf,
    pub kind: Kind,
    /// Files left in the folder after the clean-up (the user's, and what `keep` kept).
    before: BTreeSet<String>,
}

fn dir_err(dir: &Path, msg: String) -> IoError {
    IoError::OutDir {
        path: dir.to_path_buf(),
        msg,
    }
}

/// The names of the plain files directly in `dir`, and whether `dir` holds a folder `name`.
fn file_names(dir: &Path) -> Result<BTreeSet<String>, IoError> {
    let rd = std::fs::read_dir(dir).map_err(|e| IoError::from_io(dir, "list the folder", e))?;
    let mut out = BTreeSet::new();
    for e in rd {
        let e = e.map_err(|e| IoError::from_io(dir, "list the folder", e))?;
        let is_file = e
            .file_type()
            .map_err(|err| IoError::from_io(&e.path(), "inspect the file", err))?
            .is_file();
        if is_file && let Some(n) = e.file_name().to_str() {
            out.insert(n.to_string());
        }
    }
    Ok(out)
}

/// The command an existing marker names, and the files it lists (none when unreadable: a
/// marker from an older granava may list none).
fn read_marker(path: &Path, kind: &Kind) -> Option<(String, Vec<String>)> {
    let text = std::fs::read_to_string(path).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let command = v
        .get("command")
        .and_then(|c| c.as_str())
        .map(str::to_string)
        // A `summary.json` without the field is an older `granava run`'s.
        .unwrap_or_else(|| kind.command.to_string());
    let files = v
        .get("files")
        .and_then(|f| f.as_array())
        .map(|a| {
            a.iter()
                .filter_map(|e| e.get("name").and_then(|n| n.as_str()).map(str::to_string))
                .collect()
        })
        .unwrap_or_default();
    Some((command, files))
}

/// A file name listed by a marker that is safe to remove: a plain name, no path.
fn plain_name(n: &str) -> bool {
    !n.is_empty() && n != "." && n != ".." && !n.contains(['/', '\\'])
}

/// The other commands whose results `names` shows, each with the file that shows it.
fn foreign(dir: &Path, names: &BTreeSet<String>, kind: &Kind) -> Vec<(Kind, String)> {
    let mut out: Vec<(Kind, String)> = Vec::new();
    if names.contains(MANIFEST_FILE)
        && let Some((cmd, _)) = read_marker(&dir.join(MANIFEST_FILE), kind)
        && cmd != kind.command
        && let Some(k) = KINDS.iter().find(|k| k.command == cmd)
    {
        out.push((*k, MANIFEST_FILE.to_string()));
    }
    for k in KINDS.iter().filter(|k| k.command != kind.command) {
        if out.iter().any(|(o, _)| o.command == k.command) {
            continue;
        }
        if let Some(s) = k.signature.iter().find(|s| names.contains(**s)) {
            out.push((*k, s.to_string()));
        }
    }
    out
}

/// Creates `dir` and clears it for `kind`: removes every file `kind` writes and every file its
/// earlier marker listed, except `keep` (a checkpoint to resume from, the parts a merge reads).
/// Refuses, unless `force`, a folder with another command's results or with files of the
/// names `kind` writes but no earlier result of `kind` (with `force` those are removed too).
pub fn prepare(dir: &Path, kind: Kind, force: bool, keep: &[String]) -> Result<Prepared, IoError> {
    std::fs::create_dir_all(dir).map_err(|e| IoError::Io {
        path: dir.to_path_buf(),
        action: "create the output directory",
        source: e,
    })?;
    let names = file_names(dir)?;
    let others = foreign(dir, &names, &kind);
    if !others.is_empty() && !force {
        let what: Vec<String> = others
            .iter()
            .map(|(k, f)| format!("`granava {}` ({f})", k.command))
            .collect();
        return Err(dir_err(
            dir,
            format!(
                "holds the results of {}; `granava {}` would mix its files with them. Give another --out, or pass --force to replace them",
                what.join(" and "),
                kind.command
            ),
        ));
    }
    let earlier = names
        .contains(kind.marker)
        .then(|| read_marker(&dir.join(kind.marker), &kind))
        .flatten()
        .filter(|(cmd, _)| cmd == kind.command);
    let ours = earlier.is_some() || kind.signature.iter().any(|s| names.contains(*s));
    let mut remove: BTreeSet<String> = names
        .iter()
        .filter(|n| kind.owns(n) || (force && others.iter().any(|(k, _)| k.owns(n))))
        .cloned()
        .collect();
    if !ours && !remove.is_empty() && !force {
        let list: Vec<&str> = remove.iter().take(6).map(String::as_str).collect();
        return Err(dir_err(
            dir,
            format!(
                "holds {}{} with the names `granava {}` writes, but no earlier result of it ({}); they may be your own files. Move them, give another --out, or pass --force to replace them",
                list.join(", "),
                if remove.len() > 6 { ", ..." } else { "" },
                kind.command,
                kind.marker
            ),
        ));
    }
    if let Some((_, listed)) = earlier {
        remove.extend(
            listed
                .into_iter()
                .filter(|n| plain_name(n) && names.contains(n)),
        );
    }
    for n in remove.iter().filter(|n| !keep.contains(n)) {
        let p = dir.join(n);
        match std::fs::remove_file(&p) {
            Ok(()) => {}
            // Gone already (another process cleaned it): nothing to remove.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(IoError::from_io(&p, "remove the earlier result", e)),
        }
    }
    Ok(Prepared {
        dir: dir.to_path_buf(),
        kind,
        before: file_names(dir)?,
    })
}

impl Prepared {
    /// Every file written into the folder since [`prepare`] (temporaries and the marker
    /// aside), sorted by name, with its size and BLAKE3.
    pub fn produced(&self) -> Result<Vec<FileEntry>, IoError> {
        let now = file_names(&self.dir)?;
        let mut out = Vec::new();
        for n in now.difference(&self.before) {
            if n == self.kind.marker || n.ends_with(".tmp") {
                continue;
            }
            let p = self.dir.join(n);
            let bytes =
                std::fs::read(&p).map_err(|e| IoError::from_io(&p, "read the result", e))?;
            out.push(FileEntry {
                name: n.clone(),
                bytes: bytes.len() as u64,
                blake3: blake3::hash(&bytes).to_hex().to_string(),
            });
        }
        Ok(out)
    }

    /// Writes [`MANIFEST_FILE`] listing [`Prepared::produced`], last: its presence means the
    /// folder is complete. Returns the files listed.
    pub fn write_manifest(&self, version: &str) -> Result<Vec<FileEntry>, IoError> {
        self.write_manifest_with(version, None)
    }

    /// [`Self::write_manifest`] with the command's `checks`.
    pub fn write_manifest_with(
        &self,
        version: &str,
        checks: Option<serde_json::Value>,
    ) -> Result<Vec<FileEntry>, IoError> {
        let files = self.produced()?;
        let m = Manifest {
            granava_version: version.to_string(),
            command: self.kind.command.to_string(),
            files: files.clone(),
            checks,
        };
        let json = serde_json::to_string_pretty(&m).map_err(|e| IoError::Io {
            path: self.dir.join(MANIFEST_FILE),
            action: "serialise the manifest",
            source: std::io::Error::other(e),
        })?;
        super::write_bytes_atomic(&self.dir.join(MANIFEST_FILE), json.as_bytes())?;
        Ok(files)
    }
}

/// BLAKE3 (hex) of the bytes of an input file and of the sidecars that change how it reads
/// (`.prj`, a shapefile's `.shx`/`.dbf`/`.cpg`, a GeoTIFF's `.aux.xml`), in that order.
pub fn input_digest(path: &Path) -> Result<String, IoError> {
    let mut h = blake3::Hasher::new();
    let bytes = std::fs::read(path).map_err(|e| IoError::from_io(path, "read the file", e))?;
    h.update(&bytes);
    let ext = super::ext_lower(path);
    let mut sidecars: Vec<PathBuf> = vec![path.with_extension("prj")];
    match ext.as_str() {
        "shp" => {
            for e in ["shx", "dbf", "cpg"] {
                sidecars.push(path.with_extension(e));
            }
        }
        "tif" | "tiff" => sidecars.push(super::geotiff::pam_path(path)),
        _ => {}
    }
    for s in sidecars
        .iter()
        .filter(|s| s.as_path() != path && s.is_file())
    {
        let b = std::fs::read(s).map_err(|e| IoError::from_io(s, "read the file", e))?;
        // The sidecar's extension and length separate it from the bytes before it.
        h.update(
            s.extension()
                .map(|e| e.as_encoded_bytes())
                .unwrap_or_default(),
        );
        h.update(&(b.len() as u64).to_le_bytes());
        h.update(&b);
    }
    Ok(h.finalize().to_hex().to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns() {
        assert!(matches("prob_*", "prob_peak_depth_m_gt_1.tif"));
        assert!(matches("p#*_peak_*", "p90_peak_depth_m.tif"));
        assert!(!matches("p#*_peak_*", "photo_peak.jpg"));
        assert!(matches("peak_c1.*", "peak_c1.tif.aux.xml"));
        assert!(!matches("map.png", "map.png.bak"));
        assert!(RUN.owns("snapshot_t0010.0s_depth_m.asc"));
        assert!(!RUN.owns("dem.tif"));
    }

    #[test]
    fn prepare_removes_only_owned_files_and_lists_new_ones() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path();
        std::fs::write(dir.join("notes.txt"), "mine").unwrap();
        std::fs::write(dir.join("map.png"), "old").unwrap();
        // Owned names without a marker or signature: maybe the user's, refused.
        let e = prepare(dir, RUN, false, &[]).unwrap_err().to_string();
        assert!(e.contains("map.png") && e.contains("--force"), "{e}");
        std::fs::write(
            dir.join("summary.json"),
            r#"{"files":[{"name":"extra.tif"}]}"#,
        )
        .unwrap();
        std::fs::write(dir.join("extra.tif"), "listed by the old summary").unwrap();
        let p = prepare(dir, RUN, false, &[]).unwrap();
        assert!(!dir.join("map.png").exists() && !dir.join("extra.tif").exists());
        assert!(dir.join("notes.txt").exists());
        std::fs::write(dir.join("map.png"), "new").unwrap();
        let files = p.produced().unwrap();
        assert_eq!(files.len(), 1);
        assert_eq!(files[0].name, "map.png");
        // Another command's folder is refused without --force.
        std::fs::write(dir.join("summary.json"), "{}").unwrap();
        let e = prepare(dir, HAZARD, false, &[]).unwrap_err().to_string();
        assert!(e.contains("granava run"), "{e}");
    }
}
