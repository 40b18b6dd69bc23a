"""Network faults on real traffic: six drones, each in its own network namespace, over a Wi-Fi
with 20 % loss and 50 ms delay on every drone's link (the mesh profile, mutual TLS), split
3 + 3 for 8 s and healed, then one drone's Wi-Fi cut for 6 s and healed, then that drone sent
to land and cut off for 6 s as it begins to leave (it holds where it is, blind, and the others
around where they heard it last).

The rule being shown (README "Faults"): a drone that loses two or more others at once (a
partition) holds the formation, and so does one that loses one (an orphan); a drone that holds
for a reason of its own says so, and whoever hears it holds too, so that drones whose pictures
become whole at different times (a healed network relinks pair by pair) resume together; when
the picture is whole again within ``safety.orphan_timeout_s`` the formation flies on. Cuts are
made in the userspace bridge the test owns (``Lab.split``), nothing else on the machine sees
them. Judged from the SITL's ground truth: no two airborne vehicles closer than
``safety.min_separation_m`` in any phase, the landing included; the spacing error after each
fault, and whether the formation was whole again, are printed (not asserted: under this loss
Zenoh may take longer than ``safety.orphan_timeout_s`` to link a pair again after the heal,
and then the rule lands the swarm — safe, and what the README says). Under this loss TCP
stalls for up to a second or two (retransmission back-off), so the profile's
``neighbour_timeout_s`` is 2.5 s here (README "Field networks": a lossy Wi-Fi wants it
longer).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from companion.config.load import load_config
from companion.flight.machine import State
from tests.netns import Lab, unavailable_reason
from tests.netns_swarm import field_swarm, land_everyone
from tests.swarm_fixtures import closest_flying_between_m, spacing_error_pct, truth_time_s

pytestmark = pytest.mark.slow

DRONES = 6
LOSS_PCT, DELAY_MS = 20.0, 50.0
SPLIT_S, CUT_S, SETTLE_S = 8.0, 6.0, 15.0


@pytest.fixture
def lab(tmp_path: Path):
    reason = unavailable_reason()
    if reason is not None:
        pytest.skip(f"cannot make network namespaces here: {reason}")
    with Lab(DRONES, LOSS_PCT, DELAY_MS, tmp_path, partitions=True) as made:
        print(f"netns lab: {made.impairment}")
        yield made


def blind_while_leaving(said: str) -> bool:
    """Whether drone 2, between ``→ leaving`` and ``left: leaving → landing``, found every
    other drone silent or lost (its obstacle watch says so per drone, apart from the leave):
    only then was it cut off from the drones in the air while it was still leaving. Under 20 %
    loss a short leave can end before the 2.5 s of silence it takes."""
    part = said[said.rfind("→ leaving"):]
    part = part[:part.find("left: leaving → landing")] if "left: leaving" in part else part
    unheard = {i for i in range(1, DRONES + 1)
               if f"obstacle: drone {i} silent" in part or f"obstacle: drone {i} lost" in part}
    return unheard >= set(range(1, DRONES + 1)) - {2}


def settle(run, seconds: float) -> bool:
    """Fly ``seconds``; whether everyone is in formation at the end (as the ground station
    sees them: under this loss its roster may miss one for a moment)."""
    time.sleep(seconds)
    states = run.states()
    return len(states) >= DRONES - 1 and all(s is State.FORMATION for s in states.values())


@pytest.mark.solo
@pytest.mark.timeout(600)
def test_loss_delay_a_3_plus_3_partition_and_a_cut_drone_never_bring_two_drones_close(
        lab, tmp_path):
    run = field_swarm(lab, "field-mesh", tmp_path, {"flight": {"neighbour_timeout_s": 2.5}})
    phases: dict[str, tuple[float, float, float]] = {}  # name: truth from, to; wall at end
    whole: dict[str, bool] = {}  # name: everyone in formation again at its end

    def mark(name: str, t_from: float) -> None:
        phases[name] = (t_from, truth_time_s(run), time.time())

    try:
        run.start()
        assert run.wait_until(lambda: run.all_in(State.FORMATION), 240.0), run.progress_line()
        whole["loss 20 % + delay 50 ms"] = settle(run, SETTLE_S)
        mark("loss 20 % + delay 50 ms", 0.0)

        t = truth_time_s(run)
        lab.split([0, 1, 2, 3], [4, 5, 6])
        time.sleep(SPLIT_S)
        lab.split()
        whole["partition 3 + 3 for 8 s"] = settle(run, SETTLE_S)
        mark("partition 3 + 3 for 8 s", t)

        t = truth_time_s(run)  # (a swarm that landed itself under this loss has nobody to
        # notice the cut: the safe end the phases are judged on)
        cut_seen = {run.states().get(i) for i in (1, 2)} == {State.FORMATION}
        lab.split([0, 1, 3, 4, 5, 6], [2])
        time.sleep(CUT_S)
        lab.split()
        whole["drone 2's Wi-Fi cut for 6 s"] = settle(run, SETTLE_S)
        mark("drone 2's Wi-Fi cut for 6 s", t)

        t = truth_time_s(run)  # drone 2 sent to land, cut off as it begins to leave
        # (not if it has left by itself already: a partition that did not heal for someone
        # under this loss lands the swarm, a safe end the phases below are judged on as well)
        leave_cut = run.states().get(2) is State.FORMATION
        if leave_cut:
            mark_line = len(run.said(2))
            for _ in range(5):  # its own output says when it leaves (the roster lags)
                run.command("land", 2)
                if run.says(2, "→ leaving", 5.0, since=mark_line):
                    break
            assert run.says(2, "→ leaving", 0.0, since=mark_line), run.progress_line()
            lab.split([0, 1, 3, 4, 5, 6], [2])
            time.sleep(CUT_S)
            lab.split()
            assert run.wait_until(lambda: run.procs[2].poll() is not None, 90.0), \
                run.progress_line()
            mark("drone 2 cut off while leaving", t)
        else:
            print("\ndrone 2 cut off while leaving: not flown (drone 2 had left by itself)")

        t = truth_time_s(run)
        if any(p.poll() is None for p in run.procs.values()):
            land_everyone(run)
        codes = run.wait_exit(90.0)
        mark("landing (land from the ground station)", t)
    finally:
        run.stop()
    assert codes == dict.fromkeys(range(1, DRONES + 1), 0), codes
    out = {i: (run.out / f"companion-{i}.out").read_text() for i in range(1, DRONES + 1)}
    for i in (1, 4):  # each side of the split held
        assert "formation holds" in out[i], out[i]
    if cut_seen:
        assert "obstacle: drone 2 silent" in out[1] or "obstacle: drone 2 lost" in out[1], out[1]
    else:
        print("\ndrone 2's Wi-Fi cut: drones 1 and 2 were not both in formation when it began")
    assert any("'s formation holds" in o for o in out.values()), "nobody held for another"
    if leave_cut and blind_while_leaving(out[2]):
        assert "leaving: hears none of the drones in the air; holding here" in out[2], out[2]
    elif leave_cut:  # it still heard some of them when it was over its take-off spot
        print("\ndrone 2 cut off while leaving: it had left before the cut silenced everyone")
    want = load_config(run.config_path).safety.min_separation_m
    worst = []
    for name, (t_from, t_to, wall_end) in phases.items():
        closest = closest_flying_between_m(run, t_from, t_to)
        after = (spacing_error_pct(run, wall_end - 5.0, wall_end)
                 if not name.startswith("landing") else None)
        print(f"\n{name}: closest approach {closest:.2f} m (SITL truth), spacing error after "
              f"{after} %, whole again: {whole.get(name, '-')}")
        worst.append((closest, name))
    assert all(d >= want for d, _ in worst), worst
