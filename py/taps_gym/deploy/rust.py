"""The Rust deploy runtime (`taps-deploy`, crate ``deploy/``) from Python.

The binary needs no Python at run time; this module only finds it and builds its
command line from ``taps deploy``'s options, so the CLI, the harness and the
benchmarks run the one Rust implementation of the codec, supervisor and estimator.

Where the binary comes from, first match:

1. ``$TAPS_DEPLOY_BIN``;
2. ``target/release/taps-deploy`` then ``target/debug/taps-deploy`` in the source
   checkout (``cargo build --release -p taps-deploy``; ``cargo test`` builds the debug one);
3. ``taps-deploy`` on ``PATH``.

The binary drives the car, so it never outlives ``taps deploy`` (:func:`run`): every stop
signal the wrapper gets is forwarded to it, and on Linux it gets SIGTERM when the wrapper
dies, even by SIGKILL (``PR_SET_PDEATHSIG``, set in the child before the exec and again by
the binary itself from ``--parent-pid``). Either way it sends SAFE frames and exits 130.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from types import FrameType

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


#: prctl(2)'s request that sets the signal a process gets when its parent dies.
PR_SET_PDEATHSIG = 1


def _die_with_parent(parent: int) -> Callable[[], None] | None:
    """The child's hook before the exec (Linux): SIGTERM when ``parent`` dies; exit at once if it
    already has (the request would come too late: the child would then be someone else's).

    ``prctl`` is looked up here, in the parent, so the child only makes the call."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    prctl.restype = ctypes.c_int
    sigterm = int(signal.SIGTERM)

    def hook() -> None:
        prctl(PR_SET_PDEATHSIG, sigterm, 0, 0, 0)
        if os.getppid() != parent:
            os._exit(130)

    return hook


def _stop_signals() -> list[int]:
    """The signals the binary stops on (``runtime::stop_signals``): the ones to forward."""
    from taps_gym import _core

    return list(_core.deploy_stop_signals())


def _exit_code(returncode: int) -> int:
    """The child's exit code; killed by signal N (``-N``), the shell's 128 + N."""
    return 128 - returncode if returncode < 0 else returncode


def run(options: dict[str, object], bus_args: Sequence[str] = (), timeout: float | None = None) -> int:
    """Runs ``taps-deploy`` in the foreground (its output goes to this terminal); returns its exit code.

    The binary never outlives this call or this process. While it runs, each of its stop
    signals (SIGINT, SIGTERM, SIGHUP, SIGTSTP, ...) that reaches this process is forwarded to it
    (it finishes its tick, sends SAFE frames and exits 130) and this call keeps waiting for it, a
    second Ctrl-C included; the previous handlers are back afterwards. If this process dies
    (SIGKILL), the kernel sends the binary SIGTERM (Linux). After ``timeout`` seconds the binary
    gets SIGTERM and :class:`subprocess.TimeoutExpired` is raised once it has ended.
    Signals are forwarded only when this is called from the main thread (elsewhere Python
    cannot handle them); the parent-death signal works from any thread that waits here.
    """
    parent = os.getpid()
    cmd = deploy_command(find_binary(), {**options, "parent_pid": parent}, bus_args)
    child: list[subprocess.Popen] = []
    pending: list[int] = []

    def forward(signum: int, _frame: FrameType | None) -> None:
        if child:
            child[0].send_signal(signum)
        else:  # before the child exists: forwarded as soon as it does
            pending.append(signum)

    previous: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in _stop_signals():
            try:
                previous[signum] = signal.signal(signum, forward)
            except (OSError, ValueError):  # a signal this platform does not let Python catch
                pass
    try:
        proc = subprocess.Popen(cmd, preexec_fn=_die_with_parent(parent))
        child.append(proc)
        for signum in pending:
            proc.send_signal(signum)
        try:
            return _exit_code(proc.wait(timeout=timeout))
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGTERM)
            proc.wait()
            raise
        except BaseException:  # never leave the binary running behind an error of ours
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                proc.wait()
            raise
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler if handler is not None else signal.SIG_DFL)  # type: ignore[arg-type]
