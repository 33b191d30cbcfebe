"""The strict loader: TOML (or a run's scenario.json) into the typed scenario, with `extends`,
merging, the source of every key, and the command line's ``--set``."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
import types
import typing
from importlib import resources
from pathlib import Path
from typing import Literal

from uuvsim import compact, files
from uuvsim.scenario.base import SOLVERS, ScenarioError
from uuvsim.scenario.faults import Fault
from uuvsim.scenario.run import Scenario

# --- the strict loader ------------------------------------------------------------------------


def _convert(value, tp, key: str):
    """Converts a TOML value to the annotated type ``tp``; raises ScenarioError naming ``key``."""
    origin = typing.get_origin(tp)
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            raise ScenarioError(f"{key}: must be one of {list(choices)}, got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) > 1:
            return _convert(value, _variant(value, args, key), key)
        return _convert(value, args[0], key)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ScenarioError(f"{key}: expected a table, got {type(value).__name__}")
        return _build(tp, value, key)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise ScenarioError(f"{key}: expected an array, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{n}]") for n, v in enumerate(value))
        if len(value) != len(args):
            raise ScenarioError(f"{key}: expected {len(args)} values, got {len(value)}")
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_convert(v, a, f"{key}[{n}]") for n, (v, a) in pairs)
    if tp is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"{key}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ScenarioError(f"{key}: must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{key}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported annotation {tp!r} for {key}")  # a bug here, not in the file


def _variant(value, variants: list, key: str):
    """The dataclass of a tagged union that a table's ``kind`` names."""
    kinds = {typing.get_args(typing.get_type_hints(v)["kind"])[0]: v for v in variants}
    if not isinstance(value, dict):
        raise ScenarioError(f"{key}: expected a table, got {type(value).__name__}")
    if "kind" not in value:
        raise ScenarioError(f"{key}.kind: missing key (one of {list(kinds)})")
    if value["kind"] not in kinds:
        raise ScenarioError(f"{key}.kind: must be one of {list(kinds)}, got {value['kind']!r}")
    return kinds[value["kind"]]


def _build(cls, table: dict, prefix: str):
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for name in table:
        if name not in fields:
            where = f"{prefix}.{name}" if prefix else name
            raise ScenarioError(f"{where}: unknown key (known: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, f in fields.items():
        where = f"{prefix}.{name}" if prefix else name
        if name in table:
            kwargs[name] = _convert(table[name], hints[name], where)
        elif (f.default is dataclasses.MISSING
              and f.default_factory is dataclasses.MISSING):  # type: ignore[misc]
            raise ScenarioError(f"{where}: missing key")
    return cls(**kwargs)


def from_dict(table: dict, source: str = "<dict>",
              sources: dict[tuple[str, ...], str] | None = None) -> Scenario:
    """Builds and checks a Scenario from a parsed TOML table; errors name ``source``, or, for a
    merged table, the file in ``sources`` (key path -> file) that set the bad key."""
    try:
        scenario = _checked(_build(Scenario, table, ""))
    except ScenarioError as err:
        raise ScenarioError(f"{_source_of(str(err), source, sources)}: {err}") from None
    return scenario


def _checked(scenario: Scenario) -> Scenario:
    """The scenario, checked (Scenario.check), and, where its packets go as the compact modem
    frame, checked to fit the frame's ranges (uuvsim.compact.check_fits: the wire format's own
    limits, which the schema does not know)."""
    scenario.check()
    if scenario.channel.packet == "compact":
        try:
            compact.check_fits(scenario)
        except ValueError as err:
            raise ScenarioError(str(err)) from None
    return scenario


def _source_of(message: str, default: str, sources: dict[tuple[str, ...], str] | None) -> str:
    """The file that set the key a ScenarioError message starts with ("a.b[2].c: ...")."""
    if not sources:
        return default
    key = message.split(":", 1)[0]
    parts = tuple(re.sub(r"\[\d+\]", "", part) for part in key.split("."))
    for n in range(len(parts), 0, -1):
        if parts[:n] in sources:
            return sources[parts[:n]]
    return default


def shipped() -> list[str]:
    """Names of the scenarios shipped with the package."""
    folder = resources.files("uuvsim") / "scenarios"
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir()
                  if p.name.endswith(".toml"))


def resolve(name_or_path: str, relative_to: Path | None = None) -> Path:
    """The file behind ``--scenario NAME|PATH`` (or ``extends = NAME|PATH``: a relative path
    there is relative to the folder of the file that says it)."""
    path = Path(name_or_path)
    if relative_to is not None and not path.is_absolute():
        path = relative_to / path
    if path.suffix in (".toml", ".json") or path.exists():
        if not path.is_file():
            raise ScenarioError(f"{name_or_path}: no such scenario file")
        return path
    candidate = Path(str(resources.files("uuvsim") / "scenarios" / f"{name_or_path}.toml"))
    if not candidate.is_file():
        raise ScenarioError(f"{name_or_path}: no such scenario (shipped: {', '.join(shipped())})")
    return candidate


def _read(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
        if path.suffix == ".json":
            table = json.loads(text)
            if not isinstance(table, dict):
                raise ScenarioError(f"{path}: expected a JSON object")
            return table
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{path}: not valid TOML: {err}") from None
    except json.JSONDecodeError as err:
        raise ScenarioError(f"{path}: not valid JSON: {err}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: cannot read: {err}") from None


def _merge(base: dict, over: dict, source: str, sources: dict, prefix: tuple = ()) -> dict:
    """``over`` laid on ``base``: tables merge key by key, anything else (values, arrays, arrays
    of tables) is replaced whole. Records in ``sources`` which file set each key."""
    out = dict(base)
    for key, value in over.items():
        where = (*prefix, key)
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            sources.setdefault(where, source)
            out[key] = _merge(out[key], value, source, sources, where)
        else:
            for known in [k for k in sources if k[:len(where)] == where]:
                del sources[known]
            sources[where] = source
            out[key] = value
    return out


def _load_table(path: Path, chain: tuple[Path, ...] = ()) -> tuple[dict, dict]:
    """The table of ``path`` with its ``extends`` chain merged in, and who set each key."""
    if path.resolve() in chain:
        names = " -> ".join(str(p) for p in (*chain, path.resolve()))
        raise ScenarioError(f"{path}: extends: a cycle ({names})")
    table = _read(path)
    base_name = table.pop("extends", None)
    if base_name is None:
        sources: dict[tuple[str, ...], str] = {}
        return _merge({}, table, str(path), sources), sources
    if not isinstance(base_name, str):
        raise ScenarioError(f"{path}: extends: expected a scenario name or path, "
                            f"got {base_name!r}")
    if "name" not in table:
        raise ScenarioError(f"{path}: name: a scenario that extends another needs its own name")
    try:
        base_path = resolve(base_name, relative_to=path.parent)
    except ScenarioError as err:
        raise ScenarioError(f"{path}: extends: {err}") from None
    base, sources = _load_table(base_path, (*chain, path.resolve()))
    if "description" not in table:
        table["description"] = f"{table['name']}: {base_name} with changes ({path.name})"
    return _merge(base, table, str(path), sources), sources


def load(name_or_path: str, settings: dict[str, object] | None = None) -> Scenario:
    """Loads a shipped scenario by name, or a TOML file by path, with its ``extends`` chain:
    ``extends = "sim2"`` (a shipped name or a path) takes that scenario and lays this file's
    tables and keys over it (tables merge, arrays are replaced), then checks the result.

    ``settings``: dotted keys and values laid over the file last (``--set``), checked as if the
    file had said them; an error names ``--set`` and the key."""
    path = resolve(name_or_path)
    table, sources = _load_table(path)
    for key, value in (settings or {}).items():
        table = _set(table, sources, key, value)
    return from_dict(table, str(path), sources)


#: The source that ``--set`` values are named by in errors.
SET_SOURCE = "--set"


def _set(table: dict, sources: dict, key: str, value) -> dict:
    """The table with ``a.b.c = value`` merged in (as a file that said it would be: _merge)."""
    parts = key.split(".")
    if not all(parts):
        raise ScenarioError(f"{SET_SOURCE} {key}: not a dotted key (like controller.hbar)")
    where = table
    for n, part in enumerate(parts[:-1]):
        where = where.get(part, {})
        if not isinstance(where, dict):
            inner = ".".join(parts[:n + 1])
            raise ScenarioError(f"{SET_SOURCE} {key}: {inner} is not a table (an array of "
                                f"tables or a value: edit the scenario file instead)")
    for part in reversed(parts):
        value = {part: value}
    return _merge(table, value, SET_SOURCE, sources)


def parse_setting(text: str) -> tuple[str, list]:
    """``KEY=V1,V2,...`` (``--set``): the key and its values, each a TOML value (``2``,
    ``1.5``, ``true``, ``[1, 2]``, ``"ipopt"``) or else a bare string (``ipopt``)."""
    key, eq, values = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise ScenarioError(f"{SET_SOURCE} {text!r}: expected KEY=VALUE[,VALUE...]")
    items = _split_top_level(values)
    if not items or any(not v.strip() for v in items):
        raise ScenarioError(f"{SET_SOURCE} {text!r}: a value is empty")
    return key, [_toml_value(v.strip()) for v in items]


def _split_top_level(text: str) -> list[str]:
    """Splits at the commas outside brackets and quotes."""
    items, depth, quote, start = [], 0, None, 0
    for n, ch in enumerate(text):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(text[start:n])
            start = n + 1
    items.append(text[start:])
    return items


def _toml_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def to_dict(scenario: Scenario) -> dict:
    """The scenario as plain tables (what ``from_dict`` takes back); unset options left out."""
    def clean(value):
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items() if v is not None}
        if isinstance(value, list | tuple):
            return [clean(v) for v in value]
        return value
    return clean(dataclasses.asdict(scenario))


def write_json(scenario: Scenario, path: Path) -> Path:
    """Writes the resolved scenario (every value, no ``extends``) as JSON: ``load`` reads it."""
    return files.write_json(path, to_dict(scenario))


#: Keys of a summary's fault entry that are not the scenario's (``[[faults]]``).
_FAULT_RECORD_ONLY = ("step", "source")


def with_faults(scenario: Scenario, entries: list, source: str) -> Scenario:
    """The scenario with its ``[[faults]]`` replaced by ``entries`` (a run summary's
    ``faults``: the scenario's own form plus its step and source), checked."""
    faults = []
    for n, entry in enumerate(entries):
        where = f"faults[{n}]"
        if not isinstance(entry, dict):
            raise ScenarioError(f"{source}: {where}: expected a table, got {entry!r}")
        table = {k: v for k, v in entry.items() if k not in _FAULT_RECORD_ONLY}
        try:
            faults.append(_build(Fault, table, where))
        except ScenarioError as err:
            raise ScenarioError(f"{source}: {err}") from None
    try:
        return _checked(dataclasses.replace(scenario, faults=tuple(faults)))
    except ScenarioError as err:
        raise ScenarioError(f"{source}: {err}") from None


def with_overrides(scenario: Scenario, seed: int | None = None,
                   duration_s: float | None = None, solver: str | None = None) -> Scenario:
    """The scenario with the command line's --seed, --duration and --solver applied, and
    checked."""
    changes = {}
    if solver is not None:
        if solver not in SOLVERS:
            raise ScenarioError(f"--solver {solver}: must be one of {list(SOLVERS)}")
        changes["controller"] = dataclasses.replace(scenario.controller, solver=solver)
    if seed is not None:
        changes["seed"] = seed
    if duration_s is not None:
        if duration_s > scenario.duration_s:
            raise ScenarioError(f"--duration {duration_s}: longer than the scenario's "
                                f"{scenario.duration_s} s")
        changes["duration_s"] = duration_s
    try:
        return _checked(dataclasses.replace(scenario, **changes))
    except ScenarioError as err:
        raise ScenarioError(f"{scenario.name}: {err}") from None
