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
import re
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
        self.log_csv = (self.root / "LOG" / "log.csv").read_bytes()
        self.meta_json = (self.root / "LOG" / "meta.json").read_bytes()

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

        out = self.root / "OUT"
        if out.is_dir():
            shutil.rmtree(out)
        elif out.exists():  # ``params --out OUT/`` writes a file named OUT
            out.unlink()


_SANDBOX: _Sandbox | None = None


def sandbox() -> _Sandbox:
    global _SANDBOX
    if _SANDBOX is None:
        _SANDBOX = _Sandbox()
    return _SANDBOX


def check(argv: list[str], generated: dict[str, bytes] | None = None) -> None:
    """Run one argument list in the sandbox (with ``generated`` files written under GEN/ first)
    and assert the promise."""
    import shutil

    box = sandbox()
    box.reset_out()
    shutil.rmtree(box.root / "GEN", ignore_errors=True)
    for name, data in (generated or {}).items():
        path = box.root / "GEN" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    before = _tree(box.root)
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
    assert after == before, (argv, sorted(set(after) ^ set(before)),
                             [k for k in after if k in before and after[k] != before[k]])
    shutil.rmtree(box.root / "GEN", ignore_errors=True)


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


# ------------------------------------------------------------------ generated files
TOML_VALUES = ["true", "false", '"1.34"', '""', "nan", "inf", "-inf", "1e308", "-1e308", "-1", "0", "0.0", "1",
               "[]", "[1.0, 2.0]", "[1.0, true]", "{}", "9" * 400, "1979-05-27", "[[1]]", '"\u00e9"', "0.5"]
_KEY_LINE = re.compile(rb"^([A-Za-z_]+) = (.+?)(\s+#.*)?$", re.M)


@st.composite
def parameter_file(draw) -> bytes:
    """The default file with values replaced (any key, any TOML value), or bytes corrupted."""
    text = default_params_text().encode()
    lines = list(_KEY_LINE.finditer(text))
    for _ in range(draw(st.integers(1, 3))):
        m = draw(st.sampled_from(lines))
        value = draw(st.one_of(st.sampled_from(TOML_VALUES),
                               st.floats(allow_nan=False, allow_infinity=False).map(repr),
                               st.integers(-10**30, 10**30).map(str)))
        text = text.replace(m.group(0), m.group(1) + b" = " + value.encode(), 1)
    if draw(st.integers(0, 4)) == 0:  # a few random bytes somewhere
        at = draw(st.integers(0, len(text)))
        text = text[:at] + draw(st.binary(min_size=1, max_size=8)) + text[at:]
    return text


@st.composite
def recording_file(draw) -> bytes:
    header = draw(st.sampled_from(["time_s,hip_flexion_deg,knee_flexion_deg", "time_s,hip_flexion_rad,knee_flexion_rad",
                                   "TIME_S , Hip_Flexion_Deg,knee_flexion_deg,x", "time_s,hip_flexion_deg",
                                   "time_s,time_s,hip_flexion_deg,knee_flexion_deg", ""]))
    n = draw(st.integers(0, 400))
    period = draw(st.sampled_from([1.1, 0.3, 5.0, 1e-3]))
    dt = draw(st.sampled_from([0.01, 0.001, 0.1, 0.0]))
    hip_amp = draw(st.sampled_from([20.0, 0.3, 0.0, 200.0, 1e300]))
    t = np.arange(n) * dt
    rows = [f"{x:.6g},{10 + hip_amp * np.sin(2 * np.pi * x / period):.6g},{30 - 25 * np.cos(2 * np.pi * x / period):.6g}"
            for x in t]
    if rows and draw(st.booleans()):
        i = draw(st.integers(0, len(rows) - 1))
        rows[i] = draw(st.sampled_from(["", "nan,1,2", "1,2", "a,b,c", "1,2,3,4,5", ",,", "\x00"]))
    data = (header + "\n" + "\n".join(rows) + "\n").encode()
    return data if draw(st.integers(0, 5)) else data.decode().encode("utf-16")


@st.composite
def session_log(draw, box) -> dict[str, bytes]:
    lines = box.log_csv.decode().splitlines(keepends=True)
    keep = draw(st.sampled_from([0, 1, 2, 3, 10, len(lines)]))
    lines = lines[:keep] if keep else lines[:1]
    if len(lines) > 3 and draw(st.booleans()):
        i = draw(st.integers(1, len(lines) - 1))
        cells = lines[i].rstrip("\n").split(",")
        j = draw(st.integers(0, len(cells) - 1))
        cells[j] = draw(st.sampled_from(["-3", "nan", "inf", "", "x", "1e300", "0.6", "300"]))
        lines[i] = ",".join(cells) + "\n"
    if len(lines) > 4 and draw(st.booleans()):
        del lines[draw(st.integers(2, len(lines) - 2))]  # a gap
    files = {"S/log.csv": "".join(lines).encode()}
    meta = draw(st.sampled_from(["keep", "none", "binary", "list", "bad_params", "bad_effects", "truncated"]))
    if meta == "keep":
        files["S/meta.json"] = box.meta_json
    elif meta == "binary":
        files["S/meta.json"] = bytes(range(200, 256))
    elif meta == "list":
        files["S/meta.json"] = b"[1, 2, 3]"
    elif meta == "truncated":
        files["S/meta.json"] = box.meta_json[: len(box.meta_json) // 2]
    elif meta in ("bad_params", "bad_effects"):
        doc = json.loads(box.meta_json)
        if meta == "bad_params":
            doc["model"]["parameters"]["links"]["thigh_mass_kg"] = draw(st.sampled_from([True, "1", -1, None, 1e308]))
        else:
            doc["effects"] = draw(st.sampled_from([["hysteresis=5", "hysteresis=6"], "x", [1], ["nope=1"]]))
        files["S/meta.json"] = json.dumps(doc).encode()
    return files


@settings(max_examples=int(os.environ.get("AIRGAIT_FUZZ", 40)), deadline=None,
          derandomize=os.environ.get("AIRGAIT_FUZZ") is None, suppress_health_check=[HealthCheck.too_slow])
@given(parameter_file(), st.sampled_from([["params", "--check", "GEN/p.toml"],
                                          ["model", "--q", "1.5", "0.3", "--json", "--params", "GEN/p.toml"],
                                          ["simulate", "--duration", "0.05", "--out", "OUT", "--params", "GEN/p.toml"]]))
def test_generated_parameter_files_hold_the_promise(text, argv):
    check(argv, {"p.toml": text})


@settings(max_examples=int(os.environ.get("AIRGAIT_FUZZ", 30)), deadline=None,
          derandomize=os.environ.get("AIRGAIT_FUZZ") is None, suppress_health_check=[HealthCheck.too_slow])
@given(recording_file())
def test_generated_recordings_hold_the_promise(data):
    check(["simulate", "--trajectory", "recorded", "--file", "GEN/walk.csv", "--duration", "0.05", "--out", "OUT"],
          {"walk.csv": data})


@settings(max_examples=int(os.environ.get("AIRGAIT_FUZZ", 40)), deadline=None,
          derandomize=os.environ.get("AIRGAIT_FUZZ") is None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_generated_session_logs_hold_the_promise(data):
    files = data.draw(session_log(sandbox()))
    extra = data.draw(st.sampled_from([[], ["--effects", "hysteresis=5"], ["--params", "good.toml"],
                                       ["--params", "heavy.toml", "--use-params"]]))
    check(["replay", "GEN/S", *extra], files)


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
