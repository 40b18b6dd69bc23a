"""The console's server (companion/console/server.py) against a fake swarm, through aiohttp's
test client: the page carries its token; commands only by a same-origin POST with it; none
read-only; the WebSocket needs both too and pushes frames and acknowledgements."""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

from aiohttp.test_utils import TestClient, TestServer

from companion.console.server import TOKEN_HEADER, Console, make_app


class FakeSource:
    def __init__(self, operator: str | None) -> None:
        self.operator = operator
        self.sent: list[tuple[str, int | None]] = []

    def frame(self) -> dict[str, Any]:
        return {"type": "frame", "t": time.monotonic(), "drones": [{"id": 1, "x": float("nan")}],
                "figures": {}, "events": [], "enabled": {"start": [1, 2], "land": [],
                                                         "resume": []}}

    def history(self) -> list[dict[str, Any]]:
        return [{"t": 0.0, "id": 1, "kind": "state", "text": "drone 1 is ready"}]

    def send(self, action, target, drones, on_ack):
        self.sent.append((action, target))
        on_ack(frozenset({1}))
        return {"heard": True, "acked": [1, 2], "expected": [1, 2], "command": action}


def with_client(operator: str | None, check) -> Any:
    async def main() -> Any:
        source = FakeSource(operator)
        console = Console(source=source, page={"swarm": "t", "curve": []})
        async with TestClient(TestServer(make_app(console))) as client:
            await asyncio.sleep(0.1)  # the feed has made a frame
            return await check(client, console, source)

    return asyncio.run(main())


def origin(client: TestClient) -> str:
    return f"http://{client.server.host}:{client.server.port}"


async def post(client: TestClient, body: Any, **headers: str) -> int:
    r = await client.post("/api/command", data=json.dumps(body),
                          headers={"Content-Type": "application/json", **headers})
    return r.status


def test_a_command_needs_a_post_with_the_token_from_the_page_s_own_origin():
    async def check(client, console, source):
        page = await (await client.get("/")).text()
        assert console.token in page and '"operator": "ann"' in page
        good = {"Origin": origin(client), TOKEN_HEADER: console.token}
        body = {"action": "start", "target": "all"}
        assert await post(client, body, **{**good, "Origin": "http://evil.example"}) == 403
        assert await post(client, body, Origin=origin(client)) == 403
        assert await post(client, body, **{**good, TOKEN_HEADER: "guess"}) == 403
        assert (await client.get("/api/command")).status == 405
        assert source.sent == []
        assert await post(client, {"action": "land", "target": "all"}, **good) == 409
        assert await post(client, {"action": "fly", "target": "all"}, **good) == 400
        assert await post(client, body, **good) == 202
        await asyncio.sleep(0.1)
        return source.sent

    assert with_client("ann", check) == [("start", None)]


def test_a_read_only_console_refuses_every_command():
    async def check(client, console, source):
        assert '"operator": null' in await (await client.get("/")).text()
        return await post(client, {"action": "start", "target": "all"},
                          Origin=origin(client), **{TOKEN_HEADER: console.token})

    assert with_client(None, check) == 403


def test_the_websocket_needs_token_and_origin_and_pushes_frames_and_acks():
    async def check(client, console, source):
        for q, o in ((f"/ws?token={console.token}", "http://evil.example"), ("/ws?token=x", None)):
            r = await client.get(q, headers={"Origin": o or origin(client)})
            assert r.status == 403
        ws, other = [await client.ws_connect(f"/ws?token={console.token}",
                                             headers={"Origin": origin(client)})
                     for _ in range(2)]  # two pages at once: both fed
        hello = json.loads((await ws.receive()).data)
        frame = json.loads((await ws.receive()).data)
        assert json.loads((await other.receive()).data)["type"] == "hello"
        assert json.loads((await other.receive()).data)["type"] == "frame"
        await other.close()
        assert await post(client, {"action": "start", "target": 1}, Origin=origin(client),
                          **{TOKEN_HEADER: console.token}) == 202
        acks = []
        while not (acks and acks[-1].get("done")):
            m = json.loads((await ws.receive()).data)
            if m["type"] == "ack":
                acks.append(m)
        await ws.close()
        return hello, frame, acks, source.sent

    hello, frame, acks, sent = with_client("ann", check)
    assert hello["events"][0]["text"] == "drone 1 is ready"
    assert frame["type"] == "frame" and frame["drones"][0]["x"] is None  # NaN → null
    assert acks[0]["acked"] == [1] and acks[-1]["acked"] == [1, 2] and sent == [("start", 1)]


def test_with_an_access_token_the_page_needs_it():
    async def main() -> tuple[int, int]:
        console = Console(source=None, page={"curve": []}, replay={"frames": []},
                          access_token="s3cret")
        async with TestClient(TestServer(make_app(console))) as client:
            return ((await client.get("/")).status,
                    (await client.get("/?token=s3cret")).status)

    assert asyncio.run(main()) == (403, 200)


def test_with_a_client_ca_only_a_browser_with_the_swarm_s_certificate_gets_the_page(tmp_path):
    """``--tls-cert/--tls-key/--tls-client-ca``: mutual TLS for the page, the other way than
    ``--token`` to serve it off loopback. A client without a certificate, or with one of another
    CA, never gets a byte; the operator's certificate from ``companion keys`` opens it."""
    import argparse
    import ssl

    import aiohttp

    from companion.commands.serve_console import _check, _tls
    from companion.link.swarm.certs import write_swarm_keys

    write_swarm_keys(tmp_path / "k", "t", [1], ["ann"])
    write_swarm_keys(tmp_path / "other", "t", [1], ["ann"])
    k = tmp_path / "k"
    args = argparse.Namespace(tls_cert=k / "drone-1.pem", tls_key=k / "drone-1.key",
                              tls_client_ca=k / "ca.pem", token=None, replay=None,
                              config=tmp_path, operator=None, listen=("0.0.0.0", 8080))
    _check(args)  # off loopback, no token: allowed with client certificates
    server_ctx = _tls(args)
    assert server_ctx is not None and server_ctx.verify_mode == ssl.CERT_REQUIRED

    def client(keys: str | None) -> ssl.SSLContext:
        ctx = ssl.create_default_context(cafile=str(k / "ca.pem"))
        if keys is not None:
            ctx.load_cert_chain(tmp_path / keys / "ann.pem", tmp_path / keys / "ann.key")
        return ctx

    async def main() -> list[int | str]:
        console = Console(source=None, page={"curve": []}, replay={"frames": []})
        out: list[int | str] = []
        server = TestServer(make_app(console), host="127.0.0.1")
        await server.start_server(ssl=server_ctx)
        try:
            for keys in (None, "other", "k"):
                try:
                    async with aiohttp.ClientSession() as s, s.get(
                            f"https://127.0.0.1:{server.port}/", ssl=client(keys)) as r:
                        out.append(r.status)
                except aiohttp.ClientError as exc:
                    out.append(f"{type(exc).__name__}: {exc}")
        finally:
            await server.close()
        return out

    none, other, ours = asyncio.run(main())
    assert isinstance(none, str) and isinstance(other, str), (none, other)
    assert ours == 200
