"""Reference LOF values from scikit-learn for mm-replay's tests.

Writes crates/mm-replay/tests/fixtures/lof_sklearn.json: for several (n, k),
random continuous points (float32 values), and scikit-learn's LOF,
`-negative_outlier_factor_` of `LocalOutlierFactor(n_neighbors=k,
metric="precomputed")` on their Euclidean distance matrix computed in float64
and rounded to float32 (as the Rust test computes it before calling the
float32 API).

Run once, commit the output (the tests never call Python):

    python3 -m venv /tmp/skvenv && /tmp/skvenv/bin/pip install scikit-learn numpy
    /tmp/skvenv/bin/python tools/lof_fixture.py
"""

import json
import pathlib

import numpy as np
import sklearn
from sklearn.neighbors import LocalOutlierFactor

CASES = [(12, 1), (12, 3), (50, 5), (100, 10), (100, 20), (300, 20), (300, 35)]


def main() -> None:
    rng = np.random.default_rng(20261212)
    cases = []
    for n, k in CASES:
        dims = 4
        # A mixture: a dense cluster, a sparse one and a few far points, so
        # that LOF values spread well above 1.
        points = np.concatenate(
            [
                rng.normal(0.0, 0.3, size=(n // 2, dims)),
                rng.normal(2.0, 1.0, size=(n - n // 2 - 3, dims)),
                rng.uniform(-6.0, 6.0, size=(3, dims)),
            ]
        )
        points = points.astype(np.float32).astype(np.float64)
        diff = points[:, None, :] - points[None, :, :]
        distances = np.sqrt((diff**2).sum(-1)).astype(np.float32)
        lof = LocalOutlierFactor(n_neighbors=k, metric="precomputed")
        lof.fit(distances.astype(np.float64))
        cases.append(
            {
                "n": n,
                "k": k,
                "dims": dims,
                "points": [float(v) for v in points.ravel()],
                "lof": [float(v) for v in -lof.negative_outlier_factor_],
            }
        )
    out = pathlib.Path(__file__).resolve().parent.parent / "crates/mm-replay/tests/fixtures/lof_sklearn.json"
    out.write_text(json.dumps({"sklearn": sklearn.__version__, "cases": cases}))
    print(f"wrote {out} ({out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
