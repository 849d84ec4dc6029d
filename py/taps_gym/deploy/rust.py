"""The Rust deploy runtime (`taps-deploy`, crate ``deploy/``) from Python.

The binary needs no Python at run time; this module only finds it and builds its
command line from ``taps deploy``'s options, so the CLI, the harness and the
benchmarks run the one Rust implementation of the codec, supervisor and estimator.

Where the binary comes from, first match:

1. ``$TAPS_DEPLOY_BIN``;
2. ``target/release/taps-deploy`` then ``target/debug/taps-deploy`` in the source
   checkout (``cargo build --release -p taps-deploy``; ``cargo test`` builds the debug one);
3. ``taps-deploy`` on ``PATH``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path

__all__ = ["EXIT_CODES", "BinaryNotFound", "deploy_command", "find_binary", "run"]

#: The documented exit codes of ``taps deploy`` and ``taps-deploy``.
EXIT_CODES = {
    0: "scenario done",
    1: "fatal error (bus)",
    2: "bad arguments",
    3: "latched FAULT/ESTOP (after --fault-exit of SAFE frames)",
    4: "not ACTIVE within --max-wait",
    130: "SIGINT/SIGTERM (SAFE frames sent)",
}


class BinaryNotFound(RuntimeError):
    """No ``taps-deploy`` binary was found (build it with ``cargo build --release -p taps-deploy``)."""


def _repo_root() -> Path:
    return Path(__file__).resolve().parents[3]


def find_binary(prefer: str = "release") -> Path:
    """The ``taps-deploy`` binary (see the module docstring for the search order)."""
    env = os.environ.get("TAPS_DEPLOY_BIN")
    if env:
        p = Path(env)
        if p.is_file() and os.access(p, os.X_OK):
            return p
        raise BinaryNotFound(f"TAPS_DEPLOY_BIN={env} is not an executable file")
    target = Path(os.environ.get("CARGO_TARGET_DIR", _repo_root() / "target"))
    order = ("release", "debug") if prefer == "release" else ("debug", "release")
    for profile in order:
        p = target / profile / "taps-deploy"
        if p.is_file() and os.access(p, os.X_OK):
            return p
    found = shutil.which("taps-deploy")
    if found:
        return Path(found)
    raise BinaryNotFound(
        "taps-deploy not found: build it with `cargo build --release -p taps-deploy` "
        "or set TAPS_DEPLOY_BIN (or use `taps deploy --runtime python`)"
    )


def deploy_command(binary: Path | str, options: dict[str, object], bus_args: Sequence[str] = ()) -> list[str]:
    """The binary's command line: ``{"agent": "lqr", "rate": 100.0, "no_arm": True}`` → ``--agent lqr ...``.

    ``None`` and ``False`` values are left out; ``True`` is a bare flag.
    """
    cmd = [str(binary)]
    for key, value in options.items():
        if value is None or value is False:
            continue
        flag = "--" + key.replace("_", "-")
        cmd.append(flag) if value is True else cmd.extend([flag, str(value)])
    for b in bus_args:
        cmd.extend(["--bus-arg", b])
    return cmd


def run(options: dict[str, object], bus_args: Sequence[str] = (), timeout: float | None = None) -> int:
    """Runs ``taps-deploy`` in the foreground (its output goes to this terminal); returns its exit code."""
    cmd = deploy_command(find_binary(), options, bus_args)
    try:
        return subprocess.run(cmd, timeout=timeout, check=False).returncode
    except KeyboardInterrupt:  # the binary got the SIGINT too and sends SAFE frames itself
        return 130
