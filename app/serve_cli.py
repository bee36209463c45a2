"""``airgait serve`` (the session server on uvicorn) and ``airgait reindex`` (rebuild its index)."""

from __future__ import annotations

import argparse
import ipaddress
import os
import secrets
import sys

LOOPBACK = ("127.0.0.1", "localhost", "::1")


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def cmd_serve(args: argparse.Namespace) -> int:
    from app.cli import CliError

    device_options: dict = {}
    if args.device == "hardware":
        from controller.devices.device_params import DeviceParamsError, load_device_params

        try:
            load_device_params(args.device_params)  # refuse a bad file before serving
        except DeviceParamsError as error:
            raise CliError(str(error)) from None
        device_options = {"address": args.device_address, "device_params": args.device_params}
    elif args.device_address or args.device_params:
        raise CliError("--device-address and --device-params need --device hardware")
    tls = bool(args.ssl_certfile and args.ssl_keyfile)
    if bool(args.ssl_certfile) != bool(args.ssl_keyfile):
        raise CliError("--ssl-certfile and --ssl-keyfile go together")
    if not _is_loopback(args.host):
        if not args.allow_remote:
            raise CliError(f"--host {args.host} is not loopback; pass --allow-remote to serve other machines")
        if not tls:
            print(f"airgait serve: WARNING: serving {args.host} without TLS: the token and all data cross the "
                  "network in clear text (pass --ssl-certfile/--ssl-keyfile)", file=sys.stderr)
    if not 0 < args.port < 65536:
        raise CliError(f"--port {args.port}: must be 1..65535")
    import uvicorn

    from app.server import create_app
    from controller.model.params import ParameterError

    token = os.environ.get("AIRGAIT_TOKEN") or secrets.token_urlsafe(32)
    try:
        app = create_app(args.sessions_dir, token=token, params_file=args.params, device=args.device,
                         device_options=device_options, host=args.host,
                         port=args.port, allowed_hosts=tuple(args.allow_host or ()), eager_loop=True,
                         secure_cookie=tls, viewer=not args.no_viewer)
    except ParameterError as error:
        raise CliError(str(error)) from None
    # The server (and the loop process it spawns, which inherits it) ahead of the machine's ordinary
    # work, so an emergency stop is not queued behind other programs; the loop thread itself asks
    # for SCHED_FIFO. Best effort: without the privilege it stays as it is.
    priority = ""
    if args.nice:
        try:
            os.nice(-args.nice)
            priority = f"; priority raised (nice -{args.nice})"
        except OSError:
            priority = "; could not raise its priority (no privilege)"
    scheme = "https" if tls else "http"
    shown = args.host if ":" not in args.host else f"[{args.host}]"
    print(f"airgait serve: sessions in {os.path.abspath(args.sessions_dir)}; device {args.device}{priority}",
          flush=True)
    print(f"open {scheme}://{shown}:{args.port}/?token={token}", flush=True)
    config = uvicorn.Config(app, host=args.host, port=args.port, log_level=args.log_level,
                            ssl_certfile=args.ssl_certfile, ssl_keyfile=args.ssl_keyfile, lifespan="on",
                            ws="websockets-sansio" if _has_sansio() else "auto")
    server = uvicorn.Server(config)
    server.run()  # SIGINT/SIGTERM: uvicorn ends the lifespan, which stops a running session (vents)
    return 0


def _has_sansio() -> bool:
    try:
        import uvicorn.protocols.websockets.websockets_sansio_impl  # noqa: F401
        return True
    except Exception:
        return False


def cmd_reindex(args: argparse.Namespace) -> int:
    from app.server.store import INDEX_NAME, Store

    path = os.path.join(args.sessions_dir, INDEX_NAME)
    if not os.path.isdir(args.sessions_dir):
        from app.cli import CliError

        raise CliError(f"{args.sessions_dir} is not a folder")
    store = Store(args.sessions_dir)
    counts = store.reindex()
    store.close()
    print(f"reindexed {path}: {counts['sessions']} sessions, {counts['patients']} patients, "
          f"{counts['recordings']} recordings")
    return 0


def register(sub, with_params) -> None:
    p = with_params(sub.add_parser("serve", help="the session server (REST + live websocket) on this machine"))
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--sessions-dir", default="sessions", metavar="DIR")
    p.add_argument("--device", default="simulator", choices=("simulator", "hardware"),
                   help="simulator (in real time), or hardware: the rig's I/O module over UDP (or `airgait emulator`)")
    p.add_argument("--device-address", metavar="HOST:PORT", help="hardware: the device's address "
                   "(default: the device parameter file's)")
    p.add_argument("--device-params", metavar="FILE", help="hardware: device parameter file (TOML); default: built-in")
    p.add_argument("--allow-remote", action="store_true", help="allow a --host that is not loopback")
    p.add_argument("--allow-host", action="append", metavar="NAME",
                   help="a host name clients use for this server (Host/Origin check); repeatable")
    p.add_argument("--ssl-certfile", metavar="FILE", help="TLS certificate (uvicorn)")
    p.add_argument("--ssl-keyfile", metavar="FILE", help="TLS key (uvicorn)")
    p.add_argument("--nice", type=int, default=5, choices=range(0, 20), metavar="N",
                   help="raise the server's priority by N (default 5; 0: leave it)")
    p.add_argument("--no-viewer", action="store_true",
                   help="no 3D view (viser): /viewer/ answers 503, /api/viewer/state says enabled false")
    p.add_argument("--log-level", default="warning", choices=("critical", "error", "warning", "info", "debug"))
    p.set_defaults(func=cmd_serve)

    p = sub.add_parser("reindex", help="rebuild the session server's index from the session folders")
    p.add_argument("--sessions-dir", default="sessions", metavar="DIR")
    p.set_defaults(func=cmd_reindex)
