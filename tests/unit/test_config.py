from pathlib import Path

import pytest

from companion.config.load import DEFAULT_CONFIG, load_config, parse_config
from companion.errors import ConfigError


def problems(data, **kw):
    with pytest.raises(ConfigError) as info:
        parse_config(data, **kw)
    lines = str(info.value).splitlines()
    assert len(lines) == len(info.value.problems)
    return lines


def test_default_file_is_the_paper_setup():
    cfg = load_config(DEFAULT_CONFIG)
    assert (cfg.curve.type, cfg.curve.radius_m) == ("dumbbell", 1.5)
    assert (cfg.control.phase_rate_rad_s, cfg.control.k_phi) == (0.2, 2.0)
    assert cfg.sim.agents == 10 and cfg.sim.duration_s == 40.0


@pytest.mark.parametrize(
    ("data", "key", "words"),
    [
        ({"curve": {"radius": 2.0}}, "curve.radius", "unknown key"),
        ({"controll": {}}, "controll", "unknown key"),
        ({"control": {"k_x": "four"}}, "control.k_x", "valid number"),
        ({"sim": {"agents": 2.5}}, "sim.agents", "valid integer"),
        ({"curve": {"type": "spiral"}}, "curve.type", "'dumbbell'"),
        ({"curve": {"centre_ned_m": [0, 0]}}, "curve.centre_ned_m", "3 numbers"),
        ({"curve": {"centre_ned_m": [0, 0, 0, 1]}}, "curve.centre_ned_m", "3 numbers"),
        ({"curve": {"centre_ned_m": [0, "a", -5]}}, "curve.centre_ned_m", "item 2"),
        ({"control": {"k_v": 3.0}}, "control.k_v", "k_v² > 4·k_x"),
        ({"control": {"k_x": -1.0}}, "control.k_x", "greater than 0"),
        ({"curve": {"radius_m": 0.4}}, "curve.radius_m", "comes within"),
        ({"curve": {"centre_ned_m": [0, 0, -2.0]}}, "curve.centre_ned_m", "lowest point"),
        ({"limits": {"speed_max_m_s": float("inf")}}, "limits.speed_max_m_s", "finite"),
        ({"drone": {"x": {}}}, "drone.x", "id"),
        ({"control": {"state_rate_hz": 2.0}}, "flight.neighbour_timeout_s", "4 state periods"),
        ({"control": {"state_rate_hz": 0.5}}, "control.state_rate_hz", "greater than or equal"),
        ({"zenoh": {"topology": "star"}}, "zenoh.topology", "'mesh' or 'router'"),
        ({"zenoh": {"routers": 2}}, "zenoh.routers", "zenoh.topology = \"router\""),
        ({"zenoh": {"topology": "router", "routers": 0}}, "zenoh.routers", "greater than"),
        ({"zenoh": {"topology": "router", "routers": 2, "config_file": "z.json5"}},
         "zenoh.routers", "loopback recipe"),
        ({"zenoh": {"topology": "router"}, "security": {"profile": "mtls"}}, "security.router",
         "--routers router"),
    ],
)
def test_each_bad_value_is_one_line_naming_the_key(data, key, words):
    lines = problems(data)
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"{key}: "), lines
    assert words in lines[0]


def test_all_problems_are_reported_at_once():
    lines = problems({"curve": {"typo": 1}, "control": {"k_v": "x"}})
    assert [ln.split(":")[0] for ln in lines] == ["curve.typo", "control.k_v"]


def test_per_drone_override_and_command_line_override():
    data = {"mavlink": {"url": "udpin://0.0.0.0:{port}"},
            "drone": {"2": {"mavlink": {"url": "serial:///dev/ttyAMA0:921600"}}}}
    assert parse_config(data, drone_id=1).mavlink.url == "udpin://0.0.0.0:{port}"
    assert parse_config(data, drone_id=2).mavlink.url == "serial:///dev/ttyAMA0:921600"
    assert parse_config(data, overrides={"sim": {"agents": 3}}).sim.agents == 3


@pytest.mark.parametrize("drone_id", [None, 1, 2])
def test_a_typo_in_any_drone_table_is_named_by_its_whole_path_whoever_loads(drone_id):
    data = {"drone": {"2": {"mavlink": {"ulr": "serial:///dev/ttyAMA0:921600"}},
                      "3": {"curve": {"radius_m": -1.0}}}}
    with pytest.raises(ConfigError) as err:
        parse_config(data, drone_id=drone_id)
    lines = str(err.value).splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("drone.2.mavlink.ulr: unknown key"), lines
    assert lines[1].startswith("drone.3.curve.radius_m: "), lines


def test_config_objects_are_frozen():
    cfg = parse_config({})
    with pytest.raises(Exception, match="frozen"):
        cfg.curve.radius_m = 3.0  # type: ignore[misc]


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[curve\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_a_swarm_packed_closer_than_the_minimum_separation_is_refused_with_a_radius_that_fits():
    import re

    ten = {"swarm": {"drones": list(range(1, 11))}}
    with pytest.raises(ConfigError) as info:
        parse_config(ten)
    (line,) = str(info.value).splitlines()
    assert line.startswith("curve.radius_m: 10 drones evenly spaced on the dumbbell")
    fits = float(re.search(r"a radius of ([\d.]+) m would fit", line).group(1))
    parse_config({**ten, "curve": {"radius_m": fits}})  # and it does
    parse_config({"swarm": {"drones": [1, 2, 3, 4, 5]}})  # 5 on the default curve: 1.65 m


CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SHIPPED = sorted(CONFIGS.glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_every_shipped_config_loads_for_each_of_its_drones(path):
    from companion.commands.args import check_ports
    from companion.link.autopilot.connect import mavlink_url

    cfg = load_config(path)
    for drone_id in cfg.swarm.drones or (1,):
        mine = load_config(path, drone_id=drone_id)
        check_ports(mine, drone_id, None)
        assert mavlink_url(mine, drone_id)


def test_the_px4_gazebo_config_follows_px4s_instance_convention():
    """PX4 instance i is MAV_SYS_ID i + 1 and sends its offboard link to 14540 + i (README
    "PX4 SITL (Gazebo) recipe"); each drone takes only its own system id."""
    from companion.link.autopilot.connect import mavlink_url

    path = CONFIGS / "px4-gazebo.toml"
    assert path in SHIPPED
    cfg = load_config(path)
    assert cfg.frame.mode == "geodetic"
    for drone_id in cfg.swarm.drones:
        mine = load_config(path, drone_id=drone_id)
        instance = drone_id - 1
        assert mavlink_url(mine, drone_id) == f"udpin://127.0.0.1:{14540 + instance}"
        assert mine.mavlink.system_id == instance + 1
