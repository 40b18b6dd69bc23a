"""``companion console``: the operator console in the browser — the swarm live (``--config``)
or a flight replayed from its logs (``--replay DIR``), served on loopback by default; with
``--operator NAME`` it also offers the operator commands (docs/console.md)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import ipaddress
import signal
import ssl
import sys
from pathlib import Path
from typing import Any

from companion.commands.args import EXIT_OK, PORT_MAX
from companion.errors import ConfigError

DEFAULT_LISTEN = "127.0.0.1:8080"


def listen_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT`` too) → ``(host, port)``; else ``config error: --listen``."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or int(port) > PORT_MAX:
        raise ConfigError("--listen", f"expected HOST:PORT (port 0..{PORT_MAX}), got {text!r}")
    return host, int(port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, help="the swarm's TOML (live; default for --replay: "
                   "the SITL's, for the curve and the geofence)")
    p.add_argument("--listen", type=listen_address, default=listen_address(DEFAULT_LISTEN),
                   help=f"HOST:PORT to serve on (default {DEFAULT_LISTEN}; off loopback "
                   "needs --token, or TLS with --tls-client-ca)")
    p.add_argument("--operator", metavar="NAME",
                   help="command as this operator (its key, with mtls); without: read-only")
    p.add_argument("--replay", type=Path, metavar="DIR",
                   help="replay a flight's logs (CSV or ULog, what analyze reads)")
    p.add_argument("--token", help="an access token the page's address must carry "
                   "(?token=…); needed with a non-loopback --listen")
    p.add_argument("--tls-cert", type=Path, help="serve HTTPS with this certificate (PEM)")
    p.add_argument("--tls-key", type=Path, help="… and this private key (PEM)")
    p.add_argument("--tls-client-ca", type=Path, metavar="CA_PEM",
                   help="with --tls-cert: serve only browsers that present a certificate "
                   "signed by this CA (e.g. the swarm's keys_dir/ca.pem and an operator's key)")


def _tls(args: argparse.Namespace) -> ssl.SSLContext | None:
    if (args.tls_cert is None) != (args.tls_key is None):
        raise ConfigError("--tls-cert", "--tls-cert and --tls-key go together")
    if args.tls_cert is None:
        if args.tls_client_ca is not None:
            raise ConfigError("--tls-client-ca", "needs --tls-cert and --tls-key")
        return None
    ctx = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    try:
        ctx.load_cert_chain(args.tls_cert, args.tls_key)
    except (OSError, ssl.SSLError) as exc:
        raise ConfigError("--tls-cert", f"cannot load {args.tls_cert} / {args.tls_key}: "
                          f"{exc}") from None
    if args.tls_client_ca is not None:
        try:
            ctx.load_verify_locations(cafile=args.tls_client_ca)
        except (OSError, ssl.SSLError) as exc:
            raise ConfigError("--tls-client-ca", f"cannot load {args.tls_client_ca}: "
                              f"{exc}") from None
        ctx.verify_mode = ssl.CERT_REQUIRED
    return ctx


def _check(args: argparse.Namespace) -> None:
    host, _port = args.listen
    client_certs = args.tls_cert is not None and args.tls_client_ca is not None
    if not is_loopback(host) and not args.token and not client_certs:
        raise ConfigError("--listen", f"{host} is not loopback: give --token (preferably with "
                          "--tls-cert/--tls-key) or --tls-cert/--tls-key/--tls-client-ca, so "
                          "that only the operator can open the page")
    if args.replay is None and args.config is None:
        raise ConfigError("--config", "required (or --replay DIR)")
    if args.replay is not None and args.operator is not None:
        raise ConfigError("--operator", "a replay sends no commands")


def run(args: argparse.Namespace) -> int:
    from companion.config.load import DEFAULT_CONFIG, load_config
    from companion.console.page import page_settings
    from companion.console.server import Console

    _check(args)
    tls = _tls(args)
    cfg = load_config(args.config or DEFAULT_CONFIG)
    page = page_settings(cfg)
    if args.replay is not None:
        from companion.console.replay import load_replay

        console = Console(source=None, page=page, replay=load_replay(args.replay),
                          access_token=args.token)
        return _serve(console, args, tls)
    from companion.console.live import LiveSource

    with LiveSource(cfg, args.operator) as source:
        console = Console(source=source, page=page, access_token=args.token)
        return _serve(console, args, tls)


def _serve(console: Any, args: argparse.Namespace, tls: ssl.SSLContext | None) -> int:
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(serve(console, args.listen, tls, args.token))
    return EXIT_OK


async def serve(console: Any, listen: tuple[str, int], tls: ssl.SSLContext | None,
                token: str | None) -> None:
    """Serve ``console`` until SIGINT/SIGTERM; print its address first (one line, flushed)."""
    from aiohttp import web

    from companion.console.server import make_app

    runner = web.AppRunner(make_app(console), access_log=None)
    await runner.setup()
    try:
        site = web.TCPSite(runner, listen[0], listen[1], ssl_context=tls)
        try:
            await site.start()
        except OSError as exc:
            raise ConfigError("--listen", f"cannot listen on {listen[0]}:{listen[1]}: "
                              f"{exc.strerror or exc}") from None
        host, port = runner.addresses[0][:2]
        shown = f"[{host}]" if ":" in host else host
        query = f"/?token={token}" if token else "/"
        mode = console.page["mode"] + ("" if console.page.get("operator") else ", read-only")
        print(f"console: {'https' if tls else 'http'}://{shown}:{port}{query} ({mode})",
              flush=True)
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError):
                loop.add_signal_handler(sig, stop.set)
        await stop.wait()
    finally:
        await runner.cleanup()
        print("console: stopped", file=sys.stderr, flush=True)
