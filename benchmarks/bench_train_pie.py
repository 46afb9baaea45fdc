"""Throughput of ``train pie`` (DAgger) against the bare physics of the same robots, in the same run: the ``pie``
stage of ``bench_train.py`` (512 robots by default; see its docstring for what is timed)::

    python benchmarks/bench_train_pie.py [--envs 512] [--threads 2] [--repeats 3] [--short]

``--short`` (CI): the pie stage's short check of ``bench_train.py`` (each phase once on 4 robots, no timing).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_train import main

if __name__ == "__main__":
    done = main(["--stage", "pie", *sys.argv[1:]])
    sys.exit(done if isinstance(done, int) else 0)
