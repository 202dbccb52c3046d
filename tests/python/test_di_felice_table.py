"""The Di Felice table in systems/src/gas/fluid.rs is what di_felice_reference.py prints.

The Rust test compares `drag_beta` with that table; this keeps the table from
drifting away from the script that says where its numbers come from.
"""

import pathlib
import subprocess
import sys

HERE = pathlib.Path(__file__).resolve().parent


def test_the_rust_table_is_the_scripts_output():
    printed = subprocess.run(
        [sys.executable, str(HERE / "di_felice_reference.py")], check=True, capture_output=True, text=True
    ).stdout.splitlines()
    rows = [line for line in printed if line.startswith("(")]
    assert len(rows) == 30
    rust = (HERE.parents[1] / "systems" / "src" / "gas" / "fluid.rs").read_text()
    table = rust[rust.index("const DI_FELICE") :]
    table = table[: table.index("];")]
    in_rust = [line.strip() for line in table.splitlines() if line.strip().startswith("(")]
    assert in_rust == rows
