"""The batch manifest's edges (docs/batch.md): --plan under --set / --config, placeholders, duplicate keys, sizes.

No Ray and no cell runs here: a finished cell is a workspace whose ``metrics.json`` carries the
cell's fingerprint, as ``t2m.batch.cell.cell_done`` reads it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from t2m.batch.manifest import load_manifest, parse_manifest, plan_cells, with_options
from t2m.cli.main import main
from t2m.config import DEFAULT_CONFIG
from t2m.errors import InputError

SYNTH = DEFAULT_CONFIG.parent / "synthetic.yaml"


def _manifest(folder: Path, **extra) -> Path:
    m = {"config": str(SYNTH), "sequences": [{"path": "a"}], "settings": {"full": []}, **extra}
    path = folder / "manifest.yaml"
    path.write_text(json.dumps(m))  # JSON is YAML
    return path


def _finish(out: Path, cell) -> None:
    """Make ``cell``'s workspace look finished by ``t2m batch`` (its fingerprint, exports, summary)."""
    ws = cell.workspace(out)
    ws.mkdir(parents=True)
    (ws / "metrics.json").write_text(json.dumps({"batch": {"fingerprint": cell.fingerprint()}, "exports": {},
                                                 "summary": {}}))


def test_plan_reports_done_exactly_for_the_cells_the_batch_would_skip(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)
    path, out = _manifest(tmp_path), tmp_path / "out"
    [cell] = plan_cells(with_options(load_manifest(path), ["mapping.iterations=3"]))
    _finish(out, cell)  # a batch run with --set mapping.iterations=3 finished this cell
    assert main(["batch", str(path), "--out", str(out), "--plan", "--set", "mapping.iterations=3"]) == 0
    assert capsys.readouterr().out.splitlines() == ["done    a/full/s0", "t2m batch: 1 cells"]
    # without the --set (or with another one) the same command would run the cell again: the plan says so
    for extra in ([], ["--set", "mapping.iterations=4"], ["--config", str(SYNTH)]):
        assert main(["batch", str(path), "--out", str(out), "--plan", *extra]) == 0
        assert capsys.readouterr().out.splitlines()[0] == "to run  a/full/s0", extra


@pytest.mark.parametrize("extra, needle", [
    (["--set", "mapping.colour=3"], "setting full: --set mapping.colour=3: unknown key"),
    (["--config", "no/such.yaml"], "no/such.yaml"),
])
def test_plan_refuses_what_the_batch_refuses(tmp_path, monkeypatch, capsys, extra, needle):
    monkeypatch.setitem(sys.modules, "ray", None)
    assert main(["batch", str(_manifest(tmp_path)), "--out", str(tmp_path / "out"), "--plan", *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("t2m: error: ") and needle in err[0], err


@pytest.mark.parametrize("path", ["s_{seed[0]}", "s_{seed.foo}", "s_{seed.imag}", "s_{seed:>1}", "s_{seed!r}",
                                  "s_{0}", "s_{}", "s_{seed", "s_}"])
def test_only_the_plain_seed_placeholder_is_accepted(tmp_path, path):
    data = {"sequences": [{"path": path, "name": "s"}], "seeds": [0, 1]}
    with pytest.raises(InputError, match=r"the only placeholder a path may hold is \{seed\}"):
        parse_manifest(data, source=tmp_path / "m.yaml")


def test_the_seed_placeholder_gives_each_seed_its_own_path(tmp_path):
    m = parse_manifest({"sequences": [{"path": "s_{seed}_{{x}}", "name": "s"}], "seeds": [3, 12]},
                       source=tmp_path / "m.yaml")
    assert [c.data for c in plan_cells(m)] == [str(tmp_path / "s_3_{x}"), str(tmp_path / "s_12_{x}")]


@pytest.mark.parametrize("text, key, line", [
    ("sequences: [a]\nsettings: {full: []}\nsettings: {rigid: []}\n", "settings", 3),
    ("sequences: [a]\nsettings:\n  full: []\n  full: [mapping.iterations=3]\n", "full", 4),
    ("sequences:\n  - {path: a, name: x, name: y}\n", "name", 2),
])
def test_a_key_given_twice_is_an_error_naming_it_and_its_line(tmp_path, capsys, text, key, line):
    path = tmp_path / "m.yaml"
    path.write_text(text)
    assert main(["batch", str(path), "--out", str(tmp_path / "o"), "--plan"]) == 2
    assert capsys.readouterr().err == f"t2m: error: {path}: key {key!r} given twice (line {line}); each key once\n"


@pytest.mark.parametrize("size", ["0x0", "8x8", "15x256", "320x8193", "99999x99999"])
def test_size_is_range_checked_as_run_size(tmp_path, size):
    with pytest.raises(InputError, match=rf"sequences\[0\].size: '{size}': width and height must be 16..8192 px"):
        parse_manifest({"sequences": [{"path": "a", "size": size}]}, source=tmp_path / "m.yaml")
    parse_manifest({"sequences": [{"path": "a", "size": "16x8192"}]}, source=tmp_path / "m.yaml")


def test_many_seeds_are_checked_without_a_configuration_load_each(tmp_path, monkeypatch):
    import t2m.config

    loads = []
    real = t2m.config.load_config
    monkeypatch.setattr(t2m.config, "load_config", lambda *a, **k: loads.append(1) or real(*a, **k))
    seeds = list(range(100_000))
    m = parse_manifest({"sequences": ["a"], "seeds": seeds, "seed_keys": ["odometry.seed"],
                        "settings": {"x": [], "y": ["mapping.iterations=3"]}}, source=tmp_path / "m.yaml")
    assert len(loads) <= 8 and len(plan_cells(m)) == 200_000  # lowest, highest, an even, an odd seed per setting
    # a seed a key cannot take is still found
    with pytest.raises(InputError, match=r"setting x: --set odometry.seed=-1|expected a non-empty list"):
        parse_manifest({"sequences": ["a"], "seeds": [5, -1], "seed_keys": ["odometry.seed"],
                        "settings": {"x": []}}, source=tmp_path / "m.yaml")


def test_plan_of_many_seeds_prints_at_once(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)
    path = _manifest(tmp_path, seeds=list(range(20_000)))
    assert main(["batch", str(path), "--out", str(tmp_path / "out"), "--plan"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 20_001 and lines[-1] == "t2m batch: 20000 cells"
