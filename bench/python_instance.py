"""The Python side of bench/python_instance.sh: the median time of `cranio.Model.instance` on the
model of `cranio.testing.random_core_model` for the given meshes, ranks and seed 1 (the same
model the Rust example `instance_timing` builds), with the same σ coordinates.

    python bench/python_instance.py SKIN SKULL R_SKULL R_FSTT RUNS
"""

import json
import sys
import time

import cranio


def main():
    skin, skull, r_skull, r_fstt, runs = sys.argv[1:]
    model = cranio.testing.random_core_model(skin, skull, int(r_skull), int(r_fstt), seed=1)
    model.instance([1.0, -0.5], [0.75])
    seconds = []
    for _ in range(int(runs)):
        start = time.perf_counter()
        model.instance([1.0, -0.5], [0.75])
        seconds.append(time.perf_counter() - start)
    seconds.sort()
    print(json.dumps({"python_median_s": seconds[len(seconds) // 2], "runs": int(runs)}))


if __name__ == "__main__":
    main()
