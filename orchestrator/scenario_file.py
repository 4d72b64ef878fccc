"""Scenario dicts as TOML files: what a Python caller (the pytest plugin `rigidswarm.testing`,
a notebook) writes so that every process of a run (the designer reads ``--scenario FILE``) sees
the same scenario. Only the TOML a scenario uses: tables, arrays of tables, inline tables and
arrays, strings, booleans, integers and finite floats."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rigidswarm.orchestrator.scenario import ScenarioError


def _value(v: Any, where: str) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ScenarioError(f"{where} = {v}: TOML has no {v}; give a finite number")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_value(x, f'{where}.{k}')}"
                               for k, x in v.items()) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x, f"{where}[{k}]") for k, x in enumerate(v)) + "]"
    if hasattr(v, "tolist"):  # numpy arrays and scalars
        return _value(v.tolist(), where)
    raise ScenarioError(f"{where}: a {type(v).__name__} cannot go into a scenario file; give "
                        "numbers, strings, booleans, lists or tables")


def _key(k: Any) -> str:
    k = str(k)
    return k if k.replace("_", "").replace("-", "").isalnum() and k.isascii() else json.dumps(k)


def scenario_to_toml(data: Mapping[str, Any]) -> str:
    """The TOML text of a scenario dict (``tomllib.loads`` of it gives ``data`` back).

    >>> print(scenario_to_toml({"name": "demo", "formation": {"shape": "xiao-6"},
    ...                         "faults": [{"t": 5, "cut": [3, 5]}]}))
    name = "demo"
    <BLANKLINE>
    [formation]
    shape = "xiao-6"
    <BLANKLINE>
    [[faults]]
    t = 5
    cut = [3, 5]
    <BLANKLINE>
    """
    top = [f"{_key(k)} = {_value(v, k)}" for k, v in data.items()
           if not isinstance(v, Mapping) and not _is_table_array(v)]
    blocks = ["\n".join(top)] if top else []
    for k, v in data.items():
        if isinstance(v, Mapping):
            blocks.append("\n".join([f"[{_key(k)}]", *(f"{_key(a)} = {_value(b, f'{k}.{a}')}"
                                                        for a, b in v.items())]))
        elif _is_table_array(v):
            for n, row in enumerate(v):
                blocks.append("\n".join([f"[[{_key(k)}]]", *(
                    f"{_key(a)} = {_value(b, f'{k}[{n}].{a}')}" for a, b in row.items())]))
    return "\n\n".join(blocks) + "\n"


def _is_table_array(v: Any) -> bool:
    return isinstance(v, (list, tuple)) and bool(v) and all(isinstance(x, Mapping) for x in v)


def write_scenario(data: Mapping[str, Any], path: str | Path) -> Path:
    """Write ``data`` as a scenario TOML file at ``path`` (parents created)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(scenario_to_toml(data))
    return path
