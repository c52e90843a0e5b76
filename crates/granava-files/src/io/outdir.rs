//! Output folders: each command owns the files it writes there, removes them (and every file
//! its earlier result listed) before it starts, and lists what it produced in its completeness
//! marker, written last: `summary.json` for `granava run`, [`MANIFEST_FILE`] for the others.
//!
//! A folder is taken over without asking when it holds an earlier result of the same command
//! (its marker, or one of its signature files: a killed run leaves those). The command refuses,
//! unless `--force`, when the folder holds another command's results, or files with the names
//! it writes but no sign that it wrote them (they may be the user's own). It refuses, even with
//! `--force`, `/`, the home folder, a folder another granava command is writing into (its
//! [`LOCK_FILE`]) and a folder that holds one of its own inputs (but for the parts a merge
//! reads there).
//! Only exact output names are touched: a name matches a command's when it has the form the
//! command writes (`peak_depth_m.tif`, `prob_peak_depth_m_gt_1.asc`), never by prefix alone.
//!
//! The marker lists the files this process wrote into the folder ([`note_written`], called by
//! every writer of [`crate::io`]), not whatever appeared there while it ran.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde::{Deserialize, Serialize};

use super::IoError;

/// The completeness marker of every command but `granava run`.
pub const MANIFEST_FILE: &str = "manifest.json";

/// The lock a command holds on its output folder while it runs (see [`Lock`]).
pub const LOCK_FILE: &str = ".granava.lock";

/// A command's files in its output folder.
#[derive(Clone, Copy, Debug)]
pub struct Kind {
    /// The subcommand (`hazard` also for `merge`).
    pub command: &'static str,
    /// The completeness marker, written last.
    pub marker: &'static str,
    /// Files whose presence shows that the folder holds this command's results.
    pub signature: &'static [&'static str],
    /// The forms of the names it writes (see [`matches`]).
    pub owns: &'static [&'static str],
    /// Files it writes that are not part of its result (a checkpoint): never in its marker.
    pub transient: &'static [&'static str],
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
        "peak_depth_m.{r}",
        "peak_speed_m_s.{r}",
        "peak_pressure_kpa.{r}",
        "deposit_depth_m.{r}",
        "arrival_time_s.{r}",
        "peak_c1.{r}",
        "final_c1.{r}",
        "eroded_depth_m.{r}",
        "snapshot_t{n}s_{w}.{r}",
        "affected.geojson",
        "affected.qml",
    ],
    transient: &[],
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
        "runout_exceedance.csv",
        "runout_exceedance.png",
        "prob_{w}_gt_{n}.{r}",
        "prob_{w}_gt_{n}_contours.geojson",
        "prob_{w}_gt_{n}_contours.qml",
        "ci_low_prob_{w}_gt_{n}.{r}",
        "ci_high_prob_{w}_gt_{n}.{r}",
        "bound_low_prob_{w}_gt_{n}.{r}",
        "bound_high_prob_{w}_gt_{n}.{r}",
        "p{n}_{w}.{r}",
        "checkpoint.gvpart",
    ],
    transient: &["checkpoint.gvpart"],
};

pub const CALIBRATE: Kind = Kind {
    command: "calibrate",
    marker: MANIFEST_FILE,
    signature: &["calibration.resolved.toml", "trace.csv"],
    owns: &[
        MANIFEST_FILE,
        "calibration.resolved.toml",
        "trace.csv",
        "evaluations.jsonl",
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
    transient: &[],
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
    transient: &[],
};

pub const RESOLUTION: Kind = Kind {
    command: "resolution",
    marker: MANIFEST_FILE,
    signature: &["resolution.csv"],
    owns: &[MANIFEST_FILE, "resolution.csv", "resolution.png"],
    transient: &[],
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
    transient: &[],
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
    transient: &[],
};

pub const EVALUATE: Kind = Kind {
    command: "evaluate",
    marker: MANIFEST_FILE,
    signature: &["evaluate.json", "roc.csv"],
    owns: &[MANIFEST_FILE, "evaluate.json", "roc.csv", "roc.png"],
    transient: &[],
};

/// `granava run` on a scene with several release scenarios: each runs into a folder of its
/// own (a [`RUN`] folder) under this one, which holds their index.
pub const SCENARIOS: Kind = Kind {
    command: "run (scenarios)",
    marker: MANIFEST_FILE,
    signature: &["scenarios.csv"],
    owns: &[MANIFEST_FILE, "scenarios.csv"],
    transient: &[],
};

/// Every kind, to recognise another command's results.
pub const KINDS: [Kind; 9] = [
    RUN, HAZARD, CALIBRATE, VERIFY, RESOLUTION, OBSERVE, COVERAGE, EVALUATE, SCENARIOS,
];

/// The endings of a raster or map file as the writers make them: the raster (`.tif` with its
/// `.tif.aux.xml`, or `.asc` with its `.prj`), its picture and its QGIS style.
const RASTER_ENDINGS: [&str; 6] = ["tif.aux.xml", "tif", "asc", "prj", "png", "qml"];

/// `name` against a pattern of literal text and placeholders, each matching exactly what the
/// writers put there: `{r}` one of [`RASTER_ENDINGS`], `{n}` a number as written (digits,
/// `.`, `e`, `+`, `-`, starting with a digit), `{w}` a field name (`[a-z0-9_]`, at least one).
pub fn matches(pattern: &str, name: &str) -> bool {
    type Class = fn(u8) -> bool;
    fn go(p: &[u8], n: &[u8]) -> bool {
        if p.is_empty() {
            return n.is_empty();
        }
        if let Some(rest) = p.strip_prefix(b"{r}") {
            return RASTER_ENDINGS
                .iter()
                .any(|e| n.strip_prefix(e.as_bytes()).is_some_and(|m| go(rest, m)));
        }
        let class: Option<(&[u8], Class, bool)> = if let Some(rest) = p.strip_prefix(b"{n}") {
            Some((rest, |b| b.is_ascii_digit() || b".eE+-".contains(&b), true))
        } else if let Some(rest) = p.strip_prefix(b"{w}") {
            Some((
                rest,
                |b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_',
                false,
            ))
        } else {
            None
        };
        if let Some((rest, ok, digit_first)) = class {
            if digit_first && !n.first().is_some_and(u8::is_ascii_digit) {
                return false;
            }
            let run = n.iter().take_while(|b| ok(**b)).count();
            return (1..=run).any(|k| go(rest, &n[k..]));
        }
        n.first() == p.first() && go(&p[1..], &n[1..])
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

/// Per output folder prepared in this process (canonical path): how many [`Prepared`] hold
/// it, and the names this process wrote into it.
static WRITTEN: Mutex<BTreeMap<PathBuf, (usize, BTreeSet<String>)>> = Mutex::new(BTreeMap::new());

/// Records that this process wrote `path` (every writer of [`crate::io`] calls it after the
/// file is in place): a prepared folder's marker lists these, and only these.
pub fn note_written(path: &Path) {
    let (Some(dir), Some(name)) = (path.parent(), path.file_name().and_then(|n| n.to_str())) else {
        return;
    };
    let Ok(mut reg) = WRITTEN.lock() else { return };
    if reg.is_empty() {
        return;
    }
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    if let Ok(dir) = dir.canonicalize()
        && let Some((_, names)) = reg.get_mut(&dir)
    {
        names.insert(name.to_string());
    }
}

/// An output folder prepared for a command (see [`prepare`]): holds its lock until dropped.
#[derive(Debug)]
pub struct Prepared {
    pub dir: PathBuf,
    pub kind: Kind,
    /// `dir` made canonical: the key of [`WRITTEN`].
    canonical: PathBuf,
    _lock: Lock,
}

impl Drop for Prepared {
    fn drop(&mut self) {
        if let Ok(mut reg) = WRITTEN.lock()
            && let Some((holders, _)) = reg.get_mut(&self.canonical)
        {
            *holders -= 1;
            if *holders == 0 {
                reg.remove(&self.canonical);
            }
        }
    }
}

fn dir_err(dir: &Path, msg: String) -> IoError {
    IoError::OutDir {
        path: dir.to_path_buf(),
        msg,
    }
}

/// The names of the plain files directly in `dir`.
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

/// `dir` made canonical (it exists), or absolute.
fn canonical(dir: &Path) -> PathBuf {
    dir.canonicalize()
        .or_else(|_| std::path::absolute(dir))
        .unwrap_or_else(|_| dir.to_path_buf())
}

/// Refuses, whatever `--force` says, a folder that is no place for one command's files: the
/// root of the file system or the home folder (a rerun would remove files of the output
/// names there, which are too likely the user's).
pub fn check_place(dir: &Path) -> Result<(), IoError> {
    let c = canonical(dir);
    let home = std::env::var_os("HOME")
        .filter(|h| !h.is_empty())
        .map(|h| canonical(Path::new(&h)));
    let what = if c.parent().is_none() {
        "the root of the file system"
    } else if home.as_deref() == Some(c.as_path()) {
        "your home folder"
    } else {
        return Ok(());
    };
    Err(dir_err(
        dir,
        format!(
            "is {what}: a command removes and replaces the files of its output names in --out, so it needs a folder of its own (even with --force). Give one, e.g. --out {}",
            c.join("granava-results").display()
        ),
    ))
}

/// Creates `dir`, locks it ([`Lock`]) and clears it for `kind`: removes every file `kind`
/// writes and every file its earlier marker listed, except `keep` (a checkpoint to resume
/// from, the parts a merge reads). Refuses, unless `force`, a folder with another command's
/// results or with files of the names `kind` writes but no earlier result of `kind` (with
/// `force` those are removed too); refuses, even with `force`, the places [`check_place`]
/// refuses and a folder that directly holds one of `inputs` (the command's input files) not
/// in `keep`.
pub fn prepare(
    dir: &Path,
    kind: Kind,
    force: bool,
    keep: &[String],
    inputs: &[PathBuf],
) -> Result<Prepared, IoError> {
    check_place(dir)?;
    std::fs::create_dir_all(dir).map_err(|e| IoError::Io {
        path: dir.to_path_buf(),
        action: "create the output directory",
        source: e,
    })?;
    let lock = Lock::acquire(dir, LOCK_FILE, kind.command)?;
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
    let listed: BTreeSet<String> = earlier
        .as_ref()
        .map(|(_, l)| l.iter().filter(|n| plain_name(n)).cloned().collect())
        .unwrap_or_default();
    let by_force = |n: &str| force && others.iter().any(|(k, _)| k.owns(n));
    check_inputs(dir, &kind, inputs, keep, &|n| {
        kind.owns(n) || listed.contains(n) || by_force(n)
    })?;
    let ours = earlier.is_some() || kind.signature.iter().any(|s| names.contains(*s));
    let mut remove: BTreeSet<String> = names
        .iter()
        .filter(|n| kind.owns(n) || by_force(n))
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
    remove.extend(listed.into_iter().filter(|n| names.contains(n)));
    for n in remove.iter().filter(|n| !keep.contains(n)) {
        let p = dir.join(n);
        match std::fs::remove_file(&p) {
            Ok(()) => {}
            // Gone already (another process cleaned it): nothing to remove.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(IoError::from_io(&p, "remove the earlier result", e)),
        }
    }
    let canonical = canonical(dir);
    if let Ok(mut reg) = WRITTEN.lock() {
        reg.entry(canonical.clone()).or_default().0 += 1;
    }
    Ok(Prepared {
        dir: dir.to_path_buf(),
        kind,
        canonical,
        _lock: lock,
    })
}

/// Refuses a folder that directly holds one of the command's inputs, other than those it
/// reads from there on purpose and keeps (`keep`: the parts a merge reads): under a name the
/// command writes or removes (`touched`) the input would be lost, and every rerun would read
/// the previous run's output as its input; under any other name the results would mix with
/// the files they were made from.
fn check_inputs(
    dir: &Path,
    kind: &Kind,
    inputs: &[PathBuf],
    keep: &[String],
    touched: &dyn Fn(&str) -> bool,
) -> Result<(), IoError> {
    let d = canonical(dir);
    for input in inputs {
        let c = canonical(input);
        let Some(name) = c.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        if c.parent() != Some(d.as_path()) || keep.iter().any(|k| k == name) {
            continue;
        }
        let why = if touched(name) {
            format!(
                "under a name `granava {}` writes or replaces ({name}): it would be overwritten or removed, even with --force",
                kind.command
            )
        } else {
            "; an output folder holds only what a command wrote, so that a rerun can replace it all and nothing else".to_string()
        };
        return Err(dir_err(
            dir,
            format!(
                "holds {}, an input of this command{}{why}. Give another --out (a folder of its own, e.g. {}), or move the input",
                input.display(),
                if touched(name) { ", " } else { "" },
                d.join(format!("{}-results", kind.command)).display()
            ),
        ));
    }
    Ok(())
}

impl Prepared {
    /// Every file this process wrote into the folder since [`prepare`] that is still there
    /// (temporaries, transient files and the marker aside), sorted by name, with its size
    /// and BLAKE3.
    pub fn produced(&self) -> Result<Vec<FileEntry>, IoError> {
        let written = WRITTEN
            .lock()
            .ok()
            .and_then(|reg| reg.get(&self.canonical).map(|(_, n)| n.clone()))
            .unwrap_or_default();
        let mut out = Vec::new();
        for n in &written {
            if n == self.kind.marker
                || n.ends_with(".tmp")
                || self.kind.transient.contains(&n.as_str())
            {
                continue;
            }
            let p = self.dir.join(n);
            if !p.is_file() {
                continue;
            }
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

// ------------------------------------------------------------------------------------------
// The lock
// ------------------------------------------------------------------------------------------

/// Who holds a lock: written into the lock file.
#[derive(Debug, Serialize, Deserialize)]
struct Holder {
    command: String,
    pid: u32,
    host: String,
    /// When it was taken (seconds since 1970).
    started_unix_s: u64,
    /// The process's start time in clock ticks since boot (Linux), so that another process
    /// that was given the same id later is not taken for the holder.
    #[serde(default)]
    proc_start: Option<u64>,
}

/// Locks held by this process, removed by [`release_held_locks`] on an abrupt exit.
static HELD: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// A command's lock on its output folder: the file [`LOCK_FILE`] (or a shard's own,
/// [`shard_lock_name`]) created atomically while it runs and removed when it ends, so that a
/// second command into the same folder is refused instead of mixing its files with the
/// first's. A lock whose process is gone (killed) is taken over.
#[derive(Debug)]
pub struct Lock {
    path: PathBuf,
}

impl Drop for Lock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
        if let Ok(mut h) = HELD.lock() {
            h.retain(|p| p != &self.path);
        }
    }
}

/// Removes every lock this process holds: before it exits without unwinding (Ctrl-C).
pub fn release_held_locks() {
    if let Ok(mut h) = HELD.lock() {
        for p in h.drain(..) {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// The lock file of shard `k` of `n`: each shard locks only itself, as shards share a folder.
pub fn shard_lock_name(k: usize, n: usize) -> String {
    format!(".granava-shard-{k:04}-of-{n:04}.lock")
}

fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

/// The start time (clock ticks since boot) of process `pid`, None when there is no such
/// live process (a zombie is gone).
#[cfg(target_os = "linux")]
fn proc_start(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // After the command name in parentheses: the state (field 3), ..., starttime (field 22).
    let rest = &stat[stat.rfind(')')? + 1..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    if fields.first() == Some(&"Z") || fields.first() == Some(&"X") {
        return None;
    }
    fields.get(19)?.parse().ok()
}

#[cfg(not(target_os = "linux"))]
fn proc_start(_pid: u32) -> Option<u64> {
    None
}

impl Holder {
    fn me(command: &str) -> Holder {
        let pid = std::process::id();
        Holder {
            command: command.to_string(),
            pid,
            host: host_name(),
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            proc_start: proc_start(pid),
        }
    }

    /// Whether the holder may still run: certainly not when it ran on this host and its
    /// process is gone; on another host (a shared file system) it cannot be told.
    fn may_run(&self) -> bool {
        if self.host != host_name() {
            return true;
        }
        if cfg!(target_os = "linux") {
            return match proc_start(self.pid) {
                None => false,
                Some(s) => self.proc_start.is_none_or(|t| t == s),
            };
        }
        if cfg!(unix) {
            return std::process::Command::new("kill")
                .args(["-0", &self.pid.to_string()])
                .stderr(std::process::Stdio::null())
                .status()
                .is_ok_and(|s| s.success());
        }
        true
    }

    fn describe(&self) -> String {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_secs());
        format!(
            "`granava {}` (process {}{}, started {} s ago)",
            self.command,
            self.pid,
            if self.host.is_empty() {
                String::new()
            } else {
                format!(" on {}", self.host)
            },
            now.saturating_sub(self.started_unix_s)
        )
    }
}

/// What a lock file says: None when it is unreadable (being written, or not granava's).
fn read_holder(path: &Path) -> Option<Holder> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

fn in_use(dir: &Path, lock: &Path, who: &str) -> IoError {
    dir_err(
        dir,
        format!(
            "is in use: {who} is writing into it, and two commands in one folder would mix their files. Wait for it to finish, or give another --out; if that process is no longer running, remove {}",
            lock.display()
        ),
    )
}

impl Lock {
    /// Takes the lock `name` in `dir` for `command`; refuses while another live process holds
    /// it (or, for the folder's lock, any shard's lock; for a shard's, the folder's lock).
    pub fn acquire(dir: &Path, name: &str, command: &str) -> Result<Lock, IoError> {
        let path = dir.join(name);
        let me = Holder::me(command);
        let text = serde_json::to_string(&me).unwrap_or_default();
        // Written whole under a name of its own, then linked into place: the link fails when
        // the lock exists, so at most one process takes it, and no reader sees it half written.
        let tmp = dir.join(format!("{name}.{}.tmp", me.pid));
        std::fs::write(&tmp, &text).map_err(|e| IoError::from_io(&tmp, "write the lock", e))?;
        let result = (|| {
            for _ in 0..3 {
                match std::fs::hard_link(&tmp, &path) {
                    Ok(()) => return Ok(()),
                    Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                        match read_holder(&path) {
                            Some(h) if h.may_run() => {
                                return Err(in_use(dir, &path, &h.describe()));
                            }
                            Some(_) => {
                                // Its process is gone (killed): the lock is stale.
                                let _ = std::fs::remove_file(&path);
                            }
                            None => {
                                return Err(in_use(dir, &path, "another process"));
                            }
                        }
                    }
                    // A file system without hard links: an exclusive create instead.
                    Err(_) => {
                        return std::fs::OpenOptions::new()
                            .write(true)
                            .create_new(true)
                            .open(&path)
                            .and_then(|mut f| std::io::Write::write_all(&mut f, text.as_bytes()))
                            .map_err(|e| match e.kind() {
                                std::io::ErrorKind::AlreadyExists => {
                                    in_use(dir, &path, "another process")
                                }
                                _ => IoError::from_io(&path, "create the lock", e),
                            });
                    }
                }
            }
            Err(in_use(dir, &path, "another process"))
        })();
        let _ = std::fs::remove_file(&tmp);
        result?;
        if let Ok(mut h) = HELD.lock() {
            h.push(path.clone());
        }
        let lock = Lock { path };
        // The other kind of lock: the folder's excludes every shard's, and a shard's the folder's.
        for other in lock_files(dir)?
            .into_iter()
            .filter(|n| n != name && (name == LOCK_FILE || n == LOCK_FILE))
        {
            let p = dir.join(&other);
            if let Some(h) = read_holder(&p).filter(Holder::may_run) {
                return Err(in_use(dir, &p, &h.describe()));
            }
        }
        Ok(lock)
    }
}

/// The names of the lock files in `dir` (the folder's and the shards').
fn lock_files(dir: &Path) -> Result<Vec<String>, IoError> {
    Ok(file_names(dir)?
        .into_iter()
        .filter(|n| n == LOCK_FILE || (n.starts_with(".granava-shard-") && n.ends_with(".lock")))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patterns() {
        assert!(HAZARD.owns("prob_peak_depth_m_gt_1.tif"));
        assert!(HAZARD.owns("prob_peak_pressure_kpa_gt_0.5_contours.geojson"));
        assert!(HAZARD.owns("ci_low_prob_peak_depth_m_gt_1e-5.asc"));
        assert!(HAZARD.owns("p90_peak_depth_m.tif.aux.xml"));
        assert!(HAZARD.owns("p99.5_deposit_depth_m.png"));
        assert!(!HAZARD.owns("prob_mine.txt"));
        assert!(!HAZARD.owns("photo_peak.jpg"));
        assert!(RUN.owns("peak_c1.tif.aux.xml"));
        assert!(!RUN.owns("peak_depth_m.tif.orig"));
        assert!(!RUN.owns("peak_depth_m.txt"));
        assert!(!matches("map.png", "map.png.bak"));
        assert!(RUN.owns("snapshot_t0010.0s_depth_m.asc"));
        assert!(!RUN.owns("snapshot_taken.jpg"));
        assert!(!RUN.owns("dem.tif"));
        // Not ASCII: no panic.
        assert!(!RUN.owns("peak_depth_m.é"));
    }

    #[test]
    fn prepare_removes_only_owned_files_and_lists_new_ones() {
        let d = tempfile::tempdir().unwrap();
        let dir = d.path();
        std::fs::write(dir.join("notes.txt"), "mine").unwrap();
        std::fs::write(dir.join("map.png"), "old").unwrap();
        // Owned names without a marker or signature: maybe the user's, refused.
        let e = prepare(dir, RUN, false, &[], &[]).unwrap_err().to_string();
        assert!(e.contains("map.png") && e.contains("--force"), "{e}");
        std::fs::write(
            dir.join("summary.json"),
            r#"{"files":[{"name":"extra.tif"}]}"#,
        )
        .unwrap();
        std::fs::write(dir.join("extra.tif"), "listed by the old summary").unwrap();
        let p = prepare(dir, RUN, false, &[], &[]).unwrap();
        assert!(!dir.join("map.png").exists() && !dir.join("extra.tif").exists());
        assert!(dir.join("notes.txt").exists());
        crate::io::write_bytes_atomic(&dir.join("map.png"), b"new").unwrap();
        // Written by someone else while the command runs: not its own, not listed.
        std::fs::write(dir.join("timeseries.csv"), "another's").unwrap();
        let files = p.produced().unwrap();
        assert_eq!(files.len(), 1);
        assert_eq!(files[0].name, "map.png");
        // The folder is locked while the command runs.
        let e = prepare(dir, RUN, false, &[], &[]).unwrap_err().to_string();
        assert!(e.contains("in use") && e.contains(LOCK_FILE), "{e}");
        drop(p);
        assert!(!dir.join(LOCK_FILE).exists());
        // Another command's folder is refused without --force.
        std::fs::write(dir.join("summary.json"), "{}").unwrap();
        let e = prepare(dir, HAZARD, false, &[], &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("granava run"), "{e}");
    }
}
