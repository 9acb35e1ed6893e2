import pytest

from caal.config import CalibrationConfig, load_calibration_config
from caal.errors import CaalError


def test_defaults_are_table_ii():
    radar = CalibrationConfig().radar
    assert (radar.range_min_m, radar.range_max_m) == (3.0, 15.0)
    assert radar.velocity_max_mps == 0.5
    assert radar.rcs_min_dbsm == 10.0
    assert (radar.dbscan_eps_m, radar.dbscan_min_points) == (0.3, 3)


def test_yaml_then_set_overrides(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("radar:\n  rcs_min_dbsm: 12\n  dbscan_min_points: 4\nsolver:\n  min_poses: 6\n")
    config = load_calibration_config(path, ["radar.rcs_min_dbsm=14.5", "camera.search_scales=0.5,1"])
    assert config.radar.rcs_min_dbsm == 14.5  # --set wins over the file
    assert config.radar.dbscan_min_points == 4 and isinstance(config.radar.dbscan_min_points, int)
    assert config.solver.min_poses == 6
    assert config.camera.search_scales == (0.5, 1.0)
    assert config.radar.range_max_m == 15.0  # untouched default


@pytest.mark.parametrize(
    "items, message",
    [
        (["radar.rcs_min=3"], "unknown config key 'rcs_min'"),
        (["radr.rcs_min_dbsm=3"], "unknown config key 'radr'"),
        (["radar.rcs_min_dbsm=loud"], "cannot use"),
        (["radar.dbscan_min_points=2.5"], "cannot use"),
        (["radar.range_max_m=nan"], "cannot use"),
        (["no_equals_sign"], "section.key=value"),
    ],
)
def test_bad_overrides_are_one_line_errors(items, message):
    with pytest.raises(CaalError, match=message):
        load_calibration_config(None, items)


def test_malformed_yaml_names_the_file(tmp_path):
    path = tmp_path / "cfg.yaml"
    path.write_text("radar: [unclosed\n")
    with pytest.raises(CaalError, match="malformed YAML") as info:
        load_calibration_config(path)
    assert str(path) in str(info.value)
