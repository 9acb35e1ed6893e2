"""`kill -9` during `caal label`, then a rerun: the outputs are byte-identical to a clean run.

A ``--frames``-frame simulated data set is labeled once cleanly (the reference), then ``caal label`` is
started again into a new folder and killed with SIGKILL once ``K`` label files exist, for three values of
``K``; each kill is followed by a rerun of the same command. Reported per kill point: the frames finished
before the kill, the frames the rerun skipped ("resumed"), whether frames finished before the kill were
left untouched (same modification times), whether every output equals the clean run's byte for byte
(the hidden manifest, the folder's marker ``.caal_output`` and ``report.md`` aside: those record the run itself,
its time and how many frames it resumed), and the rerun's wall time against the clean run's.

    python benchmarks/resume.py [--frames 2000] [--workers 2]
"""

from __future__ import annotations

import argparse
import filecmp
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from caal.io.manifest import MANIFEST_NAME
from caal.io.outputs import MARKER_NAME
from caal.sim.labeling_scene import LabelingSceneSpec, simulate_labeling_dataset


def label_command(data: Path, out: Path, workers: int) -> list[str]:
    return [sys.executable, "-m", "caal", "label", str(data), "--masks", str(data / "masks"), "--out", str(out), "--quiet", "--workers", str(workers)]


#: what records the run itself (its folder marker, its time and resumed count), not its labels: differs by design
RUN_RECORDS = {MANIFEST_NAME, MARKER_NAME, "report.md"}


def outputs(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name not in RUN_RECORDS)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="caal_resume_") as tmp:
        tmp = Path(tmp)
        data = tmp / "data"
        simulate_labeling_dataset(data, seed=4, spec=LabelingSceneSpec(num_frames=args.frames), progress=False)
        start = time.perf_counter()
        subprocess.run(label_command(data, tmp / "clean", args.workers), check=True, capture_output=True)
        clean_s = time.perf_counter() - start
        reference = outputs(tmp / "clean")
        print(f"{args.frames} simulated frames, caal label --workers {args.workers}; clean run {clean_s:.1f} s, {len(reference)} output files")
        print()
        print("| killed after | finished at the kill | rerun: resumed | finished frames untouched | outputs identical to the clean run (run records aside) | stale temporaries left | rerun [s] | rerun / clean |")
        print("|---|---|---|---|---|---|---|---|")
        for fraction in (0.1, 0.5, 0.9):
            out = tmp / f"killed_{fraction}"
            want = int(fraction * args.frames)
            proc = subprocess.Popen(label_command(data, out, args.workers), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
            while proc.poll() is None and (not out.exists() or sum(1 for _ in out.glob("*.label")) < want):
                time.sleep(0.005)
            os.killpg(proc.pid, signal.SIGKILL)  # the workers too
            proc.wait()
            finished = {p.name: p.stat().st_mtime_ns for p in out.glob("*.label")}
            recorded = set()
            if (out / MANIFEST_NAME).exists():
                for line in (out / MANIFEST_NAME).read_text().splitlines():
                    if '"frame"' in line and line.endswith("}"):
                        recorded.add(line.split('"frame": "')[1].split('"')[0] + ".label")
            stale = len(list(out.glob(".*.tmp*")))
            start = time.perf_counter()
            rerun = subprocess.run(label_command(data, out, args.workers), check=True, capture_output=True, text=True)
            rerun_s = time.perf_counter() - start
            resumed = next((line.split()[1] for line in rerun.stdout.splitlines() if line.startswith("resumed:")), "0")
            untouched = all((out / name).stat().st_mtime_ns == mtime for name, mtime in finished.items() if name in recorded)
            mismatch, errors = filecmp.cmpfiles(tmp / "clean", out, reference, shallow=False)[1:]
            identical = outputs(out) == reference and not mismatch and not errors
            print(f"| {100 * fraction:.0f} % | {len(finished)} labels ({len(recorded)} on record) | {resumed} | {untouched} | {identical} | "
                  f"{stale} before the rerun, {len(list(out.glob('.*.tmp*')))} after | {rerun_s:.1f} | {rerun_s / clean_s:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
