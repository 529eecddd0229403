"""URDF robots end to end: the paper on the URDF two-link, and the 3-D arm scenario."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from helpers import BLFRUN, ROOT

import blfrun
from blfrun.model.build import build
from blfrun.scenario.schema import scenario_from_dict
from blfrun.sim.engines import integrate_reference


def load(name: str, **simulation) -> blfrun.Scenario:
    s = blfrun.load_scenario(ROOT / "scenarios" / f"{name}.toml")
    d = s.model_dump(by_alias=True)
    d["simulation"] = {**d["simulation"], **simulation}
    return scenario_from_dict(d, base_dir=s.base_dir, source=s.source)


def same_steps_deviation(duration: float, integrate=integrate_reference) -> float:
    """Max |x_builtin − x_urdf| when the URDF run is made to land on every step of the builtin run.

    Two adaptive runs of models that agree to 1e-12 still pick different step sequences, and then differ by
    their truncation errors (~rtol). Landing the second run on the first one's steps removes that, so what
    remains is the difference of the models themselves, accumulated over the whole closed-loop trajectory. On the
    reference engine the URDF model is Pinocchio's; with ``integrate`` = the compiled kernels, the builtin arm runs
    the two-link kernel's closed form and the URDF arm the chain kernel's RNEA of the same URDF.
    """
    builtin = build(load("paper", duration=duration))
    urdf = build(load("paper-urdf", duration=duration))
    a = integrate(builtin)
    urdf.loop.t_stops = np.union1d(urdf.loop.t_stops, a.step_t)
    b = integrate(urdf)
    assert a.status == b.status == 0
    xa = builtin.robot.fk(a.y[:, :2])
    xb = urdf.robot.fk(b.y[:, :2])
    return float(np.abs(xa - xb).max())


@pytest.mark.slow
def test_urdf_two_link_reproduces_the_builtin_paper_run_through_the_force_onset():
    assert same_steps_deviation(11.5) < 1e-9


@pytest.mark.slow
def test_urdf_two_link_reproduces_the_builtin_paper_run_over_40_s():
    """The whole horizon on the compiled kernels (Pinocchio's numpy path over 40 s took 90 s of a test worker; the
    chain kernel's dynamics equal Pinocchio's in tests/test_chain_kernel.py, and the run through the force onset
    above is Pinocchio's)."""
    from blfrun.sim.compiled import kernels

    assert kernels.kernel_of(build(load("paper-urdf", duration=1.0))).__name__.endswith("chain_kernel")
    assert same_steps_deviation(40.0, kernels.integrate) < 1e-9


def test_arm3_short_run_stays_in_its_3d_box():
    run = blfrun.simulate(load("arm3", duration=1.0, output_dt=0.05))
    assert run.status == "ok" and len(run.metrics["min_constraint_margin"]) == 3
    assert min(run.metrics["min_constraint_margin"]) > 0
    assert run.data.filter(like="theta_hat_").shape[1] == 3


@pytest.mark.slow
def test_ur5_with_the_wrist_locked_passes_blfrun_check(tmp_path):
    """The shipped real-arm scenario (needs the robots extra: example-robot-data-loaders)."""
    pytest.importorskip("example_robot_data")
    junit = tmp_path / "junit.xml"
    r = subprocess.run([*BLFRUN, "check", str(ROOT / "scenarios" / "ur5.toml"),
                        "--junit", str(junit)], capture_output=True, text=True, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    assert "ur5 (" in r.stdout and "run ok" in r.stdout and "as expected" in r.stdout
    assert 'failures="0"' in junit.read_text()


def test_ur5_estimates_its_payload():
    pytest.importorskip("example_robot_data")
    run = blfrun.simulate(load("ur5", output_dt=0.1))
    assert run.status == "ok" and min(run.metrics["min_constraint_margin"]) > 0
    assert abs(run.metrics["theta_hat_final"][0] - 2.0) < 0.05  # the 2 kg payload, from θ̂(0) = 0
