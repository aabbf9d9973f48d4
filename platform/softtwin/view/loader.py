"""`rerun-loader-softtwin`: Rerun's external data loader for softtwin recordings.

Rerun (the viewer, `rerun FILE`, File > Open, drag and drop, `log_file_from_path`) runs every
executable on PATH named ``rerun-loader-*`` with the file path and ``--recording-id ID`` (and other
``DataLoaderSettings`` flags, ignored here) and reads Rerun data from its stdout. A softtwin MCAP is
converted with the softtwin blueprint (the same `Converter` as `softtwin view`), and so is a split
session's manifest (``NAME.session.json``, the whole session as one timeline); anything else exits
with 66, Rerun's "not mine", and one line on stderr saying why, so Rerun's own loaders take it.

Measured with rerun-sdk 0.41: Rerun runs external loaders only for files none of its built-in importers
claims by extension, so for ``.mcap`` (its own MCAP importer) it does not call this loader, while for a
session manifest it does. `softtwin view FILE.mcap` (and this executable run by hand, piped into
``rerun -``) give the twin from an ``.mcap``.

`claim(path)` is the pure-ish decision (it reads the file's head and index only); `main` is the shell.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from softtwin.keys import parse_data_key
from softtwin.mcapio.records import MAGIC, RecordingError
from softtwin.mcapio.sessions import MANIFEST_SUFFIX
from softtwin.replay.timeline import Timeline

NOT_MINE = 66  # rerun: EXTERNAL_DATA_LOADER_INCOMPATIBLE_EXIT_CODE
PROG = "rerun-loader-softtwin"


@dataclass(frozen=True)
class Claim:
    """Whether the file is a softtwin recording this loader converts, and if not, why."""

    mine: bool
    reason: str = ""


def claim(path: Path) -> Claim:
    """A softtwin recording: a readable, finished MCAP (or a split session's manifest) with at least one
    softtwin data channel."""
    # lazy: pulls in PIL, pyarrow, rerun
    from softtwin.view.convert import softtwin_topics

    if not path.is_file():
        return Claim(False, f"{path}: not a file")
    if not path.name.endswith(MANIFEST_SUFFIX):
        try:
            with open(path, "rb") as f:
                head = f.read(len(MAGIC))
        except OSError as exc:
            return Claim(False, f"{path}: cannot read it ({exc.strerror})")
        if head != MAGIC:
            return Claim(False, f"{path}: not an MCAP file")
    try:
        timeline = Timeline([path])
    except RecordingError as exc:
        return Claim(False, f"not a readable MCAP recording: {exc}")
    except Exception as exc:  # the MCAP reader's own errors on a damaged index
        return Claim(False, f"{path}: not a readable MCAP recording ({type(exc).__name__}); `softtwin recover` "
                            f"can repair a truncated one")
    try:
        if not softtwin_topics(timeline.topics()):
            return Claim(False, f"{path}: an MCAP file without softtwin streams")
    finally:
        timeline.close()
    return Claim(True)


@dataclass(frozen=True)
class LoaderArgs:
    path: Path
    recording_id: str | None = None


def load(args: LoaderArgs, out=None) -> int:
    """Convert `args.path` to Rerun data on stdout (or `out`, a RecordingStream sink for tests); exit code."""
    # lazy: pulls in rerun
    import rerun as rr

    # lazy: pulls in PIL, pyarrow, rerun
    from softtwin.view.blueprint import APP_ID, blueprint_for

    # lazy: pulls in PIL, pyarrow, rerun
    from softtwin.view.convert import camera_projector, convert

    verdict = claim(args.path)
    if not verdict.mine:
        print(f"{PROG}: {verdict.reason}; leaving it to Rerun's own loaders", file=sys.stderr)
        return NOT_MINE
    timeline = Timeline([args.path])
    try:
        meta = timeline.session_metadata()
        rec = rr.RecordingStream(APP_ID, recording_id=args.recording_id or meta.get("session_id") or None)
        robots = tuple(sorted({p[0] for p in map(parse_data_key, timeline.topics()) if p is not None}))
        rec.stdout(default_blueprint=blueprint_for(meta.get("profile"), robots))
        stats = convert(timeline, rec, progress=False, project=camera_projector(timeline))
        rec.flush()
    except Exception as exc:
        print(f"{PROG}: {args.path}: conversion failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    finally:
        timeline.close()
    print(f"{PROG}: {args.path}: {stats.messages} messages in {stats.wall_s:.2f} s", file=sys.stderr)
    return 0
