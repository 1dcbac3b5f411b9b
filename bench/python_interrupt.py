"""How fast Ctrl-C returns control from a fit at the Bielefeld template's size (issue #35).

    python bench/python_interrupt.py [SHARED_DATA]

A trained synthetic model (`cranio.testing.synthetic_model`, seed 1) on the Bielefeld mean meshes
(SHARED_DATA/bielefeld-mean), fitted to one of its instances scaled by 1.1 and moved; a timer
sends the interrupt (`_thread.interrupt_main`, as Ctrl-C does) 1 s and 3 s into a fit that would
run on for many iterations; prints the time from the interrupt to the KeyboardInterrupt, and how
many iterations had been reported by then.
"""

import _thread
import os
import pathlib
import sys
import threading
import time

import cranio


def main():
    root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1
                        else os.environ.get("CRANIO_SHARED_DATA", "../shared/data"))
    mean = root / "bielefeld-mean"
    model = cranio.testing.synthetic_model(mean / "skin.off", mean / "skull.off")
    print(model)
    skin, _ = model.instance([1.0], [0.5])
    scan = (skin * 1.1 + [5.0, -3.0, 2.0], model.skin_faces)
    endless = dict(max_iterations=100_000, relative_tolerance=0.0, step_tolerance_mm=0.0)
    for delay in (1.0, 3.0):
        states, fired = [], []

        def interrupt():
            fired.append(time.perf_counter())
            _thread.interrupt_main()

        timer = threading.Timer(delay, interrupt)
        timer.start()
        try:
            model.skull_from_face(scan, progress=states.append, **endless)
            print(f"interrupt at {delay:.0f} s: the fit ended first")
        except KeyboardInterrupt:
            back = time.perf_counter() - fired[0]
            print(f"interrupt at {delay:.0f} s: control back after {back * 1e3:.0f} ms "
                  f"({len(states)} iterations reported by then)")
        finally:
            timer.cancel()


if __name__ == "__main__":
    main()
