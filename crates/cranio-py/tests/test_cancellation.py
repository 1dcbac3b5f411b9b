"""Ctrl-C during `cranio.register`, `cranio.extract` and `cranio.build` cancels the work in the
library (its cancel flag, checked at iteration, stage, pair and sample boundaries): the call
raises KeyboardInterrupt within 1 s, and no worker thread is left running — the `cranio-worker`
thread is gone and the process does no more work once the call has returned."""

import _thread
import os
import pathlib
import sys
import time

import pytest

import cranio

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"), reason="threads are counted in /proc/self/task"
)


def worker_threads():
    """The threads of this process named `cranio-worker` (the library's worker)."""
    tasks = pathlib.Path("/proc/self/task").iterdir()
    return [t for t in tasks if (t / "comm").read_text().strip() == "cranio-worker"]


def assert_nothing_left_running():
    assert worker_threads() == []
    # Nothing computes in the background (a worker, or the rayon tasks it started): the
    # process uses next to no CPU while the caller sleeps.
    cpu, wall = time.process_time(), time.perf_counter()
    time.sleep(0.3)
    assert time.process_time() - cpu < 0.1 * (time.perf_counter() - wall) + 0.02


def interrupt_after(call, condition):
    """Runs `call(progress)` where `progress` interrupts the main thread the first time
    `condition(*arguments)` holds; returns the seconds from the interrupt to the
    KeyboardInterrupt."""
    interrupted_at = []

    def progress(*arguments):
        if not interrupted_at and condition(*arguments):
            interrupted_at.append(time.perf_counter())
            _thread.interrupt_main()

    with pytest.raises(KeyboardInterrupt):
        call(progress)
    assert interrupted_at, "the work ended before the interrupt"
    return time.perf_counter() - interrupted_at[0]


def timed(call):
    started = time.perf_counter()
    call()
    return time.perf_counter() - started


def test_register_is_cancelled_within_a_second(model, face_path):
    template = (model.mean[0], model.skin_faces)
    scan = cranio.read_mesh(face_path)
    full = timed(lambda: cranio.register(template, scan))

    def call(progress):
        cranio.register(template, scan, progress=progress)

    # At the first nonrigid iteration: what is left of the registration takes longer than the
    # bound, so only cancellation can meet it.
    seconds = interrupt_after(call, lambda state: state["stage"].startswith("Nonrigid"))
    assert seconds < 1.0
    assert full > 2 * seconds, (full, seconds)
    assert_nothing_left_running()


def test_build_is_cancelled_within_a_second(dataset, tmp_path):
    def call(progress):
        cranio.build(dataset, skull_modes=2, fstt_modes=2, quick=True,
                     work_dir=tmp_path / "build.work", progress=progress)

    # While the pairs are registered (nothing is cached in this work folder).
    seconds = interrupt_after(call, lambda stage, done, total: stage == "registering pairs")
    assert seconds < 1.0
    assert_nothing_left_running()
    # The build did not run on: it left fewer finished pairs than the dataset has.
    cached = list((tmp_path / "build.work").rglob("*.json"))
    assert len(cached) < 4, cached


def test_extract_is_cancelled_within_a_second(shared_data):
    ct = shared_data / "vtk-headsq" / "headsq.nii.gz"
    options = dict(skin_hu=500, bone_hu=1150)
    full = timed(lambda: cranio.extract(ct, **options))

    def call(progress):
        cranio.extract(ct, progress=progress, **options)

    # At the skin surface stage: the skull's mask and surface are still to come.
    seconds = interrupt_after(call, lambda stage: stage == "SkinSurface")
    assert seconds < 1.0
    assert full > 2 * seconds, (full, seconds)
    assert_nothing_left_running()


def test_a_fit_leaves_no_worker_thread_after_an_interrupt(model, face_path):
    endless = dict(max_iterations=100_000, relative_tolerance=0.0, step_tolerance_mm=0.0,
                   coarse=False)

    def call(progress):
        model.skull_from_face(face_path, progress=progress, **endless)

    seconds = interrupt_after(call, lambda state: state["iteration"] == 2)
    assert seconds < 1.0
    assert_nothing_left_running()
