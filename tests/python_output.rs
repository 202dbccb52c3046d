//! The Python checks (tests/python) as part of `cargo test`: users query the
//! Parquet output with DuckDB and pandas, so a real run's tables are opened
//! with them, from a virtual environment under target/ with the versions
//! pinned in tests/python/requirements.txt. Needs python3 (with venv) and, the
//! first time, the package index; without them it fails and says so, it does
//! not skip.

mod common;

use std::path::Path;
use std::process::Command;

use common::{root, run, venv_python};

#[test]
fn python_output_tests_pass() {
    let python = venv_python(&Path::new(env!("CARGO_TARGET_TMPDIR")).join("python-venv"));
    // No bytecode or pytest cache in the source tree.
    let o = run(
        Command::new(python)
            .args(["-m", "pytest", "-q", "-p", "no:cacheprovider", "tests/python"])
            .current_dir(root())
            .env("SALTECS_BIN", env!("CARGO_BIN_EXE_saltecs"))
            .env("PYTHONDONTWRITEBYTECODE", "1"),
        "pytest tests/python",
    );
    println!("{}", String::from_utf8_lossy(&o.stdout));
}
