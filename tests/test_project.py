"""Project-level checks: import isolation, what the wheel ships, README and CI agree."""

from __future__ import annotations

import re
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_import_calib_loads_neither_mujoco_nor_testbed():
    code = "import sys, calib; print(sorted(m for m in ('mujoco', 'testbed', 'rerun') if m in sys.modules))"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"


def test_wheel_ships_the_runtime_data(tmp_path):
    """A normal (non-editable) install must carry the machine files and mjcf/."""
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "-w",
            str(tmp_path),
            str(ROOT),
        ],
        check=True,
        capture_output=True,
    )
    (wheel,) = tmp_path.glob("hexcal-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for machine in (ROOT / "calib" / "machines").glob("*.toml"):
        assert f"calib/machines/{machine.name}" in names
    for model in (ROOT / "mjcf").iterdir():
        if model.suffix in (".xml", ".md"):
            assert f"testbed/mjcf/{model.name}" in names
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    assert "hexcal = calib.cli:main" in zipfile.ZipFile(wheel).read(entry_points).decode()


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    commands = re.findall(r"```(?:sh|bash)\n(.*?)\n```", readme, flags=re.S)
    test_command = next(c for c in commands if "pytest" in c)
    assert test_command.strip() in ci
