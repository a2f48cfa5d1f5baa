"""Files ParaView and OVITO open, from a run's H5MD file (``lsm export``).

- ``xdmf``: an XDMF 2 sidecar (``run.xdmf``) over the H5MD datasets themselves: nothing is copied.
  A temporal collection of frames, each a spatial collection of two grids on the same points,
  ``particles`` (one vertex per particle: radius, mass, and per frame velocity, force, heat,
  stress as the file holds them) and ``bonds`` (one line per bond, the cell field
  ``bond_intact`` 1/0).  Each frame's values are hyperslabs of the element's ``value`` dataset,
  found by step, so an element written from a later frame on is referenced where it has the
  frame.  The HDF5 file is named relative to the sidecar (keep them side by side).  ParaView's
  "XDMF Reader" opens it.
- ``vtk``: legacy VTK polydata (binary), one file per frame: the particles as vertices, the
  bonds as lines; point fields radius, mass, velocity, speed, displacement (from frame 0, the
  minimum image along periodic axes), heat and stress where present; the cell field
  ``cell_kind`` (0 particle, 1 intact bond, 2 broken bond); the frame's time as the field TIME.
- ``extxyz``: extended XYZ, one file with a block per frame (OVITO, ASE): species, pos, radius,
  mass, velo, speed, displacement, heat and stress (sqrt(J2)) where present; each comment line
  holds Time, Step, Frame and the units.  It has no bonds.

2D runs have z = 0 in the VTK and extended XYZ files (and XY geometry in the XDMF sidecar).
Units are the model's (frames.py): lengths r0, masses m, time t0 = sqrt(m/k), speed r0/t0,
energy (heat) k r0^2, force k r0, stress k r0^(2-d); each file names them (XDMF: an
``Information Name="unit"`` per attribute; VTK: the title line; extended XYZ: ``units=``).
"""
from __future__ import annotations

import os
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .frames import Frames, InputError, stress_scalar

FORMATS = {"xdmf": (".xdmf", ".xmf"), "vtk": (".vtk",), "extxyz": (".xyz", ".extxyz")}
UNITS = {"position": "r0", "radius": "r0", "mass": "m", "velocity": "r0/t0", "speed": "r0/t0",
         "displacement": "r0", "force": "k r0", "heat": "k r0^2", "time": "t0 = sqrt(m/k)"}
UNITS_LINE = "units: length r0, mass m, time t0 = sqrt(m/k), speed r0/t0, energy k r0^2, force k r0"


def stress_unit(dim: int) -> str:
    return "k" if dim == 2 else "k/r0"


def check_out(fmt: str, out) -> Path:
    """The output path for ``fmt``, else InputError (unknown format, wrong suffix, no folder)."""
    if fmt not in FORMATS:
        raise InputError("--format", fmt, f"must be one of {', '.join(FORMATS)}")
    out = Path(out)
    if out.suffix.lower() not in FORMATS[fmt]:
        raise InputError("--out", str(out), f"must end in {' or '.join(FORMATS[fmt])} for --format {fmt}")
    if out.is_dir():
        raise InputError("--out", str(out), "is a directory")
    if not out.parent.is_dir():
        raise InputError("--out", str(out), f"directory {str(out.parent)!r} does not exist")
    return out


def export(frames: Frames, fmt: str, out, picked=None, series: bool | None = None) -> list[Path]:
    """Write ``frames`` (the frame indices ``picked``, default all) as ``fmt`` to ``out``; returns
    the files written.  ``vtk`` writes one file per frame: ``out`` itself for one frame when
    ``series`` is false, else ``<stem>_<frame:04d>.vtk`` beside it (ParaView opens them as a
    series); ``series`` defaults to more than one frame."""
    out = check_out(fmt, out)
    picked = list(range(frames.count)) if picked is None else [frames.check_frame(k, "--frames") for k in picked]
    if fmt == "xdmf":
        return [_atomic(out, lambda p: p.write_text(xdmf_text(frames, picked, out.parent)))]
    if fmt == "extxyz":
        return [_atomic(out, lambda p: _write_extxyz(frames, picked, p))]
    series = len(picked) > 1 if series is None else series
    written = []
    for k in picked:
        path = out.with_name(f"{out.stem}_{k:04d}{out.suffix}") if series else out
        written.append(_atomic(path, lambda p, k=k: p.write_bytes(vtk_bytes(frames, k))))
    return written


def _atomic(path: Path, write) -> Path:
    """write(tmp) then rename to path, so a failure leaves no partial file."""
    tmp = path.with_name(f".{path.name}.part")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


# ----------------------------------------------------------------------- XDMF
_NUMBER = {"f": "Float", "i": "Int", "u": "UInt"}


def _data_item(path_in_file: str, shape, dtype, h5name: str) -> str:
    dt = np.dtype(dtype)
    number = "UChar" if dt == np.uint8 else "Char" if dt == np.int8 else _NUMBER[dt.kind]
    dims = " ".join(str(s) for s in shape)
    return (f'<DataItem Dimensions="{dims}" NumberType="{number}" Precision="{dt.itemsize}" Format="HDF">'
            f"{h5name}:{path_in_file}</DataItem>")


def _slab(path_in_file: str, shape, dtype, t: int, h5name: str) -> str:
    """Frame t of a (T, ...) dataset."""
    rest = tuple(shape[1:])
    r = len(shape)
    start = " ".join(str(v) for v in (t,) + (0,) * (r - 1))
    stride = " ".join(["1"] * r)
    count = " ".join(str(v) for v in (1,) + rest)
    dims = " ".join(str(v) for v in rest)
    return (f'<DataItem ItemType="HyperSlab" Dimensions="{dims}" Type="HyperSlab">'
            f'<DataItem Dimensions="3 {r}" Format="XML">{start} {stride} {count}</DataItem>'
            f"{_data_item(path_in_file, shape, dtype, h5name)}</DataItem>")


def _attribute(name: str, kind: str, center: str, item: str, unit: str | None) -> str:
    info = f'<Information Name="unit" Value={quoteattr(unit)}/>' if unit else ""
    return f'<Attribute Name="{name}" AttributeType="{kind}" Center="{center}">{info}{item}</Attribute>'


def xdmf_text(frames: Frames, picked, folder: Path) -> str:
    """The XDMF sidecar for ``frames`` (module docstring), the HDF5 file named relative to
    ``folder`` (where the sidecar lies)."""
    import h5py

    h5name = os.path.relpath(os.path.abspath(frames.path), os.path.abspath(folder))
    g = f"/particles/{frames.group}"
    n, d = frames.n, frames.dim
    with h5py.File(frames.path, "r", locking=False) as f:
        def element(path):
            """(shape, dtype, {step: row}) of a time-dependent element's value dataset, or None"""
            grp = f.get(path)
            if grp is None or not isinstance(grp.get("value"), h5py.Dataset) or grp["step"].shape == ():
                return None
            v = grp["value"]
            rows = {int(s): i for i, s in enumerate(grp["step"][()][: v.shape[0]])}
            return v.shape, v.dtype, rows

        pos = element(f"{g}/position")
        per_frame = {}
        for name in ("velocity", "force", "heat") + ((frames.stress_element,) if frames.stress_element else ()):
            e = element(f"{g}/{name}")
            if e is not None:
                per_frame[name] = e
        static = {name: f[f"{g}/{name}"] for name in ("radius", "mass") if isinstance(f.get(f"{g}/{name}"), h5py.Dataset)}
        static = {name: (ds.shape, ds.dtype) for name, ds in static.items()}
        bonds = f.get("/connectivity/bonds")
        bonds = None if bonds is None or bonds.shape[0] == 0 else (bonds.shape, bonds.dtype)
        intact = element("/connectivity/bonds_intact") if bonds else None

    geometry_type = "XY" if d == 2 else "XYZ"
    lines = ['<?xml version="1.0" ?>', '<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>', '<Xdmf Version="2.0">',
             f"<!-- lattice-solid: the frames of {frames.path.name} (H5MD), read in place. {UNITS_LINE}; "
             f"stress {stress_unit(d)} -->",
             "<Domain>", f'<Grid Name="{frames.path.stem}" GridType="Collection" CollectionType="Temporal">']
    for k in picked:
        step = int(frames.step[k])
        t = pos[2][step]
        geometry = f'<Geometry GeometryType="{geometry_type}">{_slab(g + "/position/value", pos[0], pos[1], t, h5name)}</Geometry>'
        lines.append(f'<Grid Name="frame {k}" GridType="Collection" CollectionType="Spatial">')
        lines.append(f'<Time Value="{float(frames.time[k])!r}"/>')
        lines.append(f'<Information Name="step" Value="{step}"/>')
        lines.append('<Grid Name="particles" GridType="Uniform">')
        lines.append(f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1"/>')
        lines.append(geometry)
        for name, (shape, dtype) in static.items():
            lines.append(_attribute(name, "Scalar", "Node", _data_item(f"{g}/{name}", shape, dtype, h5name), UNITS[name]))
        for name, (shape, dtype, rows) in per_frame.items():
            if step not in rows:
                continue
            rank = len(shape) - 2
            kind = "Scalar" if rank == 0 else "Vector" if rank == 1 else "Tensor"
            unit = stress_unit(d) if name == frames.stress_element else UNITS[name]
            lines.append(_attribute(name, kind, "Node", _slab(f"{g}/{name}/value", shape, dtype, rows[step], h5name), unit))
        lines.append("</Grid>")
        if bonds:
            lines.append('<Grid Name="bonds" GridType="Uniform">')
            lines.append(f'<Topology TopologyType="Polyline" NumberOfElements="{bonds[0][0]}" NodesPerElement="2">'
                         f'{_data_item("/connectivity/bonds", bonds[0], bonds[1], h5name)}</Topology>')
            lines.append(geometry)
            if intact and step in intact[2]:
                item = _slab("/connectivity/bonds_intact/value", intact[0], intact[1], intact[2][step], h5name)
                lines.append(_attribute("bond_intact", "Scalar", "Cell", item, "1 intact, 0 broken"))
            lines.append("</Grid>")
        lines.append("</Grid>")
    lines += ["</Grid>", "</Domain>", "</Xdmf>", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------- point fields
def point_fields(frames: Frames, k: int) -> dict:
    """name -> (N,) or (N, 3) array of frame k for the VTK and extended XYZ files (vectors with
    z = 0 in 2D)."""
    def pad(a):
        a = np.asarray(a, float)
        return a if a.shape[1] == 3 else np.column_stack([a, np.zeros(len(a))])

    out = {"radius": frames.radius}
    if frames.mass is not None:
        out["mass"] = frames.mass
    if frames.velocity is not None:
        out["velocity"] = pad(frames.velocity[k])
        out["speed"] = frames.field("speed", k)
    out["displacement"] = pad(frames.displacement(k))
    if frames.heat is not None:
        out["heat"] = np.asarray(frames.heat[k], float)
    if frames.stress is not None:
        out["stress"] = stress_scalar(frames.stress[k])
    return out


# ------------------------------------------------------------------ legacy VTK
def vtk_bytes(frames: Frames, k: int) -> bytes:
    """Frame k as binary legacy VTK polydata (module docstring)."""
    n, b = frames.n, len(frames.bonds)
    x = frames.position[k]
    if frames.dim == 2:
        x = np.column_stack([x, np.zeros(n)])
    title = (f"lattice-solid {frames.path.name} frame {k} step {int(frames.step[k])}; {UNITS_LINE}; "
             f"stress {stress_unit(frames.dim)}")[:255]
    parts = [f"# vtk DataFile Version 3.0\n{title}\nBINARY\nDATASET POLYDATA\n".encode(),
             b"FIELD FieldData 1\nTIME 1 1 double\n", np.array([frames.time[k]], ">f8").tobytes(), b"\n",
             f"POINTS {n} double\n".encode(), np.ascontiguousarray(x, ">f8").tobytes(), b"\n",
             f"VERTICES {n} {2 * n}\n".encode(),
             np.column_stack([np.ones(n, int), np.arange(n)]).astype(">i4").tobytes(), b"\n"]
    if b:
        parts += [f"LINES {b} {3 * b}\n".encode(),
                  np.column_stack([np.full(b, 2), frames.bonds]).astype(">i4").tobytes(), b"\n"]
    kind = np.concatenate([np.zeros(n), np.where(frames.bonds_intact[k], 1, 2)]).astype(">i4")
    parts += [f"CELL_DATA {n + b}\nSCALARS cell_kind int 1\nLOOKUP_TABLE default\n".encode(), kind.tobytes(), b"\n"]
    parts.append(f"POINT_DATA {n}\n".encode())
    for name, a in point_fields(frames, k).items():
        if a.ndim == 2:
            parts.append(f"VECTORS {name} double\n".encode())
        else:
            parts.append(f"SCALARS {name} double 1\nLOOKUP_TABLE default\n".encode())
        parts += [np.ascontiguousarray(a, ">f8").tobytes(), b"\n"]
    return b"".join(parts)


# -------------------------------------------------------------- extended XYZ
_XYZ_NAMES = {"position": "pos", "velocity": "velo"}


def _write_extxyz(frames: Frames, picked, path: Path) -> None:
    with open(path, "w") as fh:
        for k in picked:
            x = frames.position[k]
            if frames.dim == 2:
                x = np.column_stack([x, np.zeros(frames.n)])
            fields = {"position": x, **point_fields(frames, k)}
            props = ["species:S:1"]
            units = []
            for name, a in fields.items():
                col = _XYZ_NAMES.get(name, name)
                props.append(f"{col}:R:{1 if a.ndim == 1 else a.shape[1]}")
                unit = stress_unit(frames.dim) if name == "stress" else UNITS[name]
                units.append(f"{col}:{unit.replace(' ', '*')}")
            units.append("Time:t0=sqrt(m/k)")
            comment = (f'Properties={":".join(props)} Time={float(frames.time[k])!r} Step={int(frames.step[k])} '
                       f'Frame={k} units="{" ".join(units)}"')
            table = np.column_stack([a.reshape(frames.n, -1) for a in fields.values()])
            fh.write(f"{frames.n}\n{comment}\n")
            np.savetxt(fh, table, fmt="P " + " ".join(["%.17g"] * table.shape[1]))
