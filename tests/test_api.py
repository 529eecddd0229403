"""The top-level API of ``blfrun`` (blfrun/__init__.py): listed by ``__all__`` and ``dir``, resolved lazily."""

from __future__ import annotations

import subprocess
import sys
import typing

import pytest

import blfrun


def test_dir_lists_the_api_and_nothing_else():
    names = dir(blfrun)
    assert names == sorted(blfrun.__all__)
    for helper in ("Any", "annotations", "import_module"):
        assert helper not in names
    for name in ("load_scenario", "simulate", "check", "Run", "Scenario", "plot", "compare", "load_sweep",
                 "run_sweep", "SweepResult", "write_starter", "read_run", "write_run"):  # fmt: skip
        assert name in names


@pytest.mark.parametrize("name", blfrun.__all__)
def test_every_listed_name_resolves(name):
    value = getattr(blfrun, name)
    assert value is not None
    if name != "__version__":
        # functions, classes and type aliases of the plugin contract (AxisValues) only, no module-level data
        assert callable(value) or typing.get_origin(value) is not None


def test_aliases_are_the_functions_they_name():
    from blfrun.analysis.checks import check_run
    from blfrun.output.figures import plot
    from blfrun.results.run import Run

    assert blfrun.check is check_run
    assert blfrun.plot is plot
    assert blfrun.Run is Run


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'simulat'"):
        blfrun.simulat  # noqa: B018


def test_import_and_dir_stay_lazy():
    code = ("import sys, blfrun; dir(blfrun); "
            "heavy = [m for m in ('numpy', 'pandas', 'matplotlib', 'blfrun.results.run') "
            "if m in sys.modules]; print(','.join(heavy))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""
