"""t2m.options: each option set is declared once and the config and the implementing code use it."""

import dataclasses
import re
import typing

import pytest

from t2m import config as config_mod
from t2m.config import Config, ConfigError, load_config, update_from_dict
from t2m.options import DepthMode, GateWeighting, NoiseLevel, NoiseModel, RansacSampler, RobustKernel, choices


def _option_fields():
    """(section, field, Literal type) of every option field of Config."""
    sections = typing.get_type_hints(Config)
    for section in dataclasses.fields(Config):
        for name, typ in typing.get_type_hints(sections[section.name]).items():
            if typing.get_origin(typ) is typing.Literal:
                yield section.name, name, typ


def test_choices():
    assert choices(RobustKernel) == ("huber", "cauchy", "none")
    with pytest.raises(TypeError):
        choices(str)


def test_config_fields_use_the_option_types():
    fields = {f"{s}.{n}": t for s, n, t in _option_fields()}
    assert fields["align.kernel"] is RobustKernel
    assert fields["posegraph.odometry_kernel"] is RobustKernel and fields["posegraph.prior_kernel"] is RobustKernel
    assert fields["align.sampler"] is RansacSampler and fields["gate.weighting"] is GateWeighting
    assert fields["depth.mode"] is DepthMode
    assert set(fields) >= {"synth.deform", "synth.motion", "align.refine", "depth.lr_check", "mapping.deform_init"}


def test_every_option_field_defaults_to_a_choice_and_refuses_others():
    cfg = Config()
    for section, name, typ in _option_fields():
        assert getattr(getattr(cfg, section), name) in choices(typ)
        with pytest.raises(ConfigError,
                           match=re.escape(
                               f"--set {section}.{name}=bogus: expected one of {choices(typ)}, got 'bogus'"
                           )):
            load_config(overrides=[f"{section}.{name}=bogus"])
        for value in choices(typ):  # and every choice passes (YAML would read a bare `off` as false)
            cfg = update_from_dict(Config(), {section: {name: value}}).validate()
            assert getattr(getattr(cfg, section), name) == value


def test_option_values_are_read_as_strings():
    with pytest.raises(ConfigError, match=r"align\.kernel=1: expected one of .*, got '1'"):
        load_config(overrides=["align.kernel=1"])


def test_implementations_check_the_same_sets():
    from t2m.eval.noise import NOISE_LEVELS, NOISE_MODELS
    from t2m.frontend.depth import SGBM_MODES
    from t2m.frontend.gate import GATE_WEIGHTINGS
    from t2m.frontend.posegraph import KERNELS
    from t2m.geometry.align import ROBUST_KERNELS, SAMPLERS

    assert ROBUST_KERNELS == KERNELS == choices(RobustKernel)
    assert SAMPLERS == choices(RansacSampler) and GATE_WEIGHTINGS == choices(GateWeighting)
    assert tuple(SGBM_MODES) == choices(DepthMode) == config_mod.DEPTH_MODES
    assert NOISE_MODELS == choices(NoiseModel) and tuple(NOISE_LEVELS) == choices(NoiseLevel)


def test_statuses_are_enums_that_read_as_the_old_strings():
    import json

    from t2m.frontend.odometry import STATUSES as FRONT_END, FrameStatus
    from t2m.mapping.mapper import STATUSES as MAPPER, MapStatus

    # gate.csv's status column is the index in this tuple: new statuses go at the end
    assert FRONT_END == ("first", "moving", "static", "held_no_depth", "held_no_tracks", "held_degenerate",
                         "relocalised", "lost", "map_tracked")
    assert MAPPER == ("first", "mapped", "skipped", "nan")
    for member in (*FrameStatus, *MapStatus):
        value = member.value
        assert member == value and hash(member) == hash(value) and {value: 1}[member] == 1
        assert str(member) == f"{member}" == value and f"{member:>16}" == f"{value:>16}"
        assert json.dumps({"status": member}) == json.dumps({"status": value})
        assert type(member)(value) is member
    # what t2m run writes into metrics.json
    assert f"{FrameStatus.MOVING}/{MapStatus.MAPPED}" == "moving/mapped"
