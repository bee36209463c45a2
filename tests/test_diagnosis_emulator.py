"""End to end on a real link (issues 9 and 11): the device emulator plays a rig with a hidden
effect, a session runs on it through the hardware adapter over UDP on loopback, `airgait diagnose`
of its log names the effect, and a second session on the same emulator with the extended
parameters (the `--write-params` file) tracks better.

The log is measured data our simulator's numerics did not make: commands reach the emulator's
1 ms cycle with the link's and the scheduler's jitter, its angles come through the potentiometer
ADC's quantization and the state datagrams' age. The thresholds are issue 9's (the cause first, at
the right place, within 25 %, held-out RMSE cut by >= 50 %; tracking at least halved, as on the
simulator in tests/test_diagnosis.py), none from a run.
"""

from __future__ import annotations

import json
import time

import numpy as np

from app.cli import main
from controller.model.params import default_params
from controller.runtime.files import load_params
from controller.runtime.logs import read_log
from controller.runtime.session import run_session
from tests.test_hardware import _adapter, _config, emulator_process

SWING_S = 15.0  # a vented leg swings this long before it hangs at rest
HIDDEN = ("extra_mass", "shank", 0.5)  # half a kilogram more on the shank than the model has


def _session(name, tmp_path, address, config, params=None):
    """One session on the emulator. On this shared 2-core computer the host process can be kept
    off the processor for longer than the protocol's timeouts (the device's 100 ms watchdog, the
    host's 50 ms link timeout), and the session then ends aborted, as it must (tests/test_hardware.py
    holds those rules); that says nothing of the diagnosis, so such a session is run once more,
    once the vented leg has stopped swinging."""
    for attempt in range(2):
        if attempt:
            time.sleep(SWING_S)
        result = run_session(_config(f"{name}{attempt or ''}", **config), tmp_path, params=params,
                             device=_adapter(address))
        if result.loop.ended == "completed" or result.loop.fault not in ("link_lost", "device_reported"):
            break
    assert result.loop.ended == "completed", (result.loop.reason, result.meta.get("pacer"))
    return result


def _tracking_rmse(result) -> float:
    return max(result.metrics.rmse_hip_rad, result.metrics.rmse_knee_rad)


def test_a_session_on_the_emulator_with_a_hidden_effect_is_diagnosed_and_the_extended_model_tracks_better(tmp_path):
    cause, where, value = HIDDEN
    # retreat: the leg is put down at rest before the vent, so that the second session does not
    # start from a leg still swinging after the first one (SWING_S)
    config = dict(duration_s=14.0, frequency_hz=0.2, retreat=True)
    with emulator_process("--effects", f"{cause}:{where}={value}", "--seed", "5") as (proc, address):
        first = _session("first", tmp_path, address, config)

        out = tmp_path / "diag.json"
        ext_file = tmp_path / "extended.toml"
        assert main(["diagnose", str(first.folder), "--json", str(out), "--write-params", str(ext_file),
                     "--quiet"]) == 0
        diag = json.loads(out.read_text(encoding="utf-8"))
        assert diag["verdict"] in ("explained", "partly_explained"), diag["summary"]
        top = diag["findings"][0]
        assert (top["cause"], top["where"]) == (cause, where), diag["summary"]
        estimate = float(next(iter(top["estimate"].values())))
        assert abs(estimate - value) <= 0.25 * value, (estimate, diag["summary"])
        nominal = np.hypot(*diag["rmse_nominal_rad"].values())
        extended = np.hypot(*diag["rmse_extended_rad"].values())
        assert extended <= 0.5 * nominal, diag["summary"]
        # the measured log is the emulator's: real-time, through the adapter (not our simulator)
        meta = json.loads((first.folder / "meta.json").read_text(encoding="utf-8"))
        assert meta["device"]["kind"] == "hardware" and meta["device"]["link"]["rtt_ms"]["samples"] > 100
        assert len(read_log(first.folder)) == first.loop.periods

        extended_params = load_params(ext_file)
        assert extended_params.effects != default_params().effects  # the finding is in the file
        second = _session("second", tmp_path, address, config, params=extended_params)
    before, after = _tracking_rmse(first), _tracking_rmse(second)
    assert after < 0.5 * before, (before, after)
