"""Reading ROS bags: PointCloud2 decoding speed, and a 1 GB bag streamed with flat memory.

1. Decoding: ``--points``-point clouds in the ars548 layout (float32 x y z v r, int8 RCS, float32 azimuth
   elevation) decoded into caal's RadarScan (fields -> float64 columns -> Cartesian + spherical,
   validated), against the read limit: copying the same bytes once (``bytes`` -> numpy).
2. Streaming: a bag of about ``--gigabytes`` GB (30 Hz CompressedImage at 1080p, 15 Hz radar) is read the
   way ``caal label`` reads it (index both topics, pair, then every scan) and the way ``caal calibrate``
   scans the image stream for still windows (every image decoded at 1/4 size), each in a fresh process:
   wall time, MB/s against reading the file's bytes, and peak resident memory against a process that only
   imports caal.

    python benchmarks/bag_reading.py [--gigabytes 1.0] [--storage mcap|sqlite3|ros1]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from caal.io.pointcloud2 import encode_fields
from caal.io.radar_layouts import PRESETS
from caal.io.rosbag_writer import BagWriter, preset_columns
from caal.model import RadarScan

IMAGE_TOPIC, RADAR_TOPIC = "/camera/image_raw/compressed", "/radar/points"
SUFFIX = {"mcap": ".mcap", "sqlite3": ".db3", "ros1": ".bag"}


def random_scan(rng, count: int, stamp: int) -> RadarScan:
    xyz = rng.uniform([1, -40, -3], [150, 40, 8], (count, 3))
    return RadarScan.from_cartesian(str(stamp), stamp, xyz, velocity_mps=rng.normal(0, 5, count), strength=rng.normal(0, 10, count), strength_kind="rcs_dbsm")


def decode_speed(points: int, repeats: int) -> None:
    from caal.io.pointcloud2 import decode_fields

    rng = np.random.default_rng(0)
    columns, datatypes = preset_columns(random_scan(rng, points, 1), "ars548")
    fields, data, step = encode_fields(columns, datatypes)
    layout = PRESETS["ars548"]
    best_decode = best_copy = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        scan = layout.scan(decode_fields(fields, data, points, 1, step, step * points), "1", 1)
        best_decode = min(best_decode, time.perf_counter() - start)
        start = time.perf_counter()
        np.frombuffer(data, np.uint8).copy()
        best_copy = min(best_copy, time.perf_counter() - start)
    assert scan.num_points == points
    print(f"PointCloud2 decode, {points} points x {step} bytes (ars548 layout), best of {repeats}:")
    print("| path | time per cloud [ms] | points/s | MB/s |")
    print("|---|---|---|---|")
    size_mb = len(data) / 1e6
    print(f"| read limit: copy the payload once | {1e3 * best_copy:.3f} | {points / best_copy:,.0f} | {size_mb / best_copy:,.0f} |")
    print(f"| caal: fields -> RadarScan (float64, spherical, checked) | {1e3 * best_decode:.3f} | {points / best_decode:,.0f} | {size_mb / best_decode:,.0f} |")
    print(f"caal / read limit: {best_decode / best_copy:.1f}x the time")


def write_big_bag(path: Path, gigabytes: float, points: int) -> tuple[int, int]:
    """A bag of about ``gigabytes``: 1080p JPEGs at 30 Hz (a few distinct noisy frames cycled), radar at 15 Hz."""
    rng = np.random.default_rng(1)
    jpegs = []
    for k in range(4):
        image = np.clip(rng.normal(120, 40, (1080, 1920, 3)), 0, 255).astype(np.uint8)
        jpegs.append(cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes())
    per_second = 30 * np.mean([len(j) for j in jpegs]) + 15 * 20 * points
    seconds = gigabytes * 1e9 / per_second
    images = scans = 0
    start_ns = 1_700_000_000_000_000_000
    with BagWriter(path) as writer:
        for k in range(int(seconds * 30)):
            stamp = start_ns + k * 33_333_333
            writer.image(IMAGE_TOPIC, stamp, jpeg=jpegs[k % len(jpegs)])
            images += 1
            if k % 2 == 0:
                writer.scan(RADAR_TOPIC, random_scan(rng, points, stamp + 5_000_000), "ars548")
                scans += 1
    return images, scans


CHILD = r"""
import json, resource, sys, time
from pathlib import Path
mode, path = sys.argv[1], Path(sys.argv[2])
import caal.sources, caal.sources.rosbag, caal.calibration.windows, caal.config  # imports count in the baseline
rss = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
if mode == "baseline":
    print(json.dumps({"peak_mb": rss()}))
    sys.exit()
from caal.sources import open_source
from caal.sources.base import SourceOptions
from caal.model import RigCalibration, CameraModel
import numpy as np
start = time.perf_counter()
if mode == "label":
    rig = RigCalibration(CameraModel(np.array([[1000.0, 0, 960], [0, 1000, 540], [0, 0, 1]]), np.zeros(5), 1920, 1080), np.eye(4))
    source = open_source(path, None, SourceOptions(calibration=rig))
    ids = source.frame_ids()
    after_index = rss()
    points = 0
    for k in range(0, len(ids), 64):
        for frame_id, frame in source.read_frames(ids[k:k + 64]):
            points += frame.num_points
    out = {"frames": len(ids), "points": points, "after_index_mb": after_index}
else:
    from caal.calibration.still_regions import RegionMotion
    from caal.config import WindowConfig
    source = open_source(path)
    config = WindowConfig()
    motion, count = RegionMotion(config), 0
    for image in source.images():  # the still-window pass: every image as a thumbnail, regions tested for motion
        motion.add(int(image.stamp_ns), image.gray(config.thumbnail_reduction))
        count += 1
    out = {"images": count}
out |= {"seconds": time.perf_counter() - start, "peak_mb": rss()}
print(json.dumps(out))
"""


def child(mode: str, path: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, mode, str(path)], capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def read_bytes_s(path: Path) -> float:
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    start = time.perf_counter()
    for file in files:
        with open(file, "rb") as handle:
            while handle.read(64 << 20):
                pass
    return time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--gigabytes", type=float, default=1.0)
    parser.add_argument("--radar-points", type=int, default=3000, help="points per scan in the big bag")
    parser.add_argument("--storage", default="mcap", choices=list(SUFFIX))
    args = parser.parse_args()
    decode_speed(args.points, args.repeats)
    if args.gigabytes <= 0:
        return 0
    with tempfile.TemporaryDirectory(prefix="caal_bigbag_") as tmp:
        path = Path(tmp) / f"big{SUFFIX[args.storage]}"
        start = time.perf_counter()
        images, scans = write_big_bag(path, args.gigabytes, args.radar_points)
        size = path.stat().st_size if path.is_file() else sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        print()
        print(f"streaming a {size / 1e9:.2f} GB {args.storage} bag ({images} CompressedImage 1080p, {scans} PointCloud2 of {args.radar_points} points; "
              f"written in {time.perf_counter() - start:.0f} s), each pass in a fresh process:")
        read_s = read_bytes_s(path)  # also warms the page cache for the passes below
        read_s = min(read_s, read_bytes_s(path))
        baseline = child("baseline", path)
        label = child("label", path)
        windows = child("windows", path)
        print("| pass | wall [s] | MB/s | peak RSS [MB] | over an idle caal process [MB] |")
        print("|---|---|---|---|---|")
        print(f"| read the file's bytes (page cache) | {read_s:.1f} | {size / 1e6 / read_s:,.0f} | | |")
        print(f"| idle process: python + caal imported | | | {baseline['peak_mb']:.0f} | 0 |")
        print(f"| caal label's reading: index + pair + {label['frames']} scans ({label['points']:,} points) | {label['seconds']:.1f} | "
              f"{size / 1e6 / label['seconds']:,.0f} | {label['peak_mb']:.0f} | {label['peak_mb'] - baseline['peak_mb']:.0f} |")
        print(f"| caal calibrate's still-window pass: {windows['images']} images decoded at 1/4 | {windows['seconds']:.1f} | "
              f"{size / 1e6 / windows['seconds']:,.0f} | {windows['peak_mb']:.0f} | {windows['peak_mb'] - baseline['peak_mb']:.0f} |")
        print(f"label pass peak after indexing {label['after_index_mb']:.0f} MB, after reading every scan {label['peak_mb']:.0f} MB (flat: the bag is never held)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
