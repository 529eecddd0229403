"""The example notebook (examples/quickstart.ipynb) runs, and progress shows in Jupyter (blfrun.results.simulate).

The notebook is stored without outputs (plain .ipynb: it opens as is in Jupyter, VS Code and on GitHub, and a diff
shows only what changed in its cells) and executed here with nbclient on a kernel registered for this test alone:
its spec (the venv's python) lives in a temporary Jupyter path, and the Jupyter and IPython configuration, data and
runtime folders point into the test's temporary folder, so the user's own set-up is neither read nor written.
"""

from __future__ import annotations

import sys
import time

import pytest
from helpers import ROOT

import blfrun

NOTEBOOK = ROOT / "examples" / "quickstart.ipynb"
KERNEL = "blfrun-test"


def _code_cells(nb) -> list:
    return [c for c in nb.cells if c.cell_type == "code"]


def test_notebook_is_stored_without_outputs():
    nbformat = pytest.importorskip("nbformat")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    assert all(c.outputs == [] and c.execution_count is None for c in _code_cells(nb))


@pytest.fixture
def kernel_env(tmp_path, monkeypatch) -> str:
    """A kernel spec for the running python in a private Jupyter path (nothing global is read or written)."""
    pytest.importorskip("nbclient")
    from ipykernel.kernelspec import install

    for var, sub in (("JUPYTER_CONFIG_DIR", "config"), ("JUPYTER_DATA_DIR", "data"),
                     ("JUPYTER_RUNTIME_DIR", "runtime"), ("IPYTHONDIR", "ipython")):  # fmt: skip
        monkeypatch.setenv(var, str(tmp_path / sub))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "share" / "jupyter"))
    monkeypatch.setenv("JUPYTER_PLATFORM_DIRS", "1")
    install(kernel_name=KERNEL, display_name="blfrun tests", prefix=str(tmp_path))
    from jupyter_client.kernelspec import KernelSpecManager

    spec = KernelSpecManager().get_kernel_spec(KERNEL)
    assert spec.argv[0] == sys.executable and spec.resource_dir.startswith(str(tmp_path))
    return KERNEL


@pytest.mark.slow
def test_example_notebook_executes(kernel_env):
    import nbclient
    import nbformat

    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(nb, kernel_name=kernel_env, timeout=120, allow_errors=False,
                                     resources={"metadata": {"path": str(NOTEBOOK.parent)}})  # fmt: skip
    t0 = time.perf_counter()
    client.execute()  # raises CellExecutionError when any cell fails
    elapsed = time.perf_counter() - t0
    outputs = {c.source.splitlines()[-1]: c.outputs for c in _code_cells(nb)}

    def data(last_line: str, mime: str) -> str:
        found = [o["data"][mime] for o in outputs[last_line] if "data" in o and mime in o["data"]]
        assert found, f"no {mime} output for the cell ending {last_line!r}: {outputs[last_line]}"
        return found[-1]

    summary = data("run", "text/html")  # the rich summary, with the checks evaluated
    assert "<code>paper</code>" in summary and "as expected" in summary and "theorem-1-ii" in summary
    bar = data("run", "application/vnd.jupyter.widget-view+json")  # progress=True: a tqdm widget (ipywidgets)
    assert bar["model_id"]
    assert data('run.plot("errors")', "image/png")  # a Figure, displayed
    frame = data("run.to_pandas().head()", "text/html")
    assert "<th>t</th>" in frame and "5 rows ×" in frame
    assert "4 runs" in data("result", "text/html")
    table = data('result.table[["controller.sigma", "status", "tracking_error_final", "theta_hat_final_1", '
                 '"theta_hat_final_2"]]', "text/plain")  # fmt: skip
    assert table.count("ok") == 4
    printed = "".join(o.get("text", "") for o in outputs["print(f\"the smallest constraint margin: "
                                                        "{min(run.metrics['min_constraint_margin']):.3g} m\")"])
    assert "2001 samples of z over 20 s" in printed
    print(f"notebook executed in {elapsed:.1f} s")


# --- progress (blfrun.results.simulate) -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_paper():
    return blfrun.load_scenario(ROOT / "scenarios" / "paper.toml", overrides={"simulation.duration": 0.5})


@pytest.mark.parametrize("engine", ["compiled", "reference"])
def test_progress_callable_receives_fractions_up_to_the_time_reached(short_paper, engine):
    seen: list[float] = []
    run = blfrun.simulate(short_paper, engine=engine, progress=seen.append)
    assert run.ok and seen and seen[-1] == 1.0
    assert all(0.0 <= f <= 1.0 for f in seen) and seen == sorted(seen)
    if engine == "reference":
        assert len(seen) > 10  # reported while integrating, not only at the end


@pytest.mark.parametrize("scenario", ["ablation-constant-barrier.toml", "paper.toml"])
def test_progress_stops_where_an_early_stop_stopped(scenario):
    """A barrier crossing at ≈ 12 s of 25 s, and (the constant barrier from the paper's x(0)) at t = 0."""
    overrides = {"controller.barrier": "constant", "simulation.duration": 0.5} if scenario == "paper.toml" else {}
    s = blfrun.load_scenario(ROOT / "scenarios" / scenario, overrides=overrides)
    seen: list[float] = []
    run = blfrun.simulate(s, progress=seen.append)
    assert not run.ok and seen[-1] == pytest.approx(run.solver["t_end"] / s.simulation.duration) and seen[-1] < 1.0


def test_progress_true_draws_a_tqdm_bar(short_paper, capsys):
    pytest.importorskip("tqdm")
    run = blfrun.simulate(short_paper, progress=True)
    err = capsys.readouterr().err
    assert run.ok and "simulating paper" in err and "100%" in err and "0.5/0.5 s" in err


def test_progress_true_without_tqdm_runs_silently(short_paper, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "tqdm.auto", None)  # import tqdm.auto raises ImportError
    run = blfrun.simulate(short_paper, progress=True)
    assert run.ok and capsys.readouterr().err == ""
    assert run.data.equals(blfrun.simulate(short_paper).data)
