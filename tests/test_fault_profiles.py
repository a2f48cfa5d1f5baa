"""Rough faults: the self-affine profile's spectral slope is -(1 + 2H), and the lattice builders cut
exactly the bonds whose segment crosses the profile (against a brute-force segment/polyline
intersection count)."""
import numpy as np
import pytest

from lattice_solid import fcc_lattice, triangular_lattice
from lattice_solid.builders import build_from_table, cut_bonds
from lattice_solid.errors import SceneError
from lattice_solid.geometry.profiles import FaultProfile, spectral_slope
from lattice_solid.geometry.space import Space

SEEDS = 64
N = 512


@pytest.mark.parametrize("hurst", [0.3, 0.5, 0.8])
def test_self_affine_spectral_slope(hurst):
    """Each periodogram ordinate is its expected power times an Exp(1) variable, so log|c_m|^2 is
    the power law plus a noise of variance pi^2/6 (the log of an Exp(1)): a least-squares slope
    over log k has variance (pi^2/6) / S_xx, S_xx = sum (log k - mean)^2.  The mean slope of SEEDS
    profiles must be within 4 of its standard errors of -(1 + 2H), and the slopes' spread must be
    the predicted one (within 30%: the sample std of 64 draws has a relative spread of 9%)."""
    length = 128.0
    slopes = np.array([spectral_slope(FaultProfile.make("self-affine", length, N, 1.0, hurst=hurst, seed=s).h, length)
                       for s in range(SEEDS)])
    logk = np.log(2 * np.pi * np.arange(1, N // 2) / length)
    sigma = np.sqrt(np.pi**2 / 6 / np.sum((logk - logk.mean()) ** 2))
    assert abs(slopes.mean() + (1 + 2 * hurst)) < 4 * sigma / np.sqrt(SEEDS)
    assert abs(slopes.std(ddof=1) / sigma - 1) < 0.3


def test_self_affine_scale_and_seed():
    a = FaultProfile.make("self-affine", 50.0, 256, 0.7, hurst=0.6, seed=5)
    b = FaultProfile.make("self-affine", 50.0, 256, 0.7, hurst=0.6, seed=5)
    c = FaultProfile.make("self-affine", 50.0, 256, 0.7, hurst=0.6, seed=6)
    np.testing.assert_allclose(np.sqrt(np.mean(a.h**2)), 0.7, rtol=1e-12)
    assert abs(a.h.mean()) < 1e-12
    assert np.array_equal(a.h, b.h) and not np.array_equal(a.h, c.h)
    s = FaultProfile.make("sine", 24.0, 96, 1.5, wavelength=8.0)
    np.testing.assert_allclose(s.height([2.0, 6.0, 26.0]), [1.5, -1.5, 1.5], atol=1e-12)


def _crosses(p, q, poly) -> int:
    """How many edges of the polyline ``poly`` the segment p-q crosses (orientation tests)."""
    a, b = poly[:-1], poly[1:]

    def orient(u, v, w):
        return np.sign((v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1]) - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0]))

    o1, o2 = orient(p, q, a), orient(p, q, b)
    o3, o4 = orient(a, b, p), orient(a, b, q)
    near = ((np.minimum(a[:, 0], b[:, 0]) <= max(p[0], q[0])) & (min(p[0], q[0]) <= np.maximum(a[:, 0], b[:, 0]))
            & (np.minimum(a[:, 1], b[:, 1]) <= max(p[1], q[1])) & (min(p[1], q[1]) <= np.maximum(a[:, 1], b[:, 1])))
    assert not np.any(near & (o1 * o2 * o3 * o4 == 0)), "a touching crossing: choose another profile"
    return int(np.sum((o1 != o2) & (o3 != o4)))


def _brute_force_cut(full, profile, level):
    """The bonds of ``full`` whose segment (to the nearer image) crosses level + h an odd number of times."""
    up = full.dim - 1
    poly = profile.polyline(periods=3, start=-1)
    poly = poly + np.array([0.0, level])
    space = Space.of(full)
    cut = set()
    for i, j in full.bonds:
        p = full.position[i]
        q = p + space.displacement(p[None], full.position[j][None])[0]
        if _crosses(p[[0, up]], q[[0, up]], poly) % 2:
            cut.add((int(i), int(j)))
    return cut


CASES = [
    ("tri periodic self-affine", lambda f: triangular_lattice(32, 18, periodic=(True, False), plate_rows=2, fault=f),
     {"profile": "self-affine", "amplitude": 1.1, "hurst": 0.7, "seed": 3}),
    ("tri open sine", lambda f: triangular_lattice(30, 14, plate_rows=1, fault=f),
     {"profile": "sine", "amplitude": 1.7, "wavelength": 7.3}),
    ("tri periodic sine", lambda f: triangular_lattice(24, 16, periodic=(True, False), plate_rows=1, fault=f),
     {"profile": "sine", "amplitude": 1.3, "wavelength": 8.0}),
    ("fcc periodic self-affine", lambda f: fcc_lattice(6, 2, 5, periodic=(True, True, False), plate_rows=1, fault=f),
     {"profile": "self-affine", "amplitude": 0.8, "hurst": 0.5, "seed": 11, "resolution": 0.5}),
]


@pytest.mark.parametrize("name, build, spec", CASES, ids=[c[0] for c in CASES])
def test_the_cut_breaks_exactly_the_crossing_bonds(name, build, spec):
    from lattice_solid.builders import _fault_profile
    full, cut = build(False), build(spec)
    up = full.dim - 1
    level = 0.5 * (full.position[:, up].min() + full.position[:, up].max())
    length = full.box.upper[0] if full.box is not None else 30 * 1.0  # the open lattice: nx * 2R
    profile = _fault_profile(spec, float(length), 1.0, bool(full.box is not None and full.box.periodic[0]))
    removed = set(map(tuple, full.bonds.tolist())) - set(map(tuple, cut.bonds.tolist()))
    assert len(cut.bonds) + len(removed) == len(full.bonds)
    expected = _brute_force_cut(full, profile, level)
    assert len(expected) > 0
    assert removed == expected


@pytest.mark.parametrize("name, build, spec", CASES[:1] + CASES[3:], ids=[CASES[0][0], CASES[3][0]])
def test_a_gouge_layer_unbonds_the_band_about_the_profile(name, build, spec):
    """fault.gouge = w: besides the crossing bonds, every bond with an end less than w / 2 above
    or below the profile (its height read off the profile's polyline) is cut, and no other."""
    from lattice_solid.builders import _fault_profile
    w = 2.0
    full, cut = build(False), build({**spec, "gouge": w})
    up = full.dim - 1
    level = 0.5 * (full.position[:, up].min() + full.position[:, up].max())
    profile = _fault_profile(spec, float(full.box.upper[0]), 1.0, True)
    poly = profile.polyline(periods=3, start=-1)
    height = full.position[:, up] - (level + np.interp(full.position[:, 0], poly[:, 0], poly[:, 1]))
    band = np.abs(height) < 0.5 * w
    removed = set(map(tuple, full.bonds.tolist())) - set(map(tuple, cut.bonds.tolist()))
    expected = _brute_force_cut(full, profile, level) | {(int(i), int(j)) for i, j in full.bonds if band[i] or band[j]}
    assert band.sum() >= full.box.upper[0] and removed == expected
    assert not np.isin(cut.bonds, np.flatnonzero(band)).any()


def test_flat_profile_is_the_mid_plane():
    full = triangular_lattice(20, 12, periodic=(True, False), plate_rows=1)
    plane = cut_bonds(full, [0.0, 0.5 * (full.position[:, 1].min() + full.position[:, 1].max())], [0.0, 1.0])
    for fault in (True, {"profile": "flat"}):
        assert np.array_equal(triangular_lattice(20, 12, periodic=(True, False), plate_rows=1, fault=fault).bonds,
                              plane.bonds)


def test_fault_table_from_toml_keys():
    table = {"kind": "triangular_lattice", "nx": 24, "ny": 16, "periodic": [True, False], "plate_rows": 1,
             "fault": {"profile": "self-affine", "amplitude": 1.0, "hurst": 0.6, "seed": 2}}
    a = build_from_table(table, {})
    b = triangular_lattice(24, 16, periodic=(True, False), plate_rows=1, fault=table["fault"])
    assert np.array_equal(a.bonds, b.bonds)


@pytest.mark.parametrize("fault, field", [
    ({"profile": "sine", "amplitude": 1.0}, "build.fault.wavelength"),
    ({"profile": "wavy"}, "build.fault.profile"),
    ({"profile": "self-affine", "amplitude": 1.0, "hurst": 1.5}, "build.fault.hurst"),
    ({"profile": "flat", "seed": 1}, "build.fault.seed"),
    ({"profile": "sine", "amplitude": 1.0, "wavelength": 5.0}, "build.fault.wavelength"),   # 24 / 5 periods
    ({"profile": "sine", "amplitude": 9.0, "wavelength": 8.0}, "build.fault.amplitude"),    # leaves the lattice
    ({"profile": "flat", "colour": 1}, "build.fault.colour"),
    ({"profile": "flat", "gouge": -1.0}, "build.fault.gouge"),
    ({"profile": "flat", "gouge": 20.0}, "build.fault.gouge"),                              # wider than the lattice
    ("yes", "build.fault"),
])
def test_bad_fault_tables(fault, field):
    table = {"kind": "triangular_lattice", "nx": 24, "ny": 16, "periodic": [True, False], "plate_rows": 1,
             "fault": fault}
    with pytest.raises(SceneError) as err:
        build_from_table(table, {})
    assert err.value.field == field, str(err.value)
