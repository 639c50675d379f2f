"""Typed configuration: defaults, YAML files, --set overrides and their errors."""

from pathlib import Path

import pytest
import yaml

from t2m.config import DEFAULT_CONFIG, Config, load_config, save_config
from t2m.errors import ConfigError


def test_default_yaml_matches_dataclass_defaults():
    # configs/default.yaml documents the defaults; it must not drift from the code.
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    assert data == Config().to_dict()


def test_file_then_overrides(tmp_path: Path):
    f = tmp_path / "c.yaml"
    f.write_text("synth:\n  frames: 12\n  deform: breathing\n")
    cfg = load_config(f, ["synth.seed=7", "synth.distort=true", "synth.baseline=0.004"])
    assert cfg.synth.frames == 12 and cfg.synth.deform == "breathing"
    assert cfg.synth.seed == 7 and cfg.synth.distort is True and cfg.synth.baseline == 0.004


def test_save_then_load_round_trip(tmp_path: Path):
    cfg = load_config(None, ["synth.frames=5"])
    save_config(cfg, tmp_path / "config.yaml")
    again = load_config(tmp_path / "config.yaml")
    assert again == cfg


@pytest.mark.parametrize(
    "override, fragment",
    [
        ("synth.nope=1", "unknown key 'nope'"),
        ("nosection.key=1", "unknown key 'nosection'"),
        ("synth.frames=abc", "expected an integer"),
        ("synth.frames=1.5", "expected an integer"),
        ("synth.distort=maybe", "expected true/false"),
        ("synth.deform=melt", "synth.deform"),
        ("frames=3", "expected section.key=value"),
    ],
)
def test_bad_overrides_name_the_key(override, fragment):
    with pytest.raises(ConfigError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        load_config(None, [override])


def test_bad_files(tmp_path: Path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("synth: [1, 2\n")
    with pytest.raises(ConfigError, match="bad.yaml"):
        load_config(bad)
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("synth:\n  width: twenty\n")
    with pytest.raises(ConfigError, match=r"wrong.yaml.*synth.width"):
        load_config(wrong)
