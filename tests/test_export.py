"""Files for the viewers (lattice_solid.viz.export, ``lsm export``), opened by the viewers
themselves: ParaView's ``pvpython`` (Debian's paraview and python3-paraview) reads the XDMF
sidecar and the legacy VTK files headless, OVITO's Python module (pip ``ovito``) the extended
XYZ file; each reads the particle count and a field's range, compared with the H5MD file.  Each
viewer's tests skip, with the reason, where it is not installed."""
from __future__ import annotations

import json
import shutil
import subprocess
import textwrap
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from lattice_solid import cli
from lattice_solid.viz.frames import load_frames
from viz_runs import run2d, run3d  # noqa: F401 (run2d, run3d: fixtures)

PVPYTHON = shutil.which("pvpython")
needs_paraview = pytest.mark.skipif(PVPYTHON is None, reason="no pvpython (apt-get install paraview python3-paraview)")

# run by pvpython: open the file, update to the time asked for, and print per block the point
# and cell counts, each point array's range per component, and each cell array's value counts
PV_SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    from paraview import servermanager, simple
    from vtk.util.numpy_support import vtk_to_numpy
    kind, frame, files = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    reader = simple.XDMFReader(FileNames=files) if kind == "xdmf" else simple.LegacyVTKReader(FileNames=files)
    times = list(reader.TimestepValues) if kind == "xdmf" else []
    reader.UpdatePipeline(times[frame] if times else 0.0)
    def blocks(ds, name=None):
        if ds.IsA("vtkMultiBlockDataSet"):
            for i in range(ds.GetNumberOfBlocks()):
                meta = ds.GetMetaData(i).Get(ds.NAME()) if ds.HasMetaData(i) else None
                yield from blocks(ds.GetBlock(i), meta)
        else:
            yield name, ds
    out = {"times": times, "blocks": {}}
    for name, b in blocks(servermanager.Fetch(reader)):
        pd, cd = b.GetPointData(), b.GetCellData()
        points = {}
        for i in range(pd.GetNumberOfArrays()):
            a = vtk_to_numpy(pd.GetArray(i)).reshape(b.GetNumberOfPoints(), -1)
            points[pd.GetArrayName(i)] = [a.min(axis=0).tolist(), a.max(axis=0).tolist()]
        cells = {}
        for i in range(cd.GetNumberOfArrays()):
            v, c = np.unique(vtk_to_numpy(cd.GetArray(i)), return_counts=True)
            cells[cd.GetArrayName(i)] = {str(int(x)): int(y) for x, y in zip(v, c)}
        pts = vtk_to_numpy(b.GetPoints().GetData())
        out["blocks"][(name or "").split("[")[0]] = dict(points=b.GetNumberOfPoints(), cells=b.GetNumberOfCells(),
                                       point=points, cell=cells, first=pts[0].tolist())
    print("RESULT " + json.dumps(out))
""")



def _pvpython(tmp_path, kind, frame, files):
    script = tmp_path / "read.py"
    script.write_text(PV_SCRIPT)
    run = subprocess.run([PVPYTHON, str(script), kind, str(frame), *map(str, files)], capture_output=True, text=True,
                         timeout=300)
    line = next((s for s in run.stdout.splitlines() if s.startswith("RESULT ")), None)
    assert run.returncode == 0 and line, run.stdout + run.stderr
    return json.loads(line[len("RESULT "):])


def _export(run, fmt, out, *extra):
    assert cli.main(["export", str(run), "--format", fmt, "--out", str(out), *extra]) == 0
    return out


def test_xdmf_names_only_datasets_of_the_h5md_file(run2d, tmp_path):
    """The sidecar copies no value: every heavy data item is a dataset of the H5MD file, with
    the dimensions it declares, and the frames' hyperslabs pick that frame's rows."""
    (tmp_path / "run.h5").symlink_to(run2d)
    side = _export(tmp_path / "run.h5", "xdmf", tmp_path / "run.xdmf")
    root = ET.parse(side).getroot()
    frames = root.findall("Domain/Grid/Grid")
    assert len(frames) == load_frames(run2d).count
    with h5py.File(run2d, "r") as f:
        items = [e for e in root.iter("DataItem") if e.get("Format") == "HDF"]
        assert items and all(e.text.split(":", 1)[0] == "run.h5" for e in items)
        for e in items:
            ds = f[e.text.split(":", 1)[1]]
            assert ds.shape == tuple(int(s) for s in e.get("Dimensions").split())
        for t, grid in enumerate(frames):
            slab = grid.find("Grid[@Name='particles']/Geometry/DataItem/DataItem[@Format='XML']").text.split()
            assert int(slab[0]) == t
    assert side.stat().st_size < 64 * 1024


@needs_paraview
@pytest.mark.parametrize("dim", [2, 3])
def test_paraview_reads_the_xdmf_sidecar(run2d, run3d, tmp_path, dim):
    run = run2d if dim == 2 else run3d
    frames = load_frames(run)
    side = _export(run, "xdmf", tmp_path / "run.xdmf")
    k = frames.count - 1
    got = _pvpython(tmp_path, "xdmf", k, [side])
    assert np.allclose(got["times"], frames.time, rtol=1e-12, atol=1e-12)
    particles = got["blocks"]["particles"]
    assert particles["points"] == frames.n and particles["cells"] == frames.n
    lo, hi = particles["point"]["velocity"]
    v = frames.velocity[k]
    assert np.allclose(lo[:dim], v.min(axis=0), rtol=1e-12) and np.allclose(hi[:dim], v.max(axis=0), rtol=1e-12)
    assert np.allclose(particles["first"][:dim], frames.position[k][0], rtol=1e-12)
    if dim == 2:
        bonds = got["blocks"]["bonds"]
        intact = frames.bonds_intact[k]
        assert bonds["cells"] == len(frames.bonds)
        assert bonds["cell"]["bond_intact"] == {"0": int((~intact).sum()), "1": int(intact.sum())}
        assert (~intact).sum() > 0


@needs_paraview
def test_paraview_reads_the_vtk_files(run2d, tmp_path):
    frames = load_frames(run2d)
    _export(run2d, "vtk", tmp_path / "run.vtk")
    files = sorted(tmp_path.glob("run*.vtk"))
    assert [p.name for p in files] == [f"run_{k:04d}.vtk" for k in range(frames.count)]
    k = frames.count - 1
    got = _pvpython(tmp_path, "vtk", k, [files[k]])["blocks"][""]
    intact = frames.bonds_intact[k]
    assert got["points"] == frames.n and got["cells"] == frames.n + len(frames.bonds)
    assert got["cell"]["cell_kind"] == {"0": frames.n, "1": int(intact.sum()), "2": int((~intact).sum())}
    speed = frames.field("speed", k)
    assert np.allclose(got["point"]["speed"], [[speed.min()], [speed.max()]], rtol=1e-12)
    d = frames.displacement(k)
    lo, hi = got["point"]["displacement"]
    assert np.allclose(lo, [*d.min(axis=0), 0.0], rtol=1e-12) and np.allclose(hi, [*d.max(axis=0), 0.0], rtol=1e-12)
    assert np.abs(d).max() > 0.1


def test_vtk_one_frame_writes_out_itself(run2d, tmp_path):
    out = _export(run2d, "vtk", tmp_path / "f.vtk", "--frame", "2")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.vtk"]
    assert out.read_bytes().startswith(b"# vtk DataFile Version 3.0\nlattice-solid run.h5 frame 2 step 40")


def _ovito():
    try:
        import ovito.io
    except Exception as exc:  # not installed, or no usable Qt/GL libraries
        pytest.skip(f"OVITO's Python module is not usable ({exc}); pip install ovito (the 'viz' extra)")
    return ovito.io


@pytest.mark.parametrize("dim", [2, 3])
def test_ovito_reads_the_extended_xyz_file(run2d, run3d, tmp_path, dim):
    io = _ovito()
    run = run2d if dim == 2 else run3d
    frames = load_frames(run)
    pipeline = io.import_file(str(_export(run, "extxyz", tmp_path / "run.xyz")))
    assert pipeline.source.num_frames == frames.count
    for k in (0, frames.count - 1):
        data = pipeline.compute(k)
        assert data.particles.count == frames.n
        assert data.attributes["Time"] == pytest.approx(frames.time[k], rel=1e-15)
        assert data.attributes["Step"] == frames.step[k]
        speed = np.asarray(data.particles["speed"])
        assert np.allclose(speed, frames.field("speed", k), rtol=1e-15)
        assert np.asarray(data.particles.velocities)[:, 0].min() == pytest.approx(frames.velocity[k][:, 0].min())
        assert np.allclose(np.asarray(data.particles.positions)[:, :dim], frames.position[k], rtol=1e-15)
        assert np.allclose(np.asarray(data.particles["Radius"]), frames.radius)
    assert speed.max() > speed.min()


@pytest.mark.parametrize("argv, message", [
    (["missing.h5", "--format", "xdmf", "--out", "{dir}/a.xdmf"], "error: RUN.h5 = 'missing.h5': no such file"),
    (["{run}", "--format", "pdb", "--out", "{dir}/a.pdb"], "error: --format = 'pdb': must be one of xdmf, vtk, extxyz"),
    (["{run}", "--format", "vtk", "--out", "{dir}/a.vtu"], "error: --out = '{dir}/a.vtu': must end in .vtk"),
    (["{run}", "--format", "vtk", "--out", "{dir}/a.vtk", "--frame", "9"], "error: --frame = 9: must be a frame index"),
    (["{run}", "--format", "extxyz", "--out", "{dir}/a.xyz", "--frames", "2:x"], "error: --frames = '2:x': must be"),
    (["{run}", "--format", "xdmf", "--out", "{dir}/no/a.xdmf"], "error: --out = '{dir}/no/a.xdmf': directory"),
])
def test_bad_input_is_one_line_exit_2_and_no_file(run2d, tmp_path, capsys, argv, message):
    names = dict(run=run2d, dir=tmp_path)
    assert cli.main(["export", *[a.format(**names) for a in argv]]) == 2
    err = capsys.readouterr().err
    assert err.startswith(message.format(**names)) and err.count("\n") == 1, err
    assert not list(tmp_path.iterdir())
