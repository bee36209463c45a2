"""The rig link on loopback: round trip, loss, time to abort, time to vent.

    python benchmarks/bench_link.py [--tries N]

Reports, over real UDP sockets with the emulator in its own process (``airgait emulator``):
the round-trip time (p50, p99) and the control loop's lateness of a 3 s session; the loss the
adapter reports with 5 % injected loss; the time from killing the emulator to the session's
abort (link lost); the time from a stop to the emulator's vent; and the time from killing the host (kill -9) to the emulator's vent, measured
on the emulator's clock from its last valid command (median and max over the tries).
"""

from __future__ import annotations

import argparse
import csv
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from controller.devices import make_device
from controller.devices.device_params import load_device_params
from controller.devices.emulator import Emulator
from controller.model.params import default_params
from controller.runtime.session import SessionConfig, TrajectorySpec, run_session

ROOT = Path(__file__).resolve().parents[1]
CLI = "import sys; from app.cli import main; sys.exit(main(sys.argv[1:]))"


def config(name: str, duration_s: float) -> SessionConfig:
    return SessionConfig(trajectory=TrajectorySpec(kind="sine", frequency_hz=0.2), controller="feedback",
                         lag_compensation=True, duration_s=duration_s, device="hardware", name=name)


def emulator(*extra: str):
    proc = subprocess.Popen([sys.executable, "-c", CLI, "emulator", "--port", "0", "--realtime", *extra], cwd=str(ROOT),
                            stdout=subprocess.PIPE, text=True)
    address = re.search(r"listening on (\S+) ", proc.stdout.readline()).group(1)
    return proc, address


def session(out: Path, name: str, address: str, duration_s: float, **kw):
    device = make_device("hardware", default_params(), 1 / 200, address=address)
    return run_session(config(name, duration_s), out, device=device, **kw), device


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tries", type=int, default=5)
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-link-"))

    proc, address = emulator()
    r, _ = session(out, "clean", address, 3.0)
    proc.terminate()
    link, pacer = r.meta["device"]["link"], r.meta["pacer"]
    print(f"clean link: {r.loop.ended}; round trip p50 {link['rtt_ms']['p50']:.2f} ms, p99 {link['rtt_ms']['p99']:.2f} ms "
          f"({link['rtt_ms']['samples']} samples); loop lateness p50 {pacer['p50_lateness_s'] * 1e3:.2f} ms, "
          f"p99 {pacer['p99_lateness_s'] * 1e3:.2f} ms, max {pacer['max_lateness_s'] * 1e3:.1f} ms")

    proc, address = emulator("--loss", "0.05", "--seed", "1")
    r, _ = session(out, "lossy", address, 3.0)
    proc.terminate()
    link = r.meta["device"]["link"]
    print(f"5 % injected loss: {r.loop.ended}; states lost {100 * link['state_loss']:.1f} %, commands lost "
          f"{100 * link['command_loss']:.1f} %")

    aborts = []
    for k in range(args.tries):
        proc, address = emulator()
        times: list[float] = []
        box = {}
        t = threading.Thread(target=lambda: box.update(r=session(out, f"kill{k}", address, 5.0,
                                                                 observer=lambda s: times.append(s.time_s))))
        t.start()
        while (not times or times[-1] < 1.5) and t.is_alive():
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
        gone = time.monotonic()
        t.join()
        result, device = box["r"]
        assert result.loop.fault == "link_lost", result.loop.reason
        aborts.append(device.fault_time - gone)
        proc.wait()
    print(f"emulator killed -> session aborted (link lost): median {statistics.median(aborts) * 1e3:.0f} ms, "
          f"max {max(aborts) * 1e3:.0f} ms over {len(aborts)} tries (limit 100 ms)")

    stops = []
    for k in range(args.tries):
        record = out / f"stop{k}.csv"
        proc, address = emulator("--record", str(record))
        times = []
        stop = threading.Event()
        t = threading.Thread(target=lambda: session(out, f"stop{k}", address, 5.0, stop=stop,
                                                    observer=lambda s: times.append(s.time_s)))
        t.start()
        while (not times or times[-1] < 1.5) and t.is_alive():
            time.sleep(0.005)
        stop.set()
        asked = time.monotonic()
        t.join()
        time.sleep(0.1)
        proc.terminate()
        proc.wait()
        with record.open() as handle:
            rows = list(csv.DictReader(handle))
        stops.append(min(float(r["monotonic_s"]) for r in rows
                         if float(r["monotonic_s"]) >= asked - 0.005 and r["latched"] == "1") - asked)
    print(f"stop event -> emulator vented: median {statistics.median(stops) * 1e3:.1f} ms, "
          f"max {max(stops) * 1e3:.1f} ms over {len(stops)} tries (limit 50 ms)")

    vents = []
    dp = load_device_params()
    for k in range(args.tries):
        emu = Emulator(default_params(), dp, port=0).start()
        host = subprocess.Popen([sys.executable, "-c", CLI, "simulate", "--device", "hardware", "--device-address",
                                 emu.address, "--controller", "feedback", "--lag-compensation", "--frequency", "0.2",
                                 "--duration", "20", "--out", str(out / f"host{k}")], cwd=str(ROOT),
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while emu.stats.commands_valid < 300:
            time.sleep(0.01)
        host.send_signal(signal.SIGKILL)
        host.wait()
        time.sleep(0.3)
        trips = [t for t, what in emu.events if what == "watchdog" and t > emu.last_valid_s]
        vents.append(trips[0] - emu.last_valid_s)
        emu.stop()
    print(f"host killed -> emulator vented, after its last valid command: median {statistics.median(vents) * 1e3:.1f} ms, "
          f"max {max(vents) * 1e3:.1f} ms over {len(vents)} tries (limit 100 ms)")


if __name__ == "__main__":
    main()
