"""The bare MAVSDK baseline of ``python -m bench cost``: what any MAVSDK offboard program costs.

    python bench/baseline_mavsdk.py --url udpin://127.0.0.1:23010 --rate 50 --seconds 30

Arms, takes off, and streams one acceleration setpoint per position sample (a PD hold over the
take-off point, sent from the telemetry callback on MAVSDK's thread), nothing else: no
neighbour link, no flight log, no state machine. Prints ``baseline: streaming`` once offboard,
then after ``--seconds`` lands and exits 0. The same MAVSDK 4.x binding as the companion.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, ForwardingOption, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.exceptions import MavsdkError
from mavsdk.plugins.offboard import AccelerationNed

K_X, K_V = 4.0, 5.0  # the companion's default gains


class Hold:
    """One acceleration setpoint per position sample, towards ``target`` (NED, m)."""

    def __init__(self, offboard: Any, target: tuple[float, float, float]) -> None:
        self.offboard, self.target, self.sent = offboard, target, 0

    def on_position(self, pv: Any, _ud: Any = None) -> None:
        p, v = pv.position, pv.velocity
        tx, ty, tz = self.target
        self.offboard.set_acceleration_ned(AccelerationNed(
            K_X * (tx - p.north_m) - K_V * v.north_m_s,
            K_X * (ty - p.east_m) - K_V * v.east_m_s,
            K_X * (tz - p.down_m) - K_V * v.down_m_s))
        self.sent += 1


async def _retry(what: str, call: Any, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while True:
        try:
            await call()
            return
        except MavsdkError:
            if time.monotonic() > end:
                raise SystemExit(f"baseline: {what} refused for {timeout_s:g} s") from None
            await asyncio.sleep(0.5)


async def fly(url: str, rate_hz: float, altitude_m: float, seconds: float) -> int:
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    await m.add_any_connection(url, ForwardingOption.OFF)
    system = await m.first_autopilot(timeout_s=20.0)
    if system is None:
        print(f"baseline: no autopilot on {url}", file=sys.stderr)
        return 1
    tel, action, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
    await _retry("set rate", lambda: tel.set_rate_position_velocity_ned(rate_hz))
    await action.set_takeoff_altitude(altitude_m)
    await _retry("arm", action.arm)
    await action.takeoff()
    last: list[Any] = []
    tel._plugin.subscribe_position_velocity_ned(lambda pv, _ud=None: last.append(pv))
    while not last or -last[-1].position.down_m < altitude_m - 0.3:
        last.clear()
        await asyncio.sleep(0.1)
    p = last[-1].position
    hold = Hold(off._plugin, (p.north_m, p.east_m, -altitude_m))
    tel._plugin.subscribe_position_velocity_ned(hold.on_position)  # replaces the waiting one
    hold.on_position(last[-1])
    await off.start()
    print("baseline: streaming", flush=True)
    await asyncio.sleep(seconds)
    await action.land()
    print(f"baseline: {hold.sent} setpoints sent", flush=True)
    m.destroy()
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/baseline_mavsdk.py", description=__doc__)
    ap.add_argument("--url", required=True, help="e.g. udpin://127.0.0.1:23010")
    ap.add_argument("--rate", type=float, default=50.0, help="position samples per second")
    ap.add_argument("--altitude", type=float, default=2.5, help="take-off altitude, m")
    ap.add_argument("--seconds", type=float, default=30.0, help="offboard streaming time")
    a = ap.parse_args(argv)
    return asyncio.run(fly(a.url, a.rate, a.altitude, a.seconds))


if __name__ == "__main__":
    sys.exit(main())
