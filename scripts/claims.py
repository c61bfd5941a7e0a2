"""The paper's claims (a)-(e), one Markdown bullet each, from results trees
(:mod:`idsrl.experiments.claims`):

    python scripts/claims.py docs/results/study [--ablations docs/results/ablations]

Each bullet gives the claim's status (supported, supported so far, not supported, contradicted,
not measured) and every comparison it needs: the statistic's difference of means, its 95%
bootstrap interval and the seeds on each side. Claims (d) and (e) read the ``--ablations``
trees when given (the ``ablations`` preset's 50K-step grid), else the positional ones.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from idsrl.errors import ConfigError
from idsrl.experiments.claims import claims_text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("paths", nargs="+", type=Path, help="results trees or run directories")
    parser.add_argument("--ablations", nargs="+", type=Path, default=None,
                        help="results trees of claims (d) and (e) (idsrl sweep --preset "
                             "ablations); default: the positional ones")  # fmt: skip
    args = parser.parse_args()
    try:
        print(claims_text(args.paths, args.ablations))
    except ConfigError as exc:
        sys.exit(f"claims.py: error: {exc}")


if __name__ == "__main__":
    main()
