"""Fixtures of the cranio Python tests: the `cranio` command line (to compare against), a
phantom dataset on the coarse built-in template and a model built from it (both made once per
session, with fixed seeds)."""

import os
import pathlib
import shutil
import subprocess

import pytest

import cranio

REPO = pathlib.Path(__file__).resolve().parents[3]


def _find_cli():
    """The `cranio` binary: $CRANIO_CLI, else the newest build under the target folders."""
    explicit = os.environ.get("CRANIO_CLI")
    if explicit:
        return explicit
    roots = [os.environ.get("CARGO_TARGET_DIR"), str(REPO / "target")]
    found = [
        pathlib.Path(root) / profile / "cranio"
        for root in roots
        if root
        for profile in ("release", "debug")
        if (pathlib.Path(root) / profile / "cranio").is_file()
    ]
    if found:
        return str(max(found, key=lambda p: p.stat().st_mtime))
    return shutil.which("cranio")


@pytest.fixture(scope="session")
def cli():
    """Runs `cranio ARGS…` and returns its stdout; a failed run fails the test."""
    binary = _find_cli()
    if binary is None:
        pytest.fail(
            "no `cranio` binary to compare against: build it (cargo build -p cranio-cli) or set "
            "CRANIO_CLI"
        )

    def run(*args):
        done = subprocess.run(
            [binary, *map(str, args)], capture_output=True, text=True, check=False
        )
        assert done.returncode == 0, f"cranio {' '.join(map(str, args))}: {done.stderr}"
        return done.stdout

    return run


@pytest.fixture(scope="session")
def dataset(tmp_path_factory):
    """A phantom dataset of 4 subjects on the coarse built-in template (seed 9)."""
    root = tmp_path_factory.mktemp("phantom") / "data"
    cranio.phantom(root, subjects=4, seed=9, coarse=True)
    return root


@pytest.fixture(scope="session")
def model_path(dataset, tmp_path_factory):
    """A quick model (2 + 2 modes) built from the dataset through `cranio.build`, saved."""
    out = tmp_path_factory.mktemp("model") / "model.cranio"
    model, report = cranio.build(dataset, out, skull_modes=2, fstt_modes=2, quick=True)
    assert out.is_file()
    assert report["r_skull"] == model.r_skull
    return out


@pytest.fixture(scope="session")
def model(model_path):
    return cranio.Model.load(model_path)


@pytest.fixture(scope="session")
def face_path(dataset):
    """The first head scan of the dataset (a phantom face in the scanner's pose and units)."""
    return dataset / "heads" / "h001.ply"


@pytest.fixture(scope="session")
def skull_path(dataset):
    return dataset / "skulls" / "s001.ply"


@pytest.fixture(scope="session")
def shared_data():
    """The project's shared data folder ($CRANIO_SHARED_DATA, else ../shared/data beside the
    repository); the test is skipped, visibly, when it is absent."""
    root = pathlib.Path(os.environ.get("CRANIO_SHARED_DATA", REPO.parent / "shared" / "data"))
    if not root.is_dir():
        pytest.skip(f"no shared data: {root}")
    return root
