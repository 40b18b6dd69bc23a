"""The Zenoh session configs a swarm's TOML describes: a drone's or a tool's
(:func:`zenoh_json5`: the configured file, the inline table, or the loopback recipe) and the
router's (:func:`router_json5`), each with the ``mtls`` profile's TLS and access control put in.
"""

from __future__ import annotations

import datetime as dt
import errno
import json
import logging
import re
import socket
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from companion.config.schema import SwarmConfig
from companion.errors import ConfigError
from companion.link.swarm.zenoh_config import (
    Secure,
    loopback_client_config,
    loopback_config,
    loopback_router_config,
    one_line,
    security_blocks,
)


def zenoh_json5(cfg: SwarmConfig, drone_id: int | None) -> str:
    """The Zenoh session config: the configured file, the inline table, or the loopback recipe.

    ``drone_id`` ``None`` is a tool (``status``, ``swarm``, the demo's watcher).
    """
    z = cfg.zenoh
    if z.config_file:
        text = _read(z.config_file, "zenoh.config_file")
        _parse(text, "zenoh.config_file")  # under any profile: a bad file is a config error
        return _secured(text, cfg, drone_id, "zenoh.config_file")
    if z.config is not None:
        _parse(json.dumps(z.config), "zenoh.config")
        return _secured(json.dumps(z.config), cfg, drone_id, "zenoh.config")
    secure = secure_session(cfg, drone_id, verify_names=True)
    if z.topology == "router":
        return loopback_client_config(drone_id, z.port_base, z.routers, z.lease_ms, secure)
    return loopback_config(drone_id, z.port_base, lease_ms=z.lease_ms, secure=secure)


def loopback_routers(cfg: SwarmConfig) -> int:
    """How many loopback routers the swarm needs (``companion router --index 0 ..``): 0 in
    a mesh or where the Zenoh files are the user's."""
    z = cfg.zenoh
    loopback = not z.config_file and z.config is None
    return z.routers if loopback and z.topology == "router" else 0


def check_sessions(cfg: SwarmConfig, drone_id: int | None, listen_free: bool = True) -> None:
    """Everything a session of ``drone_id`` (``None``: a tool) will need, checked before
    anything connects: the Zenoh files parsed (``zenoh.config_file`` and
    ``zenoh.router_config_file``), the identity's certificate and keys under ``mtls``, and
    (``listen_free``) the drone's listen endpoints free."""
    json5 = zenoh_json5(cfg, drone_id)
    if drone_id is not None and listen_free:
        _check_listen_free(_parse(json5, "zenoh.config_file"), drone_id)
    if cfg.zenoh.router_config_file:
        key = "zenoh.router_config_file"
        _parse(_read(cfg.zenoh.router_config_file, key), key)


def _parse(json5: str, key: str) -> Any:
    """``zenoh.Config`` of ``json5``; a file Zenoh refuses is one ``ConfigError`` line."""
    import zenoh

    try:
        return zenoh.Config.from_json5(json5)
    except zenoh.ZError as exc:
        raise ConfigError(key, f"not a valid Zenoh config: {one_line(str(exc))}") from None


def _check_listen_free(zc: Any, drone_id: int) -> None:
    """Each TCP/TLS endpoint drone ``drone_id`` will listen on must be free: one taken is
    another companion with this id on this computer, named as such (not Zenoh's
    ``Address already in use``)."""
    value = json.loads(zc.get_json("listen/endpoints") or "[]")
    mode = json.loads(zc.get_json("mode") or '"peer"')
    strict = json.loads(zc.get_json("listen/exit_on_failure") or "true")
    if (strict.get(mode, True) if isinstance(strict, dict) else strict) is False:
        return  # the file lets Zenoh run on without the listener
    for endpoint in _per_mode(value, mode):
        m = re.fullmatch(r"(?:tcp|tls)/\[?([^\]]*?)\]?:(\d+)(#.*)?", str(endpoint))
        if m is None or int(m[2]) == 0:
            continue
        host, port = m[1], int(m[2])
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # TIME_WAIT is free
            try:
                probe.bind((host, port))
            except OSError as exc:
                if exc.errno == errno.EADDRINUSE:
                    raise ConfigError("--id", f"drone {drone_id}'s Zenoh endpoint {endpoint} is "
                                      f"taken: another companion already runs as drone "
                                      f"{drone_id} on this computer (or another program holds "
                                      f"port {port})") from None


def _read(path: str, key: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(key, f"cannot read {path}: {exc}") from None


def router_json5(cfg: SwarmConfig, listen: Sequence[str] = (), index: int = 0,
                 connect: Sequence[str] = ()) -> str:
    """The session config of ``companion router``: ``zenoh.router_config_file`` (mode
    ``router``), else with ``zenoh.topology = "router"`` loopback router ``index`` of the
    recipe; its listen endpoints replaced by ``listen`` and ``connect`` (other routers) added
    to its own, if given; secured like :func:`zenoh_json5` but with ``security.router``'s
    certificate and the router's access control
    (:func:`~companion.link.swarm.zenoh_config.security_blocks` with ``router=True``)."""
    import zenoh

    key, z = "zenoh.router_config_file", cfg.zenoh
    if z.router_config_file:
        if index:
            raise ConfigError("--index", "is for the loopback recipe (zenoh.topology = "
                              "\"router\" without zenoh.router_config_file)")
        zc = _router_file(cfg)
    elif loopback_routers(cfg):
        if not 0 <= index < z.routers:
            raise ConfigError("--index", f"must be in 0..{z.routers - 1} (zenoh.routers = "
                              f"{z.routers})")
        sec = secure_session(cfg, None, verify_names=True, router=True)
        zc = zenoh.Config.from_json5(
            loopback_router_config(index, z.port_base, z.routers, z.lease_ms, sec))
    else:
        raise ConfigError(key, "companion router needs a Zenoh JSON5 file in mode \"router\" "
                          "(e.g. configs/zenoh/field-router.json5), or zenoh.topology = "
                          "\"router\" for the loopback recipe")
    for flag, path, endpoints, keep in (("--listen", "listen/endpoints", listen, False),
                                        ("--connect", "connect/endpoints", connect, True)):
        if endpoints:
            old = json.loads(zc.get_json(path) or "[]") if keep else []
            try:
                zc.insert_json5(path, json.dumps([*_per_mode(old, "router"), *endpoints]))
            except zenoh.ZError as exc:
                raise ConfigError(flag, f"{', '.join(endpoints)}: {exc}") from None
    if z.router_config_file:
        return _secured(str(zc), cfg, None, key, router=True)
    plain = [e for e in (*listen, *connect) if not e.startswith("tls/")]
    if cfg.security.profile == "mtls" and plain:  # the recipe's own endpoints are tls/
        raise ConfigError("--listen" if set(plain) & set(listen) else "--connect",
                          f"security.profile = \"mtls\" needs tls/ endpoints only, got "
                          f"{', '.join(plain)}")
    return str(zc)  # the recipe's: secured already


def _router_file(cfg: SwarmConfig) -> Any:
    """``zenoh.router_config_file`` parsed; its mode must be ``router``."""
    import zenoh

    key = "zenoh.router_config_file"
    assert cfg.zenoh.router_config_file
    zc = _parse(_read(cfg.zenoh.router_config_file, key), key)
    try:
        mode = json.loads(zc.get_json("mode") or "null")
    except (zenoh.ZError, ValueError) as exc:
        raise ConfigError(key, f"not a valid Zenoh config: {one_line(str(exc))}") from None
    if mode != "router":
        raise ConfigError(key, f"mode must be \"router\", got {json.dumps(mode)}")
    return zc


def secure_session(cfg: SwarmConfig, drone_id: int | None, verify_names: bool,
                   router: bool = False) -> Secure | None:
    """The ``mtls`` profile's part of a session's config (``None`` with ``profile = "none"``).

    Drones present ``drone-<id>``, tools ``security.operator``, the router (``router``)
    ``security.router``; every file must be there, and the certificate must be that identity's
    (:func:`~companion.link.swarm.certs.identity_problem`: its name, the CA, the key, the dates
    by this computer's clock). A private key others may read is used, with a warning.
    """
    sec = cfg.security
    if sec.profile == "none":
        return None
    if router and sec.router is None:
        raise ConfigError("security.router", "companion router needs the router's certificate "
                          "name (make it with 'companion keys --routers NAME')")
    cn = (sec.router if router else None) or (
        sec.operator if drone_id is None else f"drone-{drone_id}")
    keys = Path(sec.keys_dir)
    missing = [f for f in ("ca.pem", f"{cn}.pem", f"{cn}.key") if not (keys / f).is_file()]
    if missing:
        raise ConfigError("security.keys_dir", f"{keys} lacks {', '.join(missing)} (make them "
                          "with 'companion keys', see README 'Security')")
    role = "router" if router else ("operator" if drone_id is None else "drone")
    from companion.link.swarm.certs import identity_problem  # (cryptography: under mtls only)

    problem = identity_problem(keys, cn, dt.datetime.now(dt.timezone.utc), role)
    if problem:
        raise ConfigError("security.keys_dir", f"{keys}: {problem}")
    _warn_loose(keys, cn)
    return Secure(keys_dir=str(keys.resolve()), cn=cn, swarm=cfg.swarm.name,
                  drone_ids=cfg.swarm.drone_ids(),
                  operators=sec.operators, verify_names=verify_names,
                  router_cn=None if router else sec.router)


_WARNED: set[Path] = set()


def _warn_loose(keys: Path, cn: str) -> None:
    """Warn once per key file that group or others may read it (``companion keys`` writes them
    0600; a copy by hand may not keep that)."""
    from companion.link.swarm.certs import loose_keys

    path = keys / f"{cn}.key"
    loose = loose_keys(keys, [path.name])
    if loose and path not in _WARNED:
        _WARNED.add(path)
        logging.getLogger("companion").warning(
            "security.keys_dir: %s/%s is readable by others than its owner: chmod 600 %s",
            keys, loose[0], path)


def _secured(json5: str, cfg: SwarmConfig, drone_id: int | None, key: str,
             router: bool = False) -> str:
    """A user's Zenoh config with the ``mtls`` profile's TLS and access control put in.

    Its endpoints must be ``tls/`` (no plain listener may stay open); peer names are not
    verified against the addresses dialled (field addresses are in no certificate).
    """
    sec = secure_session(cfg, drone_id, verify_names=False, router=router)
    if sec is None:
        return json5
    import zenoh

    try:
        zc = zenoh.Config.from_json5(json5)
        mode = json.loads(zc.get_json("mode") or '"peer"')
        endpoints = [e for path in ("listen/endpoints", "connect/endpoints")
                     for e in _per_mode(json.loads(zc.get_json(path) or "[]"), mode)]
    except (zenoh.ZError, ValueError) as exc:
        raise ConfigError(key, f"not a valid Zenoh config: {one_line(str(exc))}") from None
    plain = [e for e in endpoints if not str(e).startswith("tls/")]
    if plain:
        raise ConfigError(key, f"security.profile = \"mtls\" needs tls/ endpoints only, got "
                          f"{', '.join(map(str, plain))}")
    tls, acl = security_blocks(sec, drone_id, router=router)
    zc.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    zc.insert_json5("transport/link/tls", json.dumps(tls))
    zc.insert_json5("access_control", json.dumps(acl))
    return str(zc)


def _per_mode(value: Any, mode: str) -> list[Any]:
    """Zenoh endpoint lists are a list, or a table by mode (its defaults: ``{peer: [...]}``)."""
    if isinstance(value, dict):
        value = value.get(mode) or []
    return list(value) if isinstance(value, list) else []
