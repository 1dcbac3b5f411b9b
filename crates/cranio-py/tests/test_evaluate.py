"""`cranio.evaluate` is the command line's k-fold cross-validation (`cranio evaluate`, both
through `cranio::eval::cross_validation`): on a tiny phantom dataset the Python result equals
the CLI's `--json` summary in every field but the timings."""

import json

import pytest

import cranio


def without_timings(value):
    """`value` with every key that holds a time (`seconds`, `seconds_mean`, …) left out."""
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if "seconds" not in k}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    return value


def approx_tree(value):
    """`value` with every float replaced by pytest.approx (1e-9 relative)."""
    if isinstance(value, dict):
        return {k: approx_tree(v) for k, v in value.items()}
    if isinstance(value, list):
        return [approx_tree(v) for v in value]
    if isinstance(value, float):
        return pytest.approx(value, rel=1e-9, abs=1e-12)
    return value


def test_evaluate_equals_the_cli_k_fold_evaluation(cli, dataset, tmp_path):
    # Python builds the fold models; the command line then reuses their work files (registered
    # pairs and samples, cached under keys of the build options: a build configured otherwise
    # would compute its own) and evaluates the held-out pairs itself.
    work = tmp_path / "evaluate.work"
    stages = []
    result = cranio.evaluate(dataset, folds=2, quick=True, work_dir=work,
                             progress=lambda *state: stages.append(state))
    printed = cli("evaluate", "--dataset", dataset, "--folds", "2", "--quick",
                  "--work-dir", work, "--json")
    expected = without_timings(json.loads(printed))
    # The same computation; numbers to 1e-9 relative (the CLI binary may be another profile).
    assert without_timings(result) == approx_tree(expected)
    pairs = json.loads((dataset / "dataset.json").read_text())["pairs"]
    # Every pair is held out once, in fold i mod 2.
    assert result["folds"] == 2 and result["pairs"] == len(pairs)
    assert sorted(p["subject"] for p in result["pairs_detail"]) == sorted(p["id"] for p in pairs)
    assert result["failed"] == []
    assert result["summary"]["face_to_skull"]["methods"][0]["subjects"] == len(pairs)
    # Progress names both folds' build stages.
    assert {fold for fold, *_ in stages} == {0, 1}
    assert all(folds == 2 and 0 <= done <= total for _, folds, _, done, total in stages)


def test_evaluate_refuses_folds_out_of_range(dataset, tmp_path):
    with pytest.raises(ValueError, match=r"folds: between 2 and the number of pairs \(4\), got 1"):
        cranio.evaluate(dataset, folds=1, work_dir=tmp_path / "w")
    with pytest.raises(OSError, match="nowhere"):
        cranio.evaluate(tmp_path / "nowhere")
