"""Every results/tables/*.csv of two study folders, timing columns dropped, compared exactly."""
import sys
from pathlib import Path

import pandas as pd

TIMING = {"mean_s", "median_s", "p95_s", "max_s", "median_s_vs_main", "mean_ratio"}
a, b = Path(sys.argv[1]), Path(sys.argv[2])
bad = 0
names = sorted(p.name for p in (a / "results/tables").glob("*.csv"))
assert names == sorted(p.name for p in (b / "results/tables").glob("*.csv")), "table sets differ"
for name in names:
    x, y = pd.read_csv(a / "results/tables" / name), pd.read_csv(b / "results/tables" / name)
    x = x.drop(columns=[c for c in x if c in TIMING]); y = y.drop(columns=[c for c in y if c in TIMING])
    try:
        pd.testing.assert_frame_equal(x, y, check_exact=True)
        print(f"{name}: identical ({x.shape[0]} rows x {x.shape[1]} non-timing columns)")
    except AssertionError as e:
        bad += 1
        print(f"{name}: DIFFERS: {str(e).splitlines()[:6]}")
sys.exit(1 if bad else 0)
