"""Project-level checks: import isolation, what the wheel ships, README and CI agree."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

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
    # Every source and data file of the packages, subpackages included: a new
    # subpackage or data folder missing from pyproject.toml fails here.
    shipped = {"calib": "calib", "testbed": "testbed", "mjcf": "testbed/mjcf"}
    expected = {
        f"{target}/{path.relative_to(ROOT / source).as_posix()}"
        for source, target in shipped.items()
        for path in (ROOT / source).rglob("*")
        if path.is_file() and "__pycache__" not in path.parts and path.suffix != ".pyc"
    }
    assert expected - names == set()
    entry_points = next(n for n in names if n.endswith("entry_points.txt"))
    assert "hexcal = calib.cli:main" in zipfile.ZipFile(wheel).read(entry_points).decode()


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    commands = re.findall(r"```(?:sh|bash)\n(.*?)\n```", readme, flags=re.S)
    test_command = next(c for c in commands if "pytest" in c)
    assert test_command.strip() in ci


KERNEL_PROBE = """
import json, numpy as np
from calib import C1, Geometry, follow_path, forward_kinematics, inverse_kinematics, leg_jacobian, observation_matrix
from calib.machine import _kernels
g = Geometry.load("pmc-design")
dq = inverse_kinematics(g, g.home_pose + np.array([[0, 0, 0, 1.0, 0, 0], [0.01, 0, 0, 0, 2.0, 0]]))
frozen = dq.copy()
frozen.setflags(write=False)
forward_kinematics(g, dq), forward_kinematics(g, frozen), forward_kinematics(g, frozen[0], guess=g.home_pose)
observation_matrix(g, C1, frozen), leg_jacobian(g, g.home_pose), follow_path(g, frozen, g.home_pose)
names = ["forward_batch", "jacobians_batch", "pose_parameter_jacobian_batch", "point_jacobian_batch", "follow_path"]
kernels = {name: getattr(_kernels, name) for name in names}
print(json.dumps({
    "path": kernels["forward_batch"].stats.cache_path,
    "signatures": {n: len(k.signatures) for n, k in kernels.items()},
    "hits": {n: sum(k.stats.cache_hits.values()) for n, k in kernels.items()},
    "misses": {n: sum(k.stats.cache_misses.values()) for n, k in kernels.items()},
}))
"""


def test_numba_kernels_are_compiled_once_and_then_loaded_from_the_cache():
    """A fresh process (a study worker, the next `hexcal design`) loads the kernels instead of compiling them."""
    import json

    runs = [
        json.loads(
            subprocess.run([sys.executable, "-c", KERNEL_PROBE], capture_output=True, text=True, check=True).stdout
        )
        for _ in range(2)
    ]
    second = runs[1]
    assert set(second["signatures"].values()) == {1}  # read-only or not, one compiled version per kernel
    assert set(second["misses"].values()) == {0} and all(second["hits"].values())
    cache = Path(second["path"])
    for name in second["signatures"]:
        assert list(cache.glob(f"_kernels.{name}-*.nbi")), f"{name}: no cache index in {cache}"


FORBIDDEN_IN_CORE = ("testbed", "mujoco", "rerun")
#: The one module of calib that may import the virtual lab: the CLI's virtual-commands entry.
VIRTUAL_ENTRY = ROOT / "calib" / "cli" / "virtual.py"


def _imported_modules(path: Path) -> set[str]:
    import ast

    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):  # every import, at module level or inside a function
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_the_calibration_core_never_imports_the_virtual_lab():
    """The import contract: calib/ is what a real controller needs; only the CLI's virtual entry reaches testbed."""
    offenders = {}
    for path in sorted((ROOT / "calib").rglob("*.py")):
        found = _imported_modules(path) & set(FORBIDDEN_IN_CORE)
        if found and path != VIRTUAL_ENTRY:
            offenders[str(path.relative_to(ROOT))] = sorted(found)
    assert offenders == {}
    assert _imported_modules(VIRTUAL_ENTRY) & {"testbed"}  # the entry exists and is where the lab is reached


def test_import_calib_cli_loads_no_heavy_library():
    code = (
        "import sys, calib, calib.cli; calib.cli.build_parser(); "
        "print(sorted(m for m in ('mujoco', 'rerun', 'dask', 'matplotlib', 'testbed') if m in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"


#: The core's stages, lowest first: a module imports only modules of its own stage or of stages before it.
#: "base" is calib's top-level modules (errors, files, defaults, sources, plots, …) and the machine files.
LAYERS = ("base", "machine", "setup", "acquisition", "estimation", "design", "checks", "run", "cli")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph(package: str) -> dict[str, set[str]]:
    """Each module of ``package`` and the modules of ``package`` it imports, at module level or inside a function."""
    import ast

    paths = {_module_name(path): path for path in sorted((ROOT / package).rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for name, path in paths.items():
        here = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                imported = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = here[: len(here) - node.level + 1] if node.level else []
                module = ".".join(base + ([node.module] if node.module else []))
                submodules = [f"{module}.{alias.name}" for alias in node.names if f"{module}.{alias.name}" in paths]
                imported = submodules if len(submodules) == len(node.names) else [module, *submodules]
            else:
                continue
            for module in imported:
                while module not in paths and "." in module:
                    module = module.rsplit(".", 1)[0]
                if module in paths and module != name:
                    targets.add(module)
        graph[name] = targets
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import circles of ``graph``: its strongly connected components of more than one module."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    names = sorted(graph)
    index = {name: k for k, name in enumerate(names)}
    edges = [(index[a], index[b]) for a in names for b in graph[a]]
    rows, cols = zip(*edges, strict=True) if edges else ((), ())
    matrix = csr_matrix(([1] * len(edges), (rows, cols)), shape=(len(names), len(names)))
    _, labels = connected_components(matrix, directed=True, connection="strong")
    groups = [[names[k] for k in range(len(names)) if labels[k] == label] for label in set(labels.tolist())]
    return sorted(sorted(group) for group in groups if len(group) > 1)


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or (len(parts) == 2 and parts[1] in LAYERS) else "base"


def test_the_core_s_stages_import_only_the_stages_before_them_and_nothing_imports_in_a_circle():
    graph = _import_graph("calib")
    stages = {
        name.split(".")[1] for name in graph if name.count(".") >= 1 and (ROOT / "calib" / name.split(".")[1]).is_dir()
    }
    assert stages - {"machines", "setups"} == set(LAYERS) - {"base"}  # every stage has its place; two data packages
    upward = sorted(
        f"{a} imports {b}"
        for a, targets in graph.items()
        if a != "calib"
        for b in targets
        if b == "calib" or LAYERS.index(_layer(b)) > LAYERS.index(_layer(a))
    )
    assert upward == []  # `from calib import X` inside the core reaches every stage through the façade: not allowed
    assert _circles(graph) == []
    assert _circles(_import_graph("testbed")) == []


def test_every_package_says_what_it_holds_and_what_it_may_import():
    import importlib

    packages = ["calib", *(f"calib.{stage}" for stage in LAYERS[1:]), "testbed", "testbed.lab"]
    for name in packages:
        doc = importlib.import_module(name).__doc__ or ""
        assert "may import" in doc.lower(), name
        modules = sorted(path.stem for path in (ROOT / name.replace(".", "/")).glob("*.py") if path.stem != "__init__")
        if name.startswith("calib."):  # each stage's docstring names each of its modules
            missing = [module for module in modules if f"{name}.{module}" not in doc]
            assert missing == [], name


BLOCKER = """
import importlib.abc, sys
BLOCKED = {"mujoco", "rerun", "pyarrow", "dask", "distributed", "testbed"}

class Blocker(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r} (hidden by the test)", name=name)
        return None

sys.meta_path.insert(0, Blocker())
from calib.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_the_core_works_without_the_testbed_and_virtual_commands_name_the_extra(tmp_path):
    """`pip install .` without extras: a real machine's commands run, virtual ones say what to install."""

    def hexcal(*args):
        return subprocess.run([sys.executable, "-c", BLOCKER, *args], capture_output=True, text=True, timeout=300)

    works = hexcal("setup", "plate", "--json")
    assert works.returncode == 0, works.stderr
    assert json.loads(works.stdout)["rank"] > 0
    shown = hexcal("machine", "show", "pmc-design")
    assert shown.returncode == 0, shown.stderr
    for args, extra in (
        (("commission", "--twin", "--out", str(tmp_path / "run")), "hexcal[testbed]"),
        (("study", "run", "--runs", "1", "--out", str(tmp_path / "study")), "hexcal[testbed]"),
        (("replay", str(tmp_path)), "hexcal[testbed]"),
    ):
        refused = hexcal(*args)
        assert refused.returncode == 1 and extra in refused.stderr and "Traceback" not in refused.stderr, refused
    assert not (tmp_path / "run").exists()  # nothing half-written


def test_version_is_the_installed_package_s(capsys):
    from importlib.metadata import version

    from calib.cli import main

    assert main(["--version"]) == 0 and capsys.readouterr().out.strip() == f"hexcal {version('hexcal')}"


#: What ``import calib`` and the command line's parser leave to the commands that use them (issue 25): a call that
#: only reads a file starts without numba, scipy's optimiser, matplotlib, the design search or the LinuxCNC I/O.
LOADED_ON_USE = (
    "matplotlib",
    "numba",
    "scipy.optimize",
    "calib.machine._kernels",
    "calib.design.search",
    "calib.machine.linuxcnc",
)
LOADED_PROBE = "import json, sys; {code}; print(json.dumps(sorted(m for m in {names!r} if m in sys.modules)))"


def _loaded(code: str) -> list[str]:
    probe = LOADED_PROBE.format(code=code, names=LOADED_ON_USE)
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.splitlines()[-1])  # after what the code printed


def test_import_calib_and_the_parser_load_only_what_a_command_uses():
    assert _loaded("import calib") == []
    assert _loaded("import calib.cli; calib.cli.build_parser()") == []
    # the flat API resolves on use, and a name that needs no kernel loads none
    assert (
        _loaded("from calib import C1, Geometry, inverse_kinematics, rotation_matrix; import calib.machine.kinematics")
        == []
    )
    # reading a machine and its home pose (machine show, check) loads no compiled code: it is solved interpreted
    assert _loaded("import calib; calib.Geometry.load('pmc-design').home_pose") == []
    shown = _loaded("import calib.cli; calib.cli.main(['machine', 'show', 'pmc-design'])")
    assert set(shown) <= {"calib.machine.linuxcnc"}  # it shows the machine as genhexkins sees it; nothing compiled
    # the laziness is real: the first kernel call loads numba (and only the kernels' modules)
    used = "import calib; g = calib.Geometry.load('pmc-design'); calib.forward_kinematics(g, [[0.0] * 6])"
    assert _loaded(used) == ["calib.machine._kernels", "numba"]


def test_the_flat_api_is_the_modules_own():
    import importlib

    import calib

    assert sorted(calib._EXPORTS) == sorted(calib.__all__)
    for name in calib.__all__:
        module = importlib.import_module(f"calib.{calib._EXPORTS[name]}")
        assert getattr(calib, name) is getattr(module, name), name
    assert set(calib.__all__) <= set(dir(calib))
    assert calib.machine.kinematics is importlib.import_module("calib.machine.kinematics")  # a submodule, as `calib.X`
    with pytest.raises(AttributeError, match="no_such_name"):
        calib.no_such_name  # noqa: B018


def test_forward_kinematics_status_codes_are_the_kernels():
    """:class:`calib.machine.legs.FKStatus` spells the kernels' codes, so kinematics loads numba on use only."""
    from calib.machine import _kernels
    from calib.machine.legs import FKStatus

    assert {status.name: status.value for status in FKStatus} == {s.name: getattr(_kernels, s.name) for s in FKStatus}


def test_the_readme_s_table_has_a_row_per_package_in_the_stages_order():
    section = (ROOT / "README.md").read_text(encoding="utf-8").split("## What is here", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `((?:calib|testbed)/[\w/]*)` \|", section, re.MULTILINE)
    packages = sorted(
        str(path.parent.relative_to(ROOT)) + "/"
        for top in ("calib", "testbed")
        for path in (ROOT / top).rglob("__init__.py")
        if "__pycache__" not in path.parts
    )
    assert sorted(rows) == packages
    stages = [row.split("/")[1] for row in rows if row.startswith("calib/") and row.count("/") == 2]
    assert [stage for stage in stages if stage in LAYERS] == list(LAYERS[1:])


#: The longest a module of calib/ or testbed/ may be, lines: past it, a module holds more than one concept.
MAX_MODULE_LINES = 700


def test_no_module_is_longer_than_the_limit():
    lengths = {
        str(path.relative_to(ROOT)): len(path.read_text(encoding="utf-8").splitlines())
        for top in ("calib", "testbed")
        for path in (ROOT / top).rglob("*.py")
    }
    assert {name: n for name, n in lengths.items() if n > MAX_MODULE_LINES} == {}
