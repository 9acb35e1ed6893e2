"""Which clock a bag topic's frame ids come from: the messages' header stamps or the bag's log time.

``--stamps header|log|auto`` (default ``auto``), for every topic or per kind (``--stamps radar=log`` or
``image=header,radar=log``). ``auto`` takes the header stamps unless they cannot be frame ids or do not
tell the capture time:

- a stamp is 0 (the driver never sets it: TI's ``ti_mmwave_rospkg``),
- stamps repeat or run backwards (frame ids must be unique and in order),
- they sit more than :data:`FAR_FROM_LOG_NS` from the log time (a sensor's own clock that is not
  synchronised with the recording computer: smartmicro stamps from the sensor's clock).

Then the log time is used and one line says so and why. The choice is made per topic from that topic's
own messages, so every command (segment, label, calibrate) gives a topic the same frame ids.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from caal.errors import CaalError

MODES = ("auto", "header", "log")
KINDS = ("image", "radar")
#: header stamps farther than this from the log time (median) are another clock: farther than any
#: transport delay, and than the radar-camera time offset calibrate estimates (time_offset.max_offset_s)
FAR_FROM_LOG_NS = 200_000_000


def parse_stamps(text: str | None) -> dict[str, str]:
    """``{kind: mode}`` for image and radar from ``--stamps`` text (``auto``, ``log``, ``radar=log,image=header``)."""
    modes = {kind: "auto" for kind in KINDS}
    if text is None:
        return modes
    for item in filter(None, (part.strip() for part in text.split(","))):
        kind, sep, mode = item.rpartition("=")
        kinds = [kind.strip()] if sep else list(KINDS)
        if mode.strip() not in MODES or any(k not in KINDS for k in kinds):
            raise CaalError(f"--stamps: cannot read {item!r}: give {'|'.join(MODES)} for every topic, or per kind e.g. radar=log,image=header")
        modes.update({k: mode.strip() for k in kinds})
    return modes


@dataclass(frozen=True)
class StampChoice:
    """What one topic's frame ids are.

    Attributes
    ----------
    used : "header" or "log"
    stamps_ns : (M,) int64 the frame ids, one per readable message in log order (strictly increasing)
    offset_ns : median of header stamp - log time over the messages (the sensor clock's offset plus the
        transport delay), or None where the header stamps are all 0
    reason : why the log time is used (auto), or None
    """

    used: str
    stamps_ns: np.ndarray
    offset_ns: int | None
    reason: str | None = None

    def line(self, topic: str) -> str | None:
        """The one line to tell the user, or None when header stamps are used as they are."""
        if self.used == "header":
            return None
        why = f": {self.reason}" if self.reason else ""
        return f"topic {topic}: frame ids are the bag's log time{why}"


def header_problem(header_ns: np.ndarray) -> str | None:
    """Why header stamps (M,) cannot be frame ids (zero, repeating, running backwards), or None."""
    header_ns = np.asarray(header_ns, dtype=np.int64)
    zeros = int(np.count_nonzero(header_ns == 0))
    if zeros:
        what = "all 0" if zeros == len(header_ns) else f"0 in {zeros} of {len(header_ns)} messages"
        return f"its header stamps are {what} (the driver does not set them)"
    step = np.diff(header_ns)
    if (step <= 0).any():
        at = int(np.flatnonzero(step <= 0)[0])
        order = "repeats" if step[at] == 0 else "runs backwards from"
        return f"header stamp {int(header_ns[at + 1])} {order} the previous message's ({int(header_ns[at])})"
    return None


def describe_offset(offset_ns: int) -> str:
    side = "behind" if offset_ns < 0 else "ahead of"
    return f"{abs(offset_ns) / 1e9:.3f} s {side}"


def choose_stamps(header_ns: np.ndarray, log_ns: np.ndarray, mode: str, topic: str, where=None) -> StampChoice:
    """The frame ids of one topic's messages from their header stamps (M,) and log times (M,), per ``mode``.

    Raises
    ------
    CaalError
        ``header`` with stamps that cannot be frame ids; log times that repeat where they are needed.
    """
    header_ns = np.asarray(header_ns, dtype=np.int64)
    log_ns = np.asarray(log_ns, dtype=np.int64)
    problem = header_problem(header_ns)
    nonzero = header_ns != 0
    offset = int(np.median(header_ns[nonzero] - log_ns[nonzero])) if nonzero.any() else None
    if mode == "header":
        if problem:
            raise CaalError(f"topic {topic}: {problem}; frame ids must be unique and in order: --stamps log (or auto) uses the bag's log time", where)
        return StampChoice("header", header_ns, offset)
    reason = None
    if mode == "auto":
        if problem is None and (offset is None or abs(offset) <= FAR_FROM_LOG_NS):
            return StampChoice("header", header_ns, offset)
        reason = problem or (f"its header stamps sit {describe_offset(offset)} the log time (the sensor's own clock, "
                             f"not synchronised with the recording computer's); --stamps header keeps them")
    step = np.diff(log_ns)
    if (step <= 0).any():
        at = int(np.flatnonzero(step <= 0)[0])
        raise CaalError(f"topic {topic}: {reason + '; and ' if reason else ''}its log time {int(log_ns[at + 1])} repeats "
                        f"the previous message's: neither clock gives unique frame ids", where)
    return StampChoice("log", log_ns, offset, reason)


def offsets_disagree(choices: dict[str, StampChoice], tolerance_ns: int) -> str | None:
    """A note with the offset when the topics' frame ids sit at offsets from the log clock (0 for a topic on the log
    time) that differ by more than the pairing tolerance (a sensor's clock is off, or one topic is much delayed), else None."""
    kept = {topic: c.offset_ns if c.used == "header" else 0 for topic, c in choices.items() if c.offset_ns is not None or c.used == "log"}
    if len(kept) < 2:
        return None
    (low_topic, low), (high_topic, high) = min(kept.items(), key=lambda kv: kv[1]), max(kept.items(), key=lambda kv: kv[1])
    if high - low <= tolerance_ns:
        return None
    return (f"the stamps of {high_topic} run {(high - low) / 1e6:.0f} ms ahead of {low_topic}'s, measured against the bag's log time "
            f"(more than the {tolerance_ns / 1e6:g} ms pairing tolerance): a sensor clock offset, or one topic delayed more in transport; "
            f"calibrate estimates a radar-camera time offset up to time_offset.max_offset_s (0.1 s), which label then pairs with")
