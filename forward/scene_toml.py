"""Scene files: TOML (or a parsed mapping) to a validated :class:`forward.scene.Scene`.

Every field is read in the type of its dataclass default (numeric strings, booleans where
numbers go and floats where integers go are refused), the only defaults are
:data:`forward.scene.OPTIONAL_FIELDS`, and :func:`forward.scene.validate_scene` checks the
values; a bad field raises :class:`forward.scene.SceneError` naming it by its dotted name
(``occluder.parts[1].width``), the file too.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

import numpy as np

from .scene import (_INT_VECTORS, _SECTIONS, _TOP_KEYS, _VEC_LEN, OPTIONAL_FIELDS,
                    REQUIRED_SECTIONS, SCENE_DIR, Occluder, Rectangle, Scene, SceneError,
                    _number_ok, validate_scene)


def _coerce(section: str, key: str, value, default):
    """The TOML ``value`` of ``section.key`` in the type of ``default``; SceneError naming the
    field for a wrong type (numeric strings and booleans are not numbers) or a non-finite
    number."""
    where = f"{section}.{key}"
    if key in _VEC_LEN or isinstance(default, tuple):
        n = _VEC_LEN.get(key, len(default) if isinstance(default, tuple) else None)
        if key == "polariser_angles_deg":
            n = None
        integer = key in _INT_VECTORS
        kind = "integers" if integer else "finite numbers"
        if not isinstance(value, (list, tuple)) or (n is not None and len(value) != n):
            raise SceneError(f"{where}: expected a list of {n if n else 'some'} {kind}, "
                             f"got {value!r}")
        for x in value:
            if not _number_ok(x, integer):
                raise SceneError(f"{where}: expected {kind}, got {x!r}")
        return tuple(int(x) if integer else float(x) for x in value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise SceneError(f"{where}: expected true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if not _number_ok(value, True):
            raise SceneError(f"{where}: expected an integer, got {value!r}")
        return int(value)
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SceneError(f"{where}: expected a number, got {value!r}")
        if not np.isfinite(value):
            raise SceneError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise SceneError(f"{where}: expected a string, got {value!r}")
        return value
    raise SceneError(f"{where}: unsupported value {value!r}")


def _section(name: str, data, cls=None) -> object:
    cls = cls or _SECTIONS[name]
    if not isinstance(data, dict):
        raise SceneError(f"{name}: expected a table, got {type(data).__name__}")
    defaults = {f.name: (f.default if f.default is not dataclasses.MISSING else None)
                for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(defaults))
    if unknown:
        raise SceneError(f"{name}: unknown key(s) {unknown}; allowed: {sorted(defaults)}")
    missing = [k for k in defaults if k not in data and f"{name}.{k}" not in OPTIONAL_FIELDS]
    if missing:
        raise SceneError(f"{name}.{missing[0]}: missing (every field of [{name}] must be given; "
                         f"missing: {', '.join(missing)})")
    kw = {}
    for k, v in data.items():
        d = defaults[k]
        if k == "intrinsics":
            d = (0.0,) * 6
        kw[k] = _parts(v) if (cls is Occluder and k == "parts") else _coerce(name, k, v, d)
    return cls(**kw)


def _parts(data) -> tuple:
    """``[[occluder.parts]]``: a list of rectangle tables, each with every Rectangle field."""
    if not isinstance(data, list):
        raise SceneError(f"occluder.parts: expected a list of tables ([[occluder.parts]]), "
                         f"got {data!r}")
    return tuple(_section(f"occluder.parts[{i}]", d, Rectangle) for i, d in enumerate(data))


def scene_from_dict(data: dict, name: str | None = None) -> Scene:
    """Build and validate a :class:`Scene` from a parsed TOML/JSON mapping.

    Every field is required except the documented defaults: ``name`` (``name`` argument,
    else "scene"), ``description`` (""), the ``ambient`` and ``occluder`` sections (absent:
    none) and :data:`OPTIONAL_FIELDS`. SceneError names the first missing, unknown, mistyped,
    non-finite or out-of-range field by its dotted name.
    """
    if not isinstance(data, dict):
        raise SceneError("scene: expected a table")
    if not data:
        raise SceneError(f"scene: empty; a scene needs rho_max and the sections "
                         f"{', '.join(f'[{s}]' for s in REQUIRED_SECTIONS)}")
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise SceneError(f"scene: unknown key(s) {unknown}; allowed: {sorted(_TOP_KEYS)}")
    missing = [k for k in ("rho_max", *REQUIRED_SECTIONS) if k not in data]
    if missing:
        raise SceneError(f"{missing[0]}: missing (a scene needs rho_max and the sections "
                         f"{', '.join(f'[{s}]' for s in REQUIRED_SECTIONS)}; missing: "
                         f"{', '.join(missing)})")
    kw = {"name": data.get("name", name or "scene")}
    if not isinstance(kw["name"], str) or not kw["name"]:
        raise SceneError(f"name: expected a non-empty string, got {kw['name']!r}")
    if "description" in data:
        kw["description"] = _coerce("scene", "description", data["description"], "")
    kw["rho_max"] = _coerce("scene", "rho_max", data["rho_max"], 0.0)
    if "convention" in data:
        kw["convention"] = _coerce("scene", "convention", data["convention"], "")
    for sec in _SECTIONS:
        if sec in data:
            kw[sec] = _section(sec, data[sec])
    scene = Scene(**kw)
    validate_scene(scene)
    return scene


def load_scene(path_or_name: str | Path) -> Scene:
    """Load a scene from a TOML file or by built-in name (``thesis``, ``tiny``, ...)."""
    p = Path(path_or_name)
    if not p.suffix and (SCENE_DIR / f"{p.name}.toml").exists():
        p = SCENE_DIR / f"{p.name}.toml"
    if not p.exists():
        raise SceneError(f"scene: no built-in scene or file named {str(path_or_name)!r}; "
                         f"built-in: {builtin_scenes()}")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SceneError(f"scene file {p}: not valid TOML ({e})") from None
    except OSError as e:
        raise SceneError(f"scene file {p}: unreadable ({e.strerror or e})") from None
    try:
        return scene_from_dict(data, name=p.stem)
    except SceneError as e:
        raise SceneError(f"scene file {p}: {e}") from None


def builtin_scenes() -> list[str]:
    return sorted(q.stem for q in SCENE_DIR.glob("*.toml"))


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def write_scene_toml(scene: Scene, path, comments: dict | None = None) -> Path:
    """Write ``scene`` as TOML (sections and fields that are None left out, occluder parts as
    ``[[occluder.parts]]`` tables); returns the path. :func:`load_scene` reads it back to an
    equal scene. ``comments`` (dotted field -> text) adds a ``# text`` after those lines."""
    comments = comments or {}
    d = scene.to_dict()

    def line(where, k, v):
        note = comments.get(f"{where}.{k}" if where else k)
        return f"{k} = {_toml_value(v)}" + (f"  # {note}" if note else "")

    lines = [line("", k, d[k]) for k in ("name", "description", "rho_max", "convention")]
    for sec in ("wall", "monitor", "camera", "ambient", "occluder", "noise"):
        if d.get(sec) is None:
            continue
        lines.append(f"\n[{sec}]")
        lines += [line(sec, k, v) for k, v in d[sec].items() if v is not None and k != "parts"]
        for i, part in enumerate(d[sec].get("parts", ()) if sec == "occluder" else ()):
            lines.append("\n[[occluder.parts]]" + (f"  # {comments[f'occluder.parts[{i}]']}"
                                                     if f"occluder.parts[{i}]" in comments else ""))
            lines += [line("occluder.parts", k, v) for k, v in part.items()]
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text("\n".join(lines) + "\n")
    return p
