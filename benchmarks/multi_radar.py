"""Several radars on one rig: each ``T_cam_radar_i`` and the radar-to-radar transforms against the simulator's truth.

Each session is a simulated rig with a front radar (``radar/``) and two corner radars (``radar_2/`` left,
``radar_3/`` right, ~30 deg outwards, each seeing the poses inside its own field of view), 24 poses,
2 images and 3 scans per pose per radar. ``caal calibrate --radar-dir radar --radar-dir radar_2
--radar-dir radar_3`` calibrates them jointly; the table gives every radar's error alone (its own
calibration, the same board detections) and after the joint refinement, the radar-to-radar transforms'
errors, and how often the truth falls inside the reported covariance's 68 / 95 % regions (6-DoF
chi-square: 7.04 / 12.59), with each radar's poses' scatter about the joint fit in its covariance (the
default) and with the noise model's alone (``scatter_inflation=False``: the "before"), in the same run.

    python benchmarks/multi_radar.py [--sessions 12] [--seed 700]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from caal.calibration.multi_radar import calibrate_radars
from caal.geometry import invert_transform, matrix_to_rvec, rotation_angle_deg
from caal.sim.calibration_session import SessionSpec, simulate_calibration_session
from caal.sources.base import SourceOptions

NAMES = ["radar", "radar_2", "radar_3"]
CHI2_6 = (7.04, 12.59)


def errors(T_true: np.ndarray, T: np.ndarray) -> tuple[float, float]:
    return rotation_angle_deg(T_true[:3, :3], T[:3, :3]), 100 * float(np.linalg.norm(T_true[:3, 3] - T[:3, 3]))


def mahalanobis2(T_true: np.ndarray, T: np.ndarray, covariance: np.ndarray) -> float:
    """Squared Mahalanobis distance of the truth, in the convention of the covariance (left rotation, then translation)."""
    d = np.concatenate([matrix_to_rvec(T_true[:3, :3] @ T[:3, :3].T), T_true[:3, 3] - T[:3, 3]])
    return float(d @ np.linalg.solve(covariance, d))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=12)
    parser.add_argument("--seed", type=int, default=700)
    args = parser.parse_args()
    rows = {f"{n} in camera": [] for n in NAMES} | {f"{b} in {NAMES[0]}": [] for b in NAMES[1:]}
    used = {n: [] for n in NAMES}
    seconds = []
    with tempfile.TemporaryDirectory(prefix="caal_rig_") as tmp:
        for k in range(args.sessions):
            session = Path(tmp) / f"rig{k}"
            simulate_calibration_session(session, args.seed + k, SessionSpec(extra_radars=2), progress=False)
            truth = {n: np.array(T) for n, T in yaml.safe_load((session / "truth.yaml").read_text())["radars"].items()}
            start = time.perf_counter()
            rig = calibrate_radars(session, NAMES, SourceOptions(), progress=False)
            seconds.append(time.perf_counter() - start)
            plain = calibrate_radars(session, NAMES, SourceOptions(), progress=False, scatter_inflation=False)
            for name, result, alone, before in zip(NAMES, rig.results, rig.separate, plain.results):
                rows[f"{name} in camera"].append((*errors(truth[name], alone), *errors(truth[name], result.T_cam_radar), mahalanobis2(truth[name], result.T_cam_radar, result.covariance),
                                                  mahalanobis2(truth[name], before.T_cam_radar, before.covariance), result.extra["rig"]["scatter_factor"]))
                used[name].append(len(result.used))
            for (a, b), (T_ab, covariance) in rig.radar_to_radar.items():
                true_ab = invert_transform(truth[a]) @ truth[b]
                alone_ab = invert_transform(rig.separate[NAMES.index(a)]) @ rig.separate[NAMES.index(b)]
                before_ab, before_covariance = plain.radar_to_radar[(a, b)]
                rows[f"{b} in {a}"].append((*errors(true_ab, alone_ab), *errors(true_ab, T_ab), mahalanobis2(true_ab, T_ab, covariance),
                                            mahalanobis2(true_ab, before_ab, before_covariance), np.nan))
    print(f"{args.sessions} simulated 3-radar rigs (front + two corner radars yawed ~30 deg out), 24 poses; "
          f"poses used per radar (mean): {', '.join(f'{n} {np.mean(used[n]):.1f}' for n in NAMES)}; {np.mean(seconds):.1f} s per rig")
    print()
    print("| transform | alone: rotation [deg] | alone: translation [cm] | joint: rotation [deg] | joint: translation [cm] | joint, worst: rot / trans "
          "| truth in 68 % / 95 % region | the same, noise model alone | scatter factor (mean) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for title, values in rows.items():
        v = np.array(values)
        inside = [100 * np.mean(v[:, 4] <= c) for c in CHI2_6]
        before = [100 * np.mean(v[:, 5] <= c) for c in CHI2_6]
        factor = f"{np.mean(v[:, 6]):.2f}" if np.isfinite(v[:, 6]).all() else "-"
        print(f"| {title} | {v[:, 0].mean():.3f} | {v[:, 1].mean():.2f} | {v[:, 2].mean():.3f} | {v[:, 3].mean():.2f} | {v[:, 2].max():.3f} / {v[:, 3].max():.2f} "
              f"| {inside[0]:.0f} % / {inside[1]:.0f} % | {before[0]:.0f} % / {before[1]:.0f} % | {factor} |")
    print("(errors are means over the rigs; 'alone' composes the radars' separate calibrations)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
