"""What a user names for diagnose, checked before any work: the model (a models/ name or a JSON
path, load_model) and the --add ladder's EFFECT[:param=value,...] specs (parse_adds).

A model is a JSON file {"name", "effects": [{"name", "params", "file"?}]} in models/ (by name) or
at a path; a relative "file" (a user's effect file) is read from the model file's folder.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from effects.loading import did_you_mean, load_library, unknown_effect_text


MODELS_DIR = Path(__file__).resolve().parent.parent / "models"


class ModelError(ValueError):
    """A model file is missing or malformed."""


def load_model(spec: str) -> dict:
    p = Path(spec)
    if not p.is_file():
        p = MODELS_DIR / f"{spec}.json"
    if not p.is_file():
        names = sorted(f.stem for f in MODELS_DIR.glob("*.json"))
        raise ModelError(f"model {spec!r}: no such file and not one of models/: {', '.join(names)}")
    try:
        m = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ModelError(f"{p}: not a readable JSON model ({e})") from None
    if not isinstance(m, dict) or not isinstance(m.get("effects", []), list):
        raise ModelError(f'{p}: expected {{"name": ..., "effects": [{{"name", "params"}}, ...]}}')
    effects = [_with_file_resolved(e, p) for e in m.get("effects", [])]
    return {"name": m.get("name", p.stem), "effects": effects, "path": str(p)}


def _with_file_resolved(entry, model_path: Path):
    """A model's effect entry with a relative "file" taken from the model file's folder (so a
    model and its effect files travel together, whatever the current directory); an absolute
    path is kept as given."""
    if not isinstance(entry, dict) or "file" not in entry:
        return entry
    given = Path(str(entry["file"])).expanduser()
    f = given if given.is_absolute() else Path(os.path.abspath(model_path.parent / given))
    if not f.is_file():
        where = "" if given.is_absolute() else ", relative to the model file's folder"
        raise ModelError(
            f"{model_path}: effect {entry.get('name')!r}: file {str(entry['file'])!r} not found "
            f"(looked for {f}{where})"
        )
    return {**entry, "file": str(f)}


class AddError(ValueError):
    """An --add value names no effect or parameter, or a value out of range."""


def parse_adds(specs, model_names=()) -> list[tuple[str, dict]]:
    """Check every ``EFFECT[:param=value,...]`` against the effect library before any work:
    returns [(effect name, {given parameter: value})]; raises AddError naming what is wrong."""
    reg = load_library()
    out, seen = [], set()
    for spec in specs:
        name, _, rest = spec.partition(":")
        name = name.strip()
        if name not in reg:
            raise AddError(f"--add {spec!r}: {unknown_effect_text(name, reg)}")
        if name in seen or name in model_names:
            where = "the model has it" if name in model_names else "given twice"
            raise AddError(f"--add {spec!r}: effect {name!r} is already in the ladder ({where})")
        seen.add(name)
        params = {p.name: p for p in reg[name].params}
        given = {}
        for kv in filter(None, (x.strip() for x in rest.split(","))):
            k, eq, v = (t.strip() for t in kv.partition("="))
            if k not in params:
                hint = did_you_mean(k, params)
                raise AddError(
                    f"--add {spec!r}: effect {name!r} has no parameter {k!r}; {hint}"
                    f"expected some of: {', '.join(params)}"
                )
            p = params[k]
            unit = f" {p.unit}" if p.unit not in ("", "1") else ""
            try:
                x = float(v) if eq else math.nan
            except ValueError:
                x = math.nan
            if not math.isfinite(x):
                raise AddError(f"--add {spec!r}: {name}.{k} = {v!r}: expected {k}=NUMBER{unit}")
            if not p.lo <= x <= p.hi:
                raise AddError(
                    f"--add {spec!r}: {name}.{k} = {x:g}{unit} is out of range: "
                    f"expected {p.lo:g} <= {k} <= {p.hi:g}"
                )
            given[k] = x
        free = [n for n in reg[name]().fitted_names() if n not in given]
        if free and not reg[name].fittable:
            raise AddError(
                f"--add {spec!r}: diagnose cannot fit effect {name!r}; give every "
                f"parameter ({', '.join(f'{n}=...' for n in free)})"
            )
        out.append((name, given))
    return out
