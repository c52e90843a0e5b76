//! The SLURM scripts of `configs/slurm/` on a real (single-node) SLURM cluster: the job array
//! of `granava hazard --shard K/N`, the merge job that depends on it, and their arguments.
//!
//! Needs `sbatch`, `sinfo`, `scontrol` and a cluster that answers. With `SLURM_CONF` set (as
//! `.ci/run` does after `tests/slurm/cluster.sh start`) that cluster is used; otherwise the
//! tests try `tests/slurm/cluster.sh start` themselves (root, Debian's `slurm-wlm` and `munge`).
//! Where SLURM cannot be had they print `SKIPPED: SLURM is not available: ...` on stderr and
//! pass.
//!
//! * `sharded_slurm_run_matches_the_unsharded_run`: the real solver, N = 3 shards, the merged
//!   probability rasters byte-identical to a local unsharded `granava hazard`.
//! * `array_and_merge_plumbing_with_a_fake_granava`: a shell script stands in for granava
//!   (GRANAVA=...) and records how it was called: N array tasks with `--shard K/N`, the merge
//!   after all of them, with every part, paths with spaces intact.
//! * `failed_shard_cancels_the_merge_and_a_rerun_of_it_completes`: the recovery documented in
//!   SLURM-NOTES.md (`SHARDS=K configs/slurm/submit.sh ...`).

use crate::common;

use common::root;
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Shards of the sharded runs.
const N: usize = 3;
/// How long a submission may take to finish, queueing included.
const JOB_TIMEOUT: Duration = Duration::from_secs(300);
/// Options for both sbatch calls: the test node may have as few as 2 cores, and the headers
/// ask for more.
const SBATCH_OPTS: [&str; 2] = ["--cpus-per-task=1", "--time=00:15:00"];

/// Straight to the process's stderr, past the test harness's capture, so that a skip is seen
/// in a plain `cargo test` too.
fn skip(why: &str) {
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED: SLURM is not available: {why}; .ci/run installs slurm-wlm and munge"
    );
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The cluster to use: `Ok(Some(conf))` for a SLURM_CONF, `Ok(None)` for the default
/// configuration, `Err(why)` when there is none. Found (or started) once per test binary.
fn slurm() -> &'static Result<Option<String>, String> {
    static SLURM: OnceLock<Result<Option<String>, String>> = OnceLock::new();
    SLURM.get_or_init(|| {
        let env_conf = std::env::var("SLURM_CONF").ok().filter(|c| !c.is_empty());
        let first = match usable(env_conf.as_deref()) {
            Ok(()) => return Ok(env_conf),
            Err(e) => e,
        };
        // Not there or not answering: bring up the single-node test cluster.
        let script = root().join("tests/slurm/cluster.sh");
        let started = Command::new("bash").arg(&script).arg("start").output();
        let o = match started {
            Ok(o) => o,
            Err(e) => return Err(format!("{first}; could not run {}: {e}", script.display())),
        };
        if !o.status.success() {
            let out = text(&o);
            let tail: Vec<&str> = out.lines().rev().take(15).collect();
            let tail: Vec<&str> = tail.into_iter().rev().collect();
            return Err(format!(
                "{first}; `tests/slurm/cluster.sh start` failed:\n{}",
                tail.join("\n")
            ));
        }
        let stdout = String::from_utf8_lossy(&o.stdout);
        let conf = stdout
            .lines()
            .find_map(|l| l.strip_prefix("export SLURM_CONF="))
            .map(|c| c.trim().to_string())
            .ok_or_else(|| format!("cluster.sh printed no SLURM_CONF: {}", text(&o)))?;
        usable(Some(&conf)).map(|()| Some(conf))
    })
}

/// `sinfo -h` answers with at least one node that can run jobs.
fn usable(conf: Option<&str>) -> Result<(), String> {
    for tool in ["sbatch", "scontrol"] {
        if let Err(e) = Command::new(tool).arg("--version").output() {
            return Err(format!("`{tool}` cannot be run ({e})"));
        }
    }
    let o = slurm_cmd("timeout", conf)
        .args(["30", "sinfo", "-h", "-N", "-o", "%t"])
        .output()
        .map_err(|e| format!("`sinfo` cannot be run ({e})"))?;
    if !o.status.success() {
        let msg = text(&o);
        let last = msg
            .trim()
            .lines()
            .last()
            .unwrap_or("no message")
            .to_string();
        return Err(format!("`sinfo -h` failed: {last}"));
    }
    let states = String::from_utf8_lossy(&o.stdout).to_string();
    let ok = states.split_whitespace().any(|s| {
        let s = s.trim_end_matches(['*', '~', '#', '!', '%', '$', '@', '^', '-']);
        matches!(s, "idle" | "mix" | "alloc" | "comp")
    });
    if ok {
        Ok(())
    } else {
        Err(format!(
            "no usable node (sinfo states: {:?})",
            states.trim()
        ))
    }
}

fn slurm_cmd(prog: &str, conf: Option<&str>) -> Command {
    let mut c = Command::new(prog);
    if let Some(conf) = conf {
        c.env("SLURM_CONF", conf);
    }
    c
}

/// Runs `configs/slurm/submit.sh ENSEMBLE OUT N SBATCH_OPTS` with GRANAVA (and `env`);
/// returns (hazard array job id, merge job id).
fn submit(
    conf: Option<&str>,
    granava: &Path,
    ensemble: &Path,
    out: &Path,
    env: &[(&str, &str)],
) -> (String, String) {
    let mut c = slurm_cmd("bash", conf);
    c.arg(root().join("configs/slurm/submit.sh"))
        .arg(ensemble)
        .arg(out)
        .arg(N.to_string())
        .args(SBATCH_OPTS)
        .env("GRANAVA", granava)
        .env_remove("SHARDS")
        .env_remove("HAZARD_ARGS");
    for (k, v) in env {
        c.env(k, v);
    }
    let o = c.output().unwrap();
    assert!(o.status.success(), "submit.sh failed:\n{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let id = |key: &str| {
        stdout
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .unwrap_or_else(|| panic!("submit.sh printed no {key}:\n{}", text(&o)))
            .trim()
            .to_string()
    };
    let (h, m) = (id("HAZARD_JOB_ID="), id("MERGE_JOB_ID="));
    assert!(
        h.parse::<u64>().is_ok() && m.parse::<u64>().is_ok(),
        "job ids {h:?} {m:?}"
    );
    (h, m)
}

/// The `JobState` of every record `scontrol show job ID` prints (one per array task).
fn job_states(conf: Option<&str>, id: &str) -> Result<Vec<String>, String> {
    let o = slurm_cmd("scontrol", conf)
        .args(["show", "job", id])
        .output()
        .map_err(|e| e.to_string())?;
    if !o.status.success() {
        return Err(text(&o));
    }
    Ok(String::from_utf8_lossy(&o.stdout)
        .split_whitespace()
        .filter_map(|w| w.strip_prefix("JobState="))
        .map(str::to_string)
        .collect())
}

const FINAL: [&str; 10] = [
    "COMPLETED",
    "FAILED",
    "CANCELLED",
    "TIMEOUT",
    "NODE_FAIL",
    "OUT_OF_MEMORY",
    "PREEMPTED",
    "BOOT_FAIL",
    "DEADLINE",
    "SPECIAL_EXIT",
];

/// Polls `scontrol show job ID` (no accounting, so no sacct) until the job has ended; returns
/// its state. On a timeout the jobs are cancelled and the test fails with their output.
fn wait_for(conf: Option<&str>, id: &str, out: &Path, all: &[&str]) -> String {
    let t0 = Instant::now();
    let mut last = String::new();
    while t0.elapsed() < JOB_TIMEOUT {
        match job_states(conf, id) {
            Ok(s) if s.len() == 1 && FINAL.contains(&s[0].as_str()) => return s[0].clone(),
            Ok(s) => last = s.join(","),
            Err(e) => last = e,
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    let report = report(conf, out, all);
    for j in all {
        let _ = slurm_cmd("scancel", conf).arg(j).output();
    }
    panic!(
        "job {id} did not finish within {JOB_TIMEOUT:?} (last state: {last}); cancelled \
         jobs {all:?}\n{report}"
    );
}

/// `scontrol show job` of the jobs and every `slurm-*.out` in `out`, for failure messages.
fn report(conf: Option<&str>, out: &Path, jobs: &[&str]) -> String {
    let mut s = String::new();
    for j in jobs {
        let o = slurm_cmd("scontrol", conf)
            .args(["show", "job", j])
            .output();
        if let Ok(o) = o {
            s += &format!("---- scontrol show job {j}\n{}\n", text(&o));
        }
    }
    let mut outs: Vec<PathBuf> = std::fs::read_dir(out)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    outs.retain(|p| {
        p.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.starts_with("slurm-") && n.ends_with(".out"))
    });
    outs.sort();
    for p in outs {
        let body = std::fs::read_to_string(&p).unwrap_or_default();
        s += &format!("---- {}\n{body}\n", p.display());
    }
    s
}

fn files_named(dir: &Path, pred: impl Fn(&str) -> bool) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .filter_map(|e| e.file_name().to_str().map(str::to_string))
        .filter(|n| pred(n))
        .collect();
    v.sort();
    v
}

fn part_names(n: usize) -> Vec<String> {
    (1..=n)
        .map(|k| format!("part-{k:04}-of-{n:04}.gvpart"))
        .collect()
}

fn assert_completed(conf: Option<&str>, out: &Path, hazard: &str, merge: &str) {
    let state = wait_for(conf, merge, out, &[hazard, merge]);
    assert_eq!(
        state,
        "COMPLETED",
        "merge job {merge} ended {state}\n{}",
        report(conf, out, &[hazard, merge])
    );
    // The array really ran N tasks, all of them successfully.
    let tasks = job_states(conf, hazard).unwrap();
    assert_eq!(
        tasks,
        vec!["COMPLETED"; N],
        "array job {hazard}\n{}",
        report(conf, out, &[hazard, merge])
    );
}

// ----------------------------------------------------------------------------------------
// The real thing

#[test]
fn sharded_slurm_run_matches_the_unsharded_run() {
    let granava = PathBuf::from(env!("CARGO_BIN_EXE_granava"));
    // `granava hazard` comes with the ensemble runner; a binary without it cannot be tested.
    let help = Command::new(&granava).args(["hazard", "--help"]).output();
    if !help.as_ref().is_ok_and(|o| o.status.success()) {
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED: this granava has no `hazard` subcommand yet, so the sharded run cannot \
             be compared (the SLURM plumbing is tested by \
             array_and_merge_plumbing_with_a_fake_granava)"
        );
        return;
    }
    let conf = match slurm() {
        Ok(c) => c.as_deref(),
        Err(why) => return skip(why),
    };
    let config = std::env::var_os("GRANAVA_HAZARD_TEST_CONFIG")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("configs/hazard-test.toml"));
    assert!(
        config.is_file(),
        "no ensemble config {} (set GRANAVA_HAZARD_TEST_CONFIG)",
        config.display()
    );

    let d = tempfile::tempdir().unwrap();
    // A copy of the config, next to copies of its sibling files: the ensemble names its scene
    // relative to itself (`scene = "inclined-plane.toml"`).
    let cfg_dir = d.path().join("configs");
    std::fs::create_dir(&cfg_dir).unwrap();
    for e in std::fs::read_dir(config.parent().unwrap())
        .unwrap()
        .flatten()
    {
        if e.file_type().unwrap().is_file() {
            std::fs::copy(e.path(), cfg_dir.join(e.file_name())).unwrap();
        }
    }
    let ensemble = cfg_dir.join(config.file_name().unwrap());

    let sharded = d.path().join("slurm out");
    let t0 = Instant::now();
    let (hazard, merge) = submit(conf, &granava, &ensemble, &sharded, &[]);
    assert_completed(conf, &sharded, &hazard, &merge);
    let slurm_s = t0.elapsed().as_secs_f64();

    assert_eq!(
        files_named(&sharded, |n| n.ends_with(".gvpart")
            && n.starts_with("part-")),
        part_names(N),
        "the array must leave one part per shard"
    );

    let local = d.path().join("local");
    let o = Command::new(&granava)
        .arg("--quiet")
        .arg("hazard")
        .arg(&ensemble)
        .arg("--out")
        .arg(&local)
        .output()
        .unwrap();
    assert!(o.status.success(), "granava hazard failed:\n{}", text(&o));

    let prob = |n: &str| n.starts_with("prob_") && n.ends_with(".tif");
    let local_probs = files_named(&local, prob);
    assert!(
        !local_probs.is_empty(),
        "the unsharded run wrote no prob_*.tif: {:?}",
        files_named(&local, |_| true)
    );
    assert_eq!(
        files_named(&sharded, prob),
        local_probs,
        "the merged run must write the same probability rasters"
    );
    for f in &local_probs {
        let a = std::fs::read(sharded.join(f)).unwrap();
        let b = std::fs::read(local.join(f)).unwrap();
        assert!(
            a == b,
            "{f}: the SLURM-sharded and merged raster differs from the unsharded one \
             ({} vs {} bytes)",
            a.len(),
            b.len()
        );
    }
    eprintln!(
        "{N} shards on SLURM and the merge in {slurm_s:.1} s; {} prob rasters identical",
        local_probs.len()
    );
}

// ----------------------------------------------------------------------------------------
// The plumbing, with a stand-in for granava

/// A stand-in for granava. Each call appends one line to calls.log beside it:
/// `START<TAB>END<TAB>SLURM_JOB_ID<TAB>SLURM_ARRAY_JOB_ID<TAB>SLURM_ARRAY_TASK_ID<TAB>
/// RAYON_NUM_THREADS<TAB>ARG<TAB>ARG...` (times in ns). `hazard ... --shard K/N` writes the
/// part file, `merge PARTS --out DIR` checks the parts and writes a prob_*.tif of them all.
/// FAIL_SHARD=K makes shard K fail.
const FAKE: &str = r#"#!/usr/bin/env bash
set -euo pipefail
start=$(date +%s%N)
log="$(dirname "$0")/calls.log"
args=("$@")
[[ "${1:-}" == --threads ]] && shift 2
[[ "${1:-}" == --quiet ]] && shift
cmd="$1"; shift
case "$cmd" in
hazard)
    ens="$1"; shift
    out=""; shard=""
    while (($#)); do
        case "$1" in
        --out) out="$2"; shift 2 ;;
        --shard) shard="$2"; shift 2 ;;
        --quiet) shift ;;
        *) echo "fake granava: unexpected argument $1" >&2; exit 2 ;;
        esac
    done
    k="${shard%/*}"; n="${shard#*/}"
    if [[ "$k" == "${FAIL_SHARD:-}" ]]; then echo "fake granava: shard $k fails" >&2; exit 3; fi
    [[ -f "$ens" ]] || { echo "fake granava: no ensemble $ens" >&2; exit 2; }
    sleep 0.2
    printf 'shard %s of %s\n' "$k" "$n" >"$out/part-$(printf %04d "$k")-of-$(printf %04d "$n").gvpart"
    ;;
merge)
    parts=(); out=""
    while (($#)); do
        case "$1" in
        --out) out="$2"; shift 2 ;;
        --quiet) shift ;;
        *) parts+=("$1"); shift ;;
        esac
    done
    cat "${parts[@]}" >"$out/prob_peak_depth_m_gt_0.01.tif"
    ;;
*) echo "fake granava: unknown command $cmd" >&2; exit 2 ;;
esac
line="$start	$(date +%s%N)	${SLURM_JOB_ID:-}	${SLURM_ARRAY_JOB_ID:-}	${SLURM_ARRAY_TASK_ID:-}	${RAYON_NUM_THREADS:-}"
for a in "${args[@]}"; do line+="	$a"; done
printf '%s\n' "$line" >>"$log"
"#;

struct Call {
    start: u128,
    end: u128,
    job: String,
    array_job: String,
    task: String,
    rayon: String,
    args: Vec<String>,
}

fn calls(log: &Path) -> Vec<Call> {
    let body = std::fs::read_to_string(log).unwrap_or_default();
    body.lines()
        .map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            Call {
                start: f[0].parse().unwrap(),
                end: f[1].parse().unwrap(),
                job: f[2].into(),
                array_job: f[3].into(),
                task: f[4].into(),
                rayon: f[5].into(),
                args: f[6..].iter().map(|s| s.to_string()).collect(),
            }
        })
        .collect()
}

/// A temp dir with the fake granava and an ensemble file, all under paths with spaces.
fn fake_setup() -> (tempfile::TempDir, PathBuf, PathBuf, PathBuf) {
    let d = tempfile::tempdir().unwrap();
    let bin_dir = d.path().join("fake bin");
    std::fs::create_dir(&bin_dir).unwrap();
    let fake = bin_dir.join("granava");
    std::fs::write(&fake, FAKE).unwrap();
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let ensemble = d.path().join("my ensemble.toml");
    std::fs::write(&ensemble, "# stand-in\n").unwrap();
    let out = d.path().join("out dir");
    (d, fake, ensemble, out)
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

#[test]
fn array_and_merge_plumbing_with_a_fake_granava() {
    let conf = match slurm() {
        Ok(c) => c.as_deref(),
        Err(why) => return skip(why),
    };
    let (_d, fake, ensemble, out) = fake_setup();
    let t0 = Instant::now();
    let (hazard, merge) = submit(conf, &fake, &ensemble, &out, &[]);
    assert_completed(conf, &out, &hazard, &merge);
    let took = t0.elapsed().as_secs_f64();

    let all = calls(&fake.with_file_name("calls.log"));
    let (shards, merges): (Vec<&Call>, Vec<&Call>) = all
        .iter()
        .partition(|c| c.args.get(2).is_some_and(|a| a == "hazard"));
    let rep = || report(conf, &out, &[&hazard, &merge]);

    // N array tasks of the hazard job, task K running shard K/N with the submit's paths.
    assert_eq!(shards.len(), N, "hazard calls\n{}", rep());
    let by_task: BTreeMap<usize, &Call> = shards
        .iter()
        .map(|c| (c.task.parse::<usize>().unwrap(), *c))
        .collect();
    assert_eq!(
        by_task.keys().copied().collect::<Vec<_>>(),
        (1..=N).collect::<Vec<_>>()
    );
    for (k, c) in &by_task {
        assert_eq!(c.array_job, hazard, "task {k} belongs to the array job");
        assert_eq!(c.rayon, "1", "RAYON_NUM_THREADS follows --cpus-per-task");
        assert_eq!(
            c.args,
            [
                "--threads",
                "1",
                "hazard",
                s(&ensemble).as_str(),
                "--out",
                s(&out).as_str(),
                "--shard",
                format!("{k}/{N}").as_str(),
                "--quiet"
            ],
            "shard {k}"
        );
    }
    assert_eq!(files_named(&out, |n| n.ends_with(".gvpart")), part_names(N));

    // One merge, the separate job, after every shard ended, given every part.
    assert_eq!(merges.len(), 1, "merge calls\n{}", rep());
    let m = merges[0];
    assert_eq!(m.job, merge);
    assert!(m.array_job.is_empty() && m.task.is_empty());
    let last_shard_end = shards.iter().map(|c| c.end).max().unwrap();
    assert!(
        m.start > last_shard_end,
        "the merge started before the last shard ended (afterok dependency)"
    );
    let mut want = vec!["--threads".to_string(), "1".into(), "merge".into()];
    want.extend(part_names(N).iter().map(|p| s(&out.join(p))));
    want.extend(["--out".into(), s(&out), "--quiet".into()]);
    assert_eq!(m.args, want);
    let prob = std::fs::read_to_string(out.join("prob_peak_depth_m_gt_0.01.tif")).unwrap();
    let want: String = (1..=N).map(|k| format!("shard {k} of {N}\n")).collect();
    assert_eq!(prob, want);

    // Every job's output file is in the out dir.
    let mut outs: Vec<String> = (1..=N)
        .map(|k| format!("slurm-hazard-{hazard}_{k}.out"))
        .collect();
    outs.push(format!("slurm-merge-{merge}.out"));
    outs.sort();
    assert_eq!(files_named(&out, |n| n.starts_with("slurm-")), outs);
    eprintln!("fake ensemble: {N} shards and the merge through SLURM in {took:.1} s");
}

#[test]
fn failed_shard_cancels_the_merge_and_a_rerun_of_it_completes() {
    let conf = match slurm() {
        Ok(c) => c.as_deref(),
        Err(why) => return skip(why),
    };
    let (_d, fake, ensemble, out) = fake_setup();
    let (hazard, merge) = submit(conf, &fake, &ensemble, &out, &[("FAIL_SHARD", "2")]);
    // --kill-on-invalid-dep=yes: the merge does not wait forever for a failed array.
    let state = wait_for(conf, &merge, &out, &[&hazard, &merge]);
    assert_eq!(
        state,
        "CANCELLED",
        "{}",
        report(conf, &out, &[&hazard, &merge])
    );
    let mut tasks = job_states(conf, &hazard).unwrap();
    tasks.sort();
    assert_eq!(tasks, ["COMPLETED", "COMPLETED", "FAILED"]);
    assert!(!out.join("prob_peak_depth_m_gt_0.01.tif").exists());
    let log = std::fs::read_to_string(out.join(format!("slurm-hazard-{hazard}_2.out"))).unwrap();
    assert!(log.contains("shard 2 fails"), "{log}");

    // The rerun of shard 2 alone (N stays 3), and a merge of all three parts.
    let (hazard2, merge2) = submit(conf, &fake, &ensemble, &out, &[("SHARDS", "2")]);
    let state = wait_for(conf, &merge2, &out, &[&hazard2, &merge2]);
    assert_eq!(
        state,
        "COMPLETED",
        "{}",
        report(conf, &out, &[&hazard2, &merge2])
    );
    assert_eq!(job_states(conf, &hazard2).unwrap(), ["COMPLETED"]);
    let rerun: Vec<Call> = calls(&fake.with_file_name("calls.log"))
        .into_iter()
        .filter(|c| c.array_job == hazard2)
        .collect();
    assert_eq!(rerun.len(), 1);
    assert!(
        rerun[0].args.contains(&format!("2/{N}")),
        "{:?}",
        rerun[0].args
    );
    let prob = std::fs::read_to_string(out.join("prob_peak_depth_m_gt_0.01.tif")).unwrap();
    let want: String = (1..=N).map(|k| format!("shard {k} of {N}\n")).collect();
    assert_eq!(prob, want);
}

/// A folder on PATH with a fake `sbatch` (answers job ids from a counter, or fails the call
/// numbered `SBATCH_FAIL_AT`, 1-based) and a fake `scancel`; both log their arguments.
fn fake_slurm_bin(d: &Path) -> PathBuf {
    let bin = d.join("fake slurm");
    std::fs::create_dir(&bin).unwrap();
    let sbatch = r#"#!/usr/bin/env bash
log="$(dirname "$0")/slurm.log"
n=$(( $(grep -c '^sbatch' "$log" 2>/dev/null || true) + 1 ))
echo "sbatch $*" >>"$log"
if [[ "$n" == "${SBATCH_FAIL_AT:-}" ]]; then
    echo "sbatch: error: Batch job submission failed: Invalid account" >&2
    exit 1
fi
echo "$((1000 + n))"
"#;
    let scancel = "#!/usr/bin/env bash\necho \"scancel $*\" >>\"$(dirname \"$0\")/slurm.log\"\n";
    use std::os::unix::fs::PermissionsExt as _;
    for (name, body) in [("sbatch", sbatch), ("scancel", scancel)] {
        let p = bin.join(name);
        std::fs::write(&p, body).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    bin
}

/// #38 item 9: the part files of an earlier full run are removed only once both jobs are
/// queued. A failing sbatch (the array's, or the merge's after the array was queued: that
/// one is cancelled) leaves every earlier part where it was, and a successful submission
/// removes them. No SLURM needed: sbatch and scancel are stand-ins on PATH.
#[test]
fn submit_keeps_the_earlier_parts_when_sbatch_fails() {
    for (case, fail_at) in [
        ("the array's sbatch fails", "1"),
        ("the merge's sbatch fails", "2"),
        ("both succeed", ""),
    ] {
        let d = tempfile::tempdir().unwrap();
        let bin = fake_slurm_bin(d.path());
        let ensemble = d.path().join("ens.toml");
        std::fs::write(&ensemble, "# stand-in\n").unwrap();
        let out = d.path().join("out");
        std::fs::create_dir(&out).unwrap();
        let parts = part_names(N);
        for p in &parts {
            std::fs::write(out.join(p), "earlier run\n").unwrap();
        }
        let path = format!(
            "{}:{}",
            bin.display(),
            std::env::var("PATH").unwrap_or_default()
        );
        let o = Command::new("bash")
            .arg(root().join("configs/slurm/submit.sh"))
            .arg(&ensemble)
            .arg(&out)
            .arg(N.to_string())
            .env("PATH", path)
            .env("GRANAVA", "/bin/true")
            .env("SBATCH_FAIL_AT", fail_at)
            .env_remove("SHARDS")
            .output()
            .unwrap();
        let log = std::fs::read_to_string(bin.join("slurm.log")).unwrap_or_default();
        let left = files_named(&out, |n| n.starts_with("part-"));
        let others = files_named(&out, |n| !n.starts_with("part-"));
        if fail_at.is_empty() {
            assert!(
                o.status.success(),
                "{case}: submit.sh failed:\n{}",
                text(&o)
            );
            assert!(
                left.is_empty(),
                "{case}: earlier parts left: {left:?}\n{}",
                text(&o)
            );
            assert!(others.is_empty(), "{case}: left in OUT: {others:?}");
            continue;
        }
        assert!(
            !o.status.success(),
            "{case}: submit.sh succeeded:\n{}",
            text(&o)
        );
        assert_eq!(
            left,
            parts,
            "{case}: the earlier parts are not all kept:\n{}\n{log}",
            text(&o)
        );
        for p in &parts {
            let body = std::fs::read_to_string(out.join(p)).unwrap();
            assert_eq!(body, "earlier run\n", "{case}: {p} changed");
        }
        assert!(others.is_empty(), "{case}: left in OUT: {others:?}");
        let cancelled = log.lines().any(|l| l == "scancel 1001");
        assert_eq!(
            cancelled,
            fail_at == "2",
            "{case}: the queued array is cancelled exactly when it was queued:\n{log}"
        );
        assert!(
            text(&o).contains("nothing submitted"),
            "{case}: no word of it:\n{}",
            text(&o)
        );
    }
}

/// #38 item 8: hazard.sbatch passes the job's memory to granava's budget (GRANAVA_MEMORY_MIB,
/// 80 % of the allocation like granava's own default share), from SLURM_MEM_PER_NODE or
/// SLURM_MEM_PER_CPU × CPUs, and leaves a value the user exported alone.
#[test]
fn hazard_sbatch_passes_the_jobs_memory() {
    let d = tempfile::tempdir().unwrap();
    let fake = d.path().join("granava");
    std::fs::write(
        &fake,
        "#!/usr/bin/env bash\necho \"budget=${GRANAVA_MEMORY_MIB:-unset}\"\n",
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    /// (case, environment, the budget the fake granava sees)
    type Case<'a> = (&'a str, &'a [(&'a str, &'a str)], &'a str);
    let cases: [Case; 4] = [
        ("--mem=300M", &[("SLURM_MEM_PER_NODE", "300")], "budget=240"),
        (
            "--mem-per-cpu=2G with 4 CPUs",
            &[("SLURM_MEM_PER_CPU", "2048"), ("SLURM_CPUS_PER_TASK", "4")],
            "budget=6553",
        ),
        (
            "an exported budget wins",
            &[("SLURM_MEM_PER_NODE", "300"), ("GRANAVA_MEMORY_MIB", "100")],
            "budget=100",
        ),
        ("no memory stated", &[], "budget=unset"),
    ];
    for (case, env, want) in cases {
        let mut c = Command::new("bash");
        c.arg(root().join("configs/slurm/hazard.sbatch"))
            .args(["ens.toml", "out", "2"])
            .env("GRANAVA", &fake)
            .env("SLURM_ARRAY_TASK_ID", "1");
        for k in [
            "SLURM_MEM_PER_NODE",
            "SLURM_MEM_PER_CPU",
            "SLURM_CPUS_PER_TASK",
            "GRANAVA_MEMORY_MIB",
        ] {
            c.env_remove(k);
        }
        for (k, v) in env {
            c.env(k, v);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{case}: {}", text(&o));
        assert!(
            String::from_utf8_lossy(&o.stdout)
                .lines()
                .any(|l| l == want),
            "{case}: expected {want}:\n{}",
            text(&o)
        );
    }
}
