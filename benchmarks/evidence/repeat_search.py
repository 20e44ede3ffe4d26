"""Repeated searches: one `autonav search` per seed, then how far the seeds' α* agree and beat chance.

    python benchmarks/evidence/repeat_search.py --config searches/quick.yaml --seeds 0 1 2 --out runs/repeat \\
        [--random 20] [--ray [ADDRESS]] [--max-retries N] [--trial-cpus C] [--no-progress]

The runner is :mod:`autonav.bench.repeat_search` (trials, resume rules, what ``OUT/table.md`` and
``OUT/results.json`` hold).
"""

import sys

from autonav.bench.repeat_search import main

if __name__ == "__main__":
    sys.exit(main())
