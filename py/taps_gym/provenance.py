"""What a result is a result of: hashes of suites and scenarios, and of the agents' files.

A leaderboard result carries the hash of the suite it ran (:func:`suite_hash`: the resolved
scenario specs, every option with its default, and the package version, since the model is
the package's), each agent's origin (:func:`agent_origin`: built in, a shipped policy, or a
file with its SHA-256 and manifest), the seeds and the plant. Two results can be merged into
one page only when their suite hashes agree (``taps leaderboard --merge``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

from taps_gym.scenarios import ScenarioSpec, Suite

__all__ = ["agent_origin", "file_digest", "scenario_hash", "scenario_record", "suite_hash"]


def _version() -> str:
    import taps_gym

    return str(taps_gym.__version__)


def scenario_record(spec: ScenarioSpec) -> dict[str, Any]:
    """Everything that defines a scenario's episodes, as plain JSON values, keys sorted.

    The seeds a suite declares are left out: a result names the seeds it ran.
    """
    record = dataclasses.asdict(spec)
    record.pop("seeds", None)
    record["fit_window"] = list(spec.fit_window)
    return json.loads(json.dumps(record, sort_keys=True, default=str))


def _digest(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def scenario_hash(spec: ScenarioSpec) -> str:
    """The hash of one resolved scenario and the package version (16 hex digits)."""
    return _digest({"scenario": scenario_record(spec), "taps_gym": _version()})


def suite_hash(suite: Suite) -> str:
    """The hash of a suite's resolved scenarios, in order, and the package version (16 hex digits).

    The suite's name and file path are not part of it: the same scenarios from another file
    are the same suite.
    """
    return _digest({"scenarios": [scenario_record(s) for s in suite], "taps_gym": _version()})


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def agent_origin(name: str, files: dict[str, Path] | None = None, **extra: Any) -> dict[str, Any]:
    """Where an agent comes from: its spec, and each file it loads by name with its SHA-256
    (no machine path: the file's name only)."""
    out: dict[str, Any] = {"spec": name}
    if files:
        out["files"] = {label: {"name": Path(p).name, "sha256": file_digest(p)} for label, p in files.items()}
    out.update({k: v for k, v in extra.items() if v is not None})
    return out
