"""Run files: every setting of a run in TOML, read by ``launch.py --config FILE`` and
written into each run's directory as ``run.toml``.

A run file holds settings by their names in ``common.config.RunConfig`` (``duration``,
``clock``, ``rt_priority`` …), each checked exactly as its flag is, and flags given beside
``--config`` override it. A run's own ``run.toml`` holds every setting, defaults included
(an unset one is left out: TOML has no null, and leaving it out means unset), all but
``out``, so that ``--config runs/<id>/run.toml`` repeats the run in a new directory; and a
``[provenance]`` table (the package's and its main dependencies' versions, Python, the git
commit of the source) that ``--config`` reads past. ``provenance()`` is also what the
summary and the recording's metadata carry.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import tomllib
from importlib import metadata
from pathlib import Path

from common.config import FIELDS, RunConfig

#: the settings a run file never holds: where a run writes is the new run's own
NOT_IN_RUN_FILE = ("out",)
#: the table of a written run file that says how the run was made (read past on loading)
PROVENANCE = "provenance"
#: the distributions whose versions a run records (the package itself first)
DISTRIBUTIONS = ("transformer-dmpc", "casadi", "numpy", "eclipse-zenoh", "mcap", "daqp")
SOURCE = Path(__file__).resolve().parents[1]


def load(path: str) -> dict:
    """The settings of run file ``path`` by name, each value checked and converted as its
    flag's text would be; ValueError (one line) on anything else."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"cannot read run file {path}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"run file {path} is not valid TOML: {str(exc)[:120]}") from None
    fields = {f.name: f for f in FIELDS}
    out = {}
    for name, value in data.items():
        if name == PROVENANCE and isinstance(value, dict):
            continue
        f = fields.get(name)
        if f is None or name in NOT_IN_RUN_FILE:
            hint = " (give it as --out)" if name in NOT_IN_RUN_FILE else ""
            raise ValueError(f"run file {path}: {name!r} is not a setting of a run file{hint}")
        out[name] = _value(path, f, value)
    return out


def _value(path: str, f, value):
    """A run file's value of setting ``f``, as its flag would read it."""
    where = f"run file {path}: {f.name}"
    if f.type == "bool":
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}")
        return value
    if isinstance(value, (dict, list)) or isinstance(value, bool):
        raise ValueError(f"{where}: expected a single value, got {value!r}")
    text = str(value)
    m = f.metadata
    if m["choices"] is not None and text not in m["choices"]:
        raise ValueError(f"{where}: {text!r} is not one of {', '.join(m['choices'])}")
    try:
        return m["parse"](text) if m["parse"] else text
    except (ValueError, argparse.ArgumentTypeError) as exc:
        raise ValueError(f"{where}: {exc}") from None


def dumps(cfg: RunConfig, prov: dict | None = None) -> str:
    """The TOML text of ``cfg``'s settings (all but ``NOT_IN_RUN_FILE``; unset ones left
    out), with ``prov`` as its provenance table."""
    lines = [
        "# The settings of a run: python launch.py --config THIS_FILE repeats it (flags given",
        "# beside --config override these; docs/cli.md says what each means).",
    ]
    for f in FIELDS:
        value = getattr(cfg, f.name)
        if f.name in NOT_IN_RUN_FILE or value is None:
            continue
        lines.append(f"{f.name} = {_toml(value)}")
    if prov:
        lines += ["", f"[{PROVENANCE}]  # how the run was made (read past by --config)"]
        lines += [f"{_key(k)} = {_toml(v)}" for k, v in prov.items() if v is not None]
    return "\n".join(lines) + "\n"


def _toml(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(str(value))  # a JSON string is a TOML basic string


def _key(name: str) -> str:
    return name if name.replace("-", "").replace("_", "").isalnum() else json.dumps(name)


def provenance() -> dict:
    """How this run is made: versions (package, dependencies, Python, the platform) and
    the source's git commit (``+dirty`` with uncommitted changes; None outside a checkout)."""
    prov = {}
    for name in DISTRIBUTIONS:
        try:
            prov[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            prov[name] = None
    prov["python"] = platform.python_version()
    prov["platform"] = platform.platform(terse=True)
    prov["git_commit"] = git_commit()
    return prov


def git_commit() -> str | None:
    try:
        head = subprocess.run(
            ["git", "-C", str(SOURCE), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(SOURCE), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "") if head else None
