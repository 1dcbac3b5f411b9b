"""`Fit.uncertainty`: the fit's Laplace posterior (issue #32, docs/decisions.md D21) equals what
the command line writes with --uncertainty / --samples (the `sigma_mm` PLY property and the
sample meshes, f32: 1e-4 mm), comes with a warning that it is not calibrated, and is None when
not asked for."""

import numpy as np
import pytest

import cranio

TOLERANCE_MM = 1e-4

PLY_TYPES = {"float": "<f4", "double": "<f8", "uchar": "u1", "int": "<i4", "uint": "<u4"}


def ply_vertex_properties(path):
    """The vertex properties of a binary little-endian PLY file as {name: array}."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert "format binary_little_endian 1.0" in header, header[:3]
    count, fields, element = 0, [], None
    for line in header:
        words = line.split()
        if words[0] == "element":
            element = words[1]
            if element == "vertex":
                count = int(words[2])
        elif words[0] == "property" and element == "vertex":
            fields.append((words[2], PLY_TYPES[words[1]]))
    vertices = np.frombuffer(data, dtype=np.dtype(fields), count=count, offset=end)
    return {name: vertices[name] for name, _ in fields}


def test_skull_from_face_uncertainty_equals_the_cli_sigma_and_samples(
    cli, model, model_path, face_path, tmp_path
):
    out = tmp_path / "fit"
    cli("skull-from-face", "--model", model_path, "--face", face_path, "--out", out,
        "--uncertainty", "--samples", "2", "--seed", "5")
    with pytest.warns(UserWarning, match="not yet calibrated.*do not read it as a confidence band"):
        fit = model.skull_from_face(face_path, uncertainty=True, samples=2, seed=5)
    u = fit.uncertainty
    skull = ply_vertex_properties(out / "skull.ply")
    skin = ply_vertex_properties(out / "skin.ply")
    assert u["skull_sigma_mm"].shape == (model.n_skull,)
    assert u["skin_sigma_mm"].shape == (model.n_skin,)
    assert np.abs(u["skull_sigma_mm"] - skull["sigma_mm"]).max() <= TOLERANCE_MM
    assert np.abs(u["skin_sigma_mm"] - skin["sigma_mm"]).max() <= TOLERANCE_MM
    # A posterior σ is a positive spread somewhere (not a field of zeros that equals zeros).
    assert u["skull_sigma_mm"].max() > 1e-3 and np.all(u["skull_sigma_mm"] >= 0)
    assert u["calibrated"] is False and u["samples_of"] == "skull"
    k = len(u["columns"])
    assert u["covariance"].shape == (k, k)
    np.testing.assert_allclose(u["covariance"], u["covariance"].T, atol=1e-12)
    assert np.linalg.eigvalsh(u["covariance"]).min() >= -1e-12
    # The draws are those of the command line (same seed), skull vertices in the scan's frame.
    assert u["samples"].shape == (2, model.n_skull, 3)
    for i in range(2):
        cli_sample, _ = cranio.read_mesh(out / f"sample_{i:03}.ply")
        assert np.abs(u["samples"][i] - cli_sample).max() <= TOLERANCE_MM
    assert np.abs(u["samples"][0] - u["samples"][1]).max() > 1e-3
    # The estimate itself does not depend on whether the posterior was computed.
    plain = model.skull_from_face(face_path)
    assert plain.uncertainty is None
    np.testing.assert_array_equal(plain.skull[0], fit.skull[0])


def test_face_from_skull_uncertainty_draws_faces_with_the_fstt_prior(model, skull_path):
    with pytest.warns(UserWarning, match="not yet calibrated"):
        fit = model.face_from_skull(skull_path, samples=3, seed=2, max_iterations=3)
    u = fit.uncertainty
    assert u["fstt_from_prior"] is True and u["samples_of"] == "skin"
    assert u["samples"].shape == (3, model.n_skin, 3)
    # Different seeds, different faces; the same seed, the same faces.
    again = model.face_from_skull(skull_path, samples=3, seed=2, max_iterations=3)
    np.testing.assert_array_equal(again.uncertainty["samples"], u["samples"])
    assert np.abs(u["samples"][0] - u["samples"][2]).max() > 1e-3
    with pytest.raises(TypeError, match="face_from_skull: samples: expected an int"):
        model.face_from_skull(skull_path, samples="many")
