"""Compare the tables of two runs of a study, timing columns dropped, exactly.

    python tests/compare_studies.py STUDY_A STUDY_B

``STUDY_*`` is a study's workdir (``.`` for the tanks, ``studies/cstr`` for the CSTR) of two
checkouts; exit status 1 when any table differs. The proof that a change moves no number.
"""

import sys
from pathlib import Path

import pandas as pd
from study_copy import TIMING_COLUMNS


def _table(path: Path) -> pd.DataFrame:
    frame = pd.read_csv(path)
    return frame.drop(columns=[c for c in frame if c in TIMING_COLUMNS])


def main(a: Path, b: Path) -> int:
    names = sorted(p.name for p in (a / "results/tables").glob("*.csv"))
    if names != sorted(p.name for p in (b / "results/tables").glob("*.csv")):
        print("the two studies have different tables")
        return 1
    bad = 0
    for name in names:
        x, y = _table(a / "results/tables" / name), _table(b / "results/tables" / name)
        try:
            pd.testing.assert_frame_equal(x, y, check_exact=True)
            print(f"{name}: identical ({x.shape[0]} rows x {x.shape[1]} non-timing columns)")
        except AssertionError as err:
            bad += 1
            print(f"{name}: DIFFERS: {' '.join(str(err).splitlines()[:6])}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1]), Path(sys.argv[2])))
