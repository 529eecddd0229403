"""Rich display (blfrun.output.notebook): a run's and a sweep's _repr_html_ are compact, escaped, well-formed."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from run_helpers import run_folder, short_judgement, short_run
from sweep_helpers import write_sweep

from blfrun.analysis.checks import Judgement
from blfrun.app.sweep import run_sweep
from blfrun.output.notebook import folder_html, run_html


def test_run_repr_html_shows_status_verdict_checks_and_metrics(tmp_path):
    run = short_run(2.0)
    html = run._repr_html_()
    ET.fromstring(html)  # well-formed
    needles = (run.scenario.name, "ok", "as expected", "theorem-1-i", "lyapunov-certificate", "min_constraint_margin")
    for needle in (*needles, "N·m"):
        assert needle in html, needle
    assert len(html) < 12_000  # compact
    assert folder_html(run_folder(tmp_path, run)) == html


def test_folder_html_says_when_the_folder_s_files_are_not_those_its_summary_records(tmp_path):
    import json

    run = short_run(2.0)
    folder = run_folder(tmp_path, run)
    (folder / "steps.csv").unlink()
    html = folder_html(folder)
    ET.fromstring(f"<div>{html}</div>")
    assert "files: " in html and "steps.csv: missing" in html and "the checks below are those summary.json" in html
    old = run_folder(tmp_path, run, "old")
    summary = json.loads((old / "summary.json").read_text())
    del summary["files"]  # written before the records
    (old / "summary.json").write_text(json.dumps(summary))
    assert "integrity not verifiable (written by blfrun" in folder_html(old)


def test_run_without_checks_says_so():
    run = short_run(2.0)
    html = run_html(run, Judgement())  # shown without a judgement
    ET.fromstring(html)
    assert "not evaluated" in html
    failed = run_html(run, Judgement(error="ValueError: no"))  # a judgement that could not be made
    assert "checks: ValueError: no" in failed and "theorem-1-i" not in failed
    assert run_html(run, short_judgement(2.0)) == run._repr_html_()  # the display judges the run


def test_sweep_repr_html(tmp_path):
    path = write_sweep(tmp_path, "[grid]\ncontroller.sigma = [0.0, 0.01]\n", "nb")
    res = run_sweep(path, tmp_path / "out", "serial", progress=False, report=False)
    html = res._repr_html_()
    ET.fromstring(html)
    assert "nb" in html and "2 runs" in html and ">ok<" in html
