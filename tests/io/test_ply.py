"""3DGS PLY: exact round trip, the Inria header byte for byte, Open3D / plyfile can read it, bad files raise."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.io.ply import (SH_C0, gaussian_property_names, read_gaussians_ply, rgb_to_sh_dc, sh_dc_to_rgb,
                        write_gaussians_ply)


def _gaussians(n=50, degree=3, seed=0):
    rng = np.random.default_rng(seed)
    k = (degree + 1) ** 2 - 1
    return dict(
        means=rng.normal(scale=0.02, size=(n, 3)).astype(np.float32),
        f_dc=rng.normal(size=(n, 3)).astype(np.float32),
        opacity_logit=rng.normal(size=n).astype(np.float32),
        log_scales=np.log(rng.uniform(1e-4, 1e-3, size=(n, 3))).astype(np.float32),
        quats_wxyz=rng.normal(size=(n, 4)).astype(np.float32),
        f_rest=rng.normal(size=(n, k, 3)).astype(np.float32) if degree else None,
    )


def inria_header(n: int, degree: int) -> bytes:
    """The header graphdeco-inria's ``save_ply`` (plyfile, all 'f4') writes, spelled out independently."""
    attrs = ["x", "y", "z", "nx", "ny", "nz"] + [f"f_dc_{i}" for i in range(3)]
    attrs += [f"f_rest_{i}" for i in range(3 * ((degree + 1) ** 2 - 1))]
    attrs += ["opacity"] + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
    lines = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    lines += [f"property float {a}" for a in attrs] + ["end_header"]
    return ("\n".join(lines) + "\n").encode("ascii")


@pytest.mark.parametrize("degree", [0, 1, 3])
def test_round_trip_is_exact(tmp_path, degree):
    g = _gaussians(degree=degree)
    path = tmp_path / "g.ply"
    write_gaussians_ply(path, **g)
    back = read_gaussians_ply(path)
    assert back.sh_degree == degree and len(back) == 50
    for key in ("means", "f_dc", "opacity_logit", "log_scales", "quats_wxyz"):
        np.testing.assert_array_equal(getattr(back, key), g[key])
    if degree:
        np.testing.assert_array_equal(back.f_rest, g["f_rest"])
    else:
        assert back.f_rest.shape == (50, 0, 3)


@pytest.mark.parametrize("degree", [0, 3])
def test_header_is_the_inria_layout_byte_for_byte(tmp_path, degree):
    g = _gaussians(n=7, degree=degree)
    path = tmp_path / "g.ply"
    write_gaussians_ply(path, **g)
    raw = path.read_bytes()
    hdr = inria_header(7, degree)
    assert raw[: len(hdr)] == hdr
    n_props = len(gaussian_property_names(degree))
    assert n_props == (62 if degree == 3 else 17)
    assert len(raw) == len(hdr) + 7 * n_props * 4
    body = np.frombuffer(raw[len(hdr):], "<f4").reshape(7, n_props)
    np.testing.assert_array_equal(body[:, 3:6], 0.0)  # normals zero
    if degree:
        # channel-major f_rest: all 15 red coefficients, then green, then blue
        np.testing.assert_array_equal(body[:, 9:24], g["f_rest"][:, :, 0])
        np.testing.assert_array_equal(body[:, 39:54], g["f_rest"][:, :, 2])


def test_open3d_reads_the_means_as_a_point_cloud(tmp_path):
    import open3d as o3d

    g = _gaussians(n=40, degree=1)
    path = tmp_path / "g.ply"
    write_gaussians_ply(path, **g)
    pc = o3d.io.read_point_cloud(str(path))
    assert len(pc.points) == 40
    np.testing.assert_allclose(np.asarray(pc.points), g["means"], atol=1e-7)


def test_plyfile_reads_the_standard_properties_in_order(tmp_path):
    plyfile = pytest.importorskip("plyfile")
    g = _gaussians(n=9, degree=3)
    path = tmp_path / "g.ply"
    write_gaussians_ply(path, **g)
    el = plyfile.PlyData.read(str(path))["vertex"]
    assert [p.name for p in el.properties] == gaussian_property_names(3)
    np.testing.assert_array_equal(el["opacity"], g["opacity_logit"])
    np.testing.assert_array_equal(el["rot_0"], g["quats_wxyz"][:, 0])


def test_reads_other_tools_files_by_name(tmp_path):
    """A gsplat-style file: no normals, other order, float64 values, an extra property, ASCII too."""
    g = _gaussians(n=5, degree=1)
    order = ["opacity", "x", "y", "z", "rot_0", "rot_1", "rot_2", "rot_3", "f_dc_0", "f_dc_1", "f_dc_2",
             "scale_0", "scale_1", "scale_2", "extra"] + [f"f_rest_{i}" for i in range(9)]
    cols = {"x": g["means"][:, 0], "y": g["means"][:, 1], "z": g["means"][:, 2], "opacity": g["opacity_logit"],
            "extra": np.arange(5.0)}
    cols.update({f"rot_{i}": g["quats_wxyz"][:, i] for i in range(4)})
    cols.update({f"f_dc_{i}": g["f_dc"][:, i] for i in range(3)})
    cols.update({f"scale_{i}": g["log_scales"][:, i] for i in range(3)})
    fr = g["f_rest"].transpose(0, 2, 1).reshape(5, 9)
    cols.update({f"f_rest_{i}": fr[:, i] for i in range(9)})
    table = np.stack([np.asarray(cols[c], np.float64) for c in order], axis=1)
    for fmt in ("binary_little_endian", "ascii"):
        head = f"ply\nformat {fmt} 1.0\ncomment from another tool\nelement vertex 5\n"
        head += "".join(f"property double {c}\n" for c in order) + "end_header\n"
        body = table.astype("<f8").tobytes() if fmt != "ascii" else "".join(
            " ".join(repr(float(v)) for v in row) + "\n" for row in table).encode()
        path = tmp_path / f"other_{fmt}.ply"
        path.write_bytes(head.encode() + body)
        back = read_gaussians_ply(path)
        np.testing.assert_array_equal(back.means, g["means"])
        np.testing.assert_array_equal(back.f_rest, g["f_rest"])
        np.testing.assert_array_equal(back.quats_wxyz, g["quats_wxyz"])


def test_malformed_files_name_the_file(tmp_path):
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"not a ply")
    with pytest.raises(InputError, match="bad.ply.*not a PLY"):
        read_gaussians_ply(bad)
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\n")
    with pytest.raises(InputError, match="bad.ply.*end_header"):
        read_gaussians_ply(bad)
    bad.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n"
                    b"property float y\nproperty float z\nend_header\n" + np.zeros(3, "<f4").tobytes())
    with pytest.raises(InputError, match="bad.ply.*missing properties f_dc_0"):
        read_gaussians_ply(bad)
    g = _gaussians(n=4, degree=0)
    write_gaussians_ply(bad, **g)
    bad.write_bytes(bad.read_bytes()[:-5])
    with pytest.raises(InputError, match="bad.ply.*truncated"):
        read_gaussians_ply(bad)
    with pytest.raises(InputError, match="not found"):
        read_gaussians_ply(tmp_path / "missing.ply")


def test_bad_arguments_raise(tmp_path):
    g = _gaussians(n=4, degree=1)
    with pytest.raises(InputError, match="log_scales"):
        write_gaussians_ply(tmp_path / "x.ply", **{**g, "log_scales": g["log_scales"][:, :2]})
    with pytest.raises(InputError, match="f_rest"):
        write_gaussians_ply(tmp_path / "x.ply", **{**g, "f_rest": np.zeros((4, 5, 3))})
    with pytest.raises(InputError, match="non-finite"):
        write_gaussians_ply(tmp_path / "x.ply", **{**g, "means": np.full((4, 3), np.nan)})
    assert not (tmp_path / "x.ply").exists()


def test_sh_dc_colour_round_trip():
    rgb = np.random.default_rng(1).uniform(size=(10, 3))
    np.testing.assert_allclose(sh_dc_to_rgb(rgb_to_sh_dc(rgb)), rgb, atol=1e-6)
    assert SH_C0 == pytest.approx(0.5 / np.sqrt(np.pi), abs=1e-16)


# graphdeco-inria/gaussian-splatting GaussianModel.construct_list_of_attributes at max_sh_degree 3
INRIA_SH3 = (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(45)]
             + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])


def _mapper_arrays(n=25, seed=4):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return {"means": rng.normal(size=(n, 3)).astype(np.float32), "f_dc": rng.normal(size=(n, 3)).astype(np.float32),
            "opacity_logits": rng.normal(size=n).astype(np.float32),
            "log_scales": rng.normal(-6, 1, (n, 3)).astype(np.float32),
            "quats_wxyz": (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)}


def test_sh_degree_3_export_has_the_inria_layout(tmp_path):
    """``--sh-degree 3`` / run.sh_degree=3: 45 zero f_rest_* in Inria's order, the rest unchanged."""
    from plyfile import PlyData

    from t2m.pipeline import export_gaussians

    g = _mapper_arrays()
    assert export_gaussians(g, tmp_path / "sh3.ply", sh_degree=3) == 25
    el = PlyData.read(str(tmp_path / "sh3.ply"))["vertex"]
    names = [p.name for p in el.properties]
    assert names == INRIA_SH3
    header = (tmp_path / "sh3.ply").read_bytes().split(b"end_header\n")[0].decode()
    assert header.count("property float ") == 62 and "binary_little_endian" in header
    # Inria's load_ply: the f_rest_* it finds must number 3 (max_sh_degree + 1)^2 - 3
    extra = sorted((n for n in names if n.startswith("f_rest_")), key=lambda s: int(s.split("_")[-1]))
    assert len(extra) == 3 * (3 + 1) ** 2 - 3
    assert all(np.all(el[n] == 0) for n in extra)
    np.testing.assert_array_equal(el["opacity"], g["opacity_logits"])
    np.testing.assert_array_equal(np.stack([el["rot_0"], el["rot_1"], el["rot_2"], el["rot_3"]], 1), g["quats_wxyz"])
    back = read_gaussians_ply(tmp_path / "sh3.ply")
    assert back.sh_degree == 3 and back.f_rest.shape == (25, 15, 3)


def test_sh_degree_0_stays_the_default_file(tmp_path):
    """The default export is unchanged: 17 properties, byte for byte what it was (no f_rest)."""
    from t2m.config import load_config
    from t2m.errors import ConfigError
    from t2m.pipeline import export_gaussians

    g = _mapper_arrays()
    assert load_config().run.sh_degree == 0
    export_gaussians(g, tmp_path / "d.ply")
    write_gaussians_ply(tmp_path / "ref.ply", g["means"], g["f_dc"], g["opacity_logits"], g["log_scales"],
                        g["quats_wxyz"])
    assert (tmp_path / "d.ply").read_bytes() == (tmp_path / "ref.ply").read_bytes()
    export_gaussians(g, tmp_path / "sh1.ply", sh_degree=1)
    assert read_gaussians_ply(tmp_path / "sh1.ply").f_rest.shape == (25, 3, 3)
    with pytest.raises(ConfigError, match="run.sh_degree"):
        load_config(None, ["run.sh_degree=4"])
