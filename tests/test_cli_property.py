"""Issue 7, "what must hold": the command line driven with generated arguments and files.

For any argument list (valid, edge, malformed) over files that are valid, edited, malformed or
binary: no traceback, exit status 0, 1 or 2, exactly one line on stderr on status 2, valid
(strict) JSON on stdout whenever --json was given and the command succeeded, and nothing
written outside --out. In-process (``app.cli.main``) for speed, plus a few real processes.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.cli import main
from controller.model.params import default_params_text

ROOT = Path(__file__).resolve().parents[1]

_walk_t = np.arange(0, 3.3, 0.01)
WALK_CSV = "time_s,hip_flexion_deg,knee_flexion_deg\n" + "".join(
    f"{t:.2f},{10 + 20 * np.sin(2 * np.pi * t / 1.1):.3f},{30 - 25 * np.cos(2 * np.pi * t / 1.1):.3f}\n"
    for t in _walk_t)


def _files() -> dict[str, bytes]:
    default = default_params_text()
    return {
        "good.toml": default.encode(),
        "heavy.toml": default.replace("shank_mass_kg = 0.97", "shank_mass_kg = 2").encode(),
        "bool.toml": default.replace("thigh_mass_kg = 1.34", "thigh_mass_kg = true").encode(),
        "string.toml": default.replace("thigh_mass_kg = 1.34", 'thigh_mass_kg = "1.34"').encode(),
        "huge.toml": default.replace("gravity_mps2 = 9.81", "gravity_mps2 = 1e308").encode(),
        "bigint.toml": default.replace("thigh_mass_kg = 1.34", "thigh_mass_kg = " + "9" * 400).encode(),
        "zero.toml": default.replace("point_m = [0.30, 0.06]", "point_m = [0.0, 0.0]").encode(),
        "latin1.toml": default.replace("reference orthosis", "orth\u00e8se").encode("latin-1"),
        "broken.toml": b"[links\nthigh_mass_kg = = 1\n",
        "empty.toml": b"",
        "binary.bin": bytes(range(256)) * 8,
        "walk.csv": WALK_CSV.encode(),
        "radians.csv": WALK_CSV.replace("_deg", "_rad").encode(),
        "walk_latin1.csv": WALK_CSV.replace("time_s", "time_s,caf\u00e9", 1).encode("latin-1"),
        "short.csv": WALK_CSV[:200].encode(),
        "garbage.csv": b"a,b\n1,2\n\x00\x01\x02",
    }


FILE_NAMES = sorted(_files())
NUMBERS = ["0", "-0", "1", "0.5", "1.57", "-1", "2", "30", "1e-300", "1e300", "-1e200", "nan", "inf", "-inf",
           "abc", "", "9" * 300, "0x10", "1_000", "3.2e1"]


def number():
    return st.one_of(st.sampled_from(NUMBERS), st.floats(allow_nan=True, allow_infinity=True, width=32).map(repr))


def a_file():
    return st.sampled_from(FILE_NAMES + ["missing.toml", "", "sub", "sub/../good.toml", "x" * 300])


@st.composite
def model_argv(draw):
    argv = ["model", "--q", draw(number()), draw(number())]
    if draw(st.booleans()):
        argv += ["--qd", draw(number()), draw(number())]
    if draw(st.booleans()):
        argv += ["--qdd", draw(number()), draw(number())]
    if draw(st.booleans()):
        argv += ["--force", draw(number())]
    for flag in ("--clinical", "--json"):
        if draw(st.booleans()):
            argv.append(flag)
    if draw(st.integers(0, 3)) == 0:
        argv += ["--params", draw(a_file())]
    return argv


@st.composite
def params_argv(draw):
    mode = draw(st.sampled_from(["print", "check", "out", "out_force", "both"]))
    argv = ["params"]
    if mode == "check":
        argv += ["--check", draw(a_file())]
    elif mode.startswith("out"):
        argv += ["--out", "OUT/" + draw(st.sampled_from(["p.toml", "", "new/p.toml", "x" * 300]))]
        if mode == "out_force":
            argv.append("--force")
    elif mode == "both":
        argv += ["--out", "OUT/p.toml", "--check", "good.toml"]
    return argv


@st.composite
def simulate_argv(draw):
    kind = draw(st.sampled_from(["sine", "square", "recorded", "walk"]))
    argv = ["simulate", "--trajectory", kind, "--out", "OUT",
            "--duration", draw(st.sampled_from(["0.05", "0.2", "0.3", "0", "-1", "1e300", "nan", "0.01"]))]
    optional = {
        "--frequency": number(), "--period": st.sampled_from(["1", "2", "0", "1e9", "x"]),
        "--file": a_file(), "--hip-amplitude": number(), "--knee-mean": number(),
        "--transition": st.sampled_from(["0.001", "0.5", "10", "-1"]),
        "--controller": st.sampled_from(["paper", "allocation", "feedback", "pid"]),
        "--base-force": number(), "--rate": st.sampled_from(["100", "200", "1000", "1e9", "5"]),
        "--seed": st.sampled_from(["0", "4", "-1", "2.5", "9" * 50]),
        "--effects": st.sampled_from(["extra_mass:shank=0.5", "hysteresis=5", "extra_mass:hip=1", "bogus",
                                      "hysteresis=1e300", "supply_limit=0.3,supply_limit=0.2"]),
        "--name": st.sampled_from(["a", "b", "", ".hidden", "x" * 300, "../up", "a/b", "sp ace"]),
        "--params": a_file(),
    }
    for flag in draw(st.lists(st.sampled_from(sorted(optional)), max_size=4)):
        argv += [flag, draw(optional[flag])]
    for flag in ("--lag-compensation", "--scale-to-fit", "--json"):
        if draw(st.integers(0, 4)) == 0:
            argv.append(flag)
    return argv


@st.composite
def replay_argv(draw):
    target = draw(st.sampled_from(["LOG", "LOG/log.csv", "LOG/meta.json", "missing", "good.toml", "binary.bin"]))
    argv = ["replay", target]
    if draw(st.booleans()):
        argv += ["--effects", draw(st.sampled_from(["hysteresis=5", "extra_mass:shank=1", "x=1"]))]
    if draw(st.booleans()):
        argv += ["--params", draw(a_file())]
    if draw(st.booleans()):
        argv.append("--use-params")
    return argv


@st.composite
def other_argv(draw):
    # validate only with an argument that must be refused before any session runs.
    return draw(st.sampled_from([
        ["validate", "--workers", "0"], ["validate", "--seed", "-1"], ["validate", "--out", "good.toml"],
        ["validate", "--params", "binary.bin", "--out", "OUT"], [], ["nonsense"], ["--version"], ["model"],
        ["params", "--bogus"], ["simulate"], ["replay"],
    ]))


def _tree(root: Path) -> dict[str, bytes | None]:
    out = {}
    for path in root.rglob("*"):
        out[str(path.relative_to(root))] = path.read_bytes() if path.is_file() else None
    return out


class _Sandbox:
    """A folder with the input files and one session log (made once), in which each example
    runs as the current directory."""

    def __init__(self) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="airgait-prop-")
        self.root = Path(self._tmp.name)
        (self.root / "sub").mkdir()
        for name, data in _files().items():
            (self.root / name).write_bytes(data)
        with self.cwd():
            with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                code = main(["simulate", "--duration", "0.5", "--frequency", "0.5", "--out", ".", "--name", "LOG",
                             "--effects", "extra_mass:shank=0.2"])
        assert code == 0
        self.before = _tree(self.root)

    @contextlib.contextmanager
    def cwd(self):
        old = os.getcwd()
        os.chdir(self.root)
        try:
            yield
        finally:
            os.chdir(old)

    def reset_out(self) -> None:
        import shutil

        shutil.rmtree(self.root / "OUT", ignore_errors=True)


_SANDBOX: _Sandbox | None = None


def sandbox() -> _Sandbox:
    global _SANDBOX
    if _SANDBOX is None:
        _SANDBOX = _Sandbox()
    return _SANDBOX


def check(argv: list[str]) -> None:
    box = sandbox()
    box.reset_out()
    out, err = io.StringIO(), io.StringIO()
    with box.cwd(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)  # a bug raises here: the example fails with its traceback
    stdout, stderr = out.getvalue(), err.getvalue()
    assert code in (0, 1, 2), (argv, code, stderr)
    assert "Traceback" not in stderr, (argv, stderr)
    if code == 2:
        assert len(stderr.strip().splitlines()) == 1, (argv, stderr)
    if code == 1:
        assert stderr.strip(), (argv, "an exit status of 1 says how the run ended")
    if "--json" in argv and code == 0:
        json.loads(stdout, parse_constant=lambda c: (_ for _ in ()).throw(AssertionError(f"{c} in JSON")))
    # Nothing written outside --out (the OUT folder): every other file is as it was.
    after = {k: v for k, v in _tree(box.root).items() if not (k == "OUT" or k.startswith("OUT/"))}
    assert after == box.before, (argv, sorted(set(after) ^ set(box.before)))


PROPERTY = settings(max_examples=int(os.environ.get("AIRGAIT_FUZZ", 60)), deadline=None, derandomize=os.environ.get("AIRGAIT_FUZZ") is None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@PROPERTY
@given(st.one_of(model_argv(), params_argv(), replay_argv(), other_argv()))
def test_quick_commands_hold_the_promise(argv):
    check(argv)


@settings(max_examples=int(os.environ.get("AIRGAIT_FUZZ", 40)), deadline=None, derandomize=os.environ.get("AIRGAIT_FUZZ") is None, suppress_health_check=[HealthCheck.too_slow])
@given(simulate_argv())
def test_simulate_holds_the_promise(argv):
    if argv[2] == "walk":  # the recorded kind with a user's file
        argv = argv[:2] + ["recorded", "--file", "walk.csv"] + argv[3:]
    check(argv)


@settings(max_examples=30, deadline=None, derandomize=os.environ.get("AIRGAIT_FUZZ") is None)
@given(st.lists(st.text(alphabet=st.characters(blacklist_categories=("Cs",)), max_size=12), max_size=6))
def test_arbitrary_words_hold_the_promise(words):
    check(words)


def test_real_processes_hold_the_promise(tmp_path):
    """The same promise from a real process: exit status, stderr, and a broken pipe."""
    box = sandbox()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cases = [
        (["params", "--check", "binary.bin"], 2),
        (["model", "--q", "1.5", "0.2", "--qd", "1e200", "0", "--json"], 2),
        (["model", "--q", "1.5", "0.2", "--json"], 0),
        (["simulate", "--out", "good.toml"], 2),
    ]
    for argv, expected in cases:
        done = subprocess.run([sys.executable, "-m", "app.cli", *argv], cwd=box.root, env=env,
                              capture_output=True, text=True, timeout=120)
        assert done.returncode == expected, (argv, done.stderr)
        assert "Traceback" not in done.stderr
        if expected == 2:
            assert len(done.stderr.strip().splitlines()) == 1
        if "--json" in argv and expected == 0:
            json.loads(done.stdout)
    piped = subprocess.run(f"{sys.executable} -m app.cli params | head -n 1", shell=True, cwd=box.root, env=env,
                           capture_output=True, text=True, timeout=120)
    assert piped.stdout.startswith("#") and piped.stderr == ""
