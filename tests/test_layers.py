"""The package's layers, and the rule that each imports only the layers below it.

    data       shipped files (read-only), nothing else
    model      parameters, PAM, geometry, dynamics, kinematics   (numpy, pydantic)
    interface  the device contract: Device, Measurement, faults   (standard library only)
    sim        plant kernel, effects, batches                     (model)
    control    controllers, safety, trajectories, feasibility     (model, interface, sim)
    devices    the simulated rig, the hardware adapter, emulator  (model, interface, sim)
    runtime    loop, sessions, logs, reading the user's files     (everything above)
    analysis   metrics reports, validation, replay of logs        (everything)

The pure layers (model, interface, sim, control) open no files, start no threads or processes and
touch no network: they compute. Files, threads and processes are the runtime's and the edges'.
The check is static (the AST of every module, function-level imports included), so it also
catches an import hidden inside a function.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import controller

PACKAGE_DIR = Path(controller.__file__).resolve().parent

ALLOWED: dict[str, set[str]] = {
    "data": set(),
    "model": {"data"},
    "interface": set(),
    "sim": {"data", "model"},
    "control": {"data", "model", "interface", "sim"},
    "devices": {"data", "model", "interface", "sim"},
    "runtime": {"data", "model", "interface", "sim", "control", "devices"},
    "analysis": {"data", "model", "interface", "sim", "control", "devices", "runtime"},
}
PURE = ("model", "interface", "sim", "control")

# Modules a pure layer must not import: threads, processes, sockets, the web, the 3D view, I/O.
IMPURE_MODULES = frozenset({
    "threading", "multiprocessing", "concurrent", "subprocess", "socket", "socketserver", "asyncio",
    "selectors", "http", "urllib", "fastapi", "starlette", "uvicorn", "viser", "shutil", "tempfile",
    "sqlite3", "matplotlib", "logging",
})
# Calls that touch the file system.
IMPURE_CALLS = frozenset({
    "open", "read_text", "write_text", "read_bytes", "write_bytes", "loadtxt", "savetxt", "genfromtxt",
    "mkdir", "unlink", "rmdir", "makedirs", "remove", "savefig", "as_file", "tofile", "fromfile",
})


def _modules() -> list[tuple[str, Path]]:
    out = []
    for path in sorted(PACKAGE_DIR.rglob("*.py")):
        rel = path.relative_to(PACKAGE_DIR.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append((".".join(parts), path))
    return out


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def imports_of(tree: ast.AST, module: str) -> list[tuple[int, str]]:
    found = []
    package = module if module.count(".") == 0 else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((node.lineno, name))
            if name in ("controller",) or (node.level and not node.module):
                found += [(node.lineno, f"{name}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if called in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                found.append((node.lineno, node.args[0].value))
    return found


def impure_calls(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            on_self = isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) and func.value.id == "self"
            if name in IMPURE_CALLS and not on_self:  # a device's own open() is not a file
                found.append((node.lineno, name))
    return found


def layer_violations() -> list[str]:
    problems = []
    for module, path in _modules():
        layer = _layer(module)
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for line, name in imports_of(tree, module):
            parts = name.split(".")
            if parts[0] != "controller" or len(parts) < 2:
                continue
            target = parts[1]
            if target == "__version__" or target not in ALLOWED:
                continue
            if layer is None:  # controller/__init__.py imports nothing of its layers
                problems.append(f"{module}:{line} imports {name}")
            elif target != layer and target not in ALLOWED[layer]:
                problems.append(f"{module}:{line} ({layer}) imports {name} ({target})")
    return problems


def purity_violations() -> list[str]:
    problems = []
    for module, path in _modules():
        if _layer(module) not in PURE:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for line, name in imports_of(tree, module):
            if name.split(".")[0] in IMPURE_MODULES:
                problems.append(f"{module}:{line} imports {name}")
        for line, name in impure_calls(tree):
            problems.append(f"{module}:{line} calls {name}()")
    return problems


def test_every_module_sits_in_a_known_layer():
    layers = {_layer(m) for m, _ in _modules()}
    assert layers - {None} <= set(ALLOWED), layers - set(ALLOWED)
    assert {m for m, _ in _modules()} >= {
        "controller.model.params", "controller.interface.device", "controller.sim.plant",
        "controller.control.controllers", "controller.devices.simulated", "controller.runtime.loop",
        "controller.analysis.validation",
    }


def test_each_layer_imports_only_the_layers_below_it():
    assert layer_violations() == []


def test_pure_layers_open_no_files_and_start_no_threads():
    assert purity_violations() == []


# ------------------------------------------------------------- the checker itself
@pytest.mark.parametrize("source, module, expected", [
    ("from controller.runtime.logs import LogWriter\n", "controller.model.params", 1),
    ("def f():\n    from controller.sim import plant\n", "controller.model.geometry", 1),
    ("from ..sim.plant import Plant\n", "controller.model.geometry", 1),
    ("from controller.model.params import MUSCLE_NAMES\n", "controller.sim.plant", 0),
    ("import importlib\nimportlib.import_module('controller.analysis.validation')\n", "controller.control.safety", 1),
])
def test_layer_checker_sees_upward_imports(tmp_path, source, module, expected):
    tree = ast.parse(source)
    layer = _layer(module)
    bad = [n for _, n in imports_of(tree, module)
           if n.startswith("controller.") and n.split(".")[1] != layer and n.split(".")[1] not in ALLOWED[layer]]
    assert len(bad) == expected


def test_purity_checker_sees_files_and_threads():
    tree = ast.parse("import threading\nfrom pathlib import Path\nPath('x').read_text()\nopen('f')\n")
    assert [n for _, n in imports_of(tree, "controller.model.x") if n.split(".")[0] in IMPURE_MODULES] == ["threading"]
    assert sorted(n for _, n in impure_calls(tree)) == ["open", "read_text"]


def test_loading_parameters_does_not_load_the_simulator():
    """Parsing a parameter file is the model layer's business alone: no plant, no controllers."""
    probe = (
        "import sys, controller.model.params as p; p.default_params(); "
        "print(sorted(m for m in sys.modules if m.startswith('controller.') and "
        "m.split('.')[1] not in ('model', 'data')))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120,
                         cwd=str(PACKAGE_DIR.parent))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
