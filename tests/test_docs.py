"""The docstring examples and the README's Python example run as written."""

from __future__ import annotations

import doctest
import importlib
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
MODULES = [
    "calib.setup.constraints",
    "calib.estimation.equations",
    "calib.machine.geometry",
    "calib.machine.kinematics",
    "calib.machine.rotation",
    "calib.machine.workspace",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples(name):
    module = importlib.import_module(name)
    globs = {"np": np, **vars(module)}
    result = doctest.testmod(module, globs=globs, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0


def test_readme_python_examples(tmp_path, monkeypatch):
    readme = (ROOT / "README.md").read_text()
    examples = re.findall(r"```python\n(.*?)\n```", readme, flags=re.S)
    assert len(examples) >= 2
    monkeypatch.chdir(tmp_path)
    results = []
    for example in examples:
        namespace: dict[str, object] = {}
        exec(compile(example, "README.md", "exec"), namespace)
        results.append(namespace)
    api = next(n for n in results if "fk" in n)
    assert api["fk"].success and api["J"].matrix.shape == (1, 39)
    assert (tmp_path / "run.rrd").stat().st_size > 0
