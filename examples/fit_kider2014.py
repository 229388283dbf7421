"""Fit one atmosphere to a day of real measured sky radiance (Kider et al. 2014, Cornell).

    .venv/bin/python examples/fit_kider2014.py [--data ../shared/data/kider2014] [--out out/kider2014] [FIT OPTIONS]
    .venv/bin/python examples/fit_kider2014.py --holdout-group 2,3,4     # fit 2 scans, predict the other 3
    .venv/bin/python examples/fit_kider2014.py --engine quantities --fit-tilt   # also the scanner's tilt

Reads the 5 scans of 2013-09-24 (81 directions each, absolute spectral radiance at 440, 550 and
680 nm; sample 0 of each scan and samples within 5 deg of the sun dropped, as the data's README
advises), writes them as a samples CSV (one group per scan, with the sun's compass azimuth of every
sample, which `--fit-tilt` needs: a tilt is fixed to the ground, the sun moves), and fits the default free quantities
with absolute radiance and the clear-sky priors (`atmos-warp fit samples.csv -o fitted.json`;
other options are passed on to it). The report, convergence and residual plots land beside fitted.json.
"""

from __future__ import annotations

from pathlib import Path

from example_support import REPOSITORY  # noqa: F401  (sets the import path)

import argparse  # noqa: E402
import sys  # noqa: E402

from app.cli import main as atmos_warp  # noqa: E402
from atmos_warp.errors import AtmosWarpError  # noqa: E402
from fit.samples import read_kider2014, write_samples_csv  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=REPOSITORY.parent / "shared" / "data" / "kider2014")
    parser.add_argument("--out", type=Path, default=REPOSITORY / "out" / "kider2014")
    args, fit_options = parser.parse_known_args()
    try:
        samples = read_kider2014(args.data / "samples_2013-09-24.csv")
    except AtmosWarpError as error:  # e.g. no ../shared beside this checkout: one line, exit 2, as the CLI
        print(f"fit_kider2014: error: {error} (give --data FOLDER)", file=sys.stderr)
        raise SystemExit(2) from None
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path = args.out / "samples.csv"
    write_samples_csv(csv_path, samples)
    print(f"{len(samples)} samples of {len(set(samples.group.tolist()))} scans written to {csv_path}")
    raise SystemExit(atmos_warp(["fit", str(csv_path), "-o", str(args.out / "fitted.json"), *fit_options]))


if __name__ == "__main__":
    main()
