"""Config loading: defaults, the shipped files, and errors that name field, unit and range."""

import pytest
import yaml

from gcs.config import (DEFAULT_CONFIG_PATH, Config, ConfigError, config_from_mapping, config_reference,
                        config_with, default_config, default_yaml, load_config)
from sim_bridge.config import SitlConfig, default_sitl_config, load_sitl_config, sitl_config_from_mapping


def test_default_file_is_the_defaults():
    assert load_sitl_config(DEFAULT_CONFIG_PATH) == default_sitl_config()
    assert load_config(DEFAULT_CONFIG_PATH) == default_config()
    assert DEFAULT_CONFIG_PATH.read_text() == default_yaml(SitlConfig), "regenerate configs/default.yaml"


def test_example_arena_config_loads():
    cfg = load_config(DEFAULT_CONFIG_PATH.parent / "arena_example.yaml")
    assert cfg.mavlink.url != default_config().mavlink.url


@pytest.mark.parametrize("data, needle", [
    ({"vehicle": {"a_max_mps2": -1}}, "vehicle.a_max_mps2 (m/s^2; range (0.0, 200.0])"),
    ({"vehicle": {"a_max_mps2": "fast"}}, "must be a number"),
    ({"vehicle": {"a_max_mps2": float("nan")}}, "must be finite"),
    ({"vehicle": {"jerk_max_mps3": [1, 2]}}, "vehicle.jerk_max_mps3 must have 3 elements"),
    ({"vehicle": {"a_min_mps2": 9.9}}, "a_min_mps2 (m/s^2) must be below g_mps2"),
    ({"vehicle": {"wings": 2}}, "unknown field vehicle.wings"),
    ({"mission": {"strategy": "fastest"}}, "one of middle, earliest, lowest_speed, largest_margin"),
    ({"arena": {"volume_min_m": [0, 0, 5]}}, "arena.volume_min_m[2]"),
    ({"arena": {"hover_point_m": [0, 0, 3.98]}}, "arena.hover_point_m[2] (z, m) must lie inside the volume, at least plan_margin_m"),
    ({"arena": {"volume_min_m": [-3, -3, 3.95]}}, "arena.plan_margin_m (0.05 m) leaves no room in z"),
    ({"arena": {"plan_margin_m": -0.01}}, "arena.plan_margin_m"),
    ({"arena": {"ned_from_arena": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]}}, "determinant"),
    ({"mavlink": {"target_system": 1.5}}, "whole number"),
    ({"sim": {"mocap": {"natnet_version": [2, 9]}}}, "natnet_version must be one of [3, 0], [3, 1], [4, 0], [4, 1], [4, 2]"),
    ({"sim": {"mocap": {"multicast_group": "10.0.0.1"}}}, "sim.mocap.multicast_group must be an IPv4 multicast address"),
    ({"natnet": {"multicast_group": "239.255.42"}}, "natnet.multicast_group must be an IPv4 multicast address"),
    ({"natnet": {"transport": "broadcast"}}, "one of auto, unicast, multicast"),
    ({"vehicle": []}, "vehicle must be a mapping"),
])
def test_errors_name_the_field(data, needle):
    with pytest.raises(ConfigError) as e:
        sitl_config_from_mapping(data)
    assert needle in str(e.value)


def test_file_errors(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config file"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("vehicle: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    part = tmp_path / "part.yaml"
    part.write_text(yaml.safe_dump({"vehicle": {"a_max_mps2": 20.0}}))
    cfg = load_config(part)
    assert cfg.vehicle.a_max_mps2 == 20.0 and cfg.arena == default_config().arena


def test_docs_config_reference_is_current():
    doc = (DEFAULT_CONFIG_PATH.parent.parent / "docs" / "config.md").read_text()
    assert config_reference(SitlConfig) in doc, "docs/config.md is stale: regenerate it from config_reference()"


def test_config_with_overrides_and_validates():
    cfg = config_with(default_config(), natnet__command_port=1600, vehicle__thrust_map__kind="quadratic")
    assert cfg.natnet.command_port == 1600 and cfg.vehicle.thrust_map.kind == "quadratic"
    with pytest.raises(ConfigError, match="unknown field natnet.cmd_port"):
        config_with(default_config(), natnet__cmd_port=1)
    with pytest.raises(ConfigError, match="natnet.command_port"):
        config_with(default_config(), natnet__command_port=70000)


@pytest.mark.parametrize("path", sorted(p for p in DEFAULT_CONFIG_PATH.parent.glob("*.yaml")
                                         if not p.name.startswith("faults_")),  # fault profiles: test_faults_impair
                         ids=lambda p: p.name)
def test_every_shipped_config_loads(path):
    load_sitl_config(path)
    load_config(path)


def test_the_controller_passes_over_the_simulator_section():
    """gcs fly reads only its own sections; the sim section is the simulator's to validate."""
    data = {"vehicle": {"a_max_mps2": 20.0}, "sim": {"mocap": {"rate_hz": 360.0}}}
    cfg = config_from_mapping(data)
    assert type(cfg) is Config and not hasattr(cfg, "sim") and cfg.vehicle.a_max_mps2 == 20.0
    full = sitl_config_from_mapping(data)
    assert full.sim.mocap.rate_hz == 360.0 and full.vehicle == cfg.vehicle
    with pytest.raises(ConfigError, match="unknown field sim.mocap.rate"):
        sitl_config_from_mapping({"sim": {"mocap": {"rate": 1}}})
    with pytest.raises(ConfigError, match="unknown field simulator"):
        config_from_mapping({"simulator": {}})


def test_overrides_keep_the_schema():
    cfg = config_with(default_sitl_config(), sim__mocap__rate_hz=240.0)
    assert isinstance(cfg, SitlConfig) and cfg.sim.mocap.rate_hz == 240.0
