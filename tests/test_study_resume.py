"""Studies keep what they finish: a study killed with SIGTERM keeps its finished variants and a
summary of them, ``--resume`` completes it, and the result equals an uninterrupted study's
(same rows and columns; numbers to 1e-9 relative, ``solve_seconds`` aside)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from click.testing import CliRunner

from hybrid.cli.errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_SOLVED
from hybrid.cli.main import main

ROOT = Path(__file__).resolve().parent.parent
CASE = ROOT / "cases" / "ieee33-voltage-limited-dr.toml"
SWEEP = "v_min_pu=0.9,0.91,0.92,0.93"
NAMES = ["v_min_pu=0.9", "v_min_pu=0.91", "v_min_pu=0.92", "v_min_pu=0.93"]
OPTIONS = ["--set", "window=[65,72]", "--workers", "1", "--no-figures", "--quiet"]


def study(out: Path, *extra: str, case: Path = CASE, sweep: str = SWEEP):
    return CliRunner().invoke(main, ["study", str(case), "--sweep", sweep, *OPTIONS,
                                     "--out", str(out), *extra])


def finished_rows(out: Path) -> list[dict]:
    path = out / "summary.json"
    return json.loads(path.read_text())["variants"] if path.exists() else []


def leftovers(out: Path) -> list[str]:
    """Temporary files or folders of an unfinished write."""
    return [p.name for folder in (out, out / "variants") if folder.exists()
            for p in folder.iterdir() if ".tmp-" in p.name]


@pytest.mark.slow
def test_a_killed_study_keeps_its_variants_and_resumes_to_the_same_summary(tmp_path):
    out = tmp_path / "killed"
    process = subprocess.Popen(
        [sys.executable, "-c", "from hybrid.cli import main; main()", "study", str(CASE),
         "--sweep", SWEEP, *OPTIONS, "--out", str(out)],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while not finished_rows(out) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    process.send_signal(signal.SIGTERM)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == EXIT_INTERRUPTED, stderr
    assert "interrupted:" in stderr and "--resume" in stderr, stderr

    summary = json.loads((out / "summary.json").read_text())
    done = [row["variant"] for row in summary["variants"]]
    assert 1 <= len(done) < len(NAMES) and done == NAMES[:len(done)]
    assert summary["complete"] is False and summary["pending"] == NAMES[len(done):]
    assert list(pd.read_csv(out / "summary.csv")["variant"]) == done
    assert sorted(p.name for p in (out / "variants").iterdir()) == done
    for name in done:
        assert json.loads((out / "variants" / name / "summary.json").read_text())["status"] \
            in ("optimal", "infeasible")
    assert not leftovers(out) and not leftovers(tmp_path)
    kept = (out / "variants" / done[0] / "summary.json").read_bytes()

    resumed = study(out, "--resume")
    assert resumed.exit_code == EXIT_SOLVED, resumed.output
    assert (out / "variants" / done[0] / "summary.json").read_bytes() == kept  # not solved again
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is True and summary["pending"] == []

    fresh = study(tmp_path / "uninterrupted")
    assert fresh.exit_code == EXIT_SOLVED, fresh.output
    a = pd.read_csv(out / "summary.csv").drop(columns="solve_seconds")
    b = pd.read_csv(tmp_path / "uninterrupted" / "summary.csv").drop(columns="solve_seconds")
    assert list(a["variant"]) == NAMES
    assert list(a["status"]) == ["optimal", "optimal", "optimal", "infeasible"]
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-9)

    again = study(out, "--resume")  # nothing left to do
    assert again.exit_code == EXIT_SOLVED, again.output
    assert (out / "variants" / done[0] / "summary.json").read_bytes() == kept

    # A folder of another sweep or another case is refused, before anything is solved.
    other = study(out, "--resume", sweep="v_min_pu=0.9,0.95")
    assert other.exit_code == EXIT_BAD_INPUT and "holds another study" in other.stderr
    assert "variant_names" in other.stderr
    other = study(out, "--resume", case=ROOT / "cases" / "ieee33-price-response.toml")
    assert other.exit_code == EXIT_BAD_INPUT and "case: folder" in other.stderr
    not_a_study = tmp_path / "plain"
    not_a_study.mkdir()
    other = study(not_a_study, "--resume")
    assert other.exit_code == EXIT_BAD_INPUT and "holds no study" in other.stderr
    assert pd.read_csv(out / "summary.csv").drop(columns="solve_seconds").equals(a)


@pytest.mark.slow
def test_resume_refuses_variants_solved_from_a_changed_case(tmp_path):
    folder = tmp_path / "case"
    folder.mkdir()
    for item in CASE.parent.glob("*.csv"):
        (folder / item.name).write_bytes(item.read_bytes())
    case = folder / CASE.name
    case.write_text(CASE.read_text())
    out = tmp_path / "study"
    first = study(out, case=case, sweep="v_min_pu=0.9")
    assert first.exit_code == EXIT_SOLVED, first.output
    load = folder / "load-residential-day.csv"
    load.write_text(load.read_text().replace("0.5102", "0.5103"))
    again = study(out, "--resume", case=case, sweep="v_min_pu=0.9")
    assert again.exit_code == EXIT_BAD_INPUT, again.output
    assert "was solved from a different case" in again.stderr
