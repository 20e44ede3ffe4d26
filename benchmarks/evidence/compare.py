"""The seed's Table 1 on our world in one command: encoders retrained alike, scored on unseen test scenes.

    python benchmarks/evidence/compare.py --config searches/quick.yaml --arch-s runs/quick/architecture.json \\
        [--arch-l runs/quick-l/architecture.json] [--seeds 3] [--episodes 100] [--workers 2] [--out runs/compare] \\
        [--ray [ADDRESS]]

The runner is :mod:`autonav.bench.compare` (its docstring says what each row is and what is written), where
``benchmarks/tools/ray_fault.py`` and the tests reach it too.
"""

import sys

from autonav.bench.compare import main

if __name__ == "__main__":
    sys.exit(main())
