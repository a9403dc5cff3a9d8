"""Finding effects: the built-in library, a user's files on ``V2V_EFFECTS_PATH`` and a config's
``{"name": ..., "params": {...}, "file": ...}`` entry, resolved to registered Effect instances
(effects.base.REGISTRY)."""

from __future__ import annotations

import difflib
import importlib.util
import os
from pathlib import Path

from . import library  # noqa: F401  (registers the built-in effects)
from .base import REGISTRY, Effect, EffectError


def _import_file(path: Path) -> None:
    """Import a user's effect file; each effect it registers remembers the file (absolute), so
    its describe() entry loads it again from anywhere (Effect.source_file)."""
    path = Path(os.path.abspath(path))
    spec = importlib.util.spec_from_file_location(f"v2v_user_effect_{abs(hash(str(path)))}", path)
    if spec is None or spec.loader is None:
        raise EffectError(f"{path}: cannot be imported as a Python effect file")
    module = importlib.util.module_from_spec(spec)
    before = dict(REGISTRY)
    spec.loader.exec_module(module)
    for name, cls in REGISTRY.items():
        if before.get(name) is not cls:
            cls.source_file = str(path)


# Said wherever an effect name is not found: a newcomer's own effect is found only these ways.
WHERE_EFFECTS_ARE_FOUND = (
    "an effect of your own is found through V2V_EFFECTS_PATH (a path list of .py files or "
    'folders of them) or through "file" in its model entry ({"name": ..., "file": "my_effect.py"})'
)


def did_you_mean(word: str, choices) -> str:
    """'did you mean X? ' for the closest of choices to word, or '' when none is close."""
    close = difflib.get_close_matches(word, choices, n=1)
    return f"did you mean {close[0]!r}? " if close else ""


def unknown_effect_text(name, registry) -> str:
    """Why an effect name is refused: the closest known name, every known name, and how an
    effect outside the library is found."""
    return (
        f"unknown effect {name!r}; {did_you_mean(str(name), registry)}"
        f"expected one of: {', '.join(sorted(registry))}; {WHERE_EFFECTS_ARE_FOUND}"
    )


def load_library() -> dict[str, type[Effect]]:
    """Import the built-in library and every file on V2V_EFFECTS_PATH; return the registry."""
    for entry in filter(None, os.environ.get("V2V_EFFECTS_PATH", "").split(os.pathsep)):
        p = Path(entry)
        files = sorted(p.glob("*.py")) if p.is_dir() else [p]
        for f in files:
            if not f.is_file():
                raise EffectError(f"V2V_EFFECTS_PATH entry {f}: no such file")
            _import_file(f)
    return REGISTRY


def load_effect(spec: dict) -> Effect:
    """An Effect from {"name": ..., "params": {...}, "file": optional path to import first}."""
    if "file" in spec:
        f = Path(spec["file"])
        if not f.is_file():
            raise EffectError(f"effect {spec.get('name')!r}: file {f} not found")
        _import_file(f)
    reg = load_library()
    name = spec.get("name")
    if name not in reg:
        raise EffectError(unknown_effect_text(name, reg))
    unknown = sorted(set(spec) - {"name", "params", "file"})
    if unknown:
        raise EffectError(
            f"effect {name!r}: unknown key(s) {', '.join(unknown)}; expected name, params, file"
        )
    return reg[name](**spec.get("params", {}))


def codec_effect(codec: str, full_scale: float, response: str = "linear") -> Effect | None:
    """The effect that models a frame header's lossy codec ("jpeg:75", "h264:18";
    frames.header.codec_setting), so that a reader of the header names no effect: the
    registered effect whose `header_codecs` lists the codec's kind, made by its
    for_header(codec, full_scale, response) (full_scale: the white level, stored units;
    response: the header's pixel_response). None for "" (not compressed); EffectError when no
    registered effect models that kind."""
    from frames.header import codec_setting

    setting = codec_setting(codec)
    if setting is None:
        return None
    for cls in load_library().values():
        if setting[0] in getattr(cls, "header_codecs", ()):
            return cls.for_header(codec, full_scale, response)
    raise EffectError(f"codec {codec!r}: no registered effect models {setting[0]!r} frames")
