"""``lsm bench --quick``: each suite runs and writes bench.json with the expected keys and its plots.

A smoke test only (CI runs the quick sizes): no figure, time or ratio is asserted.
"""
from __future__ import annotations

import json

import pytest

from lattice_solid import cli
from lattice_solid.benchmarks import SUITES

# the keys of each suite's "results" that downstream readers (the README's figures) rely on
RESULT_KEYS = {
    "throughput": ("runs", "ns_per_particle_step_vs_n", "native_vs_reference", "peers"),
    "parallel": ("runs", "parallel_fraction", "paper", "threads"),
    "work-precision": ("cases",),
    "stability": ("cases", "limits", "growth_factor"),
    "skip": ("runs", "ratios"),
}


@pytest.mark.parametrize("suite", SUITES)
def test_quick_suite_writes_json_and_plots(suite, tmp_path, capsys):
    out = tmp_path / "bench"
    rc = cli.main(["bench", suite, "--quick", "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0
    doc = json.loads((out / "bench.json").read_text())
    assert doc["schema"] == "lsm-bench/1" and doc["quick"] is True
    for key in ("cpu", "cores", "cores_available", "commit", "versions", "native", "load_average"):
        assert key in doc["machine"], key
    assert list(doc["suites"]) == [suite]
    res = doc["suites"][suite]
    for key in ("title", "results", "table", "plots", "notes", "seconds"):
        assert key in res, key
    for key in RESULT_KEYS[suite]:
        assert key in res["results"], key
    assert res["table"]["columns"] and res["table"]["rows"]
    assert all(len(r) == len(res["table"]["columns"]) for r in res["table"]["rows"])
    assert res["plots"] and all((out / p).is_file() and (out / p).stat().st_size > 0 for p in res["plots"])
    assert res["table"]["columns"][0] in printed  # the table is printed


def test_medians_carry_their_spread(tmp_path):
    from lattice_solid.benchmarks.harness import alternate, paired_ratio, summarize
    s = summarize([3.0, 1.0, 2.0])
    assert (s["median"], s["min"], s["max"], s["repeats"]) == (2.0, 1.0, 3.0, 3)
    order = []
    rounds = alternate({"a": lambda: order.append("a") or 2.0, "b": lambda: order.append("b") or 1.0}, 2)
    assert order == ["a", "b", "b", "a"]  # rotated each round
    assert paired_ratio(rounds["a"], rounds["b"])["median"] == 2.0


def test_unknown_suite_is_an_input_error(tmp_path, capsys):
    assert cli.main(["bench", "nonsense", "--out", str(tmp_path)]) == 2
    assert "unknown suite" in capsys.readouterr().err
