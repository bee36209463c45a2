"""The model core `controller/` must not depend on the web or network layer.

Forbidden: fastapi, starlette, uvicorn, viser and socket (socket is allowed in controller/devices/
only: the hardware adapter and the emulator speak UDP to the rig; the pure layers are
tests/test_layers.py's business). Two checks: a static scan of every
source file (imports, and importlib.import_module / __import__ with a literal name), and a fresh
interpreter that imports every controller module and then looks at sys.modules (socket is left out
there: scipy imports it transitively; the static scan covers direct socket imports).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import controller

FORBIDDEN = frozenset({"fastapi", "starlette", "uvicorn", "viser", "socket"})
FORBIDDEN_LOADED = ("fastapi", "starlette", "uvicorn", "viser")
PACKAGE_DIR = Path(controller.__file__).resolve().parent


def _top(name: str | None) -> str:
    return (name or "").split(".")[0]


def forbidden_imports(source: str, filename: str = "<string>") -> list[str]:
    """Violations in one module's source: 'file:line: module' for each forbidden import."""
    tree = ast.parse(source, filename=filename)
    found = []
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:  # relative imports stay inside the package
                names = [node.module or ""]
        elif isinstance(node, ast.Call) and node.args:
            func = node.func
            called = (
                func.attr if isinstance(func, ast.Attribute) else func.id if isinstance(func, ast.Name) else ""
            )
            first = node.args[0]
            if called in ("import_module", "__import__") and isinstance(first, ast.Constant) and isinstance(first.value, str):
                names = [first.value]
        for name in names:
            if _top(name) in FORBIDDEN:
                found.append(f"{filename}:{node.lineno}: {name}")
    return found


# ----------------------------------------------------------- the scanner itself
def test_scanner_flags_a_plain_socket_import():
    assert forbidden_imports("import socket\n") == ["<string>:1: socket"]


def test_scanner_flags_every_forbidden_form():
    source = "\n".join([
        "import os, fastapi.responses",
        "from starlette.routing import Route",
        "from uvicorn import run",
        "import viser as v",
        "import importlib",
        "mod = importlib.import_module('socket')",
        "other = __import__('fastapi')",
        "def f():",
        "    import socket",
    ])
    found = forbidden_imports(source)
    assert [v.split(": ", 1)[1] for v in found] == [
        "fastapi.responses", "starlette.routing", "uvicorn", "viser", "socket", "fastapi", "socket"
    ]


def test_scanner_passes_clean_and_look_alike_code():
    source = "\n".join([
        "import numpy as np",
        "from scipy.integrate import solve_ivp",
        "from . import params",
        "import socketserver_like_name_is_not_imported_here",
        "socket = 'a variable named socket'",
        "import controller.socket_free",
    ])
    assert forbidden_imports(source) == []


# ------------------------------------------------------------- the package
def test_controller_sources_import_no_web_or_network_module():
    files = sorted(PACKAGE_DIR.rglob("*.py"))
    assert PACKAGE_DIR / "model" / "params.py" in files  # the scan really sees the package
    violations = []
    for path in files:
        found = forbidden_imports(path.read_text(encoding="utf-8"), str(path.relative_to(PACKAGE_DIR.parent)))
        if path.parent == PACKAGE_DIR / "devices":  # the rig's link: UDP sockets, nothing of the web
            found = [v for v in found if not v.endswith(": socket")]
        violations += found
    assert violations == []


def test_only_the_devices_layer_opens_sockets():
    users = sorted(str(p.relative_to(PACKAGE_DIR)) for p in PACKAGE_DIR.rglob("*.py")
                   if any(v.endswith(": socket") for v in forbidden_imports(p.read_text(encoding="utf-8"))))
    assert users and all(u.startswith("devices/") for u in users), users


_PROBE = """
import importlib, json, pkgutil, sys
import controller
names = ["controller"] + [m.name for m in pkgutil.walk_packages(controller.__path__, "controller.")]
for name in names:
    importlib.import_module(name)
print(json.dumps({"modules": names, "loaded": sorted(k for k in sys.modules if k.split(".")[0] in %r)}))
""" % (FORBIDDEN_LOADED,)


def test_importing_every_controller_module_loads_no_web_framework():
    result = subprocess.run(
        [sys.executable, "-c", _PROBE],
        capture_output=True,
        text=True,
        cwd=str(PACKAGE_DIR.parent),
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert "controller.model.params" in report["modules"]
    assert "controller.model.dynamics" in report["modules"]
    assert report["loaded"] == []
