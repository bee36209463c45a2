"""The live adjustments' check, in a process of its own.

A change is checked before it is applied (controller/control/adjust.py ``check_adjustment``: the
rest of the session simulated on the nominal plant), and the check sits between the request and
the ramp's start (issue 17: within 50 ms). In the server's process it shares the interpreter with
the event loop, the live stream and the 3D view, and took 1.5-2.5 times as long as alone
(benchmarks/bench_adjust.py); and while it ran, every other request waited on it. So it runs in
one spawned process, started with the server (``airgait serve``; else with the first adjustment)
and prepared when a session starts (``prepare``: the session's model, trajectory and controller
built once). Each check sends the session's accepted changes and the new one; the worker rebuilds
the adjusted reference from them (the same floats as the loop's). A worker that fails (killed, broken) is replaced, and the check made in the server's
process meanwhile: no change is ever applied unchecked.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool

_CACHE: dict = {}  # in the worker: the session being checked (key -> what its checks need)


def _start(name: str, parent_pid: int) -> None:
    """The worker's start: its name (ps shows airgait-check), and a watch that ends it once the
    server is gone (killed, even with -9: a pool worker does not notice on its own)."""
    import os

    from controller.runtime.worker import name_process

    name_process(name)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(0.25)
        os._exit(0)

    threading.Thread(target=watch, name="airgait-check-watch", daemon=True).start()


def _built(key: str, setup: dict) -> dict:
    """The session's check material, built once per session (in the worker, or in the server)."""
    got = _CACHE.get(key)
    if got is None:
        got = build_setup(setup)
        _CACHE.clear()  # one session at a time
        _CACHE[key] = got
    return got


def build_setup(setup: dict) -> dict:
    """From the session's request as data (``config``: SessionConfig, ``params``: the session's
    parameters, a patient's narrower range included; ``orthosis``: the orthosis's own when that is
    narrower, else None): the model, the controller factory and the adjustable trajectory as set."""
    from controller.control.adjust import AdjustableTrajectory, guidance_of
    from controller.control.controllers import make_controller
    from controller.model.orthosis import OrthosisModel
    from controller.model.params import params_from_dict
    from controller.runtime.session import SessionConfig

    config = SessionConfig.model_validate(setup["config"])
    params = params_from_dict(setup["params"], "the session's parameters")
    model = OrthosisModel.from_params(params)
    orthosis = (OrthosisModel.from_params(params_from_dict(setup["orthosis"], "the orthosis's parameters"))
                if setup.get("orthosis") else None)
    trajectory = config.trajectory.build()
    rate = config.rate_hz or params.control.rate_hz

    def controller_for(traj):
        return make_controller(config.controller, model, traj, config.base_force_n, config.lag_compensation, rate)

    first = controller_for(trajectory)
    return {"config": config, "model": model, "orthosis": orthosis, "rate_hz": rate, "controller_for": controller_for,
            "base": AdjustableTrajectory(trajectory, first.base_force_n, guidance_of(first) is not None),
            "guidance": guidance_of(first)}


def check_change(key: str, setup: dict, changes: list, new: dict, start_s: float) -> dict:
    """Check ``new`` (Settings as a dict) ramping in from ``start_s`` after ``changes`` (the
    accepted ones: [(start_s, settings dict)]). Returns {"ok": True} or the refusal's parts."""
    from controller.control.adjust import AdjustmentRefused, Settings, check_adjustment

    b = _built(key, setup)
    adjustable = b["base"].copy()
    for start, settings in changes:
        adjustable.schedule(start, Settings(**settings))
    config = b["config"]
    try:
        check_adjustment(adjustable, Settings(**new), start_s, b["model"], config.duration_s, b["rate_hz"],
                         b["controller_for"], config.seed, config.controller, b["orthosis"])
    except AdjustmentRefused as error:
        return {"ok": False, "field": error.field, "message": error.message, "limit": error.limit,
                "joint": error.joint, "beyond": error.beyond}
    return {"ok": True}


def warm(key: str | None = None, setup: dict | None = None) -> None:
    """Import what a check needs (at the worker's start) and build a session's material (at the
    session's start): the first check then does the check's work only."""
    import controller.control.adjust  # noqa: F401
    import controller.control.feasibility  # noqa: F401
    import controller.runtime.session  # noqa: F401

    if key is not None:
        _built(key, setup)


class AdjustChecker:
    """The check process (spawned on the first session), one check at a time."""

    def __init__(self) -> None:
        self._pool: ProcessPoolExecutor | None = None
        self._lock = threading.Lock()

    def start(self) -> None:
        """Spawn the worker and import what it needs now (the server's start-up), not during a session."""
        self._submit(warm)

    def _executor(self) -> ProcessPoolExecutor:
        with self._lock:
            if self._pool is None:
                self._pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                                 initializer=_start, initargs=("airgait-check", os.getpid()))
            return self._pool

    def _broken(self) -> None:
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def _submit(self, fn, *args) -> None:
        try:
            self._executor().submit(fn, *args)
        except RuntimeError:  # a broken or shut pool: the next check replaces it
            self._broken()

    def prepare(self, key: str, setup: dict) -> None:
        """Build a session's material in the worker (in the background, as the session starts)."""
        self._submit(warm, key, setup)

    def check(self, key: str, setup: dict, changes: list, new: dict, start_s: float, timeout_s: float = 10.0) -> dict:
        """The check (check_change), in the worker; in this process when the worker fails."""
        try:
            return self._executor().submit(check_change, key, setup, changes, new, start_s).result(timeout_s)
        except (BrokenProcessPool, FutureTimeout, RuntimeError, OSError, EOFError):
            self._broken()
            return check_change(key, setup, changes, new, start_s)

    def close(self) -> None:
        self._broken()

