"""The one registry of built-in names: agents, shipped policies, suites and RL hyperparameter files.

Everything built in ships inside the package, under ``taps_gym/data/`` and read through
:mod:`importlib.resources`, so a wheel installed anywhere finds it:

- ``data/suites/{name}.toml``: the suites ``paper``, ``extended``, ``robustness``, ``smoke``;
- ``data/policies/{name}/``: the shipped RL policies (``model.zip``, ``config.json``, maybe
  ``vecnormalize.pkl`` and ``policy.onnx``), each laid out like a ``taps train`` run;
- ``data/rl/{algo}.yml``: the hyperparameters ``taps train`` starts from.

Agent names are the same for every command (``taps leaderboard --agents``, ``taps eval``,
``taps deploy --agent``, ``taps record``, Ray workers): a built-in controller with options
(``passive``, ``lqr:mode=preview``, ``mpc:horizon=50``), a shipped policy (``ppo``, ``sac``,
``ppo-mpc``, ``ppo-robust``), or a path to an SB3 ``.zip`` or a run directory. A user's own suite or
policy is always a path.

What we write (leaderboard provenance, a run's ``config.json``) names built-in files relative
to the package data (``suites/paper.toml``, ``rl/ppo.yml``, see :func:`portable_path`), never
by a machine path; :func:`from_portable` reads such a name back.
"""

from __future__ import annotations

import importlib.resources
import json
import os
import shlex
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from taps_gym import extras
from taps_gym.errors import ConfigError, MissingExtraError, UnknownNameError

__all__ = [
    "BUILTIN_AGENTS",
    "SHIPPED_POLICIES",
    "AgentFactory",
    "available_agents",
    "available_suites",
    "command_line",
    "data_dir",
    "from_portable",
    "hyperparameter_file",
    "onnx_manifest",
    "parse_agent",
    "policies_dir",
    "portable_path",
    "resolve_agent",
    "rl_dir",
    "shipped_policies",
    "shipped_policy_path",
    "suite_file",
    "suites_dir",
]

BUILTIN_AGENTS = ("passive", "lqr", "mpc")
"""The controllers built into the extension, with their registry names."""
SHIPPED_POLICIES = ("ppo", "sac", "ppo-robust", "td3", "ppo-mpc")
"""Names of shipped RL policies; a name is available when ``data/policies/<name>/`` exists
(:func:`shipped_policies` lists the directories)."""


# --------------------------------------------------------------------------- package data


def data_dir(*parts: str) -> Path:
    """A path inside the package data (``taps_gym/data/...``).

    Wheels install unpacked, so the resource is a real file; this is the one place that
    turns the :mod:`importlib.resources` traversable into a :class:`~pathlib.Path`.
    """
    return Path(str(importlib.resources.files("taps_gym").joinpath("data", *parts)))


def suites_dir() -> Path:
    """Where the built-in suites live: ``$TAPS_SUITES_DIR`` or the package's ``data/suites``."""
    env = os.environ.get("TAPS_SUITES_DIR")
    return Path(env) if env else data_dir("suites")


def rl_dir() -> Path:
    """Where the hyperparameter files live: the package's ``data/rl``."""
    return data_dir("rl")


def policies_dir() -> Path:
    """Where the shipped RL policies live: the package's ``data/policies``."""
    return data_dir("policies")


def available_suites() -> list[str]:
    """Names of the built-in suites."""
    d = suites_dir()
    return sorted(p.stem for p in d.glob("*.toml")) if d.is_dir() else []


def suite_file(name: str) -> Path | None:
    """The TOML file of a built-in suite name, if it exists."""
    p = suites_dir() / f"{name}.toml"
    return p if p.is_file() else None


def hyperparameter_file(algo: str) -> Path:
    """The shipped hyperparameter YAML of an algorithm (``rl/{algo}.yml``; it may not exist)."""
    return rl_dir() / f"{algo}.yml"


def shipped_policies() -> dict[str, Path]:
    """The shipped policies that are present: ``{name: directory}`` (a ``model.zip`` or ``policy.onnx``)."""
    d = policies_dir()
    if not d.is_dir():
        return {}
    return {
        p.name: p
        for p in sorted(d.iterdir())
        if p.is_dir() and ((p / "model.zip").is_file() or (p / "policy.onnx").is_file())
    }


def shipped_policy_path(name: str) -> Path | None:
    """The SB3 zip of a shipped policy name, if it exists."""
    d = policies_dir()
    for p in (d / f"{name}.zip", d / name / "model.zip"):
        if p.is_file():
            return p
    return None


def deploy_agent_spec(name: str) -> str:
    """The ``taps-deploy`` agent spec of an agent name: a shipped policy runs as ``onnx:PATH`` of
    its export (the binary has no Python); every other name is passed through unchanged."""
    d = shipped_policies().get(name)
    onnx = _onnx_file(d) if d is not None else None
    return f"onnx:{onnx}" if onnx is not None else name


def _onnx_file(directory: Path) -> Path | None:
    p = directory / "policy.onnx"
    return p if p.is_file() else None


def _usable(name: str, directory: Path) -> bool:
    """A shipped policy runs here: through SB3 (the rl extra) or through its ONNX export."""
    if (directory / "model.zip").is_file() and extras.available("rl"):
        return True
    return _onnx_file(directory) is not None


# --------------------------------------------------------------------------- portable paths


def portable_path(path: str | os.PathLike[str] | None) -> str | None:
    """How a file is named in what we write: relative to the package data, else to the working folder.

    ``.../taps_gym/data/suites/paper.toml`` → ``"suites/paper.toml"``; a user's file under the
    working folder → its relative path; anything else stays as given (the user chose it).
    """
    if path is None:
        return None
    p = Path(path)
    try:
        resolved = p.resolve()
    except OSError:
        return str(p)
    for base in (data_dir().resolve(), Path.cwd().resolve()):
        try:
            return resolved.relative_to(base).as_posix()
        except ValueError:
            continue
    return str(p)


def from_portable(name: str | os.PathLike[str]) -> Path:
    """Read back a name :func:`portable_path` wrote: a file that exists as given, else one in the package data."""
    p = Path(name)
    if p.exists() or p.is_absolute():
        return p
    q = data_dir(*p.parts)
    return q if q.exists() else p


def command_line(argv: list[str] | None = None) -> str:
    """The command that is running, as a user would type it (``taps leaderboard ...``, no machine path)."""
    argv = list(sys.argv if argv is None else argv)
    if not argv:
        return ""
    return shlex.join([Path(argv[0]).name, *argv[1:]])


# --------------------------------------------------------------------------- agents


def split_agents(names: str) -> list[str]:
    """``"passive,mpc:horizon=50,solver=clarabel,lqr"`` → ``["passive", "mpc:horizon=50,solver=clarabel", "lqr"]``.

    Agents and an agent's options share the comma: a ``key=value`` part whose key is a plain
    name is another option of the agent before it, never an agent (a path or ``mpc:…`` is one).
    """
    out: list[str] = []
    for part in (p.strip() for p in names.split(",")):
        if not part:
            continue
        key = part.partition("=")[0]
        if out and "=" in part and key.isidentifier():
            out[-1] += "," + part
        else:
            out.append(part)
    return out


def parse_agent(name: str) -> tuple[str, dict[str, Any]]:
    """``"mpc:horizon=50,speed_constraints=true"`` → ``("mpc", {"horizon": 50, ...})``."""
    kind, _, rest = name.partition(":")
    if kind.strip() == "onnx":  # onnx:PATH: the rest is a path, not options
        return "onnx", {"path": rest.strip()}
    kwargs: dict[str, Any] = {}
    for part in filter(None, rest.split(",")):
        key, eq, raw = part.partition("=")
        if not eq:
            raise ConfigError(f"agent option `{part}` in {name!r} must be key=value")
        low = raw.strip().lower()
        value: Any
        if low in ("true", "false"):
            value = low == "true"
        else:
            try:
                value = int(raw)
            except ValueError:
                try:
                    value = float(raw)
                except ValueError:
                    value = raw
        kwargs[key.strip()] = value
    return kind.strip(), kwargs


def shipped_policy_suites(name: str) -> list[str] | None:
    """The suites a shipped policy declares (``config.json`` ``suites``); ``None`` when it declares none."""
    directory = shipped_policies().get(name)
    config = directory / "config.json" if directory is not None else None
    if config is None or not config.is_file():
        return None
    suites = json.loads(config.read_text()).get("suites")
    return [str(x) for x in suites] if suites else None


def available_agents(suite: str | None = None) -> list[str]:
    """Registry names usable now: the built-ins and the shipped policies that can run in this install.

    With ``suite``, only the shipped policies made for it (their declared ``suites``; a policy
    that declares none fits every suite).
    """
    shipped = [n for n, d in shipped_policies().items() if _usable(n, d)]
    if suite is not None:
        shipped = [n for n in shipped if (s := shipped_policy_suites(n)) is None or suite in s]
    return [*BUILTIN_AGENTS, *shipped]


@dataclass
class AgentFactory:
    """Builds an agent for a scenario's env, and the env options it needs.

    ``label`` is how tables name it (the registry name for built-ins, ``"ppo (PPO)"`` for a policy).
    """

    name: str
    build: Callable[[Any], Any]
    env_options: dict[str, Any] = field(default_factory=dict)
    label: str = ""
    suites: list[str] | None = None
    """The suites the agent was made for (``None``: any)."""
    policy: Any = None
    """A policy's loaded object (``None`` for the built-in controllers): what a loop without an
    env, such as the deploy host, runs on the observation it builds."""
    origin: dict[str, Any] = field(default_factory=dict)
    """Where the agent comes from, for the result's provenance: ``source`` (built-in, shipped
    policy, ONNX file, SB3 zip), each file it loads with its SHA-256, its manifest, its suites."""

    def __post_init__(self) -> None:
        self.label = self.label or self.name
        self.origin = self.origin or {"spec": self.name, "source": "built-in"}

    def check_suite(self, suite: str) -> str | None:
        """A warning when the agent declares suites and ``suite`` is not one of them, else ``None``."""
        if self.suites is None or suite in self.suites:
            return None
        return (
            f"agent {self.name!r} was made for suite(s) {', '.join(self.suites)}, not {suite!r}: "
            "its scores here are outside what it was trained for"
        )


def _policy_factory(name: str, policy: Any, label: str) -> AgentFactory:
    options = dict(getattr(policy, "env_options", {}) or {})

    def build(env: Any) -> Any:
        check = getattr(policy, "check_env", None)
        if check is not None:
            check(env)
        return policy

    return AgentFactory(name, build, options, label, policy=policy)


#: The keys of an ONNX policy's manifest (:func:`onnx_manifest`).
MANIFEST_KEYS = ("name", "suites", "observation", "source", "description")


def onnx_manifest(onnx: Path) -> dict[str, Any] | None:
    """The manifest beside an external ONNX policy, if there is one: ``NAME.json`` next to
    ``NAME.onnx``, else ``manifest.json`` in its folder.

    A manifest is a small JSON object: ``name`` (how the page names the policy), ``suites``
    (what it was trained on), ``observation`` (the env options it reads: ``obs_mode``,
    ``preview_steps``, ``scaled``), ``source`` (where it comes from: a paper, a repository, a
    team) and ``description``. Unknown keys and wrong types are a ``ConfigError`` naming them.
    """
    for path in (onnx.with_suffix(".json"), onnx.parent / "manifest.json"):
        if not path.is_file():
            continue
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise ConfigError(f"the manifest {path.name!r} of {onnx.name!r} cannot be read: {e}") from None
        if not isinstance(doc, dict):
            raise ConfigError(
                f"the manifest {path.name!r} must be a JSON object (keys: {', '.join(MANIFEST_KEYS)})"
            )
        unknown = sorted(set(doc) - set(MANIFEST_KEYS))
        if unknown:
            raise ConfigError(
                f"the manifest {path.name!r} has unknown key(s) {', '.join(unknown)} (allowed: {', '.join(MANIFEST_KEYS)})"
            )
        for key, kind in (("name", str), ("source", str), ("description", str), ("observation", dict)):
            if key in doc and not isinstance(doc[key], kind):
                raise ConfigError(
                    f"invalid value for `{key}` in the manifest {path.name!r}: {doc[key]!r} (allowed: a {kind.__name__})"
                )
        suites = doc.get("suites")
        if suites is not None and not (isinstance(suites, list) and all(isinstance(x, str) for x in suites)):
            raise ConfigError(
                f"invalid value for `suites` in the manifest {path.name!r}: {suites!r} (allowed: a list of suite names)"
            )
        return {**doc, "file": path.name}
    return None


def _onnx_factory(name: str, onnx: Path, source: str = "ONNX file") -> AgentFactory:
    """An exported policy (``onnx:PATH``, a ``.onnx`` path, or a shipped policy without torch)."""
    from taps_gym import agents
    from taps_gym.provenance import agent_origin

    if not onnx.is_file():
        raise ConfigError(f"agent {name!r}: no such ONNX file {str(onnx)!r}")
    policy = agents.OnnxPolicy(str(onnx))
    manifest = onnx_manifest(onnx) if source == "ONNX file" else None
    label = f"{onnx.parent.name} (ONNX)" if onnx.name == "policy.onnx" else f"{onnx.stem} (ONNX)"
    if manifest is not None:
        # The file's own observation options are what the policy runs on; a manifest that
        # says otherwise describes another policy.
        for key, value in (manifest.get("observation") or {}).items():
            have = policy.env_options.get(key)
            if have is None or str(have).lower() != str(value).lower():
                raise ConfigError(
                    f"the manifest {manifest['file']!r} says `observation.{key}` = {value!r}, the ONNX "
                    f"file {onnx.name!r} has {have!r} (allowed keys: {', '.join(policy.env_options)}, equal to the file's)"
                )
        label = f"{manifest['name']} (ONNX)" if manifest.get("name") else label
    factory = _policy_factory(name, policy, label)
    suites = (manifest or {}).get("suites") or list(getattr(policy, "suites", None) or [])
    factory.suites = list(suites) or None
    factory.origin = agent_origin(
        name, {"onnx": onnx}, source=source, suites=factory.suites, manifest=manifest
    )
    return factory


def _sb3_factory(name: str, path: Path) -> AgentFactory:
    with extras.requires("rl", f"the SB3 policy {name!r}"):
        from taps_gym.train import load_policy

        policy = load_policy(path)
    from taps_gym.provenance import agent_origin

    factory = _policy_factory(name, policy, f"{policy.name} ({policy.algo.upper()})")
    zip_path = path / "model.zip" if path.is_dir() else path
    factory.origin = agent_origin(name, {"zip": zip_path} if zip_path.is_file() else None, source="SB3 zip")
    return factory


def resolve_agent(name: str, **defaults: Any) -> AgentFactory:
    """The factory of a registry name, an SB3 zip or a run directory; unknown names list what exists.

    ``defaults`` are keyword arguments for a built-in controller's ``from_env`` that the
    name's own options override (``taps eval --threads`` gives MPC its ``threads``); a
    keyword the controller does not take is left out.

    A shipped policy runs through SB3 when the ``rl`` extra is installed, else through its
    ``policy.onnx`` (through :class:`taps_gym.agents.OnnxPolicy`); with neither it is a
    :class:`~taps_gym.errors.MissingExtraError` naming the ``rl`` extra.
    """
    import inspect

    from taps_gym import agents

    kind, kwargs = parse_agent(name)
    classes = {"passive": agents.Passive, "lqr": agents.LQR, "mpc": agents.MPC}
    if kind.lower() in classes:
        cls = classes[kind.lower()]
        params = inspect.signature(cls.__init__).parameters
        takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
        merged = {**{k: v for k, v in defaults.items() if takes_any or k in params}, **kwargs}
        return AgentFactory(name, lambda env: cls.from_env(env, **merged))
    if kind == "onnx":
        return _onnx_factory(name, Path(kwargs["path"]))
    shipped = shipped_policies().get(kind)
    if shipped is not None:
        if (shipped / "model.zip").is_file() and extras.available("rl"):
            factory = _sb3_factory(name, shipped)
        elif (onnx := _onnx_file(shipped)) is not None:
            factory = _onnx_factory(name, onnx, source="shipped policy")
        else:
            raise MissingExtraError(f"the shipped policy {kind!r}", "rl")
        factory.suites = shipped_policy_suites(kind) or factory.suites
        factory.origin = {**factory.origin, "source": "shipped policy", "suites": factory.suites}
        return factory
    path = Path(kind)
    if kind.endswith(".zip") or path.is_file() or (path.is_dir() and (path / "model.zip").is_file()):
        if not path.exists():
            raise ConfigError(f"agent {name!r}: no such file {str(path)!r}")
        if path.suffix == ".onnx":
            return _onnx_factory(name, path)
        return _sb3_factory(name, path)
    raise UnknownNameError(
        f"unknown agent {name!r}; valid: {', '.join(available_agents())}, "
        "options like mpc:horizon=50, or a path to an SB3 .zip or a run directory"
    )
