"""The output policy as a table: every command that writes × every case of what is at its output path.

    python benchmarks/output_policy.py [--slow] [--markdown]

Cases (tests/output_cases.py, the same table tests/test_output_policy.py asserts):
- own kind: caal's own output of the command's kind is there (without --force; resumable batches resume);
- own kind --force: the same, with --force (replaced; a bag never);
- another kind --force: caal's output of another kind (a rig calibration, a camera.yaml) — never replaced;
- not caal's --force: a folder of someone's files, a file caal did not write — never replaced;
- inside an input: the output inside the command's input folder (a session, a data set);
- read-only: the output's folder on a read-only mount (root ignores file modes).

Each command runs as a subprocess (``python -m caal``), as a user would. The table gives the exit code, what
happened to what was at the path (or to the input), and whether stderr held a traceback. ``--slow`` also
replaces a previous demo (``caal demo --force`` runs the whole demo).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from output_cases import CASES, COMMANDS, expected_exit, has_rerun, make_fixtures, outcome, prepare, read_only, snapshot  # noqa: E402


def run(argv: list[str]) -> tuple[int, str]:
    done = subprocess.run([sys.executable, "-m", "caal", *argv], capture_output=True, text=True, timeout=600)
    return done.returncode, done.stderr


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--slow", action="store_true", help="also caal demo --force (the whole demo)")
    args = parser.parse_args()
    start = time.perf_counter()
    rows, wrong = [], 0
    with tempfile.TemporaryDirectory(prefix="caal-policy-") as tmp:
        root = Path(tmp)
        with contextlib.redirect_stdout(io.StringIO()):  # the fixtures' own commands print what they wrote
            fixtures = make_fixtures(root / "fixtures")
        for command in COMMANDS:
            if command.kind == "rerun recording" and not has_rerun():
                rows.append((command.name, "all", "-", "skipped: rerun-sdk not installed", ""))
                continue
            for number, case in enumerate(CASES):
                expected = expected_exit(command, case)
                if expected is None:
                    rows.append((command.name, case, "-", "n/a (reads no folder)", ""))
                    continue
                if command.slow and case == "own kind --force" and not args.slow:
                    rows.append((command.name, case, "-", "not run (--slow)", ""))
                    continue
                out, argv, guarded = prepare(command, case, fixtures, root / "cases" / f"{command.name.replace(' ', '_')}_{number}")
                before = snapshot(guarded) if guarded is not None else {}
                if case == "read-only":
                    with read_only(out.parent) as made:
                        code, err = run(argv) if made else (None, "")
                    if code is None:
                        rows.append((command.name, case, "-", "not run (no read-only mount here)", ""))
                        continue
                    what = "nothing written" if not out.exists() else "WRITTEN"
                else:
                    code, err = run(argv)
                    kept = (out / "previous.txt").exists() if command.folder and out.is_dir() else None
                    what = outcome(command, case, code, before, snapshot(guarded) if guarded is not None else {}, kept)
                traceback = "TRACEBACK" if "Traceback" in err else ""
                message = next((line for line in err.splitlines() if line.startswith("caal: error: ")), "").replace(f"{root}/", "")
                ok = code in expected and not traceback and what not in ("CHANGED", "WRITTEN") and "LOST" not in what
                wrong += not ok
                rows.append((command.name, case, str(code), what + ("" if ok else "  <-- NOT AS EXPECTED"), traceback or message[:110]))
    print("| command | case | exit | what happened to what was there | message (first line) |")
    print("|---|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(cell.replace("|", "/") for cell in row) + " |")
    print(f"\n{sum(r[2] != '-' for r in rows)} cells run in {time.perf_counter() - start:.0f} s; {wrong} not as expected")
    return 1 if wrong else 0


if __name__ == "__main__":
    sys.exit(main())
