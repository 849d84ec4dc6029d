"""The env options, derived from the one ``SimSpec`` in Rust (``env-core/src/spec.rs``).

Everything that lists the options is made here from ``_core.sim_options()``: the
options table of the ``FullCarEnv`` docstring (at import time), the ``SimOptions``
TypedDict of ``_core.pyi`` and the options table of ``docs/model.md`` (by
``make stubs docs``, checked by ``make lint``)::

    python -m taps_gym.schema          # rewrite the generated regions
    python -m taps_gym.schema --check  # exit 1 when a committed file differs
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from taps_gym.config import SIM_OPTIONS, env_options, options_docstring

__all__ = ["env_options", "main", "options_docstring", "options_markdown", "options_stub"]

BEGIN = "BEGIN GENERATED: python -m taps_gym.schema"
END = "END GENERATED"


def options_markdown() -> str:
    """The options table of ``docs/model.md``."""
    rows = [
        "| option | type | default | unit | allowed | meaning |",
        "|---|---|---|---|---|---|",
    ]
    for o in SIM_OPTIONS:
        name = f"`{o['name']}`" + (" (set by the env)" if o["fixed_by_env"] else "")
        allowed = o["allowed"].replace("|", "\\|")
        kind = o["type"].replace("|", "\\|")
        rows.append(f"| {name} | `{kind}` | `{o['default']}` | {o['unit']} | {allowed} | {o['doc']} |")
    return "\n".join(rows)


def options_stub() -> str:
    """The ``SimOptions`` TypedDict of ``_core.pyi``."""
    lines = [
        "class SimOptions(TypedDict, total=False):",
        '    """The options of ``Sim`` (the Rust ``SimSpec``)."""',
        "",
    ]
    for o in SIM_OPTIONS:
        lines.append(f"    {o['name']}: {o['type']}")
    # A blank line before the end marker, as ruff formats a stub.
    return "\n".join(lines) + "\n"


def _regions(root: Path) -> dict[Path, tuple[str, str]]:
    """file of the checkout at ``root`` → (comment prefix, generated text)."""
    return {
        root / "py" / "taps_gym" / "_core.pyi": ("# ", options_stub()),
        root / "docs" / "model.md": ("<!-- ", options_markdown()),
    }


def render(text: str, prefix: str, body: str, path: Path) -> str:
    """``text`` with the region between the markers replaced by ``body``."""
    close = " -->" if prefix.startswith("<!--") else ""
    begin, end = f"{prefix}{BEGIN}{close}", f"{prefix}{END}{close}"
    try:
        head, rest = text.split(begin + "\n", 1)
        _, tail = rest.split(end, 1)
    except ValueError:
        raise SystemExit(f"{path}: no generated region ({begin} ... {end})") from None
    return f"{head}{begin}\n{body}\n{end}{tail}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="fail when a generated region is out of date")
    ap.add_argument(
        "--root", type=Path, default=Path.cwd(), help="the checkout (default: the current folder)"
    )
    args = ap.parse_args(argv)
    root = args.root.resolve()
    stale = []
    for path, (prefix, body) in _regions(root).items():
        old = path.read_text(encoding="utf-8")
        new = render(old, prefix, body, path)
        if new != old:
            if args.check:
                stale.append(str(path.relative_to(root)))
            else:
                path.write_text(new, encoding="utf-8")
                print(f"wrote {path.relative_to(root)}")
    if stale:
        print(f"generated regions out of date (run `make stubs`): {', '.join(stale)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
