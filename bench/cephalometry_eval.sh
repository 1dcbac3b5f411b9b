#!/usr/bin/env bash
# Cephalometry on held-out phantom subjects vs their truth (issue #33, "Must show").
#
# Usage: bench/cephalometry_eval.sh DEMO_DIR [CRANIO]
#   DEMO_DIR: the --out folder of a finished `cranio demo` run (model.cranio, phantom/ with the
#   train/test split and truth/), e.g. `cranio demo --quick --template-skull skull.off
#   --template-skin skin.off --out DEMO_DIR` for a Bielefeld-template population.
#   CRANIO: the binary (default target/release/cranio).
#
# For every test subject: skull-from-face --cephalometry with the MLM (the estimate) and with
# λ = 1e9 (the weights stay at the mean: the mean-skull baseline, similarity only), and
# `cranio cephalometry` on the truth meshes (template topology and frame) with the model's
# landmarks, so the truth's landmark is the same barycentric point on the truth mesh. Prints per
# landmark the mean error (mm, in the truth's frame: the estimate mapped back by the inverse of
# truth/<id>/head_pose.json, scan_from_truth), the
# fraction of placements within the 2 mm clinical tolerance, per measurement the mean absolute
# error (lengths as reported: in the model's mm by the fit's scale), and how often the skeletal
# class is right (vs always answering the most common class).
# Needs python3 (standard library only).
set -euo pipefail
demo=${1:?usage: $0 DEMO_DIR [CRANIO]}
cranio=${2:-target/release/cranio}
model="$demo/model.cranio"
data="$demo/phantom"
work="$demo/cephalometry_eval"
mkdir -p "$work"
tests=$(python3 -c 'import json,sys; print(" ".join(json.load(open(sys.argv[1]))["split"]["test"]))' "$data/dataset.json")
for id in $tests; do
  face="$data/heads/h$id.ply"
  [ -d "$work/mlm/$id" ] || "$cranio" skull-from-face --model "$model" --face "$face" --out "$work/mlm/$id" --cephalometry --json > /dev/null
  [ -d "$work/mean/$id" ] || "$cranio" skull-from-face --model "$model" --face "$face" --out "$work/mean/$id" --cephalometry --regularization 1e9 --json > /dev/null
  [ -d "$work/truth/$id" ] || "$cranio" cephalometry --model "$model" --skull "$data/truth/$id/skull.ply" --skin "$data/truth/$id/skin.ply" --out "$work/truth/$id" --json > /dev/null
done
python3 - "$work" "$data" $tests <<'EOF'
import json, math, sys
work, data, ids = sys.argv[1], sys.argv[2], sys.argv[3:]
def load(path):
    return json.load(open(path))
def unapply(sim, p):
    """The inverse of x -> s R x + t."""
    r, s, t = sim["rotation"], sim["scale"], sim["translation"]
    d = [p[i] - t[i] for i in range(3)]
    return [sum(r[k][i] * d[k] for k in range(3)) / s for i in range(3)]
methods = ["mlm", "mean"]
errors = {m: {} for m in methods}
meas = {m: {} for m in methods}
classes = {m: [] for m in methods}
truth_classes = []
for id in ids:
    truth = load(f"{work}/truth/{id}/cephalometry.json")
    pose = load(f"{data}/truth/{id}/head_pose.json")
    truth_classes.append(truth["skeletal_class"])
    t_pos = {l["name"]: l["position"] for l in truth["landmarks"]}
    t_val = {m["name"]: m["value"] for m in truth["measurements"]}
    for m in methods:
        est = load(f"{work}/{m}/{id}/cephalometry.json")
        for l in est["landmarks"]:
            if l["name"] in t_pos:
                d = math.dist(unapply(pose, l["position"]), t_pos[l["name"]])
                errors[m].setdefault(l["name"], []).append(d)
        for x in est["measurements"]:
            if x["value"] is not None and t_val.get(x["name"]) is not None:
                meas[m].setdefault(x["name"], []).append(abs(x["value"] - t_val[x["name"]]))
        classes[m].append(est["skeletal_class"])
mean = lambda v: sum(v) / len(v) if v else float("nan")
print(f"{len(ids)} held-out subjects; landmark error (mm): MLM | mean skull (similarity only)")
for name in errors["mlm"]:
    print(f"  {name:24s} {mean(errors['mlm'][name]):6.2f} | {mean(errors['mean'].get(name, [])):6.2f}")
for m in methods:
    all_d = [d for v in errors[m].values() for d in v]
    print(f"  within 2 mm ({m}): {sum(d <= 2.0 for d in all_d)}/{len(all_d)} = {sum(d <= 2.0 for d in all_d) / max(len(all_d), 1):.3f}")
print("measurement mean absolute error: MLM | mean skull")
for name in meas["mlm"]:
    print(f"  {name:12s} {mean(meas['mlm'][name]):7.2f} | {mean(meas['mean'].get(name, [])):7.2f}")
common = max(set(truth_classes), key=truth_classes.count)
print(f"skeletal class right: MLM {sum(a == b for a, b in zip(classes['mlm'], truth_classes))}/{len(ids)}, "
      f"mean skull {sum(a == b for a, b in zip(classes['mean'], truth_classes))}/{len(ids)}, "
      f"always '{common}' {truth_classes.count(common)}/{len(ids)} (truth classes {truth_classes})")
EOF
