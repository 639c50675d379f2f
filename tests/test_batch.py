"""`t2m batch` (issue 15): manifest checks, a cell's verdicts, and batches on a local Ray (2 CPUs).

The Ray tests share one local Ray instance (2 CPUs) and two tiny synthetic
scenes. The first batch (2 sequences x 2 settings + a sequence whose path does
not exist) runs uninterrupted; the second reruns it with one cell removed and
a launcher that SIGKILLs that cell's first attempt in the middle of its run:
Ray retries it, the three others are skipped as done, and the table is the
first batch's (the seconds per frame aside, which are timings).
"""

from __future__ import annotations

import _thread
import json
import os
import shutil
import signal
import stat
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from t2m.batch.cell import CellCrashed, CellFailed, cell_done, run_cell
from t2m.batch.manifest import parse_manifest, plan_cells
from t2m.cli.main import main
from t2m.config import DEFAULT_CONFIG, SynthConfig
from t2m.errors import InputError
from t2m.synthetic import write_sequence

ROOT = Path(__file__).resolve().parent.parent
SYNTH = DEFAULT_CONFIG.parent / "synthetic.yaml"
FAST = ["mapping.iterations=2", "mapping.iterations_first=5", "mapping.pose_iterations=1",
        "run.checkpoint_every=1"]  # a checkpoint (and metrics.json) after every frame: a kill leaves one
KILLED = "a/full/s0"
FIGURES = ("psnr", "ssim", "ate", "rpe", "rpe_deg")  # s_frame is a timing


def _manifest(folder: Path, bad: bool = True) -> Path:
    seqs = [{"path": "a", "gt": "a"}, {"path": "b", "gt": "b", "prior": "b/groundtruth.txt"}]
    if bad:
        seqs.append({"path": "no/such/sequence", "name": "bad"})
    m = {"config": str(SYNTH), "set": FAST, "sequences": seqs,
         "settings": {"full": [], "rigid": ["mapping.no_deformation=true"]}}
    path = folder / "manifest.yaml"
    path.write_text(json.dumps(m))  # JSON is YAML
    return path


# ---------------------------------------------------------------------------- without Ray


def test_without_ray_batch_says_how_to_install(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError, as when it is missing
    (tmp_path / "a").mkdir()
    rc = main(["batch", str(_manifest(tmp_path)), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("t2m: error: ") and err.count("\n") == 1
    assert "pip install 't2m[batch]'" in err
    assert not (tmp_path / "out").exists()


def test_plan_lists_the_cells_without_ray(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)
    assert main(["batch", str(_manifest(tmp_path)), "--out", str(tmp_path / "out"), "--plan"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == ["to run  a/full/s0", "to run  a/rigid/s0", "to run  b/full/s0", "to run  b/rigid/s0",
                     "to run  bad/full/s0", "to run  bad/rigid/s0", "t2m batch: 6 cells"]


@pytest.mark.parametrize("patch, needle", [
    ({"colour": 1}, "unknown key(s) colour"),
    ({"sequences": []}, "`sequences:` must be a non-empty list"),
    ({"sequences": ["a", "a"]}, "sequence name(s) a used twice"),
    ({"sequences": ["a"], "priors": ["light"]}, "need its `prior:` (or `gt:`)"),
    ({"priors": ["medium"]}, "prior levels must be"),
    ({"settings": {"x": ["mapping.iterations=-3"]}}, "setting x: --set mapping.iterations=-3"),
    ({"settings": {"x/y": []}}, "a name is letters"),
    ({"seeds": [0, 0]}, "repeated seed"),
    ({"sequences": [{"path": "s_{seed}"}]}, "needs a `name:`"),
    ({"sequences": [{"path": "s_{run}", "name": "s"}]}, "the only placeholder"),
])
def test_manifest_errors_name_the_file_and_entry(tmp_path, patch, needle):
    data = {"sequences": [{"path": "a", "gt": "a"}], "settings": {"full": []}, **patch}
    with pytest.raises(InputError) as e:
        parse_manifest(data, source=tmp_path / "m.yaml")
    assert str(e.value).startswith(str(tmp_path / "m.yaml")) and needle in str(e.value)


def test_bad_manifest_file_is_one_line_exit_2(tmp_path, capsys):
    m = tmp_path / "m.yaml"
    m.write_text("sequences: [a\n")
    assert main(["batch", str(m), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"t2m: error: {m}: not valid YAML") and err.count("\n") == 1


def test_plan_is_the_grid_in_manifest_order(tmp_path):
    m = parse_manifest({"sequences": [{"path": "s{seed}", "name": "s", "gt": "s{seed}"}],
                        "seeds": [3, 4], "seed_keys": ["mapping.seed"], "priors": ["none", "light"],
                        "settings": {"full": [], "abl": {"set": ["mapping.no_pose_opt=true"], "priors": ["heavy"]}}},
                       source=tmp_path / "m.yaml")
    cells = plan_cells(m)
    assert [c.key for c in cells] == ["s/full/s3", "s/full/s4", "s/full-light/s3", "s/full-light/s4",
                                      "s/abl-heavy/s3", "s/abl-heavy/s4"]
    c = cells[-1]
    assert c.data == str(tmp_path / "s4") and c.prior_source == c.gt == str(tmp_path / "s4")
    assert c.overrides == ("mapping.no_pose_opt=true", "mapping.seed=4") and c.prior_level == "heavy"
    assert c.workspace(tmp_path / "o") == tmp_path / "o" / "s" / "abl-heavy" / "s4"
    assert len({x.fingerprint() for x in cells}) == len(cells)


# ---------------------------------------------------------------------------- one cell, no Ray


def _spec(tmp_path: Path, data: Path) -> dict:
    return {"key": "x/y/s0", "ws": str(tmp_path / "ws"), "data": str(data), "prior_level": "none",
            "prior_source": None, "gt": None, "threads": 3, "seed": 0}


def _fake_python(code: str) -> list[str]:
    """A launcher whose 'cell' is ``code`` (its sys.argv[1:] are ``-m t2m.cli.batch_cell SPEC``)."""
    return [sys.executable, "-c", textwrap.dedent(code)]


def test_cell_verdicts_from_exit_status(tmp_path):
    spec = _spec(tmp_path, tmp_path)
    with pytest.raises(CellFailed, match=r"attempt 1 .*: t2m: error: cfg.yaml: bad value"):
        run_cell(spec, "b1", _fake_python("import sys; print('t2m: error: cfg.yaml: bad value'); sys.exit(2)"))
    with pytest.raises(CellCrashed, match="attempt 2 .*: exit 3: boom"):
        run_cell(spec, "b1", _fake_python("import sys; print('boom'); sys.exit(3)"))
    with pytest.raises(CellCrashed, match="killed by SIGKILL"):
        run_cell(spec, "b1", _fake_python("import os, signal; os.kill(os.getpid(), signal.SIGKILL)"))
    out = run_cell(spec, "b2", _fake_python("import os; print('threads', os.environ['OMP_NUM_THREADS'], "
                                            "os.environ['OMP_WAIT_POLICY'])"))
    assert out["attempt"] == 1  # counted per batch invocation
    log = (tmp_path / "ws" / "batch.log").read_text()
    assert "threads 3 PASSIVE" in log and log.count("=== t2m batch x/y/s0 batch b1 attempt") == 3
    with pytest.raises(CellFailed, match=f"sequence {tmp_path / 'nope'}: not found on"):
        run_cell(_spec(tmp_path, tmp_path / "nope"), "b3", _fake_python("print('never')"))


def test_cancelled_cell_terminates_its_subprocess(tmp_path):
    """Ray cancels a task (Ctrl-C of the batch) with ``_thread.interrupt_main()``: the subprocess gets SIGTERM."""
    flag = tmp_path / "terminated"
    code = f"""
        import signal, sys, time
        def bye(*a):
            open({str(flag)!r}, "w").write("SIGTERM")
            sys.exit(143)
        signal.signal(signal.SIGTERM, bye)
        print("started", flush=True)
        time.sleep(60)
    """
    # interrupt_main does nothing while SIGINT is ignored, as it is in a process started in the background
    # by a non-interactive shell (`.ci/run &`); a Ray worker has Python's handler, so the test installs it
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(2.0, _thread.interrupt_main)  # what ray.cancel(force=False) does in the worker
    timer.start()
    t0 = time.perf_counter()
    try:
        with pytest.raises(KeyboardInterrupt):
            run_cell(_spec(tmp_path, tmp_path), "b1", _fake_python(code))
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    assert flag.read_text() == "SIGTERM" and time.perf_counter() - t0 < 30
    assert "attempt 1: cancelled after" in (tmp_path / "ws" / "batch.log").read_text()


# ---------------------------------------------------------------------------- batches on a local Ray


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    import logging

    # the workers (and so the cells' subprocesses) import this tree's t2m
    path = os.pathsep.join([str(ROOT)] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING,
             runtime_env={"env_vars": {"PYTHONPATH": path}})
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def scenes(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("batch")
    for name, seed, deform, motion in (("a", 0, "breathing", "moving"), ("b", 1, "tool", "intermittent")):
        write_sequence(SynthConfig(frames=4, width=96, height=80, seed=seed, deform=deform, motion=motion,
                                   segment_frames=2, pngs=True), root / name, progress=False)
    return root


@pytest.fixture(scope="module")
def first_batch(ray_local, scenes):
    from t2m.batch import load_manifest, run_batch

    manifest = load_manifest(_manifest(scenes))
    out = scenes / "out1"
    res = run_batch(manifest, out)
    return manifest, out, res


def _figures(out: Path) -> dict[str, dict]:
    cells = json.loads((out / "results.json").read_text())["cells"]
    return {c["key"]: (c["state"], c["figures"] and {k: c["figures"][k] for k in FIGURES}) for c in cells}


def test_batch_two_sequences_two_settings(first_batch):
    manifest, out, res = first_batch
    good = ["a/full/s0", "a/rigid/s0", "b/full/s0", "b/rigid/s0"]
    assert sorted(res.done) == good
    assert sorted(res.failed) == ["bad/full/s0", "bad/rigid/s0"]
    for key in good:
        c = next(c for c in res.cells if c.key == key)
        assert cell_done(c.workspace(out), c.fingerprint(), needs_eval=True)
        assert res.done[key]["attempt"] == 1
    # the bad path fails its own cells, with the path, and nothing else
    for key in res.failed:
        assert f"sequence {manifest.sequences[2].path}: not found on" in res.failed[key]
    figs = _figures(out)
    assert all(figs[k][0] == "done" and all(v is not None for v in figs[k][1].values()) for k in good)
    assert figs["bad/full/s0"] == ("failed", None)
    md = (out / "results.md").read_text()
    assert "| a | full | 1/1 |" in md and "| bad | rigid | 0/1 |" in md and "Failed cells (2)" in md
    # one report page per finished cell, linked from the results page
    assert "Reports (4, one page per cell):" in md
    for key in good:
        assert f"- [`{key}`]({key}/report.html)" in md
        assert "<figure" in (out / key / "report.html").read_text(encoding="utf-8")
    csv_rows = (out / "results.csv").read_text().splitlines()
    assert csv_rows[0].startswith("sequence,setting,seeds,done,failed,psnr_median") and len(csv_rows) == 7
    rows = json.loads((out / "results.json").read_text())["rows"]
    a_full = next(r for r in rows if (r["sequence"], r["setting"]) == ("a", "full"))
    assert a_full["psnr"]["median"] == figs["a/full/s0"][1]["psnr"] and a_full["psnr"]["n"] == 1
    assert 15 < a_full["psnr"]["median"] < 45 and 0 < a_full["ssim"]["median"] <= 1


def _killer(folder: Path, target: str) -> Path:
    """A launcher that SIGKILLs the first attempt of ``target`` mid-run (after a checkpoint's metrics.json)."""
    script = folder / "kill_once.py"
    script.write_text(f"#!{sys.executable}\n" + textwrap.dedent(f"""
        import json, os, signal, subprocess, sys, time
        from pathlib import Path
        spec = json.loads(sys.argv[-1])
        marker = Path({str(folder)!r}) / "killed.json"
        if spec["key"] != {target!r} or marker.exists():
            os.execv(sys.executable, [sys.executable] + sys.argv[1:])
        proc = subprocess.Popen([sys.executable] + sys.argv[1:])
        metrics, seen = Path(spec["ws"]) / "metrics.json", {{}}
        t_end = time.time() + 600
        while proc.poll() is None and time.time() < t_end:
            if metrics.is_file():
                seen = json.loads(metrics.read_text())
                if seen.get("frames"):
                    break
            time.sleep(0.02)
        running = proc.poll() is None
        proc.kill()
        proc.wait()
        marker.write_text(json.dumps({{"running": running, "frames": len(seen.get("frames", [])),
                                        "keys": sorted(seen)}}))
        os.kill(os.getpid(), signal.SIGKILL)
    """))
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    return script


def test_killed_cell_is_retried_and_the_table_is_the_same(first_batch, scenes):
    from t2m.batch import BatchOptions, run_batch

    manifest, out1, _ = first_batch
    out2 = scenes / "out2"
    shutil.copytree(out1, out2)
    shutil.rmtree(out2 / KILLED)  # this cell runs again; the other three are done
    res = run_batch(manifest, out2, BatchOptions(python=[str(_killer(scenes, KILLED))]))
    killed = json.loads((scenes / "killed.json").read_text())
    assert killed["running"] and killed["frames"] >= 1 and "batch" not in killed["keys"]  # killed mid-run
    assert res.done[KILLED]["attempt"] == 2
    assert {k: v for k, v in res.done.items() if k != KILLED} == {k: {"skipped": True} for k in
                                                                  ("a/rigid/s0", "b/full/s0", "b/rigid/s0")}
    log = (out2 / KILLED / "batch.log").read_text()
    assert "attempt 1: exit -9" in log and "attempt 2: exit 0" in log
    assert _figures(out2) == _figures(out1)
