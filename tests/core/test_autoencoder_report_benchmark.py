"""The autoencoder report's per-corpus reconstruction table (benchmarks/autoencoder_report.py)."""

import numpy as np

from benchmark_modules import load_benchmark

report = load_benchmark("autoencoder_report")


def test_per_corpus_scores_each_source_and_split_by_feature_block(tiny_dataset, tiny_generator):
    ae = tiny_generator.autoencoder
    out = report.per_corpus(ae, tiny_dataset, per_split=3)
    corpora = {r.get("corpus") or "" for r in tiny_dataset.records}
    assert set(out) == corpora
    for splits in out.values():
        assert set(splits) <= {"train", "val", "test"} and "train" in splits
        for row in splits.values():
            assert 1 <= row["clips"] <= 3
            assert set(row["blocks"]) == set(tiny_dataset.layout.slices)
            # the whole-clip error is the blocks' errors weighted by their widths
            sizes = {k: s.stop - s.start for k, s in tiny_dataset.layout.slices.items()}
            weighted = sum(row["blocks"][k] * sizes[k] for k in sizes) / sum(sizes.values())
            np.testing.assert_allclose(row["feature_mse"], weighted, rtol=2e-3, atol=1e-4)
            assert row["feature_mse"] > 0  # a random autoencoder does not reconstruct
