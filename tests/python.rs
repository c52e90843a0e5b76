//! The Python package's pytest suite (`python/tests`), run with the interpreter that
//! `GRANAVA_PYTHON` names: one of a venv where `pip install ./python` installed granava,
//! with pytest and numpy (`.ci/run` makes it and installs them from PyPI). The package is
//! built by pip, not here: a cargo run inside `cargo test` would wait on this build's lock.
//! Without `GRANAVA_PYTHON` the test prints SKIPPED and passes; with it, a missing package
//! or a failing pytest fails it.

use crate::common;
use common::root;

#[test]
fn the_python_package_passes_its_pytest_suite() {
    let Some(python) = std::env::var_os("GRANAVA_PYTHON") else {
        eprintln!(
            "SKIPPED: GRANAVA_PYTHON is not set (a venv's python with `pip install ./python pytest`; \
             .ci/run makes one)"
        );
        return;
    };
    let o = std::process::Command::new(&python)
        .args([
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "python/tests",
        ])
        .current_dir(root())
        .output()
        .unwrap_or_else(|e| panic!("GRANAVA_PYTHON = {python:?} does not start: {e}"));
    let out = String::from_utf8_lossy(&o.stdout);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "pytest failed:\n{out}\n{err}");
    // Every test ran: none skipped, none deselected.
    assert!(
        out.contains(" passed") && !out.contains("skipped") && !out.contains("error"),
        "{out}"
    );
    eprintln!("{out}");
}
