"""Typed configuration: defaults, YAML files, --set overrides and their errors."""

from pathlib import Path

import pytest

import dataclasses
import math
import typing

from t2m.config import DEFAULT_CONFIG, _read_yaml, LIMITS, SECTIONS, Config, limit_of, load_config, save_config
from t2m.errors import ConfigError


def test_default_yaml_matches_dataclass_defaults():
    # configs/default.yaml documents the defaults; it must not drift from the code.
    data = _read_yaml(DEFAULT_CONFIG)  # also: no key given twice (safe_load would keep the last silently)
    assert data == Config().to_dict()


def test_a_key_given_twice_is_an_error_naming_file_key_and_line(tmp_path: Path):
    # PyYAML keeps the last of two equal keys silently; a user editing one of them would see no effect.
    f = tmp_path / "c.yaml"
    f.write_text("synth:\n  frames: 12\n  seed: 1\n  frames: 14\n")
    with pytest.raises(ConfigError) as err:
        load_config(f)
    assert str(err.value) == f"{f}: key 'frames' given twice (line 4); each key once"
    f.write_text("synth:\n  frames: 12\nsynth:\n  seed: 1\n")
    with pytest.raises(ConfigError, match="key 'synth' given twice \\(line 3\\)"):
        load_config(f)
    f.write_text("synth:\n  frames: 12\ngate:\n  frames: 3\n")  # the same key in two sections is fine
    with pytest.raises(ConfigError, match="unknown key"):
        load_config(f)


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
        ("synth.nope=1", "synth.nope=1: unknown key"),
        ("nosection.key=1", "unknown section 'nosection'"),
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


@pytest.mark.parametrize(
    "override, message",
    [
        ("posegraph.anchor_sigma=0", "--set posegraph.anchor_sigma=0: must be > 0, got 0.0"),
        ("posegraph.static_sigma=nan", "--set posegraph.static_sigma=nan: must be a finite number, got nan"),
        ("posegraph.prior_sigma_rot=-0.1", "--set posegraph.prior_sigma_rot=-0.1: must be > 0, got -0.1"),
        ("depth.wls_lambda=nan", "--set depth.wls_lambda=nan: must be a finite number, got nan"),
        ("gate.tau=inf", "--set gate.tau=inf: must be a finite number, got inf"),
        ("gate.tau=nan", "--set gate.tau=nan: must be a finite number, got nan"),
        ("tracking.border_px=100000", "--set tracking.border_px=100000: must be in [0, 4096], got 100000"),
        ("align.min_depth=-1", "--set align.min_depth=-1: must be > 0, got -1.0"),
        ("align.threshold=nope", "--set align.threshold=nope (a number or 'auto'): expected a number, got 'nope'"),
        ("mapping.iterations=1.0e+23", "--set mapping.iterations=1.0e+23: must be in [0, 100000], got 1e+23"),
        ("mapping.iterations=1e30", "--set mapping.iterations=1e30: must be in [0, 100000], got 1e+30"),
        ("run.checkpoint_every=-1", "--set run.checkpoint_every=-1: must be >= 0, got -1"),
        ("run.keyframe_every=0", "--set run.keyframe_every=0: must be in [1, 1000000], got 0"),
        ("tracking.win_size=4", "--set tracking.win_size=4: must be an odd integer in [3, 255], got 4"),
        ("gate.nosuch=1", "--set gate.nosuch=1: unknown key (known in gate: "),
        ("gate.tau=abc", "--set gate.tau=abc: expected a number, got 'abc'"),
        ("a.b=x", "--set a.b=x: unknown section 'a' (known: align, "),
        ("gate.tau.x=1", "--set 'gate.tau.x=1': expected section.key=value"),
        ("gate.weighting=nope", "--set gate.weighting=nope: expected one of ("),
        ("synth.frames=.inf", "--set synth.frames=.inf: expected an integer, got inf"),
    ],
)
def test_every_value_is_checked_at_load_time(override, message):
    # Issue 16.4 / 16.17 / 14.6: refused at load time, naming the --set once (not "gate.tau.gate.tau").
    with pytest.raises(ConfigError) as exc:
        load_config(None, [override])
    assert str(exc.value).startswith(message), str(exc.value)
    assert str(exc.value).count(override.split("=")[0]) == 1 or override.startswith("align")


def test_file_errors_name_the_file_and_the_key(tmp_path: Path):
    f = tmp_path / "c.yaml"
    f.write_text("posegraph:\n  anchor_sigma: .nan\n")
    with pytest.raises(ConfigError, match=r"^.*c\.yaml: posegraph\.anchor_sigma: must be a finite number, got nan$"):
        load_config(f)
    f.write_text("depth:\n  min_depth: 0.3\n  max_depth: 0.2\n")
    with pytest.raises(ConfigError, match=r"c\.yaml: depth\.min_depth: need depth\.min_depth < depth\.max_depth"):
        load_config(f)
    # the override wins the blame when it makes the pair inconsistent
    f.write_text("depth:\n  min_depth: 0.05\n")  # max_depth auto: the pair is checked once both are numbers
    load_config(f)
    with pytest.raises(ConfigError, match=r"^--set depth\.max_depth=0\.04: need depth\.min_depth < depth\.max_depth"):
        load_config(f, ["depth.max_depth=0.04"])


def test_non_utf8_config_is_one_error(tmp_path: Path):
    f = tmp_path / "latin1.yaml"
    f.write_bytes("# r\xe9glages\ngate:\n  tau: 0.3\n".encode("latin-1"))
    with pytest.raises(ConfigError, match=r"latin1\.yaml: not UTF-8 text"):
        load_config(f)


def test_every_numeric_field_has_a_declared_limit():
    # A new int/float field needs its line in t2m.config.LIMITS (a pattern counts).
    missing = []
    for section in SECTIONS:
        cls = type(getattr(Config(), section))
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if hints[f.name] in (int, float) and limit_of(f"{section}.{f.name}") is None:
                missing.append(f"{section}.{f.name}")
    assert missing == []
    assert all(pat.split(".")[0] in SECTIONS for pat in LIMITS)


def test_defaults_satisfy_their_limits_and_boundaries_hold():
    cfg = Config().validate()
    assert cfg == load_config()
    assert limit_of("mapping.lr_means").problem(0.0) is None and limit_of("mapping.lr_means").problem(-1e-9)
    assert limit_of("align.confidence_level").problem(1.0) and limit_of("align.confidence_level").problem(0.999) is None
    assert limit_of("gate.tau").problem(math.inf) and limit_of("gate.tau").problem(1e-9) is None


def test_section_validate_uses_the_table():
    from t2m.config import DepthConfig

    with pytest.raises(ConfigError, match=r"^depth\.wls_lambda: must be a finite number, got nan$"):
        DepthConfig(wls_lambda=math.nan).validate()


def test_real_footage_profile_is_the_measured_setting_at_every_size():
    """configs/real.yaml (docs/real-data.md, "Settings for real footage"): the mapper setting measured on
    hamlyn6 at 640x480 — stride 3, the 640x480 budget, the visit weighting's switch at 646 steps — and,
    with run.mapping_scaling fixed, the same at any size."""
    from t2m.config import scale_mapping_to_size

    cfg = load_config(DEFAULT_CONFIG.parent / "real.yaml")
    default = scale_mapping_to_size(load_config(), 640, 480).mapping
    for w, h in ((320, 240), (640, 480), (1280, 1024)):
        m = scale_mapping_to_size(cfg, w, h).mapping
        assert (m.seed_stride, m.add_stride, m.max_gaussians, m.freeze_visits) == (3, 3, default.max_gaussians, 480.0)
    assert (default.seed_stride, default.freeze_visits) == (4, 100.0)  # what the profile departs from
    changed = {k for k, v in cfg.mapping.__dict__.items() if v != getattr(Config().mapping, k)}
    assert changed == {"freeze_visits", "max_gaussians"}  # the strides as the defaults, but not scaled


def test_packaged_configs_by_name(tmp_path, monkeypatch):
    """`--config real` (and the repository path configs/real.yaml) work from any folder after pip install."""
    from t2m.config import DEFAULT_CONFIG, load_config, resolve_config_path

    monkeypatch.chdir(tmp_path)
    want = DEFAULT_CONFIG.parent / "real.yaml"
    for name in ("real", "real.yaml", "configs/real.yaml"):
        assert resolve_config_path(name) == want
    assert load_config("real") == load_config(want)
    (tmp_path / "real").write_text("run:\n  sh_degree: 1\n")  # a file of that name where t2m runs wins
    assert resolve_config_path("real") == Path("real") and load_config("real").run.sh_degree == 1
    with pytest.raises(ConfigError, match="packaged one: default, real, synthetic"):
        load_config("nosuch")
