"""Find machine paths (``/work/...``, ``/root``, ``/home/...``, a checkout or temp folder) in files.

``python tests/path_scan.py DIR... [--needle TEXT]...`` prints every hit and exits 1 if there is
one. Zip members (SB3 model zips) are scanned unpacked. Used by tests/test_registry.py on the
package data and a fresh leaderboard, and by tests/wheel_smoke.sh on the installed wheel's data
and the results it writes.
"""

from __future__ import annotations

import re
import sys
import zipfile
from collections.abc import Iterable
from pathlib import Path

PATTERN = re.compile(rb"(?<![\w.:/])/(?:work|root|home|tmp|Users)/[\w.+-]*")


def _blobs(path: Path) -> Iterable[tuple[str, bytes]]:
    data = path.read_bytes()
    yield str(path), data
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as z:
            for name in z.namelist():
                yield f"{path}!{name}", z.read(name)


def machine_paths(roots: Iterable[Path], needles: Iterable[str] = ()) -> list[str]:
    """``"file: match"`` for every absolute machine path (or ``needle``) found under ``roots``."""
    extra = [n.encode() for n in needles if n]
    hits = []
    for root in roots:
        files = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
        for f in files:
            if "__pycache__" in f.parts:
                continue
            for name, blob in _blobs(f):
                found = {m.group().decode(errors="replace") for m in PATTERN.finditer(blob)}
                found |= {n.decode() for n in extra if n in blob}
                hits += [f"{name}: {m}" for m in sorted(found)]
    return hits


if __name__ == "__main__":
    args, needles = [], []
    it = iter(sys.argv[1:])
    for a in it:
        if a == "--needle":
            needles.append(next(it))
        else:
            args.append(a)
    hits = machine_paths([Path(a) for a in args], needles)
    for h in hits:
        print(h)
    print(f"path scan: {len(hits)} machine paths in {', '.join(args)}")
    sys.exit(1 if hits else 0)
