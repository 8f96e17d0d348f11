"""Which score tells novel shapes from familiar ones: the Prior Flow against shape distances.

Reads the views of ``benchmarks.novelty_views`` (the benchmark's 640 scenes and 3,000 train
scenes, with each view's BPS code, encoder feature and Prior Flow log-likelihood) and scores
every candidate two ways:

1. **Selection, train views only.** Leave one *family* out: the reference is the views of
   24 objects of each of the other nine train families, the positives every view of the
   left-out family, the negatives the views of the other six objects of the nine. The mean
   AUROC over the ten families picks the score; no benchmark view is read for it.
2. **Test.** The reference is all 24 x 10 fitting objects; the AUROC of novel (and YCB)
   against similar benchmark views, reported for the record.

Candidates: Mahalanobis distance (shrunk covariance) and k-nearest-neighbour distance in the
encoder's feature space and in BPS space, and the Prior Flow's mean log p(z | x) (negated:
a low likelihood flags). Writes a Markdown table to stdout::

    .venv/bin/python -m benchmarks.novelty_views --out data/novelty_views.npz  # 2 min
    .venv/bin/python -m benchmarks.object_novelty data/novelty_views.npz       # 1 min
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import numpy as np

from service.evaluation.stats import auroc
from service.pipeline.novelty import squared_distances

Scorer = Callable[[np.ndarray], np.ndarray]
FIT_OBJECTS_PER_FAMILY = 24


def mahalanobis(reference: np.ndarray, shrink: float) -> Scorer:
    mean = reference.mean(axis=0)
    covariance = np.cov(reference.T)
    covariance += shrink * np.trace(covariance) / len(covariance) * np.eye(len(covariance))
    precision = np.linalg.inv(covariance)
    return lambda x: np.einsum("ij,jk,ik->i", x - mean, precision, x - mean)


def nearest(reference: np.ndarray, k: int) -> Scorer:
    """Mean Euclidean distance to the k nearest reference rows (the served bank's brute
    force, :func:`service.pipeline.novelty.squared_distances`)."""
    ref = reference.astype(np.float32)
    norms = np.einsum("ij,ij->i", ref, ref)

    def score(x: np.ndarray) -> np.ndarray:
        squared = squared_distances(x.astype(np.float32), ref, norms)
        return np.sqrt(np.partition(squared, k - 1, axis=1)[:, :k]).mean(axis=1)

    return score


def pca_mahalanobis(reference: np.ndarray, dims: int) -> Scorer:
    mean = reference.mean(axis=0)
    directions = np.linalg.svd(reference - mean, full_matrices=False)[2][:dims].T
    inner = mahalanobis((reference - mean) @ directions, 1e-3)
    return lambda x: inner((x - mean) @ directions)


CANDIDATES: dict[str, tuple[str, Callable[[np.ndarray], Scorer]]] = {
    **{f"feature Mahalanobis, shrink {s:g}": ("feature", lambda r, s=s: mahalanobis(r, s))
       for s in (1e-4, 1e-3, 1e-2, 1e-1)},
    **{f"feature {k}-NN": ("feature", lambda r, k=k: nearest(r, k)) for k in (1, 5, 20)},
    **{f"BPS {k}-NN": ("bps", lambda r, k=k: nearest(r, k)) for k in (1, 5)},
    **{f"BPS PCA-{d} Mahalanobis": ("bps", lambda r, d=d: pca_mahalanobis(r, d))
       for d in (32, 128)},
}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("views", help="benchmarks.novelty_views output (.npz)")
    args = parser.parse_args()
    data = np.load(args.views, allow_pickle=False)
    sets, families, objects = data["set"], data["family"], data["object"]
    train = sets == "train"
    index = np.array(
        [int(o.rsplit("_", 1)[1]) if t else -1 for o, t in zip(objects, train, strict=True)]
    )
    fit, held = train & (index < FIT_OBJECTS_PER_FAMILY), train & (index >= FIT_OBJECTS_PER_FAMILY)
    similar, novel, ycb = sets == "similar", sets == "novel", sets == "ycb"

    def test(score: np.ndarray) -> tuple[float, float, float]:
        return (
            auroc(score[novel], score[similar]),
            auroc(score[ycb], score[similar]),
            auroc(score[novel | ycb], score[similar]),
        )

    rows = []
    prior = -data["prior_ll"]
    rows.append(("Prior Flow −log p(z∣x) (served)", "—", "—", *test(prior)))
    for name, (space, make) in CANDIDATES.items():
        x = data[space].astype(np.float64)
        lofo = []
        for family in np.unique(families[train]):
            score = make(x[fit & (families != family)])
            lofo.append(
                auroc(score(x[train & (families == family)]), score(x[held & (families != family)]))
            )
        rows.append((name, f"{np.mean(lofo):.3f}", f"{np.min(lofo):.3f}", *test(make(x[fit])(x))))
    print("| score | leave-one-family-out AUROC (train): mean | min | novel | YCB | novel + YCB |")
    print("|---|---|---|---|---|---|")
    for name, mean, low, a, b, c in rows:
        print(f"| {name} | {mean} | {low} | {a:.3f} | {b:.3f} | {c:.3f} |")


if __name__ == "__main__":
    main()
