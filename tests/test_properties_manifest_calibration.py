"""Properties of the batch manifest and the calibration readers (hypothesis), beside ``test_fuzz_parsers.py``.

The fuzz tests there check "parses or raises a T2MError"; these check what an accepted input
means. Manifest: every accepted manifest plans cells with distinct keys and workspaces, a path
with ``{seed}`` distinct per seed and nothing left of another placeholder, sizes that ``t2m run``
takes, and configurations that load; a YAML round trip reads the same mapping, and a key given
twice is refused. Calibration: a rig written to a file is read back unchanged exactly when it is
inside the endoscope limits (``t2m.geometry.rig``), refused naming the file otherwise, and read
back unchanged whatever it is under ``rig="any"``. Deterministic (``derandomize``) and small.
"""

from __future__ import annotations

import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, assume, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import yaml  # noqa: E402

from t2m.batch.manifest import parse_manifest, plan_cells  # noqa: E402
from t2m.config import MAX_IMAGE_SIDE, MIN_IMAGE_SIDE, load_config  # noqa: E402
from t2m.errors import CalibrationError, InputError  # noqa: E402
from t2m.geometry.rig import (  # noqa: E402
    MAX_ASPECT,
    MAX_FOCAL_RATIO,
    MAX_STEREO_ANGLE_DEG,
    PLAUSIBLE_BASELINE_M,
    make_calibration,
)
from t2m.geometry.se3 import so3_exp  # noqa: E402
from t2m.io.batch import read_manifest  # noqa: E402
from t2m.io.calibration import read_calibration, write_opencv_calibration, write_stereomis_ini  # noqa: E402

PROPS = settings(max_examples=80, derandomize=True, deadline=None, database=None,
                 suppress_health_check=[HealthCheck.too_slow])

# ------------------------------------------------------------------------------------------- manifest

# what a user writes (GOOD), and anything, what goes wrong included (ANY)
GOOD_NAMES = ["a", "b", "seq_1", "x.y", "a+b", "c"]
GOOD = {
    "name": st.sampled_from(GOOD_NAMES),
    "path": st.sampled_from(GOOD_NAMES + ["s_{seed}", "d/{seed}/x", "/abs/{seed}", "s_{{seed}}"]),
    "size": st.sampled_from(["320x256", "16x16", "8192x8192", "64x48", "640x512"]),
    "set": st.lists(st.sampled_from(["mapping.iterations=3", "run.keyframe_every=2", "mapping.no_deformation=true",
                                     "odometry.seed=4"]), max_size=2),
    "seeds": st.lists(st.integers(0, 2**31 - 1), min_size=1, max_size=5, unique=True),
    "seed_keys": st.sampled_from([["odometry.seed"]]),
    "priors": st.lists(st.sampled_from(["none", "clean", "light", "heavy"]), min_size=1, max_size=2),
}
BAD = {
    "name": st.sampled_from(["-bad", "sp ace", "", "a/b", "a"]),
    "path": st.sampled_from(["s_{seed.imag}", "s_{seed[0]}", "s_{seed:03d}", "s_{", "s_}", "{0}", "", "{seed}"]),
    "size": st.one_of(st.sampled_from(["x", "320 x 256", 320, "0x0"]),
                      st.tuples(st.integers(0, 20000), st.integers(0, 20000)).map(lambda s: f"{s[0]}x{s[1]}")),
    "set": st.lists(st.sampled_from(["mapping.iterations=-1", "mapping.colour=1", "nokey"]), min_size=1, max_size=2),
    "seeds": st.one_of(st.lists(st.integers(-3, 2**31 + 3), max_size=4), st.integers(0, 9), st.just([1, 1])),
    "seed_keys": st.sampled_from([["mapping.iterations"], ["no.key"]]),
    "priors": st.lists(st.sampled_from(["none", "medium"]), max_size=2),
}


@st.composite
def manifests(draw) -> dict:
    """A manifest mapping: half the examples all GOOD values, the others each value GOOD or BAD at random."""
    clean = draw(st.booleans())

    def pick(key: str):
        return draw(GOOD[key] if clean or draw(st.booleans()) else BAD[key])

    seqs, names = [], draw(st.lists(GOOD["name"], min_size=1, max_size=3, unique=True))
    for name in names:
        if draw(st.booleans()):
            seqs.append(name if clean else pick("name"))
            continue
        item = {"path": pick("path"), "name": name if clean else pick("name"), "gt": pick("path")}
        if draw(st.booleans()):
            item["size"] = pick("size")
        seqs.append(item)
    data = {"sequences": seqs}
    if draw(st.booleans()):
        data["settings"] = {n: pick("set") for n in draw(st.lists(GOOD["name"], min_size=1, max_size=3, unique=True))}
    for key in ("seeds", "seed_keys", "priors"):
        if draw(st.booleans()):
            data[key] = pick(key)
    return data


def _filled(path: str, seed: int) -> str:
    """The reference: ``{seed}`` replaced by the seed, ``{{`` / ``}}`` by a brace, nothing else changed."""
    return path.replace("{{", "\0").replace("}}", "\1").replace("{seed}", str(seed)).replace("\0", "{").replace(
        "\1", "}")


@PROPS
@given(data=manifests())
def test_an_accepted_manifest_plans_distinct_runnable_cells(data):
    with tempfile.TemporaryDirectory() as tmp:
        try:
            m = parse_manifest(data, source=Path(tmp) / "m.yaml")
        except InputError as exc:
            assert str(exc).startswith(str(Path(tmp) / "m.yaml"))  # names the file
            hypothesis.event("refused")
            return
        hypothesis.event("accepted")
        cells = plan_cells(m)
        assert len(cells) == len(m.sequences) * sum(len(s.priors) for s in m.settings) * len(m.seeds)
        assert len({c.key for c in cells}) == len(cells)
        assert len({str(c.workspace(tmp)) for c in cells}) == len(cells)
        for seq in m.sequences:
            mine = [c for c in cells if c.sequence == seq.name]
            assert all(c.data == _filled(seq.path, c.seed) for c in mine)
            if "{seed}" in seq.path.replace("{{", "").replace("}}", ""):  # one data folder per seed
                assert len({c.data for c in mine if c.setting == mine[0].setting}) == len(m.seeds)
            if seq.size is not None:
                assert all(MIN_IMAGE_SIDE <= int(v) <= MAX_IMAGE_SIDE for v in seq.size.split("x"))
        for c in cells[:: max(1, len(cells) // 4)]:
            load_config(c.config, c.overrides)  # what the cell's `t2m run` loads: valid


@PROPS
@given(data=manifests(), dup=st.booleans())
def test_a_manifest_file_reads_back_its_mapping_and_refuses_a_repeated_key(data, dup):
    text = yaml.safe_dump(data, sort_keys=False)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.yaml"
        if dup:
            path.write_text(text + text.splitlines()[0] + "\n")  # the first top-level key once more
            with pytest.raises(InputError, match=r"given twice \(line \d+\)"):
                read_manifest(path)
        else:
            path.write_text(text)
            assert read_manifest(path) == data


# ------------------------------------------------------------------------------------------- calibration


# each parameter's range inside the endoscope limits, and the whole range drawn from
ANGLE = ((0.0, MAX_STEREO_ANGLE_DEG), (0.0, 179.0))  # deg
LOG2_RATIO = ((-np.log2(MAX_FOCAL_RATIO), np.log2(MAX_FOCAL_RATIO)), (-2.5, 2.5))
LOG2_ASPECT = ((-np.log2(MAX_ASPECT), np.log2(MAX_ASPECT)), (-3.5, 3.5))
LOG10_BASELINE = (tuple(np.log10(PLAUSIBLE_BASELINE_M)), (-5.0, 1.0))  # m


@st.composite
def rigs(draw) -> tuple[object, bool]:
    """A calibration of random angle, focal ratio, pixel aspect and baseline, and whether an endoscope's.

    Half the examples have every parameter inside the limits; the others one (or more) drawn
    from the whole range, so that each limit is crossed on its own.
    """
    free = set() if draw(st.booleans()) else draw(st.sets(st.sampled_from(["angle", "ratio", "aspect", "baseline"]),
                                                           min_size=1))

    def value(name: str, ranges: tuple) -> float:
        lo, hi = ranges[1] if name in free else ranges[0]
        return draw(st.floats(float(lo), float(hi)))

    angle = value("angle", ANGLE)
    ratio = 2.0 ** value("ratio", LOG2_RATIO)
    aspect = 2.0 ** value("aspect", LOG2_ASPECT)
    baseline = 10.0 ** value("baseline", LOG10_BASELINE)
    axis = np.array(draw(st.tuples(*[st.floats(-1.0, 1.0)] * 3)))
    assume(np.linalg.norm(axis) > 0.1)
    lo, hi = PLAUSIBLE_BASELINE_M
    # away from every limit by 1 %: the files keep every digit, but no property should hang on the last one
    near = [(angle, MAX_STEREO_ANGLE_DEG), (ratio, MAX_FOCAL_RATIO), (ratio, 1 / MAX_FOCAL_RATIO),
            (aspect, MAX_ASPECT), (aspect, 1 / MAX_ASPECT), (baseline, lo), (baseline, hi)]
    assume(all(abs(v / limit - 1.0) > 0.01 for v, limit in near))
    R = so3_exp(axis / np.linalg.norm(axis) * np.radians(angle))
    c = make_calibration((640, 480), fx=400.0, baseline=baseline)
    K_left = c.K_left.copy()
    K_left[1, 1] = 400.0 / aspect
    K_right = K_left.copy()
    K_right[0, 0] *= ratio
    K_right[1, 1] *= ratio
    calib = replace(c, K_left=K_left, K_right=K_right, R=R, T=R @ c.T)
    ok = (angle < MAX_STEREO_ANGLE_DEG and 1 / MAX_FOCAL_RATIO < ratio < MAX_FOCAL_RATIO
          and 1 / MAX_ASPECT < aspect < MAX_ASPECT and lo < baseline < hi)
    return calib, ok


def _same(a, b) -> None:
    for name in ("K_left", "K_right", "R"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(a.T, b.T, rtol=1e-9, atol=1e-15)


@PROPS
@given(rig=rigs(), ext=st.sampled_from([".ini", ".yaml", ".xml"]))
def test_a_rig_reads_back_unchanged_exactly_when_an_endoscope_could_be_it(rig, ext, monkeypatch_module):
    calib, ok = rig
    hypothesis.event(f"endoscope {ok}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"calib{ext}"
        (write_stereomis_ini if ext == ".ini" else write_opencv_calibration)(path, calib)
        if ok:
            _same(read_calibration(path), calib)
        else:
            with pytest.raises(CalibrationError, match=rf"^{path}: .*for a rig that is no endoscope set T2M_RIG=any$"):
                read_calibration(path)
        _same(read_calibration(path, rig="any"), calib)  # another rig: the same numbers, with warnings


@pytest.fixture(scope="module")
def monkeypatch_module():
    """No ``T2M_RIG`` from the environment in this module (the property is about the default)."""
    mp = pytest.MonkeyPatch()
    mp.delenv("T2M_RIG", raising=False)
    yield mp
    mp.undo()
