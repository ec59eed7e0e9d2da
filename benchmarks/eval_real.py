"""Rigging quality on the real characters in shared/data/characters: ours vs baselines.

Prints a markdown table per character and overall, and saves it to
``benchmarks/results/eval_real.md``. Same as ``splatrig eval``; arguments pass through,
e.g. ``python benchmarks/eval_real.py --methods nearest,blender --animations 1``.
"""

import sys

from splatrig.cli import main

if __name__ == "__main__":
    sys.exit(main(["eval", *sys.argv[1:]]))
