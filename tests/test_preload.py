"""The pre-load: from vented regulators (a rig), the muscles' forces ramp up before anything moves.

Without it the paper's controller, started on vented regulators, swings the knee past its 0 rad
limit by more than the safety layer's 30 mrad tolerance and the session aborts (the hardware
issue's finding); with it every controller starts cleanly, on the simulator and on the emulator.
"""

from __future__ import annotations

import pytest

from controller.control.trajectories import RefSample
from controller.devices import make_device
from controller.interface.device import Measurement
from controller.model.facts import CONTROLLER_NAMES, HANGING_POSTURE_RAD
from controller.model.params import default_params
from controller.runtime.logs import read_log
from controller.runtime.loop import Preload
from controller.runtime.session import SessionConfig, TrajectorySpec, prepare, run_session, session_device

SINE = TrajectorySpec(kind="sine", frequency_hz=0.2)


def test_the_ramp_scales_every_force_and_so_every_torque():
    params = default_params()
    prep = prepare(SessionConfig(trajectory=SINE, duration_s=1.0), params)
    hip, knee = HANGING_POSTURE_RAD
    held = prep.controller.settled_pressure_mpa(RefSample(hip, knee, 0.0, 0.0, 0.0, 0.0), Measurement(0.0, hip, knee))
    pre = Preload.from_params(1.0, params)
    y = pre.geometry.at(hip, knee)
    full = [pre.pam.force_n(p, c) for p, c in zip(held, y.contraction)]
    assert Preload.ramp(0.0) == 0.0 and Preload.ramp(1.0) == 1.0 and abs(Preload.ramp(0.5) - 0.5) < 1e-12
    assert pre.scaled(0.0, hip, knee, held) == pytest.approx((0.0,) * 6, abs=params.pneumatics.pressure_max_mpa)
    assert pre.scaled(1.0, hip, knee, held) == tuple(held)
    for t in (0.2, 0.4, 0.6, 0.8):
        g = Preload.ramp(t)
        scaled = pre.scaled(t, hip, knee, held)
        for p, c, f in zip(scaled, y.contraction, full):
            least = pre.pam.force_bounds_n(c)[0]
            if g * f >= least:  # reachable: the force is the ramp's share of the commanded one
                assert pre.pam.force_n(p, c) == pytest.approx(g * f, rel=1e-6, abs=1e-6)
        torque = [sum(r * pre.pam.force_n(p, c) for r, p, c in zip(arms, scaled, y.contraction))
                  for arms in (y.moment_arm_hip_m, y.moment_arm_knee_m)]
        torque_full = [sum(r * f for r, f in zip(arms, full)) for arms in (y.moment_arm_hip_m, y.moment_arm_knee_m)]
        if all(g * f >= pre.pam.force_bounds_n(c)[0] for f, c in zip(full, y.contraction)):
            assert torque == pytest.approx([g * v for v in torque_full], abs=1e-6)


def _vented_session(tmp_path, controller: str, preload_s: float | None = None):
    kw = {} if preload_s is None else {"preload_s": preload_s}
    config = SessionConfig(trajectory=SINE, duration_s=2.0, controller=controller, name=f"{controller}-{preload_s}",
                           **kw)
    device = session_device(config, realtime=False, start="vented")
    assert device.starts_vented
    return run_session(config, tmp_path, device=device)


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_from_vented_regulators_every_controller_starts_cleanly(tmp_path, controller):
    params = default_params()
    result = _vented_session(tmp_path, controller)
    assert result.loop.ended == "completed", result.loop.reason
    assert result.meta["plan"]["preload_s"] == pytest.approx(1.0)
    log = read_log(result.folder / "log.csv")
    pre = log.time_s < 1.0
    # Held at rest while the forces rise: the reference stays where the leg was.
    assert float(log["hip_ref_rad"][pre].max() - log["hip_ref_rad"][pre].min()) < 1e-12
    lo, hi = params.joints.knee_rom_rad
    tol = params.safety.rom_tolerance_rad
    assert log["knee_rad"].min() > lo - tol and log["knee_rad"].max() < hi + tol
    # The commands start vented; while the forces rise the leg stays where it hung (within the
    # safety layer's tolerance: the swing that aborted sessions without the ramp is gone).
    assert float(log.commands_mpa[0].max()) < 1e-9
    assert float(abs(log["knee_rad"][pre] - log["knee_rad"][0]).max()) < tol
    assert float(abs(log["hip_rad"][pre] - log["hip_rad"][0]).max()) < tol


def test_without_the_preload_the_paper_controller_swings_past_the_limit(tmp_path):
    # What the pre-load is for: the same start with no ramp aborts on the range of motion.
    result = _vented_session(tmp_path, "paper", preload_s=0.0)
    assert result.loop.ended == "aborted" and "range of motion" in result.loop.reason


def test_a_settled_start_has_no_preload(tmp_path):
    config = SessionConfig(trajectory=SINE, duration_s=0.5)
    result = run_session(config, tmp_path, device=session_device(config, realtime=False, start="rest"))
    assert result.meta["plan"]["preload_s"] == 0.0


def test_the_paper_controller_on_the_emulated_rig_completes(tmp_path):
    from serverproc import EmulatorProcess  # the emulator in its own process, as the rig is

    params = default_params()
    with EmulatorProcess() as emu:
        config = SessionConfig(trajectory=SINE, duration_s=1.0, controller="paper", device="hardware", name="rig")
        device = make_device("hardware", params, 1.0 / 200.0, address=emu.address)
        result = run_session(config, tmp_path, device=device)
    assert result.loop.ended == "completed", result.loop.reason
    assert result.meta["plan"]["preload_s"] == pytest.approx(1.0)
