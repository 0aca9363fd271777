"""`robotapp bench WHAT [...]`: benchmarks. Each reports ratios against a baseline run in the
same process; nothing here is asserted by tests."""
from __future__ import annotations

import importlib

# what -> module with main(argv) -> int
BENCHES = {
    "flow": "robotapp.flow.bench",
    "tick": "robotapp.perception.bench_tick",
    "ground-speed": "robotapp.perception.bench_ground_speed",
    "soak": "robotapp.bench_soak",
    "seeds": "robotapp.bench_seeds",
}


def add_arguments(p) -> None:
    p.add_argument("what", choices=sorted(BENCHES), help="which benchmark")
    p.add_argument("rest", nargs="*", help="arguments of that benchmark (after --)")


def main(args) -> int:
    return importlib.import_module(BENCHES[args.what]).main(list(args.rest))
