"""The config fuzzer at benchmark size (issue 18): 2,000 seeded configs through the config reader and the predict
stage, each in a child process limited to 10 s and 2 GB (tests/config_fuzz.py; tests/test_fuzz.py runs 300).

    python benchmarks/bench_fuzz.py [--n 2000] [--seed 18] [--texts 100] [--dump DIR]

Prints how many were accepted, refused (by error class), and how many ended in a traceback, a timeout, memory over
the limit, a bad sigma in the outputs or a crash, each failure with its index and a YAML file to reproduce it
(`python -m pipeline predict DIR/fuzz-<index>.yaml`), then the largest resident set and the slowest config.
Exit status 1 when anything failed.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from tests.config_fuzz import MAX_RSS_MB, TIMEOUT_S, fuzz_configs, fuzz_texts, run_fuzz  # noqa: E402

FAILURES = ("traceback", "timeout", "memory", "bad_sigma", "bad_refusal", "crash")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="fuzzed configs (default 2000)")
    parser.add_argument("--seed", type=int, default=18, help="seed of the generator (default 18)")
    parser.add_argument("--texts", type=int, default=100, help="raw files for the YAML reader besides (default 100)")
    parser.add_argument("--dump", type=Path, default=None, help="folder for the failing configs (default: a temp one)")
    args = parser.parse_args()
    dump = args.dump or Path(tempfile.mkdtemp(prefix="bench-fuzz-"))
    items = fuzz_configs(args.seed, args.n) + fuzz_texts(args.seed, args.texts)
    t0 = time.perf_counter()

    def progress(i: int) -> None:
        if (i + 1) % 250 == 0:
            print(f"  {i + 1} / {len(items)} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)

    outcomes = run_fuzz(items, dump_dir=dump, progress=progress)
    wall = time.perf_counter() - t0
    kinds = collections.Counter(o.kind for o in outcomes)
    refused = collections.Counter(o.error_class for o in outcomes if o.kind == "refused")
    print(f"seed {args.seed}: {args.n} configs + {args.texts} raw files in {wall:.1f} s "
          f"(limits {TIMEOUT_S:g} s, {MAX_RSS_MB:g} MB per config)")  # fmt: skip
    print(f"accepted    {kinds['accepted']}")
    print(f"refused     {kinds['refused']}  " + ", ".join(f"{k} {v}" for k, v in refused.most_common()))
    for kind in FAILURES:
        print(f"{kind:<11} {kinds[kind]}")
    print(f"max RSS     {max(o.max_rss_mb for o in outcomes):.0f} MB")
    slowest = max(outcomes, key=lambda o: o.seconds)
    print(f"max seconds {slowest.seconds:.2f} (item {slowest.index}, {slowest.kind})")
    warned = collections.Counter(w for o in outcomes for w in o.warnings)
    if warned:
        print("warnings    " + "; ".join(f"{w} ({n})" for w, n in warned.most_common(5)))
    failed = [o for o in outcomes if o.kind in FAILURES]
    for o in failed:
        print(f"\n[{o.index}] {o.kind} {o.error_class}: {o.message[:200]}\n{o.detail[-1500:]}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
