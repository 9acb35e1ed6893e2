"""Command line: ``caal demo | calibrate | check | simulate | label | evaluate | ablate | segment | view | intrinsics | target``.

Thin by design: parse arguments, open the source, call the pipeline, print, and map :class:`CaalError`
to one line on stderr and exit code 2. One module per command (``caal.cli.<command>``: ``add_arguments(parser)``
and ``run(args)``); only the command being run is imported, with its pipeline, so ``caal --help`` and a
command's ``--help`` import no numerical library they do not use. The choices of ``--format``, ``--method``
and ``--radar-preset`` come from the registries.
"""

from __future__ import annotations

import errno
import importlib
import sys

from caal import __version__
from caal.cli.args import Parser
from caal.cli.common import EXIT_BUG, EXIT_INPUT, EXIT_INTERRUPTED, EXIT_PIPE
from caal.errors import CaalError
from caal.memory import keep_freed_memory

#: (command, one-line help, description or None), in the order ``caal --help`` lists them; each has a module ``caal.cli.<command>``
COMMANDS = (
    ('demo', 'simulate a recording as a bag, calibrate from it, compare with the truth, label a simulated drive bag', None),
    ('calibrate', 'estimate T_cam_radar from a session folder, a recording or a bag', None),
    ('simulate', 'write a simulated session, recording, drive or bag with ground truth', None),
    ('label', 'label every radar scan of a recording, bag or data set from camera instance masks', None),
    ('check', 'check a calibration on drive data (with --masks) or on a target recording: flag a drift, estimate its correction',
     "Drive data (--masks): radar points of moving objects should fall inside the camera's instance masks; a drifted extrinsic"
     ' moves them out (rotation only). A target recording (no --masks): it is calibrated and the stored extrinsic tested '
     'against the result in rotation and translation. Exit code 0: no drift; 3: drift flagged (the correction is printed, and '
     'written with --out).'),
    ('evaluate', 'panoptic quality (PQ, SQ, RQ), IoU over all true instances, and the point figures of written labels', None),
    ('ablate', "scores of every preset of a method: the paper's Table IV (A0-A5, full), or robust's parts", None),
    ('segment', "instance masks with Mask2Former (optional extra: pip install 'caal[segment]')",
     'Runs a Mask2Former checkpoint from a local folder (never downloads). Get one on a machine with network access, e.g. '
     '`huggingface-cli download facebook/mask2former-swin-large-coco-instance --local-dir M2F`. PATH is a folder of images, a '
     'recording, a data set or a bag (masks are named after the image ids).'),
    ('view', 'review written labels (a Rerun recording, extra caal[view], or a static HTML page) or a calibration',
     'Labels (--labels): per frame the image, the masks, the radar points in 3D and in the image, coloured by class and '
     'instance, points the method removed (in a mask, unlabeled) or added (labeled off its mask), and confidence. A '
     'calibration (PATH a session, recording or bag, --calibration CALIB, --out): every board and reflector in 3D, per pose '
     "the image, the corners and the reflector's residual."),
    ('intrinsics', 'calibrate the camera (camera.yaml with per-parameter sigma) from board images or a bag', None),
    ('target', 'write the printable calibration board (PDF, exact scale) and its target.yaml', None),
)


def build_parser(command: str | None = None) -> Parser:
    """The parser of every command, or with ``command`` only that command's arguments (the others are listed with
    their help but not built: building one imports its module and the registries its choices come from)."""
    parser = Parser(prog="caal", description="4D radar-camera calibration and radar auto-labeling (4D-CAAL)")
    parser.add_argument("--version", action="version", version=f"caal {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for name, help_text, description in COMMANDS:
        p = sub.add_parser(name, help=help_text, description=description)
        if command is None or command == name:
            module = importlib.import_module(f"caal.cli.{name}")
            module.add_arguments(p)
            p.set_defaults(func=module.run)
    return parser


def _command_in(argv: list[str]) -> str:
    """The command ``argv`` names (its first word that is not an option), or "" when it names none."""
    return next((word for word in argv if not word.startswith("-")), "")


def main(argv: list[str] | None = None) -> int:
    """Run one command; user errors become one line and an exit code, a bug keeps its traceback.

    Without ``argv`` this is caal's own process (the console script, ``python -m caal``): it reads
    ``sys.argv`` and ends the process itself when the command is done (:func:`_end_process`).
    """
    if argv is not None:
        return _run(list(argv))
    keep_freed_memory()
    try:
        code = _run(sys.argv[1:])
    except SystemExit as exc:  # argparse's --help, --version and usage errors
        if not (exc.code is None or isinstance(exc.code, int)):
            raise
        code = exc.code or 0
    _end_process(code)
    return code  # only where the normal exit is needed (see _end_process)


def _end_process(code: int) -> None:
    """End caal's own process with ``code`` without Python's teardown of every module, when that is safe.

    The teardown frees the ~900 modules a command loads (numpy, SciPy, OpenCV), ~65 ms that nobody waits for.
    What the normal exit does that matters still happens: the atexit handlers run (a coverage tool's, Rerun's
    flush, multiprocessing's), then Python's and C's output buffers are flushed. It returns, for the normal exit,
    when a thread that is not a daemon still runs (the normal exit waits for it), when a profiler, a tracer
    (a debugger, coverage in trace mode) or ``python -i`` waits for the process's end, or when the interpreter
    has no ``atexit._run_exitfuncs``.
    """
    import atexit
    import os
    import threading

    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not threading.main_thread()):
        return
    if sys.getprofile() is not None or sys.gettrace() is not None or sys.flags.inspect:
        return
    run_exit_handlers = getattr(atexit, "_run_exitfuncs", None)
    if run_exit_handlers is None:
        return
    run_exit_handlers()
    for stream in (sys.stdout, sys.stderr, sys.__stdout__, sys.__stderr__):
        try:
            if stream is not None:  # None: started with the stream closed
                stream.flush()
        except (OSError, ValueError):  # a reader that left, a closed stream: nothing more reaches it
            pass
    try:  # what C code printed through stdio (OpenCV's and libjpeg's messages)
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass
    os._exit(code)


def _run(argv: list[str]) -> int:
    """Parse ``argv`` and run its command (see :func:`main`)."""
    args = build_parser(_command_in(argv)).parse_args(argv)
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler, not at interpreter exit
        return code
    except CaalError as exc:
        print(f"caal: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        resumes = args.command in RESUMABLE and (args.command != "ablate" or args.out)
        if resumes:
            said = "the finished frames are kept: rerun the same command to resume"
        elif args.command == "demo":
            said = f"the demo's output so far is in {args.out}; rerun with --force to start it again"
        else:
            said = "no file was left half-written (each is renamed into place only when complete)"
        print(f"caal: interrupted; {said}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # `caal ... | head`: the reader left; say nothing more
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_PIPE
    except OSError as exc:
        if exc.errno not in _ENVIRONMENT_ERRORS:  # not the machine's doing: a bug, keep its traceback
            return _internal_error()
        where = exc.filename if exc.filename is not None else getattr(args, "out", None) or getattr(args, "html", None)
        print(f"caal: error: {f'{where}: ' if where else ''}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_INPUT
    except Exception:
        return _internal_error()



#: commands whose batches resume where an interrupted run stopped
RESUMABLE = ("label", "segment", "ablate")

#: errors of the machine rather than of caal (a full disk, a read-only or vanished folder, no permission): one line
_ENVIRONMENT_ERRORS = {getattr(errno, name) for name in ("EACCES", "EPERM", "EROFS", "ENOSPC", "EDQUOT", "ENOENT", "ENOTDIR", "EISDIR",
                                                            "ENAMETOOLONG", "EIO", "EMFILE", "ENFILE", "ESTALE", "EXDEV") if hasattr(errno, name)}



def _internal_error() -> int:
    import traceback

    traceback.print_exc()
    print(f"caal: internal error: this is a bug in caal {__version__}, not a problem with your data; "
          "please report it with the command line and the traceback above", file=sys.stderr)
    return EXIT_BUG



if __name__ == "__main__":
    sys.exit(main())
