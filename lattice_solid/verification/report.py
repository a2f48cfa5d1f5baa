"""Run the verification cases and write the report: ``report.json``, ``report.md`` and one plot per case.

``run_and_write(out_dir, backend="reference", names=None, progress=True)`` is what ``lsm verify`` calls;
it returns ``({name: Outcome}, all_passed)``.  The cases come from the same registry pytest runs
(``tests/test_verification.py``), so the report and the test suite cannot disagree.
"""
from __future__ import annotations

import datetime
import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .registry import Outcome, load_all


# ============================================================================ machine facts
def _version(module: str) -> str | None:
    try:
        mod = __import__(module)
    except Exception:
        return None
    return getattr(mod, "__version__", None)


def _git(*args) -> str | None:
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def machine_facts(backend: str) -> dict:
    commit = _git("rev-parse", "HEAD")
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "backend": backend,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpu_count": _cpu_count(),
        "python": sys.version.split()[0],
        "implementation": platform.python_implementation(),
        "numpy": _version("numpy"),
        "scipy": _version("scipy"),
        "matplotlib": _version("matplotlib"),
        "hypothesis": _version("hypothesis"),
        "lattice_solid": _version("lattice_solid"),
        "git_commit": commit,
        "git_dirty": bool(dirty) if dirty is not None else None,
    }


def _cpu_count():
    import os

    return os.cpu_count()


# ============================================================================ serialisation
def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else repr(v)
    if value is None or isinstance(value, (int, str)):
        return value
    return str(value)


def _num(value, digits: int = 6) -> str:
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if v == 0.0:
            return "0"
        if not math.isfinite(v):
            return str(v)
        return f"{v:.{digits}g}"
    return str(value)


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def case_record(c, o: Outcome, wall: float, plot: str | None) -> dict:
    return _jsonable({
        "name": c.name, "title": c.title, "quantity": c.quantity, "expected_text": c.expected,
        "source": c.source, "tolerance_text": c.tolerance,
        "measured": o.measured, "expected": o.expected, "error": o.error, "tolerance": o.tolerance,
        "relative": o.relative, "passed": o.passed, "details": o.details, "message": o.message,
        "wall_seconds": wall, "plot": plot,
    })


# ============================================================================ plots
_REFERENCE_WORDS = ("bound", "dt^2", "theory", "exact", "linear", "expected", "(w dt)", "/ v_max")

def plot_outcome(name: str, title: str, o: Outcome, path: Path) -> bool:
    """One figure of the outcome's series (log-log when asked and all values are positive)."""
    if not o.series:
        return False
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    positive = all(np.all(np.asarray(x, float) > 0) and np.all(np.asarray(y, float) > 0) for x, y in o.series.values())
    for label, (x, y) in o.series.items():
        x, y = np.asarray(x, float), np.asarray(y, float)
        reference = any(w in label.lower() for w in _REFERENCE_WORDS)  # analytic curves and bounds: dashed
        style = ("--" if reference else "o-") if len(x) <= 12 else ("--" if reference else "-")
        if o.loglog and positive:
            ax.loglog(x, y, style, label=label, ms=4, lw=1.2)
        else:
            ax.plot(x, y, style, label=label, ms=4, lw=1.2)
    ax.set_xlabel(o.xlabel or "x")
    ax.set_ylabel(o.ylabel or "y")
    verdict = "PASS" if o.passed else "FAIL"
    ax.set_title(f"{name} [{verdict}]", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return True


# ============================================================================ markdown
def _markdown(facts: dict, rows: list[dict], all_passed: bool, total_wall: float) -> str:
    passed = sum(r["passed"] for r in rows)
    skipped = [r for r in rows if r.get("skipped")]
    lines = [f"# lattice-solid verification report ({facts['backend']} backend)", "",
             f"**{passed} of {len(rows) - len(skipped)} cases passed** - {'ALL PASSED' if all_passed else 'FAILURES'}"
             + (f", {len(skipped)} skipped ({', '.join(r['name'] for r in skipped)}: the reason under each)"
                if skipped else "")
             + f"; {total_wall:.1f} s.", "",
             "| machine | |", "|---|---|"]
    for k in ("date", "platform", "python", "numpy", "scipy", "matplotlib", "hypothesis", "cpu_count",
              "git_commit", "git_dirty"):
        lines.append(f"| {k} | {_cell(facts.get(k))} |")
    lines += ["", "## Summary", "",
              "| case | quantity | measured | expected | error / tolerance | pass |",
              "|---|---|---|---|---|---|"]
    for r in rows:
        kind = "rel" if r["relative"] else "abs"
        err = f"{_num(r['error'], 3)} / {_num(r['tolerance'], 3)} ({kind})"
        lines.append(f"| [{r['name']}](#{r['name']}) | {_cell(r['quantity'])} | {_cell(_num(r['measured']))} | "
                     f"{_cell(_num(r['expected']))} | {_cell(err)} | "
                     f"{'skipped' if r.get('skipped') else 'yes' if r['passed'] else '**NO**'} |")
    for r in rows:
        lines += ["", f"<a id=\"{r['name']}\"></a>", f"## {r['name']}: {r['title']}", "",
                  f"- **result**: {'skipped: ' + str(r['skipped']) if r.get('skipped') else 'PASS' if r['passed'] else '**FAIL**'}"
                  f" ({r['wall_seconds']:.2f} s)",
                  f"- **quantity**: {r['quantity']}",
                  f"- **measured**: {_num(r['measured'])}",
                  f"- **expected**: {r['expected_text']} (compared with {_num(r['expected'])})",
                  f"- **error / tolerance**: {_num(r['error'], 4)} / {_num(r['tolerance'], 4)} "
                  f"({'relative' if r['relative'] else 'absolute'})",
                  f"- **source**: {r['source']}",
                  f"- **tolerance rationale**: {r['tolerance_text']}"]
        if r["message"]:
            lines += ["", "```", str(r["message"]).strip(), "```"]
        checks = r["details"].get("checks") if isinstance(r["details"], dict) else None
        if checks:
            lines += ["", "| sub-check | value | required | pass |", "|---|---|---|---|"]
            for ch in checks:
                lines.append(f"| {_cell(ch['check'])} | {_cell(_num(ch['value']))} | {_cell(ch['bound'])} | "
                             f"{'yes' if ch['passed'] else '**NO**'} |")
        other = {k: v for k, v in r["details"].items() if k != "checks"} if isinstance(r["details"], dict) else {}
        if other:
            lines += ["", "<details><summary>details</summary>", "", "| figure | value |", "|---|---|"]
            for k, v in other.items():
                text = _num(v) if not isinstance(v, (list, dict)) else json.dumps(v)
                if len(text) > 300:
                    text = text[:297] + "..."
                lines.append(f"| {_cell(k)} | {_cell(text)} |")
            lines += ["", "</details>"]
        if r["plot"]:
            lines += ["", f"![{r['name']}]({r['plot']})"]
    return "\n".join(lines) + "\n"


# ============================================================================ entry point
def run_and_write(out_dir, backend: str = "reference", names=None, progress: bool = True):
    """Run the selected cases (all when ``names`` is None) on ``backend`` and write ``out_dir/report.json``,
    ``out_dir/report.md`` and ``out_dir/<case>.png``.  Returns ``({name: Outcome}, all_passed)``."""
    cases = load_all()
    selected = list(cases) if names is None else list(dict.fromkeys(names))
    unknown = [n for n in selected if n not in cases]
    if unknown:
        raise KeyError(f"unknown verification case(s): {', '.join(unknown)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    facts = machine_facts(backend)
    results: dict[str, Outcome] = {}
    rows = []
    t_all = time.perf_counter()
    iterator = selected
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(selected, unit="case", desc="verify", dynamic_ncols=True)
        iterator = bar
    for name in iterator:
        c = cases[name]
        if bar is not None:
            bar.set_postfix_str(name)
        t0 = time.perf_counter()
        o = c.execute(backend)
        wall = time.perf_counter() - t0
        results[name] = o
        plot = None
        try:
            if plot_outcome(name, c.title, o, out / f"{name}.png"):
                plot = f"{name}.png"
        except Exception as exc:  # a plotting problem must not hide the result
            o.details.setdefault("plot_error", f"{type(exc).__name__}: {exc}")
        rows.append(case_record(c, o, wall, plot))
    if bar is not None:
        bar.close()
    total = time.perf_counter() - t_all
    # a peer case whose peer code is not installed is skipped: neither a pass nor a failure
    ran = {k: o for k, o in results.items() if not o.details.get("skipped")}
    all_passed = bool(ran) and all(o.passed for o in ran.values())
    for r in rows:
        r["skipped"] = r["details"].get("skipped") if isinstance(r.get("details"), dict) else None
    report = {"machine": _jsonable(facts), "all_passed": all_passed, "passed": sum(r["passed"] for r in rows),
              "skipped": sum(bool(r["skipped"]) for r in rows),
              "total": len(rows), "wall_seconds": total, "cases": rows}
    (out / "report.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    (out / "report.md").write_text(_markdown(facts, rows, all_passed, total))
    return results, all_passed
