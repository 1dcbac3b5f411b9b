"""The Python package as a researcher uses it: results equal the command line's (to the f32
precision of the PLY files it writes, 1e-4 mm), numpy arrays of any float / int type and layout
are accepted, bad input raises ValueError / OSError naming the file or argument and the cause,
and Ctrl-C during a fit returns control within 1 s."""

import _thread
import json
import threading
import time

import numpy as np
import pytest

import cranio

# The command line writes f32 PLY files: 1e-4 mm bounds their rounding at head size (< 300 mm).
TOLERANCE_MM = 1e-4


def test_instance_equals_the_cli_instance(cli, model, model_path, tmp_path):
    out = tmp_path / "instance"
    cli("instance", "--model", model_path, "--skull-sigma", "1.5,-0.5",
        "--fstt-sigma=-1,0.75", "--out", out)
    skin, skull = model.instance([1.5, -0.5], [-1.0, 0.75])
    cli_skin, skin_faces = cranio.read_mesh(out / "skin.ply")
    cli_skull, skull_faces = cranio.read_mesh(out / "skull.ply")
    assert skin.dtype == np.float64 and skin.shape == (model.n_skin, 3)
    assert skull.shape == (model.n_skull, 3)
    assert np.abs(skin - cli_skin).max() <= TOLERANCE_MM
    assert np.abs(skull - cli_skull).max() <= TOLERANCE_MM
    np.testing.assert_array_equal(skin_faces, model.skin_faces)
    np.testing.assert_array_equal(skull_faces, model.skull_faces)
    # The instance moved away from the mean (the comparison is not of two means).
    assert np.abs(skin - model.mean[0]).max() > 1.0


def test_raw_weights_give_the_sigma_instance(model):
    w_skull = model.weights_skull([1.0])
    w_fstt = model.weights_fstt([0.0, -1.0])
    by_weights = model.instance(w_skull=w_skull, w_fstt=w_fstt)
    by_sigma = model.instance([1.0], [0.0, -1.0])
    for a, b in zip(by_weights, by_sigma):
        np.testing.assert_array_equal(a, b)


def test_skull_from_face_equals_the_cli_fit(cli, model, model_path, face_path, tmp_path):
    out = tmp_path / "fit"
    cli("skull-from-face", "--model", model_path, "--face", face_path, "--out", out, "--json")
    params = json.loads((out / "params.json").read_text())
    vertices, faces = cranio.read_mesh(face_path)
    states = []
    fit = model.skull_from_face(vertices, faces, progress=states.append)
    cli_skull, _ = cranio.read_mesh(out / "skull.ply")
    cli_skin, _ = cranio.read_mesh(out / "skin.ply")
    assert np.abs(fit.skull[0] - cli_skull).max() <= TOLERANCE_MM
    assert np.abs(fit.skin[0] - cli_skin).max() <= TOLERANCE_MM
    np.testing.assert_allclose(fit.weights["w_skull"], params["w_skull"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(fit.weights["w_fstt"], params["w_fstt"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(fit.coordinates["c_skull"], params["c_skull"], rtol=0, atol=1e-9)
    assert fit.kind == "multilinear"
    assert fit.iterations == params["iterations"] == len(fit.energies)
    assert fit.pose["scale"] == pytest.approx(params["scan_from_model"]["scale"], abs=1e-12)
    matrix = fit.pose["matrix"]
    np.testing.assert_allclose(matrix[:3, :3], fit.pose["scale"] * fit.pose["rotation"])
    assert fit.uncertainty is None
    # One progress report per iteration (coarse and full resolution).
    assert len(states) == fit.iterations + fit.coarse_iterations
    assert all(s["rms_mm"] >= 0 for s in states)
    np.testing.assert_array_equal(fit.skull[1], model.skull_faces)


def test_the_same_face_as_float32_int32_strided_arrays_or_a_path(model, face_path):
    vertices, faces = cranio.read_mesh(face_path)
    options = dict(max_iterations=2, coarse=False)
    reference = model.skull_from_face(face_path, **options)
    # Fortran order, a strided view, f32 vertices and int32 faces are all accepted.
    padded = np.zeros((len(vertices), 6), dtype=np.float32)
    padded[:, ::2] = vertices
    strided = padded[:, ::2]
    assert not strided.flags["C_CONTIGUOUS"]
    f32_fit = model.skull_from_face(strided, np.asfortranarray(faces.astype(np.int32)), **options)
    # f32 rounding of the scan moves the fit by far less than a millimetre.
    assert np.abs(f32_fit.skull[0] - reference.skull[0]).max() < 0.05


def test_face_from_skull_gives_several_faces_on_one_skull(model, skull_path):
    fit = model.face_from_skull(skull_path)
    assert fit.skin[0].shape == (model.n_skin, 3)
    thin = fit.skin_at([-2.0])
    thick = fit.skin_at([2.0])
    mean = fit.skin_at([])
    np.testing.assert_allclose(mean, fit.skin[0], atol=1e-3)
    assert np.abs(thick - thin).max() > 0.1


def test_mesh_and_landmark_files_round_trip(tmp_path):
    vertices = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float32)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]], dtype=np.int64)
    cranio.write_mesh(tmp_path / "t.ply", vertices, faces)
    back, back_faces = cranio.read_mesh(tmp_path / "t.ply")
    assert back.dtype == np.float64 and back_faces.dtype == np.int64
    np.testing.assert_array_equal(back, vertices)
    np.testing.assert_array_equal(back_faces, faces)
    landmarks = {"Nasion": [1.0, 2.0, 3.0], "Pogonion": np.array([4.0, 5.0, 6.5])}
    cranio.write_landmarks(tmp_path / "l.json", landmarks)
    read = cranio.read_landmarks(tmp_path / "l.json")
    assert list(read) == ["Nasion", "Pogonion"]
    np.testing.assert_array_equal(read["Pogonion"], [4.0, 5.0, 6.5])


def test_compare_measures_distances_to_the_reference(face_path):
    vertices, faces = cranio.read_mesh(face_path)
    same = cranio.compare((vertices, faces), vertices)
    assert same["max_mm"] == pytest.approx(0.0, abs=1e-9)
    moved = cranio.compare((vertices, faces), vertices + [0.0, 0.0, 1e3])
    assert moved["mean_mm"] > 100.0
    masked = cranio.compare((vertices, faces), vertices, mask=[0, 1, 2])
    assert masked["vertices"] == 3


def test_register_similarity_only_moves_the_template_rigidly_onto_the_scan(model, face_path):
    template = (model.mean[0], model.skin_faces)
    stages = []
    result = cranio.register(template, face_path, similarity_only=True, progress=stages.append)
    pose = result["target_from_template"]
    assert result["vertices"].shape == (model.n_skin, 3)
    np.testing.assert_array_equal(result["faces"], model.skin_faces)
    # Similarity only: the result is the template under the returned pose.
    moved = pose["scale"] * template[0] @ pose["rotation"].T + pose["translation"]
    np.testing.assert_allclose(result["vertices"], moved, atol=1e-6)
    # And it is closer to the scan than the template where it started.
    before = cranio.compare(face_path, template[0])["rms_mm"]
    after = cranio.compare(face_path, result["vertices"])["rms_mm"]
    assert after < before
    assert stages and {"stage", "iteration", "rms_mm"} <= set(stages[0])


def test_cephalometry_of_a_fit(model, face_path):
    fit = model.skull_from_face(face_path, max_iterations=3)
    result = model.cephalometry(fit.skull, fit.skin, mm_per_unit=1 / fit.pose["scale"])
    assert result["landmarks"]
    names = [m["name"] for m in result["measurements"]]
    assert names and all(m["sigma"] is None for m in result["measurements"])


def test_trimesh_objects_are_meshes(tmp_path, face_path):
    trimesh = pytest.importorskip("trimesh")
    vertices, faces = cranio.read_mesh(face_path)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    cranio.write_mesh(tmp_path / "from_trimesh.ply", mesh)
    back, back_faces = cranio.read_mesh(tmp_path / "from_trimesh.ply")
    np.testing.assert_array_equal(back, vertices)
    np.testing.assert_array_equal(back_faces, faces)
    assert cranio.compare(mesh, vertices)["max_mm"] == pytest.approx(0.0, abs=1e-9)


# --- bad input: one-line messages naming the file or argument and the cause -------------------


def test_missing_and_corrupt_files_raise_oserror_and_valueerror(tmp_path):
    missing = tmp_path / "missing.cranio"
    with pytest.raises(OSError, match="missing.cranio"):
        cranio.Model.load(missing)
    corrupt = tmp_path / "corrupt.cranio"
    corrupt.write_bytes(b"not a model at all")
    with pytest.raises(ValueError, match="corrupt.cranio") as error:
        cranio.Model.load(corrupt)
    assert "\n" not in str(error.value)
    with pytest.raises(OSError, match="nothing.ply"):
        cranio.read_mesh(tmp_path / "nothing.ply")
    (tmp_path / "bad.ply").write_text("ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n")
    with pytest.raises(ValueError, match="bad.ply"):
        cranio.read_mesh(tmp_path / "bad.ply")
    with pytest.raises(ValueError, match=r"mesh\.xyz.*unknown mesh format"):
        cranio.read_mesh(tmp_path / "mesh.xyz")
    with pytest.raises(OSError, match="ct-missing"):
        cranio.extract(tmp_path / "ct-missing.nii")


def test_bad_arguments_raise_valueerror_naming_them(model, face_path):
    vertices, faces = cranio.read_mesh(face_path)
    cases = [
        (lambda: model.instance([float("nan")]), "skull_sigma: not a finite number"),
        (lambda: model.instance([0.0] * 50), "skull_sigma"),
        (lambda: model.instance(w_skull=[0.0], w_fstt=[0.0]), "w_skull: 1 weights"),
        (lambda: model.skull_from_face(vertices[:, :2], faces), r"face vertices: expected shape \(N, 3\)"),
        (lambda: model.skull_from_face(vertices.astype(np.int64), faces), "face vertices: dtype int64"),
        (lambda: model.skull_from_face(vertices, faces + len(vertices)), "face faces: face 0: vertex index"),
        (lambda: model.skull_from_face(vertices, faces.astype(np.float64)), "face faces: dtype float64"),
        (lambda: model.skull_from_face(np.full((5, 3), np.nan), None), "face vertices: vertex 0 has a non-finite"),
        (lambda: model.skull_from_face(face_path, scale="huge"), "scale: \"huge\" is not"),
        (lambda: model.skull_from_face(face_path, regularization=-1.0), "regularization: must be a non-negative"),
        (lambda: model.skull_from_face(np.zeros((0, 3))), "face: fit failed: the scan has no points"),
        (lambda: model.skull_from_face(face_path, landmarks={"a": [0, 0, 0]}), "landmarks and model_landmarks"),
        (lambda: cranio.compare(np.zeros((0, 3)), vertices), "reference: the reference has no vertices"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError, match=message) as error:
            call()
        assert "\n" not in str(error.value), str(error.value)


# --- Ctrl-C --------------------------------------------------------------------------------------

# A fit that runs far longer than the test waits: every iteration, no convergence test.
ENDLESS = dict(max_iterations=100_000, relative_tolerance=0.0, step_tolerance_mm=0.0, coarse=False)


def test_keyboard_interrupt_during_a_fit_returns_within_a_second(model, face_path):
    vertices, faces = cranio.read_mesh(face_path)
    interrupted_at = []

    def on_state(state):
        # The signal arrives mid-fit, after a few iterations (as a user's Ctrl-C).
        if state["iteration"] == 3 and not interrupted_at:
            interrupted_at.append(time.perf_counter())
            _thread.interrupt_main()

    with pytest.raises(KeyboardInterrupt):
        model.skull_from_face(vertices, faces, progress=on_state, **ENDLESS)
    assert interrupted_at, "the fit ended before the interrupt"
    assert time.perf_counter() - interrupted_at[0] < 1.0


def test_keyboard_interrupt_from_a_timer_without_a_callback(model, face_path):
    vertices, faces = cranio.read_mesh(face_path)
    fired = []

    def interrupt():
        fired.append(time.perf_counter())
        _thread.interrupt_main()

    timer = threading.Timer(0.5, interrupt)
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            model.skull_from_face(vertices, faces, **ENDLESS)
    finally:
        timer.cancel()
    assert fired and time.perf_counter() - fired[0] < 1.0
    # The model still fits after a cancelled fit.
    assert model.skull_from_face(vertices, faces, max_iterations=1).iterations == 1


def test_an_exception_in_the_progress_callback_stops_the_fit(model, face_path):
    class Stop(Exception):
        pass

    def on_state(state):
        raise Stop("enough")

    with pytest.raises(Stop):
        model.skull_from_face(face_path, progress=on_state, **ENDLESS)


def test_unknown_or_mistyped_fit_options_raise_typeerror(model, face_path):
    with pytest.raises(TypeError, match="skull_from_face: unexpected keyword argument 'regularisation'"):
        model.skull_from_face(face_path, regularisation=0.1)
    with pytest.raises(TypeError, match="face_from_skull: max_iterations: expected an int"):
        model.face_from_skull(face_path, max_iterations="many")


def test_extract_equals_the_cli_on_the_headsq_ct(cli, shared_data, tmp_path):
    ct = shared_data / "vtk-headsq" / "headsq.nii.gz"
    out = tmp_path / "extract"
    cli("extract", "--ct", ct, "--skin-hu", "500", "--bone-hu", "1150", "--out", out)
    stages = []
    result = cranio.extract(ct, skin_hu=500, bone_hu=1150, progress=stages.append)
    for name in ("skin", "skull"):
        vertices, faces = result[name]
        cli_vertices, cli_faces = cranio.read_mesh(out / f"{name}.ply")
        assert vertices.shape == cli_vertices.shape and len(vertices) > 1000
        assert np.abs(vertices - cli_vertices).max() <= TOLERANCE_MM
        np.testing.assert_array_equal(faces, cli_faces)
    assert result["report"]["skull"]["vertices"] == len(result["skull"][0])
    assert len(stages) >= 4


def test_plain_lists_are_meshes_too(tmp_path):
    cranio.write_mesh(tmp_path / "l.obj", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    vertices, faces = cranio.read_mesh(tmp_path / "l.obj")
    np.testing.assert_array_equal(vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(faces, [[0, 1, 2]])
    with pytest.raises(ValueError, match="mesh vertices: not an array of numbers"):
        cranio.write_mesh(tmp_path / "x.obj", [["a", "b", "c"]])
