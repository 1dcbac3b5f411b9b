"""The phantom pipeline end to end from Python: a synthetic population with known truth, a
model built from it, the skull estimated from each held-out face, its distance to the true
skull, and a histogram of those distances (matplotlib; skipped when it is not installed).

    python examples/python/phantom_pipeline.py [OUT_DIR]

Needs the package: `pip install ./crates/cranio-py`. A quick model on the coarse built-in
template; everything is written under OUT_DIR (default cranio-py-demo), and a re-run reuses the
population and the build's finished samples.
"""

import json
import pathlib
import sys

import numpy as np

import cranio


def main():
    out = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "cranio-py-demo")
    out.mkdir(parents=True, exist_ok=True)
    data = out / "phantom"
    if not (data / "dataset.json").exists():
        print("phantom population (12 subjects) ...")
        cranio.phantom(data, subjects=12, seed=1, coarse=True)
    dataset = json.loads((data / "dataset.json").read_text())
    test = set(dataset["split"]["test"])

    print(f"building a quick model from the {len(dataset['split']['train'])} training pairs ...")
    model, report = cranio.build(data, out / "model.cranio", quick=True, train_split=True)
    print(model)
    eval_mask = model.masks.get("skull_eval")

    distances = []
    for head in dataset["heads"]:
        if head["subject"] not in test:
            continue
        fit = model.skull_from_face(data / head["mesh"])
        truth = next(t for t in dataset["truth"] if t["head"] == head["id"])
        # The true skull is in the truth frame; head_pose (scan_from_truth) maps it to the scan's.
        pose = json.loads((data / truth["head_pose"]).read_text())
        true_vertices, true_faces = cranio.read_mesh(data / truth["skull"])
        rotation = np.array(pose["rotation"])
        true_vertices = pose["scale"] * true_vertices @ rotation.T + pose["translation"]
        result = cranio.compare((true_vertices, true_faces), fit.skull, mask=eval_mask)
        scale = fit.pose["scale"]  # scan units per model mm
        distances.append(result["distances"][eval_mask] / scale)
        print(f"{head['id']}: {fit.iterations} iterations, skull RMS "
              f"{result['rms_mm'] / scale:.2f} mm on skull_eval")
    distances = np.concatenate(distances)
    print(f"all held-out skulls: mean {distances.mean():.2f} mm, "
          f"95th percentile {np.percentile(distances, 95):.2f} mm")

    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed: no histogram")
        return
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(distances, bins=50, color="#4477aa")
    ax.set_xlabel("distance of the estimated skull to the true skull (mm)")
    ax.set_ylabel("vertices")
    ax.set_title("skull from face, held-out phantom subjects")
    fig.tight_layout()
    fig.savefig(out / "distance_histogram.png", dpi=120)
    print(f"histogram → {out / 'distance_histogram.png'}")


if __name__ == "__main__":
    main()
