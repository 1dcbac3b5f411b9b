"""How long Ctrl-C takes to stop cranio.register / extract / build / a fit from Python, against
the time the uninterrupted call takes (issue #35, decisions D24).

    python bench/python_cancel.py [SHARED_DATA] [--runs N]

On a phantom dataset (4 subjects, coarse template, seed 9) and a quick model built from it, and
on the shared headsq CT (skipped when SHARED_DATA has none): each call runs once uninterrupted
(the baseline: what a call that cannot be cancelled keeps computing), then N times interrupted
(`_thread.interrupt_main`, as Ctrl-C) from its progress callback at a fixed point. Prints the
median seconds from the interrupt to the KeyboardInterrupt and whether a `cranio-worker`
thread was left (Linux /proc).
"""

import _thread
import pathlib
import statistics
import sys
import tempfile
import time

import cranio


def worker_threads():
    tasks = pathlib.Path("/proc/self/task").iterdir()
    return sum((t / "comm").read_text().strip() == "cranio-worker" for t in tasks)


def interrupted(call, condition):
    """Seconds from the interrupt to the KeyboardInterrupt of `call(progress)`."""
    at = []

    def progress(*arguments):
        if not at and condition(*arguments):
            at.append(time.perf_counter())
            _thread.interrupt_main()

    try:
        call(progress)
    except KeyboardInterrupt:
        return time.perf_counter() - at[0]
    raise RuntimeError("the call ended before the interrupt")


def row(name, call, condition, runs):
    started = time.perf_counter()
    call(lambda *_: None)
    full = time.perf_counter() - started
    times = [interrupted(call, condition) for _ in range(runs)]
    print(f"| {name} | {full:.2f} s | {statistics.median(times) * 1e3:.0f} ms "
          f"({min(times) * 1e3:.0f}–{max(times) * 1e3:.0f}) | {worker_threads()} |", flush=True)


def main():
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    runs = int(sys.argv[sys.argv.index("--runs") + 1]) if "--runs" in sys.argv else 5
    shared = pathlib.Path(args[0]) if args else pathlib.Path("../shared/data")
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="cranio-cancel-"))
    data = tmp / "data"
    cranio.phantom(data, subjects=4, seed=9, coarse=True)
    model, _ = cranio.build(data, skull_modes=2, fstt_modes=2, quick=True,
                            work_dir=tmp / "model.work")
    face = data / "heads" / "h001.ply"
    template = (model.mean[0], model.skin_faces)
    scan = cranio.read_mesh(face)
    print("| call (interrupted at) | uninterrupted | interrupt → KeyboardInterrupt, median (min–max) "
          "| worker threads left |")
    print("|---|---|---|---|")
    row("register (first nonrigid iteration)",
        lambda p: cranio.register(template, scan, first_step_iterations=50, progress=p),
        lambda s: s["stage"].startswith("Nonrigid"), runs)
    row("skull_from_face (iteration 2)",
        lambda p: model.skull_from_face(face, progress=p, coarse=False),
        lambda s: s["iteration"] == 2, runs)
    counter = iter(range(10**6))
    row("build (registering pairs, nothing cached)",
        lambda p: cranio.build(data, skull_modes=2, fstt_modes=2, quick=True,
                               work_dir=tmp / f"build{next(counter)}.work", progress=p),
        lambda stage, done, total: stage == "registering pairs", runs)
    ct = shared / "vtk-headsq" / "headsq.nii.gz"
    if ct.is_file():
        row("extract headsq (skin surface stage)",
            lambda p: cranio.extract(ct, skin_hu=500, bone_hu=1150, progress=p),
            lambda stage: stage == "SkinSurface", runs)
    else:
        print(f"(no {ct}: extract not measured)")


if __name__ == "__main__":
    main()
