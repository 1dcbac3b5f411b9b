#!/usr/bin/env python3
"""Calibration of the per-vertex sigma_mm of `cranio skull-from-face` / `face-from-skull` (issue #32).

    bench/uncertainty_calibration.py CRANIO_BIN DEMO_DIR [--linear] [--out DIR]

DEMO_DIR is a `cranio demo` folder (model.cranio, phantom/ with dataset.json). For every held-out
(test) pair of the phantom: skull-from-face on the pair's skin (estimate: skull, truth: the pair's
skull, summarised on the template's skull_eval mask) and face-from-skull on the pair's skull
(estimate: skin, truth: the pair's skin, all vertices). Per estimate vertex: the error is the
distance to the truth surface, approximated by the nearest of the truth's vertices and triangle
centroids (an over-estimate by at most about half an edge). Prints, pooled and per subject, the
fraction of vertices within 2 sigma, Spearman(sigma, error), and the mean Gaussian log-likelihood of
the errors under sigma_v and under a constant sigma (the mean of sigma_v).
"""
import json, os, subprocess, sys
import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import spearmanr

TYPES = {"double": "<f8", "float": "<f4", "uchar": "u1", "int": "<i4", "uint": "<u4"}


def read_ply(path):
    with open(path, "rb") as f:
        data = f.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode().splitlines()
    elements, current = [], None
    for line in header:
        w = line.split()
        if w[0] == "element":
            current = [w[1], int(w[2]), []]
            elements.append(current)
        elif w[0] == "property":
            current[2].append(w[1:])
    assert "binary_little_endian" in header[1], path
    offset, out = end, {}
    for name, count, props in elements:
        if name == "vertex":
            dtype = np.dtype([(p[1], TYPES[p[0]]) for p in props])
            v = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
            offset += dtype.itemsize * count
            out["v"] = np.stack([v["x"], v["y"], v["z"]], 1).astype(float)
            if "sigma_mm" in v.dtype.names:
                out["sigma"] = v["sigma_mm"].astype(float)
        elif name == "face":
            dtype = np.dtype([("n", "u1"), ("i", "<i4", 3)])
            f = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
            offset += dtype.itemsize * count
            out["f"] = f["i"].astype(int)
    return out


def truth_points(mesh):
    v, f = mesh["v"], mesh.get("f")
    if f is None or len(f) == 0:
        return v
    return np.concatenate([v, v[f].mean(1)])


def stats(err, sig):
    inside = float(np.mean(err <= 2 * sig))
    rho = float(spearmanr(sig, err).correlation)
    s = np.maximum(sig, 1e-9)
    # Log-likelihood of the unsigned error under |N(0, s²)| (half-normal).
    ll = float(np.mean(np.log(2) - 0.5 * np.log(2 * np.pi * s * s) - err * err / (2 * s * s)))
    c = float(np.mean(sig))
    llc = float(np.mean(np.log(2) - 0.5 * np.log(2 * np.pi * c * c) - err * err / (2 * c * c)))
    return dict(within_2sigma=inside, spearman=rho, loglik=ll, loglik_constant=llc,
                mean_sigma=float(np.mean(sig)), rms_error=float(np.sqrt(np.mean(err * err))))


def main():
    cranio, demo = sys.argv[1], sys.argv[2]
    linear = "--linear" in sys.argv
    out = sys.argv[sys.argv.index("--out") + 1] if "--out" in sys.argv else "/tmp/uncert-calib"
    phantom = os.path.join(demo, "phantom")
    dataset = json.load(open(os.path.join(phantom, "dataset.json")))
    eval_mask = np.loadtxt(os.path.join(phantom, dataset["template"]["masks"]["skull_eval"]), dtype=int)
    pairs = {p["subject"]: p for p in dataset["pairs"]}
    report = {}
    for direction in ["skull-from-face", "face-from-skull"]:
        errors, sigmas, per_subject = [], [], {}
        for subject in dataset["split"]["test"]:
            pair = pairs[subject]
            folder = os.path.join(out, direction + ("-lm" if linear else "-mlm"), subject)
            source = pair["skin"] if direction == "skull-from-face" else pair["skull"]
            flag = "--face" if direction == "skull-from-face" else "--skull"
            cmd = [cranio, direction, "--model", os.path.join(demo, "model.cranio"), flag,
                   os.path.join(phantom, source), "--out", folder, "--json"]
            if linear:
                cmd.append("--linear")
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            name, truth = ("skull.ply", pair["skull"]) if direction == "skull-from-face" else ("skin.ply", pair["skin"])
            est = read_ply(os.path.join(folder, name))
            tru = read_ply(os.path.join(phantom, truth))
            err = cKDTree(truth_points(tru)).query(est["v"])[0]
            sig = est["sigma"]
            if direction == "skull-from-face":
                err, sig = err[eval_mask], sig[eval_mask]
            per_subject[subject] = stats(err, sig)
            errors.append(err)
            sigmas.append(sig)
        pooled = stats(np.concatenate(errors), np.concatenate(sigmas))
        fractions = [s["within_2sigma"] for s in per_subject.values()]
        report[direction] = dict(pooled=pooled, per_subject_within_2sigma_min=min(fractions),
                                 per_subject_within_2sigma_max=max(fractions), subjects=per_subject)
        print(f"{direction} {'LM' if linear else 'MLM'}: within 2σ {pooled['within_2sigma']:.3f} pooled "
              f"(per subject {min(fractions):.3f}–{max(fractions):.3f}), Spearman {pooled['spearman']:.3f}, "
              f"log-lik {pooled['loglik']:.2f} vs constant σ {pooled['loglik_constant']:.2f}, "
              f"mean σ {pooled['mean_sigma']:.3f} mm, RMS error {pooled['rms_error']:.3f} mm "
              f"({len(per_subject)} subjects)")
    json.dump(report, open(os.path.join(out, "report-" + ("lm" if linear else "mlm") + ".json"), "w"), indent=1)


if __name__ == "__main__":
    main()
