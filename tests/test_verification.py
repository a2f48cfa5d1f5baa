"""Every registered verification case, run on the reference backend (the same registry `lsm verify` reports)."""
import pytest

from lattice_solid.verification import CASES, load_all


def _explain(name, outcome) -> str:
    c = CASES[name]
    lines = [f"verification case {name!r} failed: {c.title}",
             f"  measured : {outcome.measured!r}",
             f"  expected : {outcome.expected!r}  ({c.expected})",
             f"  error    : {outcome.error!r} vs tolerance {outcome.tolerance!r} "
             f"({'relative' if outcome.relative else 'absolute'})",
             f"  tolerance rationale: {c.tolerance}"]
    for ch in outcome.details.get("checks", []):
        if not ch["passed"]:
            lines.append(f"  failed sub-check: {ch['check']} = {ch['value']!r} (required {ch['bound']})")
    if outcome.message:
        lines.append(f"  message  : {outcome.message}")
    return "\n".join(lines)


@pytest.mark.parametrize("name", sorted(n for n, c in load_all().items() if "peer" not in c.tags))
def test_case(name):  # the peer-code cases run in tests/test_peers.py, skipped where a peer is missing
    outcome = CASES[name].execute("reference")
    assert outcome.passed, _explain(name, outcome)


def test_registry_fields_are_filled():
    for name, c in load_all().items():
        for field in ("title", "quantity", "expected", "source", "tolerance"):
            assert getattr(c, field).strip(), f"{name}: empty {field}"


def test_report_writes_json_markdown_and_plots(tmp_path):
    import json

    from lattice_solid.verification.report import run_and_write

    results, ok = run_and_write(tmp_path, names=["fault_cut", "gravity_free_fall"], progress=False)
    assert set(results) == {"fault_cut", "gravity_free_fall"} and ok
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["all_passed"] is True and report["total"] == 2
    assert {"platform", "python", "numpy", "scipy", "git_commit", "date"} <= set(report["machine"])
    row = report["cases"][1]
    for key in ("name", "title", "quantity", "expected", "source", "tolerance_text", "measured", "error",
                "tolerance", "passed", "details", "message", "wall_seconds"):
        assert key in row
    assert (tmp_path / "gravity_free_fall.png").stat().st_size > 0
    md = (tmp_path / "report.md").read_text()
    assert "| case | quantity | measured | expected | error / tolerance | pass |" in md
    assert "gravity_free_fall.png" in md and row["source"] in md


def test_report_marks_a_failing_case(tmp_path, monkeypatch):
    from lattice_solid.verification import registry
    from lattice_solid.verification.report import run_and_write

    def broken(backend):
        raise RuntimeError("deliberate")

    monkeypatch.setitem(registry.CASES, "zz_broken", registry.Case("zz_broken", "t", "q", "e", "s", "tol", broken))
    results, ok = run_and_write(tmp_path, names=["zz_broken"], progress=False)
    assert not ok and not results["zz_broken"].passed and "deliberate" in results["zz_broken"].message
    assert "**NO**" in (tmp_path / "report.md").read_text()
