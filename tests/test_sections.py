"""blfrun.core.sections's bounded reading of input files."""

from __future__ import annotations

import pytest

from blfrun.core import sections as config


def test_read_input_bytes_reads_a_file_of_several_chunks_whole(tmp_path):
    p = tmp_path / "big.bin"
    data = bytes(range(256)) * (3 * 2**12 + 7)  # ~3 MiB: several 1 MiB chunks and a remainder
    p.write_bytes(data)
    assert config.read_input_bytes(p, "file", len(data)) == data


def test_a_file_that_grows_beyond_the_limit_while_read_is_refused(tmp_path, monkeypatch):
    p = tmp_path / "grows.txt"
    p.write_bytes(b"x" * 5000)
    monkeypatch.setattr(config, "check_input_file", lambda *a, **k: None)  # it passed the size check when smaller
    with pytest.raises(ValueError, match="grew beyond"):
        config.read_input_bytes(p, "file", 4096)
    assert config.read_input_bytes(p, "file", 5000) == b"x" * 5000  # at the limit: read whole


def test_model_paths_visit_the_lazy_plugin_unions():
    """The sections whose kinds a plugin may add to are lazy unions (resolved when first needed): their keys are
    still every dotted key (``--set`` validation and shell completion read them), a plugin barrier's included."""
    from blfrun.core.sections import model_paths
    from blfrun.scenario.schema import Scenario, barrier_plugins

    paths = set(model_paths(Scenario))
    assert {"force.amplitude", "force.kind", "trajectory.kind", "robot.urdf", "controller.barrier"} <= paths
    for kind, model in barrier_plugins().items():  # the example plugin's, when installed
        assert {f"controller.barrier.{k}" for k in model.model_fields} <= paths, kind
