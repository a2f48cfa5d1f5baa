"""The scene file: a scene as TOML (examples/*.toml), read, validated and written.

    load_scene(path) -> Scene        save_scene(scene, path)
    scene_from_dict(table) -> Scene  scene_to_dict(scene) -> table

A file gives either explicit ``[particles]`` (and ``[bonds]``) or a ``[build]`` table that names
a builder (``builders.BUILDERS``) and its arguments; ``[params]``, ``[box]``, ``[[walls]]`` and
``[[plates]]`` complete it.  Every key is checked: an unknown one raises SceneError naming it.
"""
from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np

from .builders import build_from_table
from .checkpoint import scene_to_dict
from .errors import SceneError
from .scene import Box, Params, Plate, Scene, Wall

_TOP_KEYS = {"dim", "particles", "bonds", "params", "box", "walls", "plates", "build"}
_PARTICLE_KEYS = {"position", "velocity", "radius", "mass"}
_PARAM_KEYS = {f.name for f in dataclasses.fields(Params)}


def _check_keys(table, allowed, where):
    if not isinstance(table, dict):
        raise SceneError(where, table, "must be a table")
    for key in table:
        if key not in allowed:
            raise SceneError(f"{where}.{key}" if where else key, table[key], f"unknown key (allowed: {', '.join(sorted(allowed))})")


def scene_from_dict(data: dict) -> Scene:
    """Build and validate a Scene from the TOML structure (see examples/)."""
    _check_keys(data, _TOP_KEYS, "")
    params_table = data.get("params", {})
    _check_keys(params_table, _PARAM_KEYS, "params")
    if "build" in data:
        if "particles" in data:
            raise SceneError("particles", "...", "give either [build] or [particles], not both")
        scene = build_from_table(data["build"], params_table)
    else:
        if "dim" not in data or "particles" not in data:
            raise SceneError("dim" if "dim" not in data else "particles", None, "required (or give a [build] table)")
        part = data["particles"]
        _check_keys(part, _PARTICLE_KEYS, "particles")
        for key in ("position", "radius", "mass"):
            if key not in part:
                raise SceneError(f"particles.{key}", None, "required")
        bonds = data.get("bonds", {})
        _check_keys(bonds, {"pairs"}, "bonds")
        scene = Scene(dim=data["dim"], position=part["position"], velocity=part.get("velocity"),
                      radius=part["radius"], mass=part["mass"], bonds=bonds.get("pairs"),
                      params=Params(**params_table))
    if "box" in data:
        _check_keys(data["box"], {"lower", "upper", "periodic"}, "box")
        bt = data["box"]
        d = scene.dim
        scene.box = Box(np.array(bt.get("lower", [0.0] * d), float), np.array(bt.get("upper", [1.0] * d), float),
                        np.array(bt.get("periodic", [False] * d), bool))
    for k, w in enumerate(data.get("walls", [])):
        _check_keys(w, {"point", "normal"}, f"walls[{k}]")
        scene.walls.append(Wall(w.get("point"), w.get("normal")))
    for k, pt in enumerate(data.get("plates", [])):
        _check_keys(pt, {"name", "particles", "drive", "value"}, f"plates[{k}]")
        existing = [p for p in scene.plates if p.name == pt.get("name")]
        if existing and "particles" not in pt:  # override a builder-made plate's drive
            existing[0].drive = pt.get("drive", existing[0].drive)
            existing[0].value = pt.get("value", existing[0].value)
        else:
            scene.plates.append(Plate(pt.get("name", f"plate{k}"), pt.get("particles", []),
                                      pt.get("drive", "velocity"), pt.get("value", [0.0] * scene.dim)))
    return scene.validate()


def load_scene(path: str | Path) -> Scene:
    """Read and validate a TOML scene file."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise SceneError("scene file", str(path), "does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError("scene file", str(path), f"is not valid TOML ({exc})") from None
    return scene_from_dict(data)


def save_scene(s: Scene, path: str | Path) -> None:
    """Write the scene as TOML (explicit arrays)."""
    import tomli_w
    Path(path).write_bytes(tomli_w.dumps(scene_to_dict(s)).encode())
