"""Radar driver layouts: axis conventions, per-field units, detection that never drops a velocity field, the
drivers' field-name generations, ARS548's filled-entry count and sensor_msgs/PointCloud channels."""

import itertools
from types import SimpleNamespace

import numpy as np
import pytest

from caal.errors import CaalError
from caal.io.radar_layouts import VELOCITY_LIKE, axes_matrix, parse_radar_fields, resolve_layout
from caal.io.ros_messages import ARS548_DETECTIONS_TYPE, POINTS_TYPE, radar_field_names, scan_from_message

#: where each letter points in x forward, y left, z up
_DIRECTION = {"f": (1, 0, 0), "b": (-1, 0, 0), "l": (0, 1, 0), "r": (0, -1, 0), "u": (0, 0, 1), "d": (0, 0, -1)}


def _conventions():
    for letters in itertools.permutations("flu"):
        for signs in itertools.product((0, 1), repeat=3):
            flip = {"f": "b", "l": "r", "u": "d"}
            yield "".join(flip[c] if s else c for c, s in zip(letters, signs))


def test_every_axis_convention_reads_back_the_points():
    rng = np.random.default_rng(0)
    truth = rng.uniform([1, -5, -2], [30, 5, 2], (40, 3))
    conventions = list(_conventions())
    assert len(conventions) == 48
    right_handed = 0
    for axes in conventions:
        basis = np.array([_DIRECTION[c] for c in axes], float)  # row k: where the message's axis k points
        published = truth @ basis.T  # the coordinate along each of the message's axes
        layout = parse_radar_fields(f"x=a,y=b,z=c,axes={axes}")
        scan = layout.scan({"a": published[:, 0], "b": published[:, 1], "c": published[:, 2]}, "1", 1)
        np.testing.assert_allclose(scan.xyz_radar_m, truth, atol=1e-12)
        handed = np.linalg.det(basis) > 0
        right_handed += handed
        assert (layout.note == "") == handed, (axes, layout.note)
    assert right_handed == 24


def test_camera_like_axes_by_hand():
    """A point 5 m ahead, 1 m left, 2 m up is (x -1, y -2, z 5) in x right, y down, z forward."""
    layout = parse_radar_fields("x=x,y=y,z=z,axes=rdf")
    scan = layout.scan({"x": np.array([-1.0]), "y": np.array([-2.0]), "z": np.array([5.0])}, "1", 1)
    np.testing.assert_allclose(scan.xyz_radar_m, [[5.0, 1.0, 2.0]])
    np.testing.assert_allclose(axes_matrix("rdf") @ [-1, -2, 5], [5, 1, 2])


@pytest.mark.parametrize("axes, needle", [("ffu", "same axis"), ("xyz", "three letters"), ("fl", "three letters")])
def test_bad_axes(axes, needle):
    with pytest.raises(CaalError, match=needle):
        parse_radar_fields(f"x=x,y=y,z=z,axes={axes}")


def test_each_angle_its_own_unit():
    layout = parse_radar_fields("range=r,azimuth=alpha:deg,elevation=beta:rad")
    scan = layout.scan({"r": np.array([10.0]), "alpha": np.array([30.0]), "beta": np.array([0.1])}, "1", 1)
    np.testing.assert_allclose(scan.spherical, [[10.0, np.radians(30.0), 0.1]])
    np.testing.assert_allclose(scan.xyz_radar_m, [[10 * np.cos(0.1) * np.cos(np.radians(30)), 10 * np.cos(0.1) * np.sin(np.radians(30)), 10 * np.sin(0.1)]])


@pytest.mark.parametrize("velocity", VELOCITY_LIKE)
def test_a_velocity_like_field_is_never_dropped(velocity):
    if velocity == "velocity":  # x y z intensity velocity is TI's own cloud (mmWaveCloudType)
        assert resolve_layout(["x", "y", "z", "intensity", velocity]).name == "ti-mmwave"
    layout = resolve_layout(["x", "y", "z", "intensity", velocity])
    assert layout.velocity == velocity
    assert resolve_layout(["x", "y", "z", "intensity", velocity.upper()]).velocity == velocity.upper()


def test_an_xyzi_cloud_with_doppler_is_not_taken_for_ti():
    layout = resolve_layout(["x", "y", "z", "intensity", "doppler"])  # e.g. 4DRadarSLAM's RadarPointCloudType
    assert layout.name == "generic" and layout.velocity == "doppler" and "--radar-fields" in layout.note
    multi = resolve_layout(["x", "y", "z", "intensity", "doppler", "classification"])  # NCUT Multi-ARS548: intensity is the RCS
    assert multi.name == "ars548" and multi.strength_kind == "rcs_dbsm"
    ti = resolve_layout(["x", "y", "z", "intensity"])
    assert ti.name == "ti-mmwave" and ti.velocity is None and "RadarScan" in ti.note and ti.strength_kind == "power_db"


def test_several_velocity_fields_are_refused():
    with pytest.raises(CaalError, match="doppler, velocity"):
        resolve_layout(["x", "y", "z", "doppler", "velocity"])
    with pytest.raises(CaalError, match="several velocity-like"):
        resolve_layout(["x", "y", "z", "intensity", "doppler", "vr"], preset="ti-mmwave")


def test_fields_of_two_presets_name_both():
    names = ["x", "y", "z", "v", "r", "RCS", "azimuth", "elevation", "radial_speed", "power", "noise", "snr"]
    with pytest.raises(CaalError, match=r"several presets \(ars548, smartmicro\).*--radar-preset"):
        resolve_layout(names)
    assert resolve_layout(names, preset="smartmicro").velocity == "radial_speed"


def test_smartmicro_generations():
    """Before 2022-11 the node put the RCS into the field named power (RCS held the noise); later names match values."""
    old = resolve_layout(["x", "y", "z", "radial_speed", "RCS", "Noise", "power"])
    assert (old.name, old.strength, old.strength_kind) == ("smartmicro", "power", "rcs_dbsm")
    middle = resolve_layout(["x", "y", "z", "radial_speed", "RCS", "Noise", "power", "snr"])
    assert (middle.name, middle.strength) == ("smartmicro", "RCS")
    current = resolve_layout(["x", "y", "z", "radial_speed", "power", "rcs", "noise", "snr", "azimuth_angle", "elevation_angle", "range"])
    assert (current.name, current.strength) == ("smartmicro", "rcs")


def test_oculii_is_forward_left_up():
    layout = resolve_layout(["x", "y", "z", "Doppler", "Range", "Power", "Alpha", "Beta"])
    assert (layout.name, layout.axes, layout.velocity, layout.strength) == ("oculii", "flu", "Doppler", "Power")


def test_fields_named_that_the_message_lacks():
    with pytest.raises(CaalError, match="'speed'.*they have x, y, z, doppler"):
        resolve_layout(["x", "y", "z", "doppler"], fields="x=x,y=y,z=z,velocity=speed")


def _detection(**values):
    names = ("f_azimuthangle", "f_elevationangle", "f_range", "f_rangerate", "s_rcs", "u_invalidflags")
    return SimpleNamespace(**{n: values.get(n, 0) for n in names}, __dataclass_fields__={n: None for n in names})


def test_ars548_detection_list_reads_only_the_filled_entries():
    filled = [_detection(f_range=10.0 + k, f_azimuthangle=0.1 * k, f_elevationangle=0.01, f_rangerate=-1.0 * k, s_rcs=5 + k) for k in range(3)]
    msg = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=1, nanosec=0), frame_id="ARS_548"),
                          list_detections=filled + [_detection() for _ in range(797)], list_numofdetections=3,
                          __dataclass_fields__={"header": None, "list_detections": None, "list_numofdetections": None})
    layout = resolve_layout(radar_field_names(msg, ARS548_DETECTIONS_TYPE))
    assert layout.name == "ars548" and layout.count == "list_numofdetections"
    scan = scan_from_message(msg, ARS548_DETECTIONS_TYPE, layout, "test")
    assert scan.num_points == 3  # not 800: no phantom points at the origin
    np.testing.assert_allclose(scan.spherical, [[10.0, 0.0, 0.01], [11.0, 0.1, 0.01], [12.0, 0.2, 0.01]], atol=1e-12)
    np.testing.assert_allclose(scan.velocity_mps, [0.0, -1.0, -2.0])
    np.testing.assert_allclose(scan.strength, [5, 6, 7])
    msg.list_numofdetections = 801
    with pytest.raises(CaalError, match="801"):
        scan_from_message(msg, ARS548_DETECTIONS_TYPE, layout, "test")


def _point_cloud(names, count=4):
    rng = np.random.default_rng(1)
    xyz = rng.uniform(1, 10, (count, 3)).astype(np.float32)
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=1, nanosec=0), frame_id="radar"),
                           points=[SimpleNamespace(x=float(a), y=float(b), z=float(c)) for a, b, c in xyz],
                           channels=[SimpleNamespace(name=n, values=np.full(count, float(k + 1), np.float32)) for k, n in enumerate(names)]), xyz


def test_point_cloud_channels_by_name_and_by_index():
    msg, xyz = _point_cloud(["Doppler", "Range", "Power", "Alpha", "Beta"])
    names = radar_field_names(msg, POINTS_TYPE)
    assert names == ["x", "y", "z", "Doppler", "Range", "Power", "Alpha", "Beta"]
    scan = scan_from_message(msg, POINTS_TYPE, resolve_layout(names), "test")
    np.testing.assert_allclose(scan.xyz_radar_m, xyz)
    np.testing.assert_allclose(scan.velocity_mps, 1.0)  # channel 0
    np.testing.assert_allclose(scan.strength, 3.0)  # channel 2
    unnamed, _ = _point_cloud(["", "", "", "", ""])
    layout = resolve_layout(radar_field_names(unnamed, POINTS_TYPE))
    assert layout.name == "oculii" and (layout.velocity, layout.strength) == ("channel0", "channel2")
    with pytest.raises(CaalError, match="'speed'.*Doppler, Range, Power"):
        resolve_layout(names, fields="x=x,y=y,z=z,velocity=speed")
    other, _ = _point_cloud(["intensity", "doppler", "rcs"])  # not Oculii's: read by its names, channel 0 is not taken for Doppler
    assert resolve_layout(radar_field_names(other, POINTS_TYPE)).velocity == "doppler"
    empty, _ = _point_cloud(["Doppler", "Range", "Power"], count=0)
    assert radar_field_names(empty, POINTS_TYPE) == []  # no points tell nothing of the layout


def test_radar_fields_match_any_case_and_axes_need_xyz():
    layout = resolve_layout(["X", "Y", "Z", "Doppler"], fields="x=x,y=y,z=z,velocity=doppler")
    assert (layout.x, layout.velocity) == ("X", "Doppler")
    with pytest.raises(CaalError, match="axes= applies to x="):
        parse_radar_fields("range=r,azimuth=a,elevation=e,axes=rdf")


def test_ti_velocities_pair_repeats_in_order_and_ignore_a_stale_frame():
    """Two detections in one cell (same x, y, z, two Doppler bins) pair in order; the RadarScans of a frame whose cloud
    is missing (before the last point_id reset) and the ROS 2 driver's repeated messages are not used."""
    from caal.io.ros_messages import ti_velocities

    xyz = np.float32(np.random.default_rng(0).uniform(1, 9, (5, 3))).astype(np.float64)
    xyz[3] = xyz[1]
    message = lambda i, v: SimpleNamespace(point_id=i, x=float(xyz[i, 0]), y=float(xyz[i, 1]), z=float(xyz[i, 2]), velocity=v)  # noqa: E731
    stale = [message(i, -9.0) for i in range(5)]
    current = [m for i in range(5) for m in (message(i, 0.5 * i), message(i, 0.5 * i))]
    velocity, unmatched = ti_velocities(xyz, stale + current)
    np.testing.assert_allclose(velocity, [0.0, 0.5, 1.0, 1.5, 2.0])
    assert unmatched == 0
    velocity, unmatched = ti_velocities(xyz, current[:6])  # the last two points' messages were dropped
    np.testing.assert_allclose(velocity, [0.0, 0.5, 1.0, 0.0, 0.0])
    assert unmatched == 2
