"""The gross slow-down check of bench/bench_regression.py (issue 15): each fast path's time as a ratio to
a reference computation timed in the same run must stay within 5× of the committed ratio. Ratios, not
seconds, so a shared or slower machine does not fail it; a fast path that stops being fast does."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).parents[1] / "bench" / "bench_regression.py"


def test_no_gross_slowdown():
    ref = BENCH.parent / "results" / "regression_reference.json"
    if not ref.exists():
        pytest.fail(f"{ref} is missing: record it with `python {BENCH} --write`")
    proc = subprocess.run([sys.executable, str(BENCH), "--runs", "3", "--check"], capture_output=True,
                          text=True, timeout=600)
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert proc.returncode == 0, f"more than {report['factor']}x slower than committed: {report}"
    assert set(report["workloads"]) == {"polish", "render", "score"}


def test_a_slowdown_is_caught(tmp_path):
    """Against a reference 100x faster than anything measurable, --check must fail."""
    ref = json.loads((BENCH.parent / "results" / "regression_reference.json").read_text())
    ref["ratios"] = {k: v / 100 for k, v in ref["ratios"].items()}
    fake = tmp_path / "ref.json"
    fake.write_text(json.dumps(ref))
    proc = subprocess.run([sys.executable, str(BENCH), "--runs", "1", "--check", "--reference", str(fake)],
                          capture_output=True, text=True, timeout=600)
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    if report["reference"] is None:
        pytest.skip("the committed reference was recorded with the other C-kernel availability")
    assert proc.returncode == 1 and set(report["too_slow"]) == {"polish", "render", "score"}


def test_bad_arguments_exit_2():
    proc = subprocess.run([sys.executable, str(BENCH), "--runs", "0"], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "need --runs" in proc.stderr
