"""Publishing run folders under faults and concurrency: the guard in every caller, the lock, the atomic swap,
recovery of a killed run, symbolic links — with real processes, real signals and real files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fault_helpers import cli, snapshot, start, wait_for
from helpers import ROOT, make_scenario, processes_naming

import blfrun
from blfrun.core import files as io
from blfrun.core.errors import BlfrunError
from blfrun.output.publish import MANIFEST, guard_run_dir, publish_run

SHORT = '[simulation]\nduration = 0.5\noutput_dt = 0.05\nengine = "reference"\n'


def scenario(folder: Path, name: str = "short", text: str = "") -> Path:
    p = folder / f"{name}.toml"
    p.write_text(f'name = "{name}"\n' + text + SHORT)
    return p






def hidden(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


@pytest.fixture(scope="module")
def short_run():
    return blfrun.simulate(make_scenario(name="short", simulation={"duration": 0.2, "output_dt": 0.05,
                                                                   "engine": "reference"}))  # fmt: skip


# --- item 1: `check --out` gets the guard (it lives in publish_run) ----------------------------------------------


def test_check_out_does_not_delete_unrelated_files(tmp_path):
    mine = tmp_path / "out" / "short"
    mine.mkdir(parents=True)
    (mine / "notes.txt").write_text("my notes")
    r = cli("check", str(scenario(tmp_path)), "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and "holds no blfrun run" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert (mine / "notes.txt").read_text() == "my notes" and sorted(os.listdir(mine)) == ["notes.txt"]


def test_check_out_does_not_overwrite_a_run_of_another_scenario(tmp_path):
    out = tmp_path / "out"
    assert cli("simulate", str(scenario(tmp_path)), "--out", str(out / "short"), "--no-report").returncode == 0
    before = snapshot(out / "short")
    other = tmp_path / "b"
    other.mkdir()
    r = cli("check", str(scenario(other, text="[controller]\nsigma = 0.05\n")), "--out", str(out))
    assert r.returncode == 2 and "different scenario" in r.stderr, r.stderr
    assert snapshot(out / "short") == before


def test_publish_run_guards_every_caller(tmp_path, short_run):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "data.bin").write_bytes(b"\0\1")
    with pytest.raises(BlfrunError, match="holds no blfrun run"):
        publish_run(short_run, folder, report=False, force=True)
    assert sorted(os.listdir(folder)) == ["data.bin"] and hidden(tmp_path) == []


# --- item 2: --force never deletes sweeps or foreign files ------------------------------------------------------


def test_a_scenario_named_sweeps_never_deletes_the_sweeps(tmp_path):
    sweep = tmp_path / "reports" / "sweeps" / "ablation"
    sweep.mkdir(parents=True)
    (sweep / "sweep.json").write_text("{}")
    (sweep / "results.csv").write_text("run\n0\n")
    r = cli("simulate", str(scenario(tmp_path, name="sweeps")), "--force", "--no-report", cwd=tmp_path)
    assert r.returncode == 2 and "sweeps" in r.stderr and "--force neither" in r.stderr, r.stderr
    assert (sweep / "results.csv").read_text() == "run\n0\n"


@pytest.mark.parametrize("marker", ["sweep.json", "nested-sweep", "nested-run", "foreign-file"])
def test_force_replaces_only_blfrun_runs(tmp_path, short_run, marker):
    out = tmp_path / "run"
    publish_run(short_run, out, report=False)
    if marker == "sweep.json":
        (out / "sweep.json").write_text("{}")
    elif marker == "foreign-file":
        (out / "thesis.tex").write_text("chapter 1")
    else:
        (out / "inside").mkdir()
        (out / "inside" / ("sweep.json" if marker == "nested-sweep" else "summary.json")).write_text("{}")
    before = snapshot(out)
    with pytest.raises(BlfrunError, match="choose another --out"):
        guard_run_dir(short_run.scenario, out, force=True)
    with pytest.raises(BlfrunError, match="choose another --out"):
        publish_run(short_run, out, report=False, force=True)
    assert snapshot(out) == before


def test_a_rerun_replaces_what_blfrun_wrote(tmp_path, short_run):
    out = tmp_path / "run"
    publish_run(short_run, out, report=False)
    entries = json.loads((out / MANIFEST).read_text())["entries"]
    assert "summary.json" in entries and MANIFEST in entries
    publish_run(short_run, out, report=False)  # its own files are no strangers
    assert sorted(os.listdir(out)) == sorted(entries) and hidden(tmp_path) == []


# --- item 3: two concurrent writers of one folder ---------------------------------------------------------------


@pytest.mark.slow  # two racing processes
def test_a_second_simulate_into_the_same_folder_is_refused_while_the_first_publishes(tmp_path):
    out = tmp_path / "new"
    first = start("simulate", str(scenario(tmp_path)), "--out", str(out), "--no-report",
                  env={io.FAULT_ENV: "publish.locked:60"})  # fmt: skip
    try:
        wait_for(first, "fault point publish.locked")  # the first holds the lock, nothing is published yet
        other = tmp_path / "b"
        other.mkdir()
        second = cli("simulate", str(scenario(other, text="[controller]\nsigma = 0.05\n")), "--out", str(out),
                     "--no-report")  # fmt: skip
        assert second.returncode == 2, second.stderr
        assert "being written by another blfrun process" in second.stderr and f"pid {first.pid}" in second.stderr
        assert not out.exists()
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=60)
    assert not out.exists() and hidden(tmp_path) == []  # the interrupted first left nothing behind


@pytest.mark.slow
def test_report_and_simulate_force_into_the_same_folder_exclude_each_other(tmp_path):
    out = tmp_path / "run"
    a = scenario(tmp_path)
    assert cli("simulate", str(a), "--out", str(out), "--no-report").returncode == 0
    old = snapshot(out)
    other = tmp_path / "b"
    other.mkdir()
    b = scenario(other, text="[controller]\nsigma = 0.05\n")
    first = start("simulate", str(b), "--out", str(out), "--no-report", "--force",
                  env={io.FAULT_ENV: "publish.locked:60"})  # fmt: skip
    try:
        wait_for(first, "fault point publish.locked")
        r = cli("report", str(out))  # refused while simulate holds the folder, nothing written into it
        assert r.returncode == 2 and "being written by another blfrun process" in r.stderr, r.stderr
        assert snapshot(out) == old
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=60)
    rep = start("report", str(out), env={io.FAULT_ENV: "report.locked:60"})
    try:
        wait_for(rep, "fault point report.locked")
        r = cli("simulate", str(b), "--out", str(out), "--no-report", "--force")
        assert r.returncode == 2 and "being written by another blfrun process" in r.stderr, r.stderr
    finally:
        rep.send_signal(signal.SIGINT)
        rep.communicate(timeout=60)
    assert snapshot(out) == old and hidden(tmp_path) == []
    r = cli("report", str(out))  # unhindered: rendered in a sibling and swapped in, the run's files unchanged
    assert r.returncode == 0 and (out / "report.html").is_file(), r.stderr
    assert {k: v for k, v in snapshot(out).items() if k in old and k != MANIFEST} == \
        {k: v for k, v in old.items() if k != MANIFEST}  # fmt: skip
    assert hidden(tmp_path) == []


def test_a_folder_lock_is_exclusive_and_leaves_no_file(tmp_path):
    target = tmp_path / "run"
    with io.FolderLock(target):
        assert (tmp_path / ".run.lock").read_text().strip() == str(os.getpid())
        with pytest.raises(io.FolderBusy, match=f"being written by another blfrun process \\(pid {os.getpid()}\\)"):
            io.FolderLock(target).acquire()
    assert hidden(tmp_path) == []
    with io.FolderLock(target):  # free again
        pass
    with io.FolderLock(tmp_path / "missing" / "run", required=False):  # nowhere to put the lock: a no-op
        pass


def test_the_lock_of_a_killed_process_is_not_stale(tmp_path, short_run):
    out = tmp_path / "run"
    proc = start("simulate", str(scenario(tmp_path)), "--out", str(out), "--no-report",
                 env={io.FAULT_ENV: "publish.locked:60"})  # fmt: skip
    wait_for(proc, "fault point publish.locked")
    assert (tmp_path / ".run.lock").read_text().strip() == str(proc.pid)
    with pytest.raises(io.FolderBusy, match=f"pid {proc.pid}"):
        publish_run(short_run, out, report=False)
    proc.kill()
    proc.communicate()
    publish_run(short_run, out, report=False)  # the kernel dropped the dead process's lock
    assert (out / "summary.json").is_file() and hidden(tmp_path) == []


def published_a_then_b(tmp_path: Path) -> tuple[Path, Path, Path, dict[str, bytes]]:
    """A run of scenario a published in ``tmp_path/run``, and a scenario b (another σ) to publish over it: the run
    folder, a, b and the snapshot of a's folder."""
    out = tmp_path / "run"
    a = scenario(tmp_path)
    b_dir = tmp_path / "b"
    b_dir.mkdir()
    b = scenario(b_dir, text="[controller]\nsigma = 0.05\n")
    assert cli("simulate", str(a), "--out", str(out), "--no-report").returncode == 0
    return out, a, b, snapshot(out)


@pytest.mark.slow
@pytest.mark.parametrize("point", ["publish.locked", "publish.assembled"])
def test_sigterm_is_handled_like_ctrl_c_the_old_run_kept_nothing_left(tmp_path, point):
    """SIGTERM (a job scheduler, `kill`) of `blfrun simulate` while it publishes, with its report's figure workers
    running: exit 130 with one line, the previous run as it was, no temporary folder and no worker left."""
    out, a, b, old = published_a_then_b(tmp_path)
    proc = start("simulate", str(b), "--out", str(out), "--force",
                 env={io.FAULT_ENV: f"{point}:60", "BLFRUN_REPORT_WORKERS": "2"})  # fmt: skip
    wait_for(proc, f"fault point {point}")
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1].startswith("interrupted:") and "Traceback" not in err
    assert snapshot(out) == old
    assert hidden(tmp_path) == []
    assert processes_naming(str(out)) == []  # no figure worker left


# --- item 4 and 21: SIGKILL at the swap, recovery on the next run -----------------------------------------------


@pytest.mark.parametrize(
    ("point", "env"),
    [("swap.exchanged", {}), ("swap.moved-aside", {io.NO_EXCHANGE_ENV: "1"}), ("publish.assembled", {})],
)
@pytest.mark.slow
def test_sigkill_during_the_swap_loses_nothing_and_the_next_run_recovers(tmp_path, point, env):
    out, a, b, old = published_a_then_b(tmp_path)
    proc = start("simulate", str(b), "--out", str(out), "--no-report", "--force",
                 env={io.FAULT_ENV: f"{point}:60", **env})  # fmt: skip
    wait_for(proc, f"fault point {point}")
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    left = [n for n in hidden(tmp_path) if n != ".run.lock"]
    assert left, "the kill should leave a leftover to recover"
    if point == "swap.exchanged":
        assert json.loads((out / "summary.json").read_text())["scenario"]["controller"]["sigma"] == 0.05
    elif point == "swap.moved-aside":
        assert not out.exists() and any(n.startswith(".run.old-") for n in left)  # the window exchange closes
    else:
        assert snapshot(out) == old
    # the next run (a's scenario, without --force) finds the previous state restored, then publishes
    r = cli("simulate", str(a), "--out", str(out), "--no-report")
    if point == "swap.exchanged":  # b's run is in place: a needs --force, and is refused without
        assert r.returncode == 2 and "different scenario" in r.stderr, r.stderr
        assert hidden(tmp_path) == left  # a refused command touches nothing, its leftovers neither
        assert cli("simulate", str(a), "--out", str(out), "--no-report", "--force").returncode == 0
    else:  # a's run is (back) in place: the same scenario reruns
        assert r.returncode == 0, r.stderr
        assert snapshot(out)["timeseries.csv"] == old["timeseries.csv"]
    assert hidden(tmp_path) == []


def test_recover_folder_restores_a_missing_target_and_removes_the_rest(tmp_path):
    target = tmp_path / "run"
    for name, content in ((".run.old-aaaaaaaa", "older"), (".run.old-bbbbbbbb", "newer"),
                          (".run.0123abcd.tmp", "half"), (".run.x.tmp", "not ours"), (".runx.old-cc", "other"),
                          (".run.mydraft1.tmp", "no hex"), (".run.old-keepkeep", "no hex")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(content)
        time.sleep(0.01)  # mtimes in order  # fmt: skip
    (tmp_path / ".run.cafebabe.tmp").mkdir()  # blfrun's name, but no run inside: not blfrun's leftover
    (tmp_path / ".run.cafebabe.tmp" / "notes").write_text("mine")
    (tmp_path / ".run.old-deadbeef").write_text("a plain file is never a leftover")
    half = io.make_sibling_dir(target)  # killed while assembling, before any run file: ours by its marker
    (half / "figures").mkdir()
    (tmp_path / ".run.00000000.tmp").mkdir()  # killed between its mkdir and its marker: empty, nothing to lose
    done = io.recover_folder(target)
    assert (target / "summary.json").read_text() == "newer" and len(done) == 5 and not half.exists()
    assert hidden(tmp_path) == [".run.cafebabe.tmp", ".run.mydraft1.tmp", ".run.old-deadbeef",
                                ".run.old-keepkeep", ".run.x.tmp", ".runx.old-cc"]  # fmt: skip
    assert io.recover_folder(target) == []


@pytest.mark.slow  # a process each; its sibling refusals stay in the fast suite
def test_a_refused_or_fresh_simulate_leaves_hidden_neighbours_of_out_alone(tmp_path):
    """Hidden files and folders beside --out that are not blfrun's leftovers survive, whatever the exit code."""
    hid = tmp_path / "hid"
    hid.mkdir()
    (hid / ".run.old.notes").write_text("n")
    (hid / ".run.mydraft1.tmp").write_text("d")
    (hid / ".run.old-keep").mkdir()
    (hid / ".run.old-keep" / "f").write_text("")
    (hid / ".run.0123abcd.tmp").mkdir()  # blfrun's name but a user's folder (no run inside)
    (hid / ".run.0123abcd.tmp" / "draft").write_text("mine")
    before = snapshot(hid)
    (hid / "other").mkdir()
    (hid / "other" / "x").write_text("not a run")
    r = cli("simulate", str(scenario(tmp_path)), "--no-report", "--out", str(hid / "other"), cwd=tmp_path)
    assert r.returncode == 2, r.stderr  # refused: nothing beside it is touched
    r = cli("simulate", str(scenario(tmp_path)), "--no-report", "--out", str(hid / "run"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    after = snapshot(hid)
    assert {k: v for k, v in after.items() if not k.startswith(("run", "other"))} == before


def test_the_exchange_is_atomic_on_linux(tmp_path):
    if sys.platform != "linux":
        pytest.skip("renameat2 is Linux-only")
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    (a / "x").write_text("a")
    (b / "y").write_text("b")
    assert io.exchange_paths(a, b)
    assert os.listdir(a) == ["y"] and os.listdir(b) == ["x"]


def test_out_a_symlink_replaces_what_it_points_to(tmp_path, short_run):
    real = tmp_path / "real"
    link = tmp_path / "link"
    publish_run(short_run, real, report=False)
    link.symlink_to(real)
    before = real.stat().st_ino
    publish_run(short_run, link, report=False)
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert real.stat().st_ino != before and (real / "summary.json").is_file()  # a new folder at the target
    assert hidden(tmp_path) == []
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "made")
    publish_run(short_run, dangling, report=False)
    assert dangling.is_symlink() and (tmp_path / "made" / "summary.json").is_file()


def test_out_a_symlink_loop_is_refused_and_left_as_it_is(tmp_path, short_run, capsys):
    """docs/outputs.md: the link stays. A loop cannot be followed, so nothing is written and nothing replaced —
    by the library and by every command's --out (one line naming it, exit 2)."""
    from blfrun.app import cli
    (tmp_path / "loopA").symlink_to("loopB")
    (tmp_path / "loopB").symlink_to("loopA")
    loop = tmp_path / "loopA"
    with pytest.raises(BlfrunError, match="a symbolic link loop"):
        publish_run(short_run, loop, report=False)
    runs = [publish_run(short_run, tmp_path / n, report=False) for n in ("r1", "r2")]
    for args in (
        ["simulate", str(scenario(tmp_path)), "--no-report"],
        ["check", str(scenario(tmp_path))],
        ["compare", *map(str, runs)],
        ["sweep", str(scenario(tmp_path)), "--grid", "controller.sigma=0,1"],
    ):
        with pytest.raises(SystemExit) as e:
            cli.main([*args, "--out", str(loop)])
        err = capsys.readouterr().err
        assert e.value.code == 2 and err.startswith(f"error: --out {loop}: a symbolic link loop"), err
        assert err.count("\n") == 1
    assert os.readlink(tmp_path / "loopA") == "loopB" and os.readlink(tmp_path / "loopB") == "loopA"
    assert hidden(tmp_path) == []  # no ".loopA.<hex8>.tmp" link left beside it


@pytest.mark.slow
def test_a_killed_report_leaves_a_temporary_that_the_next_report_removes(tmp_path):
    out = tmp_path / "run"
    assert cli("simulate", str(scenario(tmp_path)), "--out", str(out), "--no-report").returncode == 0
    rep = start("report", str(out))
    try:
        t0 = time.monotonic()  # killed once its sibling copy holds the run: rendering the figures
        while not [p for p in tmp_path.glob(".run.*.tmp") if (p / "summary.json").is_file()]:
            assert rep.poll() is None and time.monotonic() - t0 < 120, rep.communicate()
            time.sleep(0.005)
        rep.send_signal(signal.SIGKILL)
    finally:
        rep.communicate(timeout=60)
    left = [p.name for p in tmp_path.glob(".run.*.tmp")]
    assert len(left) == 1
    r = cli("report", str(out))
    assert r.returncode == 0 and (out / "report.html").is_file(), r.stderr
    assert hidden(tmp_path) == []


# --- a real full disk: a 192 KB tmpfs in a private mount namespace ----------------------------------------------

IN_NAMESPACE = """
import json, subprocess, sys
from pathlib import Path
fs = Path(sys.argv[1])
subprocess.run(["mount", "-t", "tmpfs", "-o", "size=192k", "tmpfs", str(fs)], check=True)
def cli(*a):
    return subprocess.run([sys.executable, "-m", "blfrun.app.cli", *a], capture_output=True, text=True)
def snap(f):
    return {p.relative_to(f).as_posix(): p.read_bytes().hex() for p in sorted(f.rglob("*")) if p.is_file()}
a = cli("simulate", sys.argv[2], "--out", str(fs / "run"), "--no-report")
before = snap(fs / "run") if (fs / "run").is_dir() else None
b = cli("simulate", sys.argv[3], "--out", str(fs / "run"), "--force")  # the report does not fit
print(json.dumps({"a": a.returncode, "b": b.returncode, "b_err": b.stderr, "kept": snap(fs / "run") == before,
                  "left": sorted(p.name for p in fs.iterdir() if p.name != "run")}))
"""


@pytest.mark.slow
def test_a_full_disk_keeps_the_old_run_and_leaves_nothing(tmp_path):
    import shutil

    unshare = ["unshare", "-m"] if os.geteuid() == 0 else ["unshare", "-rm"]
    if not shutil.which("unshare") or subprocess.run([*unshare, "true"], capture_output=True).returncode != 0:
        pytest.skip("no private mount namespace here (unshare) for a tiny tmpfs")
    fs = tmp_path / "fs"
    fs.mkdir()
    b = tmp_path / "b"
    b.mkdir()
    r = subprocess.run([*unshare, sys.executable, "-c", IN_NAMESPACE, str(fs), str(scenario(tmp_path)),
                        str(scenario(b, text="[controller]\nsigma = 0.05\n"))], capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    if r.returncode != 0 and "mount" in r.stderr:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip().splitlines()[-1]}")
    res = json.loads(r.stdout)
    assert res["a"] == 0 and res["b"] == 2, res
    assert "No space left on device" in res["b_err"] and "previous contents are kept" in res["b_err"]
    assert "Traceback" not in res["b_err"] and len(res["b_err"].strip().splitlines()) == 1
    assert res["kept"] and res["left"] == []


def test_a_scenario_with_overrides_gets_its_own_default_folder():
    """``--set`` never collides with the run of the file itself (Hydra names multirun folders by overrides too)."""
    import blfrun
    from blfrun.output.publish import default_run_dir

    plain = blfrun.load_scenario(ROOT / "scenarios" / "paper.toml")
    over = blfrun.load_scenario(ROOT / "scenarios" / "paper.toml", {"controller.sigma": 0, "force.kind": "none"})
    assert default_run_dir(plain).name == "paper"
    assert default_run_dir(over).name == "paper+controller.sigma=0,force.kind=none"
    many = blfrun.load_scenario(ROOT / "scenarios" / "paper.toml", {
        "simulation.duration": 10.0, "controller.sigma": 0.02, "force.amplitude": [1.5, 2.5], "reference.beta": 0.8})
    assert len(default_run_dir(many).name) == len("paper+") + 8
