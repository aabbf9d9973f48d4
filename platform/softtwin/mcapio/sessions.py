"""The files of one recording: a single file, a split-session manifest or a folder.

Only names and the manifest JSON, never the inside of an MCAP file; info, recover and the replayer
all resolve a recording here, so a split session is one timeline everywhere.
"""

from __future__ import annotations

import json
from pathlib import Path

from .records import RecordingError

MANIFEST_SUFFIX = ".session.json"
ACTIVE_SUFFIX = ".active"


def _load_manifest(path: Path) -> list[Path]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise RecordingError(f"{path}: cannot read the session manifest ({e.strerror or e})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise RecordingError(f"{path}: not a valid session manifest (bad JSON: {e})") from None
    files = doc.get("files") if isinstance(doc, dict) else None
    if not isinstance(files, list) or not all(isinstance(f, str) for f in files):
        raise RecordingError(f"{path}: not a valid session manifest (no list of file names under 'files')")
    if not files:
        raise RecordingError(f"{path}: the session manifest lists no files")
    out: list[Path] = []
    for name in files:
        p = path.parent / name
        if p.is_file():
            out.append(p)
            continue
        active = p.with_name(p.name + ACTIVE_SUFFIX)
        if active.is_file():  # an unfinished session: the last file is still .active
            out.append(active)
            continue
        raise RecordingError(f"{path}: the session manifest lists {name}, which does not exist in {path.parent}")
    return out


def session_files(path: str | Path) -> list[Path]:
    """The files of one recording, in timeline order.

    - a single MCAP file (``.mcap``, ``.mcap.active`` or any other name): ``[path]``;
    - a split-session manifest ``NAME.session.json``: the files it lists (relative to the
      manifest's folder); a listed ``X.mcap`` that is missing but has an ``X.mcap.active``
      twin (an unfinished session) resolves to the ``.active`` file;
    - a folder: the files of its single manifest; without a manifest, every ``*.mcap`` file
      plus every ``*.mcap.active`` that has no finished twin, sorted by name (the split
      suffix ``-0000``, ``-0001``, ... sorts in order).

    Raises :class:`RecordingError` for a missing path, a bad manifest, a folder with several
    manifests or without any recording.
    """
    p = Path(path)
    if p.is_dir():
        manifests = sorted(p.glob("*" + MANIFEST_SUFFIX))
        if len(manifests) == 1:
            return _load_manifest(manifests[0])
        if len(manifests) > 1:
            names = ", ".join(m.name for m in manifests)
            raise RecordingError(f"{p}: the folder holds {len(manifests)} session manifests ({names}); "
                                 "name one of them")
        finished = {f.name for f in p.glob("*.mcap") if f.is_file()}
        files = [p / n for n in finished]
        for f in p.glob("*.mcap" + ACTIVE_SUFFIX):
            if f.is_file() and f.name[: -len(ACTIVE_SUFFIX)] not in finished:
                files.append(f)
        if not files:
            raise RecordingError(f"{p}: the folder holds no .mcap file and no session manifest")
        return sorted(files, key=lambda f: f.name)
    if p.name.endswith(MANIFEST_SUFFIX):
        if not p.exists():
            raise RecordingError(f"{p}: no such session manifest")
        return _load_manifest(p)
    if not p.exists():
        raise RecordingError(f"{p}: no such file or folder")
    if not p.is_file():
        raise RecordingError(f"{p}: not a regular file")
    return [p]
