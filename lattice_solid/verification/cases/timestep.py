"""The adaptive time step: the documented rule, its bounds, and the stability bound."""
from __future__ import annotations

import math

import numpy as np

from lattice_solid import Params, Scene, triangular_lattice
from lattice_solid.geometry.stability import stable_dt

from ..registry import NO_LAMMPS_ADAPTIVE
from ._common import case, hypothesis_settings, record, require, run_property, simulation


def _rule(v, r0_min, p, dt_stable):
    """The documented rule, written out independently: clip(max_move r0_min / v_max, dt_min, min(dt_max, dt_stable))."""
    vmax = float(np.sqrt((v * v).sum(axis=1)).max())
    upper = min(p.dt_max, dt_stable)
    if vmax == 0.0:
        return upper
    return min(max(p.max_move * r0_min / vmax, p.dt_min), upper)


@case("adaptive_dt_bounds",
      only=NO_LAMMPS_ADAPTIVE,
      title="Adaptive dt: follows clip(max_move r0_min / v_max, dt_min, min(dt_max, dt_stable)) every step, "
            "never above the stability bound, and shrinks as velocities grow",
      quantity="max relative deviation of each step's dt from the rule evaluated on the velocities at the start "
               "of that step, over 20 hypothesis-drawn scenes x 40 steps (lattices and dimers, k_bond 0.5..500 so "
               "the stability bound is sometimes the active limit, velocity scales 1e-3..0.3, random dt_min, "
               "dt_max, max_move), plus a particle accelerating under gravity",
      expected="0 (to round-off); dt <= stable_dt always; dt in [dt_min, min(dt_max, stable_dt)] whenever that "
               "interval is non-empty",
      source="reference.timestep.adaptive_dt and Params' docstring (the paper's dt range 0.04 .. 0.2 with the "
             "maximum particle velocity); stable_dt = 2/w_max bound of timestep.py",
      tolerance="1e-12 relative: the rule is a closed-form expression evaluated on the same velocities, only the "
                "order of the norm's summation differs. Also required: the bounds (exact comparisons), and in "
                "free fall the step is non-increasing while v_max grows, equal to max_move r0_min / v_max in "
                "between, and reaches dt_min.")
def adaptive_dt_bounds(backend: str):
    from hypothesis import given, strategies as st

    stats = {"worst_rule_deviation": 0.0, "examples": 0, "steps": 0, "stable_limited_steps": 0,
             "dt_min_limited_steps": 0, "velocity_limited_steps": 0, "empty_interval_examples": 0}

    @hypothesis_settings(20)
    @given(st.data())
    def prop(data):
        k = data.draw(st.floats(0.5, 500.0))
        dt_min = data.draw(st.floats(0.005, 0.05))
        dt_max = data.draw(st.floats(dt_min, 0.4))
        p = Params(adaptive_dt=True, dt_min=dt_min, dt_max=dt_max, max_move=data.draw(st.floats(0.002, 0.05)),
                   k_bond=k, k_contact=k, dt=data.draw(st.floats(0.01, 0.3)), alpha=0.5)
        speed = 10 ** data.draw(st.floats(-3.0, math.log10(0.3)))
        seed = data.draw(st.integers(0, 2**31 - 1))
        if data.draw(st.booleans()):
            scene = triangular_lattice(5, 5, random_velocity=speed, seed=seed, params=p)
        else:
            rng = np.random.default_rng(seed)
            scene = Scene(dim=2, position=[[0.0, 0.0], [1.02, 0.0]], radius=[0.5, 0.5], mass=[1.0, 2.0],
                          velocity=rng.normal(0, speed, (2, 2)), bonds=[[0, 1]], params=p).validate()
        sim = simulation(scene)
        e = sim.engine
        bound = stable_dt(scene)
        upper = min(dt_max, bound)
        stats["empty_interval_examples"] += int(dt_min > upper)
        vs, dts = [], []
        record(sim, 40, lambda s: (vs.append(e.v.copy()), dts.append(e.dt)))
        r0_min = 2 * scene.radius.min()
        for t in range(1, len(vs)):
            want = _rule(vs[t - 1], r0_min, p, bound)
            got = dts[t]
            dev = abs(got - want) / want
            stats["worst_rule_deviation"] = max(stats["worst_rule_deviation"], dev)
            assert dev <= 1e-12, f"step {t}: dt = {got!r}, rule gives {want!r}"
            assert got <= bound, f"step {t}: dt = {got!r} above the stability bound {bound!r}"
            if dt_min <= upper:
                assert dt_min * (1 - 1e-15) <= got <= upper, f"step {t}: dt = {got!r} outside [{dt_min}, {upper}]"
            else:
                assert got == upper, f"step {t}: dt = {got!r}, expected the stability-limited {upper!r}"
            stats["steps"] += 1
            if got == bound:
                stats["stable_limited_steps"] += 1
            elif got == dt_min:
                stats["dt_min_limited_steps"] += 1
            elif got < upper:
                stats["velocity_limited_steps"] += 1
        stats["examples"] += 1

    out = run_property(prop, stats, measured_key="worst_rule_deviation", bound=1e-12, expected_text="<= 1e-12")
    # free fall: v_max grows linearly, so dt = max_move r0 / v_max shrinks until dt_min
    p = Params(adaptive_dt=True, dt_min=0.04, dt_max=0.2, max_move=0.01, gravity=[0.0, -0.01])
    s = Scene(dim=2, position=[[0.0, 0.0]], radius=[0.5], mass=[1.0], velocity=[[0.0, -0.01]], params=p).validate()
    sim = simulation(s)
    t, dts, vmax = [], [], []
    record(sim, 500, lambda sm: (t.append(sm.engine.time), dts.append(sm.engine.dt),
                                 vmax.append(float(np.linalg.norm(sm.engine.v, axis=1).max()))))
    dts, vmax = np.array(dts[1:]), np.array(vmax[:-1])  # dt of step n+1 from v at step n
    nonincreasing = bool(np.all(np.diff(dts) <= 1e-15))
    inner = (dts > 0.04) & (dts < 0.2)
    follows = float(np.abs(dts[inner] * vmax[inner] / (0.01 * 1.0) - 1).max()) if inner.any() else math.inf
    out.series = {"dt (free fall)": (t[1:], dts.tolist()), "0.01 r0 / v_max": (t[1:], (0.01 / vmax).tolist())}
    out.xlabel, out.ylabel = "time", "dt"
    if out.passed:
        require(out, [("free fall: dt non-increasing", nonincreasing, "True", nonincreasing),
                      ("free fall: |dt v_max / (max_move r0) - 1| inside the bounds", follows, "<= 1e-12", follows <= 1e-12),
                      ("free fall: final dt", float(dts[-1]), "== dt_min = 0.04", dts[-1] == 0.04),
                      ("steps limited by the stability bound", stats["stable_limited_steps"], ">= 1",
                       stats["stable_limited_steps"] >= 1),
                      ("steps limited by velocity", stats["velocity_limited_steps"], ">= 1",
                       stats["velocity_limited_steps"] >= 1),
                      ("examples with stable_dt < dt_min (dt must be stable_dt)", stats["empty_interval_examples"],
                       ">= 1", stats["empty_interval_examples"] >= 1)])
    return out
