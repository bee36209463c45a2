"""The rig link on loopback: round trip, loss, time to abort, time to vent.

    python benchmarks/bench_link.py [--tries N] [--server-stops N] [--pollers N] [--only-server]

Reports, over real UDP sockets with the emulator in its own process (``airgait emulator``):
the round-trip time (p50, p99) and the control loop's lateness of a 3 s session; the loss the
adapter reports with 5 % injected loss; the time from killing the emulator to the session's
abort (link lost); the time from a stop to the emulator's vent; and the time from killing the host (kill -9) to the emulator's vent, measured
on the emulator's clock from its last valid command (median and max over the tries).

Then through the session server (``airgait serve --device hardware`` and ``airgait emulator``,
each its own process): the link as the live record shows it, and ``--server-stops`` emergency
stops (``POST /api/stop``) while ``--pollers`` clients load the API from a process of their own,
each timed from the request to the vent in the emulator's event log (``--events``, on the
monotonic clock), with the server's part (request at the route to the loop's vent call) and the
HTTP part (the client's send to the route) apart. tests/test_server_hardware.py gates it.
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
sys.path.insert(0, str(ROOT / "tests"))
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
    ap.add_argument("--server-stops", type=int, default=30)
    ap.add_argument("--pollers", type=int, default=50)
    ap.add_argument("--only-server", action="store_true", help="only the session server's part")
    args = ap.parse_args()
    out = Path(tempfile.mkdtemp(prefix="bench-link-"))
    if not args.only_server:
        direct(args, out)
    through_server(args, out)


def through_server(args, out: Path) -> None:
    import httpx

    from serverproc import HARDWARE_SESSION, EmulatorProcess, ServerProcess, run_hardware_stops, wait_status

    events, record = out / "events.jsonl", out / "emulator.csv"
    # joint damping: the leg a stop lets fall comes to rest before the next session (see the test)
    with EmulatorProcess("--events", str(events), "--record", str(record), "--effects", "viscous_friction:knee=0.5",
                         "viscous_friction:hip=1") as emu, \
            ServerProcess(out / "server", extra_args=("--device", "hardware", "--device-address", emu.address)) as server:
        with httpx.Client(base_url=server.base, headers=server.headers, timeout=10) as client:
            sid = client.post("/api/sessions", json={**HARDWARE_SESSION, "duration_s": 3.0}).json()["id"]
            links = []
            while True:
                body = client.get(f"/api/sessions/{sid}").json()
                if body["status"] not in ("pending", "running"):
                    break
                link = (body.get("live") or {}).get("link")
                if link and link["connected"]:
                    links.append(link)
                time.sleep(0.1)
            wait_status(client, sid, ("completed", "stopped", "aborted"))
        if links:
            rtt = [x["rtt_ms"] for x in links if x["rtt_ms"] is not None]
            p99 = [x["rtt_p99_ms"] for x in links if x["rtt_p99_ms"] is not None]
            print(f"server, live link of a 3 s session ({len(links)} polls): round trip median of the live p50 "
                  f"{statistics.median(rtt):.2f} ms, of the live p99 {statistics.median(p99):.2f} ms (max "
                  f"{max(p99):.2f}); state loss {links[-1]['state_loss']:.4f}, command loss {links[-1]['command_loss']}")
        r = run_hardware_stops(server, events, record, tries=args.server_stops, pollers=args.pollers)
    print(f"server, POST /api/stop -> emulator vented, {r['stopped']} of {r['tries']} stops under {args.pollers} "
          f"polling clients: p50 {r['stop_to_vent_p50_ms']:.1f} ms, p99 {r['stop_to_vent_p99_ms']:.1f} ms, max "
          f"{r['stop_to_vent_max_ms']:.1f} ms (limit p99 50 ms); the server's part p50 "
          f"{r['server_stop_to_vent_p50_ms']:.1f} / p99 {r['server_stop_to_vent_p99_ms']:.1f} ms, client to the route "
          f"p50 {r['request_to_route_p50_ms']:.1f} / p99 {r['request_to_route_p99_ms']:.1f} ms; API requests "
          f"{r['requests']} ({r['failed_requests']} failed, p99 {r['request_p99_ms']:.0f} ms); "
          f"{len(r['ended_before_stop'])} sessions ended before their stop; problems: {r['problems'] or 'none'}")


def direct(args, out: Path) -> None:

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
