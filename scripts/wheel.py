"""Build the shipped wheel: abi3, baseline x86-64, with an x86-64-v3 build of the extension inside.

    .venv/bin/python scripts/wheel.py [--out dist] [--no-v3]

1. ``maturin build --release`` for baseline x86-64 (``RUSTFLAGS`` empty, cargo target
   ``target/wheel``): this is the wheel, it runs on any x86-64 CPU.
2. The same build with ``-C target-cpu=x86-64-v3``; its
   ``_core.abi3.so`` goes into the wheel as ``taps_gym/_v3/_core.abi3.so`` and ``RECORD`` is
   rewritten. At import, ``taps_gym._native`` takes it on a CPU with AVX2/FMA (5–20x faster
   batches, depending on the host); elsewhere the baseline build runs. Both give bit-identical
   results. On a CPU with AVX2 this build shares ``target/`` with ``make setup``'s editable
   build, which uses the same flags, so after ``make setup`` it costs nothing; elsewhere it uses ``target/wheel-v3``.

On a non-x86-64 machine (e.g. aarch64) step 2 is skipped. Prints the wheel's path.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
V3_MEMBER = "taps_gym/_v3/_core.abi3.so"


def maturin_build(out: Path, target_dir: Path, rustflags: str) -> Path:
    """One ``maturin build --release``; returns the wheel it wrote."""
    maturin = shutil.which("maturin", path=str(Path(sys.executable).parent)) or "maturin"
    env = {**os.environ, "CARGO_TARGET_DIR": str(target_dir), "RUSTFLAGS": rustflags}
    out.mkdir(parents=True, exist_ok=True)
    before = set(out.glob("*.whl"))
    subprocess.run([maturin, "build", "--release", "--quiet", "-o", str(out)], cwd=ROOT, env=env, check=True)
    made = sorted(set(out.glob("*.whl")) - before) or sorted(out.glob("*.whl"))
    return made[-1]


def _v3_target_dir() -> Path:
    """``target/`` where ``make setup`` builds with the same flags (the CPU has AVX2), else its own."""
    try:
        flags = next(
            (ln for ln in Path("/proc/cpuinfo").read_text().splitlines() if ln.startswith("flags")), ""
        )
    except OSError:
        flags = ""
    return ROOT / "target" if "avx2" in flags.split() else ROOT / "target" / "wheel-v3"


def _record_hash(data: bytes) -> str:
    return "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()


def add_member(wheel: Path, name: str, data: bytes) -> None:
    """Add (or replace) ``name`` in ``wheel`` and rewrite its ``RECORD``."""
    tmp = wheel.with_suffix(".tmp")
    with zipfile.ZipFile(wheel) as src, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
        record_name = next(n for n in src.namelist() if n.endswith(".dist-info/RECORD"))
        lines = []
        for info in src.infolist():
            if info.filename in (name, record_name):
                continue
            body = src.read(info.filename)
            dst.writestr(info, body)
            lines.append(f"{info.filename},{_record_hash(body)},{len(body)}")
        info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
        info.external_attr = 0o755 << 16
        info.compress_type = zipfile.ZIP_DEFLATED
        dst.writestr(info, data)
        lines.append(f"{name},{_record_hash(data)},{len(data)}")
        lines.append(f"{record_name},,")
        dst.writestr(record_name, "\n".join(lines) + "\n")
    tmp.replace(wheel)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="dist", help="folder for the wheel")
    p.add_argument("--no-v3", action="store_true", help="only the baseline build")
    args = p.parse_args()
    out = (ROOT / args.out).resolve() if not Path(args.out).is_absolute() else Path(args.out)
    wheel = maturin_build(out, ROOT / "target" / "wheel", "")
    if not args.no_v3 and platform.machine() in ("x86_64", "AMD64"):
        with tempfile.TemporaryDirectory() as tmp:
            v3 = maturin_build(Path(tmp), _v3_target_dir(), "-C target-cpu=x86-64-v3")
            with zipfile.ZipFile(v3) as z:
                so = z.read(next(n for n in z.namelist() if n.startswith("taps_gym/_core")))
        add_member(wheel, V3_MEMBER, so)
    print(wheel)


if __name__ == "__main__":
    main()
