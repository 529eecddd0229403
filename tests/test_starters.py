"""``blfrun init``: the starters are written, validate and run, and existing files are never lost."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from helpers import ROOT, cli_in_process

from blfrun.app.sweep.spec import load_sweep
from blfrun.scenario.starters import STARTERS, StarterError, shipped_scenarios, starter_files, write_starter


def blfrun(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """The command run by the command line's main in this process (helpers.cli_in_process)."""
    return cli_in_process(*args, cwd=cwd)


def test_shipped_scenarios_of_a_source_checkout_are_the_root_scenarios():
    assert shipped_scenarios() == ROOT / "scenarios"


def test_list():
    r = blfrun("init", "--list")
    assert r.returncode == 0, r.stderr
    starters, shipped = r.stdout.split("\n\n")
    assert [line.split()[0] for line in starters.splitlines()] == ["paper", "urdf", "ablation"]
    # the shipped scenarios a bare name addresses (`blfrun simulate corner-start`) are listed, not only guessed
    prefix = "shipped scenarios, by name (blfrun simulate NAME): "
    assert shipped.startswith(prefix) and shipped.strip() == prefix + ", ".join(
        sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml")))  # fmt: skip


@pytest.mark.parametrize("name", list(STARTERS))
def test_written_scenarios_validate(tmp_path, name):
    r = blfrun("init", name, str(tmp_path / "x"))
    assert r.returncode == 0, r.stderr
    written = sorted(p.relative_to(tmp_path / "x").as_posix() for p in (tmp_path / "x").rglob("*") if p.is_file())
    assert written == sorted(f.path for f in STARTERS[name].files)
    for f in STARTERS[name].files:
        text = (tmp_path / "x" / f.path).read_text()
        assert f"wrote {tmp_path / 'x' / f.path}" in r.stdout
        if f.source:  # the shipped file, below a header of comments, named after the folder (x)
            shipped = (shipped_scenarios() / f.source).read_text()
            assert text.endswith(shipped.replace(f'\nname = "{f.study}"\n', '\nname = "x"\n') if f.study else shipped)
    scenarios = [f.path for f in STARTERS[name].files if f.path.endswith(".toml") and f.path != "ablation.toml"]
    v = blfrun("validate", *scenarios, cwd=tmp_path / "x")
    assert v.returncode == 0, v.stderr
    assert v.stdout.count(": ok (") == len(scenarios)


def test_paper_starter_runs_from_the_current_folder(tmp_path):
    assert blfrun("init", cwd=tmp_path).returncode == 0  # the defaults: the paper starter, here
    r = blfrun("simulate", "paper.toml", "--no-report", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "reports" / "paper" / "summary.json").read_text())
    # the paper's actuation-sanity fails, advisory (docs/checks.md): every check that decides is as expected
    assert summary["status"] == "ok" and summary["verdict"]["as_expected"]
    assert all(c["as_expected"] for c in summary["checks"] if c["required"])


def test_urdf_starter_runs(tmp_path):
    assert blfrun("init", "urdf", str(tmp_path)).returncode == 0
    r = blfrun("check", "arm3.toml", cwd=tmp_path)  # robot.urdf = "robots/arm3.urdf", written beside it
    assert r.returncode == 0, r.stdout + r.stderr
    assert "as expected" in r.stdout


def test_ablation_sweep_expands_and_validates(tmp_path):
    write_starter("ablation", tmp_path)
    sweep = load_sweep(tmp_path / "ablation.toml")
    runs = sweep.runs()  # the scenario models and the build-time checks of every run
    assert len(runs) == 4 and not any(r.invalid for r in runs)
    assert {(r.scenario.controller.barrier, r.scenario.controller.sigma) for r in runs} == {
        ("time-varying", 0.0), ("time-varying", 0.01), ("constant", 0.0), ("constant", 0.01)}  # fmt: skip
    assert all(r.scenario.simulation.duration == 25.0 for r in runs)


@pytest.mark.slow
def test_ablation_sweep_runs(tmp_path):
    write_starter("ablation", tmp_path)
    r = blfrun("sweep", "ablation.toml", "--workers", "1", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "reports" / "sweeps" / tmp_path.name / "results.csv").is_file()  # named after its folder


def test_existing_files_are_kept_exit_2(tmp_path):
    (tmp_path / "paper.toml").write_text("mine\n")
    r = blfrun("init", "ablation", str(tmp_path))
    assert r.returncode == 2
    assert (
        r.stderr.strip()
        == f"error: {tmp_path / 'paper.toml'} already exists; nothing written (use --force to overwrite)"
    )
    assert (tmp_path / "paper.toml").read_text() == "mine\n"
    assert not (tmp_path / "ablation.toml").exists()  # all or nothing
    r = blfrun("init", "ablation", str(tmp_path), "--force")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "paper.toml").read_text().startswith("# The base scenario of ablation.toml.")


def test_unknown_starter_and_bad_target_exit_2(tmp_path):
    r = blfrun("init", "papr", str(tmp_path))
    assert r.returncode == 2 and "unknown starter 'papr' (did you mean 'paper'?)" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not list(tmp_path.iterdir())
    (tmp_path / "file").write_text("")
    r = blfrun("init", "paper", str(tmp_path / "file"))
    assert r.returncode == 2 and "not a folder" in r.stderr
    (tmp_path / "d" / "paper.toml").mkdir(parents=True)
    with pytest.raises(StarterError, match="a folder where the starter writes a file"):
        write_starter("paper", tmp_path / "d", force=True)


def test_starter_lookup():
    assert starter_files("urdf").name == "urdf"
    with pytest.raises(StarterError, match="the starters are paper, urdf, ablation"):
        starter_files("nope")


@pytest.mark.parametrize(("template", "file", "results"), [
    ("paper", "paper.toml", "reports/my-study/"), ("urdf", "arm3.toml", "reports/my-study/"),
    ("ablation", "ablation.toml", "reports/sweeps/my-study/")])  # fmt: skip
def test_a_starter_written_into_a_named_folder_takes_its_name(tmp_path, template, file, results):
    """`blfrun init paper my-study` wrote name = "paper" (results in reports/paper, not my-study); the current
    folder keeps the shipped names."""
    r = blfrun("init", template, "my-study", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    text = (tmp_path / "my-study" / file).read_text()
    assert '\nname = "my-study"\n' in text and results in text and results in r.stdout, r.stdout
    assert f'name = "{Path(file).stem}"' not in text
    if template == "ablation":  # the sweep's base keeps its own name
        assert '\nname = "paper"\n' in (tmp_path / "my-study" / "paper.toml").read_text()
        assert load_sweep(tmp_path / "my-study" / file).name == "my-study"
    else:
        v = blfrun("validate", file, cwd=tmp_path / "my-study")
        assert v.returncode == 0 and "my-study" in v.stdout, v.stdout + v.stderr
    write_starter(template, tmp_path / "here")
    here = (tmp_path / "here" / file).read_text()
    assert '\nname = "here"\n' in here
    (cwd := tmp_path / "cwd-is-kept").mkdir()
    assert blfrun("init", template, cwd=cwd).returncode == 0
    assert f'\nname = "{Path(file).stem}"\n' in (cwd / file).read_text()
