"""Live adjustment in the runtime: a session whose settings change while it runs (batch simulator,
the loop's own path), its log (smooth reference: bounded jerk from log.csv, no pressure step, the
phase kept), its meta.json, the replay of its log; the shared-memory hand-over to the loop
(controller/runtime/adjust.py: scheduled, late, not in the run phase)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.analysis.replay import replay_log, replay_setup
from controller.control.adjust import RAMP_S, AdjustableTrajectory, Settings
from controller.control.trajectories import SineTrajectory
from controller.runtime.adjust import BUFFER_BYTES, AdjustChannel, LoopAdjuster, ScriptedAdjuster
from controller.runtime.logs import read_log
from controller.runtime.phases import Quintic, SessionReference
from controller.runtime.session import SessionConfig, TrajectorySpec, run_session
from controller.sim.effects import parse_effects

F0 = 0.5  # Hz: the session's sine, the paper's amplitudes (hip 1.57 +- 0.4, knee 0.4 +- 0.4 rad)
AMP, HIP_MEAN, KNEE_MEAN = 0.4, 1.57, 0.4
FIRST_S, SECOND_S = 2.0, 4.5  # session times of the two changes (no approach: the run's clock too)
SET = Settings(1.0, 1.0, 1 / F0, 60.0, None)
FIRST = SET.replace(hip_amplitude_fraction=0.6)
SECOND = FIRST.replace(knee_amplitude_fraction=0.75, period_s=2.6, base_force_n=90.0)


@pytest.fixture(scope="module")
def adjusted(tmp_path_factory):
    """A 9 s paper-controller session on the simulator, changed twice while it runs."""
    out = tmp_path_factory.mktemp("adjusted")
    config = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=F0), duration_s=9.0, name="adj")
    script = ScriptedAdjuster([(FIRST_S, FIRST), (SECOND_S, SECOND)])
    result = run_session(config, out, adjust=script)
    log = read_log(result.folder)
    return result, log, script


def _rows(log, t0, t1):
    t = log.time_s
    return (t >= t0 - 1e-9) & (t <= t1 + 1e-9)


def test_the_changes_are_taken_when_asked_and_recorded_in_meta(adjusted):
    result, _, script = adjusted
    assert result.loop.ended == "completed"
    assert script.taken == [(pytest.approx(FIRST_S), "scheduled"), (pytest.approx(SECOND_S), "scheduled")]
    adj = result.meta["adjustments"]
    assert adj["count"] == 2 and adj["final"] == SECOND.as_dict() and adj["initial"] == SET.as_dict()
    assert [c["time_s"] for c in adj["changes"]] == pytest.approx([FIRST_S, SECOND_S])
    assert adj["changes"][1]["fields"] == ["knee_amplitude_fraction", "period_s", "base_force_n"]
    assert adj["changes"][1]["old"]["base_force_n"] == 60.0 and adj["changes"][1]["new"]["base_force_n"] == 90.0


def _phase_after_second(t):
    """The sine's phase [cycles] after both ramps, computed here from the speeds alone: f0 until
    the change, the mean of f0 and f1 over the minimum-jerk ramp, f1 after."""
    f1 = 1 / SECOND.period_s
    return F0 * SECOND_S + RAMP_S * (F0 + f1) / 2 + f1 * (t - SECOND_S - RAMP_S)


def test_the_logged_reference_is_the_trajectory_then_the_new_settings_with_the_phase_kept(adjusted):
    _, log, _ = adjusted
    t, hip, knee = log.time_s, log["hip_ref_rad"], log["knee_ref_rad"]
    before = _rows(log, 0.0, FIRST_S)
    assert np.max(np.abs(hip[before] - (HIP_MEAN + AMP * np.sin(2 * np.pi * F0 * t[before])))) < 1e-8
    between = _rows(log, FIRST_S + RAMP_S, SECOND_S)
    assert np.max(np.abs(hip[between] - (HIP_MEAN + 0.6 * AMP * np.sin(2 * np.pi * F0 * t[between])))) < 1e-8
    after = _rows(log, SECOND_S + RAMP_S, 9.0)
    phase = _phase_after_second(t[after])
    assert np.max(np.abs(hip[after] - (HIP_MEAN + 0.6 * AMP * np.sin(2 * np.pi * phase)))) < 1e-8
    assert np.max(np.abs(knee[after] - (KNEE_MEAN + 0.75 * AMP * np.sin(2 * np.pi * phase)))) < 1e-8


def _jerk_bounds():
    """The jerk bound of docs/runtime.md for these two changes, computed here (B_n = A w^n of the
    sine, B_0 = A; each ramp's n-th derivative peak |d| c_n / D^n, c = 15/8, 10/sqrt 3, 60)."""
    w = 2 * np.pi * F0
    b0, b1, b2, b3 = AMP, AMP * w, AMP * w ** 2, AMP * w ** 3
    c1, c2, c3 = 15 / 8 / RAMP_S, 10 / math.sqrt(3) / RAMP_S ** 2, 60 / RAMP_S ** 3
    ds = SET.period_s / SECOND.period_s - 1.0  # the speed's step
    s0, s1, s2 = 1.0, abs(ds) * c1, abs(ds) * c2
    out = []
    for d in (0.4, 0.25):  # the hip's amplitude step (first change), the knee's (second)
        a0, a1, a2, a3 = 1.0, d * c1, d * c2, d * c3
        out.append(a3 * b0 + 3 * a2 * b1 * s0 + 3 * a1 * (b2 * s0 ** 2 + b1 * s1)
                   + a0 * (b3 * s0 ** 3 + 3 * b2 * s0 * s1 + b1 * s2))
    return out


def test_the_ramp_is_smooth_in_the_log_bounded_jerk_and_no_pressure_step(adjusted):
    _, log, _ = adjusted
    h = float(np.median(np.diff(log.time_s)))
    hip_bound, knee_bound = _jerk_bounds()
    # Third differences of the logged reference (its 9 significant digits add < 0.1 rad/s^3).
    for column, bound in (("hip_ref_rad", hip_bound), ("knee_ref_rad", knee_bound)):
        jerk = np.abs(np.diff(log[column], 3)) / h ** 3
        assert np.max(jerk) <= bound + 0.1, column
    # A step (no ramp) of the hip's amplitude would be 0.16 rad in one period, 1.3e6 rad/s^3.
    # Pressures: the largest change per period while a ramp runs is within twice the largest of
    # the plain motion in the cycle before the first change and after the last ramp (the ramp's
    # own motion adds to the speed by at most A1 B0 / (A0 B1) = 24 % here); a step of the base
    # force by 30 N would change the co-contraction pressures by ~0.03 MPa in one period.
    dp = np.max(np.abs(np.diff(log.commands_mpa, axis=0)), axis=1)
    t = log.time_s[1:]
    ramps = _rows(log, FIRST_S, FIRST_S + RAMP_S)[1:] | _rows(log, SECOND_S, SECOND_S + RAMP_S)[1:]
    plain = (t > FIRST_S - 2.0) & (t < FIRST_S) | (t > SECOND_S + RAMP_S + 0.5) & (t < SECOND_S + RAMP_S + 3.1)
    assert np.max(dp[ramps]) <= 2.0 * np.max(dp[plain])


def test_the_replay_of_an_adjusted_session_reproduces_it(adjusted):
    """Replay uses what was commanded (log.csv's pressures): an adjusted session replays open loop
    on the nominal plant to about the sensor noise (2 mrad), as a plain one does (tests/test_cli.py)."""
    _, log, _ = adjusted
    setup = replay_setup(log)
    rmse = replay_log(log, setup.params, [setup.effects]).rmse_rad[0]
    assert rmse[0] < 0.006 and rmse[1] < 0.006
    moved = replay_log(log, setup.params, [[*setup.effects, *parse_effects(["extra_mass:shank=1"])]]).rmse_rad[0]
    assert moved[1] > 0.02  # the comparison can tell a rig that differs


@pytest.mark.parametrize("effects", [[], ["extra_mass:shank=0.5"]], ids=["nominal rig", "a heavier shank"])
def test_the_diagnosis_of_an_adjusted_log_is_as_exact(tmp_path, params, effects):
    """The diagnosis replays the logged commands against the logged reference: an adjusted session
    on the nominal rig shows no discrepancy, one on a rig with an unmodelled shank mass names it."""
    from controller.analysis.diagnosis import check_session_log, diagnose

    config = SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=F0), duration_s=14.0, name="d",
                           effects=effects, seed=5)
    script = ScriptedAdjuster([(3.0, FIRST), (7.0, SECOND)])
    result = run_session(config, tmp_path, adjust=script)
    assert result.meta["adjustments"]["count"] == 2
    diag = diagnose(check_session_log(read_log(result.folder)), params)
    if not effects:
        assert diag.verdict == "no_discrepancy", diag.sentence
    else:
        assert diag.findings and diag.findings[0].cause == "extra_mass" and diag.findings[0].where == "shank", \
            diag.sentence


# ------------------------------------------------------------------ the hand-over to the loop
class _Loop:
    """The loop's side of an AdjustChannel on a session reference (approach 1 s)."""

    def __init__(self, session_no=3):
        self.channel = AdjustChannel(bytearray(BUFFER_BYTES))
        self.adjustable = AdjustableTrajectory(SineTrajectory(0.5), 60.0)
        approach = type("Approach", (), {"duration_s": 1.0, "sample": lambda self, t: SineTrajectory(0.5).sample(0)})()
        self.reference = SessionReference(self.adjustable, approach)
        self.adjuster = LoopAdjuster(self.channel, session_no)
        self.adjuster.bind(self.adjustable, self.reference, 10.0)


def test_the_loop_schedules_a_request_and_says_when_it_reached_the_ramp():
    loop = _Loop()
    loop.channel.send(3, 7, 2.5, FIRST)  # ramp at trajectory time 2.5 s = session time 3.5 s
    assert loop.channel.answer(7) is None
    loop.adjuster(3.0)
    answer = loop.channel.answer(7)
    assert answer["status"] == "scheduled" and answer["session_start_s"] == pytest.approx(3.5)
    assert answer["reached_monotonic_s"] is None and loop.adjustable.changes[0].start_s == 2.5
    loop.adjuster(3.495)
    assert loop.channel.answer(7)["reached_monotonic_s"] is None
    loop.adjuster(3.5)
    assert loop.channel.answer(7)["reached_monotonic_s"] > answer["taken_monotonic_s"]
    loop.adjuster(3.505)  # the same request is not taken twice
    assert len(loop.adjustable.changes) == 1


@pytest.mark.parametrize("session_no, start_s, t, status", [
    (3, 1.0, 2.5, "late"),           # its ramp would begin before the period the loop is in
    (4, 2.5, 2.0, "not_running"),    # another session's request
    (3, -0.5, 0.2, "not_running"),   # in the approach
    (3, 10.0, 5.0, "not_running"),   # after the run's end
])
def test_a_request_the_loop_cannot_take_changes_nothing(session_no, start_s, t, status):
    loop = _Loop()
    before = loop.adjustable.sample(4.0)
    loop.channel.send(session_no, 1, start_s, FIRST)
    loop.adjuster(t)
    assert loop.channel.answer(1)["status"] == status
    assert loop.adjustable.changes == [] and loop.adjustable.sample(4.0) == before


def test_the_loop_takes_nothing_during_the_retreat():
    loop = _Loop()
    loop.reference.begin_retreat(4.0, 0.005)
    loop.channel.send(3, 2, 3.5, FIRST)
    loop.adjuster(4.2)
    assert loop.channel.answer(2)["status"] == "not_running" and loop.adjustable.changes == []


def test_a_request_from_before_the_session_is_not_taken():
    channel = AdjustChannel(bytearray(BUFFER_BYTES))
    channel.send(3, 1, 2.5, FIRST)
    loop = _Loop()
    loop.channel = channel
    loop.adjuster = LoopAdjuster(channel, 3)
    loop.adjuster.bind(loop.adjustable, loop.reference, 10.0)
    loop.adjuster(3.0)
    assert loop.adjustable.changes == [] and channel.answer(1) is None


def test_a_ramp_is_the_minimum_jerk_path_the_approach_plans():
    """A channel's ramp is the minimum-jerk path from rest to rest (zero rate and acceleration at
    both ends): the approach's own quintic between the same values agrees to rounding."""
    q = Quintic.between(1.0, 0.0, 0.0, 0.6, 0.0, 0.0, RAMP_S)
    a = AdjustableTrajectory(SineTrajectory(0.5), 60.0)
    a.schedule(0.0, SET.replace(hip_amplitude_fraction=0.6))
    for x in np.linspace(0.0, RAMP_S, 9).tolist():
        assert a._channels(x)[0][0] == pytest.approx(q.at(x)[0], abs=1e-12)


def test_a_withdrawn_request_the_loop_had_not_read_is_never_taken():
    loop = _Loop()
    loop.channel.send(3, 1, 2.5, FIRST)
    # The server gave up waiting (the loop did not run meanwhile): nothing was taken.
    assert loop.channel.withdraw(3, 1, 2, timeout_s=0.0) is None
    loop.adjuster(3.0)
    assert loop.channel.answer(2)["status"] == "not_running" and loop.adjustable.changes == []
    assert loop.channel.withdraw(3, 1, 3, timeout_s=0.0) is None


def test_a_withdrawal_tells_the_server_what_the_loop_took_before_it():
    loop = _Loop()
    loop.channel.send(3, 4, 2.5, FIRST)
    loop.adjuster(3.0)  # the loop took it, but the server had stopped waiting
    taken = loop.channel.withdraw(3, 4, 5, timeout_s=0.0)
    assert taken["status"] == "scheduled" and taken["session_start_s"] == pytest.approx(3.5)
    loop.adjuster(3.005)  # the withdrawal: not_running, and it says request 4 was scheduled
    after = loop.channel.answer(5)
    assert after["status"] == "not_running" and after["last_scheduled_id"] == 4
    assert len(loop.adjustable.changes) == 1
